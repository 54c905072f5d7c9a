"""A robot the project has never seen (#30): its MJCF and task file, written here, go through ``implant-train
pipeline`` (tiny budgets) and then through the stack (``implant-run``) with the bundle the pipeline made; a bundle
knows the robot it was trained on, and a task file that is wrong is refused naming the file, the key, the reason."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from implant_core.bundle import BundleError, ModelBundle
from implant_core.envs import Environment, Simulation, TaskFileError, canonical_env_name
from implant_recording.reader import read_recording
from tests.conftest import next_domain_id

BIN = Path(sys.executable).parent

# A planar crawler: a torso on three root joints (x, z, pitch) and two legs on hinges, pushed by two motors.
INCHWORM_XML = """<mujoco model="inchworm">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.01" integrator="RK4"/>
  <default>
    <joint armature="0.05" damping="0.5" limited="true"/>
    <geom conaffinity="0" condim="3" contype="1" friction="1 0.1 0.1" rgba="0.8 0.6 0.4 1"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="20 20 0.1" conaffinity="1" rgba="0.8 0.9 0.8 1"/>
    <body name="torso" pos="0 0 0.25">
      <joint name="rootx" type="slide" axis="1 0 0" limited="false" damping="0" armature="0"/>
      <joint name="rootz" type="slide" axis="0 0 1" limited="false" damping="0" armature="0"/>
      <joint name="rooty" type="hinge" axis="0 1 0" limited="false" damping="0" armature="0"/>
      <geom name="torso_geom" type="capsule" fromto="-0.25 0 0 0.25 0 0" size="0.05"/>
      <body name="back_leg" pos="-0.25 0 0">
        <joint name="back_hip" type="hinge" axis="0 1 0" range="-60 60"/>
        <geom name="back_leg_geom" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.04"/>
      </body>
      <body name="front_leg" pos="0.25 0 0">
        <joint name="front_hip" type="hinge" axis="0 1 0" range="-60 60"/>
        <geom name="front_leg_geom" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.04"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="back_hip" ctrlrange="-1 1" gear="20"/>
    <motor joint="front_hip" ctrlrange="-1 1" gear="20"/>
  </actuator>
</mujoco>
"""

INCHWORM_TASK = """name: {name}
model: inchworm.xml
actuators: 2
frame_skip: 4
max_episode_steps: 200
observation:
  exclude_qpos: [rootx]
  qvel_clip: 10.0
reward:
  forward: rootx
  forward_weight: 1.0
  ctrl_cost_weight: 0.01
  healthy_reward: 0.0
termination: null
reset: {{noise_scale: 0.01, qvel_noise: uniform}}
planning: {{budget: 8, horizon: 10}}
nuisance: {{velocity_threshold: 0.3}}
"""


def write_robot(folder: Path, name: str, **replace: str) -> Path:
    """The inchworm's MJCF and task file in ``folder`` (names are per process: each test its own robot's)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "inchworm.xml").write_text(INCHWORM_XML)
    task = INCHWORM_TASK.format(name=name)
    for old, new in replace.items():
        assert old in task
        task = task.replace(old, new)
    path = folder / "inchworm.yaml"
    path.write_text(task)
    return path


def ros_env() -> dict[str, str]:
    return {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(next_domain_id())}


@pytest.mark.timeout(600)
def test_a_new_robot_goes_through_the_pipeline_and_then_the_stack(tmp_path):
    task = write_robot(tmp_path / "robot", "Inchworm")
    models = tmp_path / "models"
    pipeline = subprocess.run(
        [str(BIN / "implant-train"), "pipeline", "--env", str(task), "--seeds", "0", "--stages", "expert", "demos",
         "bc", "gail", "--models", str(models), "--runs", str(tmp_path / "runs"), "--num-cpus", "2",
         "--expert-steps", "600", "--expert-learning-starts", "200", "--expert-eval-every", "300",
         "--expert-buffer-size", "2000", "--export-checkpoint", "last", "--eval-episodes", "1",
         "--demo-episodes", "4", "--bc-steps", "50", "--gail-steps", "1024", "--n-steps", "512", "--no-progress"],
        capture_output=True, text=True, timeout=500)
    assert pipeline.returncode == 0, pipeline.stdout[-3000:] + pipeline.stderr[-3000:]
    for agent in ("expert", "bc", "bc_dropout", "gail"):  # under the robot's name
        bundle = ModelBundle.load(models / "inchworm" / agent)
        assert bundle.environment == str(task.resolve()) and Environment.named(bundle.environment).name == "Inchworm"
    gail = ModelBundle.load(models / "inchworm" / "gail", environment=str(task))
    assert gail.reward is not None and gail.value is not None and gail.policy.action_dim == 2

    run = subprocess.run(
        [str(BIN / "implant-run"), "--env", str(task), "--bundle", str(models / "inchworm" / "gail"),
         "--episodes", "1", "--steps", "40", "--output", str(tmp_path / "run"), "--no-progress"],
        capture_output=True, text=True, timeout=300, env=ros_env())
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "episode 1: return" in run.stdout and "over 40 steps (time_limit)" in run.stdout
    recording = read_recording(tmp_path / "run" / "run.mcap")
    states = [m for _, m in recording.decoded("/joint_states")]
    assert list(states[0].name) == ["rootx", "rootz", "rooty", "back_hip", "front_hip"] and len(states) >= 41
    assert recording.run_metadata()["environment"] == str(task.resolve())
    moved = [m.position[0] for m in states]
    assert np.ptp(moved) > 0, "the robot moved under the planner's actions"

    sweep = subprocess.run(
        [str(BIN / "implant-eval"), "sweep", "--envs", str(task), "--methods", "BC", "IMPLANT", "--settings",
         "motor 0.1", "--seeds", "0", "--models", str(models), "--results", str(tmp_path / "results"),
         "--max-steps", "30", "--num-cpus", "2"], capture_output=True, text=True, timeout=300)
    assert sweep.returncode == 0, sweep.stdout[-3000:] + sweep.stderr[-3000:]
    cells = sorted(p.name for p in (tmp_path / "results" / "cells").iterdir())
    assert cells == ["Inchworm__BC__motor_0.1__seed0__T30.json", "Inchworm__IMPLANT__motor_0.1__seed0__T30.json"]


def test_a_bundle_knows_its_robot(tmp_path):
    task = write_robot(tmp_path / "robot", "InchwormB")
    reference = canonical_env_name(str(task))
    bundle = ModelBundle.random(reference, seed=0, kind="gail").save(tmp_path / "bundle")
    assert ModelBundle.load(tmp_path / "bundle").environment == reference
    with pytest.raises(BundleError, match="trained on InchwormB, not Hopper"):
        ModelBundle.load(bundle, environment="Hopper")
    # The same robot's file changed since: another robot, as far as the bundle can tell.
    task.write_text(task.read_text().replace("ctrl_cost_weight: 0.01", "ctrl_cost_weight: 0.02"))
    with pytest.raises(BundleError, match=r"trained on another InchwormB: .*inchworm.yaml or its MJCF has changed"):
        ModelBundle.load(bundle)


def test_a_bundle_whose_task_file_is_gone_says_where_it_was(tmp_path):
    task = write_robot(tmp_path / "robot", "InchwormC")
    bundle = ModelBundle.random(canonical_env_name(str(task)), seed=0, kind="gail").save(tmp_path / "bundle")
    # In a new process (a container, another machine): the task file is not where the bundle saw it.
    task.rename(tmp_path / "robot" / "moved.yaml")
    code = (f"from implant_core.bundle import ModelBundle\n"
            f"ModelBundle.load({str(bundle)!r})\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode != 0
    assert (f"was trained on InchwormC, described by {task.resolve()}, which is not here: give its task file"
            in result.stderr), result.stderr[-2000:]
    # Given the task file where it is now, the same robot loads.
    code = (f"from implant_core.bundle import ModelBundle\n"
            f"print(ModelBundle.load({str(bundle)!r}, environment={str(tmp_path / 'robot' / 'moved.yaml')!r})"
            f".environment)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and result.stdout.strip().endswith("moved.yaml"), result.stderr[-2000:]


def test_a_task_file_that_is_wrong_is_refused_by_the_tools_naming_the_file_the_key_and_the_reason(tmp_path):
    cases = [
        ({"actuators: 2": "actuators: 3"}, "actuators: the task file says 3, inchworm.xml has 2"),
        ({"forward: rootx": "forward: {body: tail}"}, "reward.forward.body: no body 'tail' in inchworm.xml"),
        ({"termination: null": "termination:\n  healthy:\n    - {qpos: rootz, range: [0.5, 0.1]}"},
         "termination.healthy[0].range: cannot hold: low 0.5 is not below high 0.1"),
    ]
    for i, (replace, reason) in enumerate(cases):
        task = write_robot(tmp_path / f"robot{i}", f"Wrong{i}", **replace)
        run = subprocess.run([str(BIN / "implant-run"), "--env", str(task), "--dry-run"], capture_output=True,
                             text=True, timeout=120, env=ros_env())
        assert run.returncode != 0 and f"{task}: {reason}" in run.stderr, run.stderr[-2000:]
        train = subprocess.run([str(BIN / "implant-train"), "expert", "--env", str(task), "--out",
                                str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
        assert train.returncode != 0 and f"{task}: {reason}" in train.stderr, train.stderr[-2000:]
    # A name that a shipped environment has is refused too (bundles, recordings and models/ go by name).
    task = write_robot(tmp_path / "copycat", "hopper")
    with pytest.raises(TaskFileError, match="'hopper' is a shipped environment's name"):
        canonical_env_name(str(task))


def test_a_users_robot_steps_as_its_task_file_says(tmp_path):
    task = write_robot(tmp_path / "robot", "InchwormD")
    env = Environment.named(canonical_env_name(str(task)))
    assert env.joint_names == ("rootx", "rootz", "rooty", "back_hip", "front_hip") and env.obs_dim == 9
    sim = Simulation(env, seed=0)
    sim.reset()
    total = 0.0
    for t in range(200):  # a travelling wave through the legs crawls forward
        result = sim.step(np.sin(np.array([0.3 * t, 0.3 * t + 1.5])))
        total += result.reward
    assert result.truncated and result.info["reason"] == "time_limit" and sim.step_index == 200
    assert sim.qpos[0] > 0.5 and total > 0
