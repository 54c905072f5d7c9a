"""3D robots through the nodes (#30): Ant's and Humanoid's floating base travels on sim/odometry (for viewers,
REP 105) and, to the bit, on sim/state_complement with the observed contact forces, so that a lockstep run
through the nodes is the offline episode bit for bit, perturbations included; implant-run records the hinge joints
on JointState and the base on sim/odometry."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from implant_eval.episode import run_episode

from implant_bringup.run_config import RunConfig
from implant_bringup.stack import InProcessStack
from implant_core.bundle import ModelBundle
from implant_core.envs import Environment
from implant_core.perturbations import PerturbationConfig
from implant_recording.reader import read_recording
from implant_ros import topics
from implant_ros.conversions import ns_from_time, state_from_messages
from tests.conftest import next_domain_id

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def bundles(tmp_path_factory) -> dict[str, Path]:
    """Small random GAIL bundles (policy, reward, value) of the two floating-base robots."""
    root = tmp_path_factory.mktemp("floating")
    return {name: ModelBundle.random(name, seed=3, kind="gail").save(root / name.lower())
            for name in ("Ant", "Humanoid")}


@pytest.mark.parametrize("name,kind,sigma,steps", [("Ant", "none", 0.0, 40), ("Ant", "motor", 0.1, 40),
                                                   ("Ant", "transition", 0.05, 30), ("Humanoid", "motor", 0.1, 12)])
def test_a_lockstep_run_through_the_nodes_is_the_offline_episode_bit_for_bit(bundles, name, kind, sigma, steps):
    perturbation = PerturbationConfig(kind=kind, sigma=sigma, mode="test", seed=5)
    bundle = ModelBundle.load(bundles[name])
    offline = run_episode(bundle, "implant", perturbation, seed=5, budget=6, horizon=4, max_steps=steps)
    config = RunConfig(environment=name, method="implant", bundle=str(bundles[name]), budget=6, horizon=4,
                       max_episode_steps=steps, seed=5, record=False, perturbation=perturbation)
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        result = stack.run_episodes(1)[0]
    assert result.length == offline.length
    assert float(result.episode_return).hex() == offline.episode_return.hex(), (result.episode_return,
                                                                                offline.episode_return)


def test_the_shipped_ant_gail_plans_through_the_nodes_as_it_does_offline():
    """models/ant/gail (trained, not random) at its task file's B and H under motor noise: the nodes' episode is
    the offline one to the bit."""
    path = Path(__file__).resolve().parents[1] / "models" / "ant" / "gail"
    perturbation = PerturbationConfig(kind="motor", sigma=0.1, mode="test", seed=0)
    offline = run_episode(ModelBundle.load(path), "implant", perturbation, seed=0, max_steps=30)
    config = RunConfig(environment="Ant", method="implant", bundle=str(path), max_episode_steps=30, seed=0,
                       record=False, perturbation=perturbation)
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        result = stack.run_episodes(1)[0]
    assert (result.length, offline.length) == (30, 30)
    assert float(result.episode_return).hex() == offline.episode_return.hex(), (result.episode_return,
                                                                                offline.episode_return)


@pytest.fixture(scope="module")
def ant_run(bundles, tmp_path_factory) -> Path:
    """implant-run on Ant (IMPLANT with a random bundle, B=6, H=4, motor noise), two episodes of 25 steps."""
    out = tmp_path_factory.mktemp("ant_run") / "run"
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(next_domain_id())}
    run = subprocess.run([str(BIN / "implant-run"), "--env", "Ant", "--bundle", str(bundles["Ant"]), "--episodes",
                          "2", "--steps", "25", "--set", "budget=6", "--set", "horizon=4", "--seed", "2", "--output",
                          str(out), "--no-progress"], capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert run.stdout.count("episode ") >= 2, run.stdout
    return out / "run.mcap"


def test_implant_run_records_the_hinge_joints_and_the_floating_base(ant_run):
    recording = read_recording(ant_run)
    ant = Environment.named("Ant")
    states = [m for _, m in recording.decoded_relative(topics.JOINT_STATES)]
    odometry = {ns_from_time(m.header.stamp): m for _, m in recording.decoded_relative(topics.ODOMETRY)}
    complements = {ns_from_time(m.header.stamp): m for _, m in recording.decoded_relative(topics.STATE_COMPLEMENT)}
    assert len(states) > 20 and len(odometry) == len(complements) == len(states)
    hinges = ["hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3", "hip_4", "ankle_4"]
    assert all(list(m.name) == hinges and len(m.position) == len(m.velocity) == len(m.effort) == 8 for m in states)
    for msg in states:
        stamp = ns_from_time(msg.header.stamp)
        base = odometry[stamp]
        assert base.header.frame_id == "world" and base.child_frame_id == "torso"
        exact_qpos, exact_qvel = state_from_messages(ant, msg, complement=complements[stamp])
        qpos, qvel = state_from_messages(ant, msg, odometry=base)
        assert np.array_equal(qpos, exact_qpos) and np.allclose(qvel, exact_qvel, rtol=1e-14, atol=1e-15)
    # The torso moves: its recorded pose is the simulator's, step after step (not a constant).
    heights = [odometry[ns_from_time(m.header.stamp)].pose.pose.position.z for m in states]
    assert len(set(heights)) > 20 and all(0.2 < z < 1.2 for z in heights)
    assert recording.run_metadata()["environment"] == "Ant"


def test_a_recorded_ant_run_becomes_demonstrations_that_replay_bit_for_bit(ant_run):
    """Ant's states come back whole from a bag (joint_states and sim/state_complement: the base to the bit, the
    contact forces its observation holds), so demonstrations of it replay the recorded rewards exactly."""
    from implant_recording.demonstrations import demonstrations_from_recordings
    from tests.test_demos_from_bags import assert_demonstrations_replay

    demos = demonstrations_from_recordings([ant_run])
    assert demos.environment == "Ant" and len(demos.episode_starts) == 2 and demos.observations.shape[1] == 105
    assert_demonstrations_replay(demos)


def _gif_frames(path: Path) -> list[np.ndarray]:
    from PIL import Image

    with Image.open(path) as image:
        frames = []
        for i in range(image.n_frames):
            image.seek(i)
            frames.append(np.asarray(image.convert("RGB"), dtype=np.int16))
    return frames


def test_a_3d_robot_renders_in_3d_and_says_with_which_renderer(ant_run, tmp_path):
    """implant-bag render draws Ant with MuJoCo's renderer where EGL or OSMesa works, else a matplotlib
    projection, saying which; the side view, exact for planar robots only, is refused for it."""
    import ctypes.util

    from implant_recording.render import RenderError, render

    recording = read_recording(ant_run)
    states = recording.counts()["/joint_states"]
    auto = subprocess.run([str(BIN / "implant-bag"), "render", str(ant_run), "--out", str(tmp_path / "auto.gif"),
                           "--episode", "1", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert auto.returncode == 0, auto.stderr[-2000:]
    drawn = _gif_frames(tmp_path / "auto.gif")
    assert len(drawn) >= 20 and f"rendered {len(drawn)} frames" in auto.stdout
    with_gl = ctypes.util.find_library("EGL") or ctypes.util.find_library("OSMesa")
    if with_gl:
        assert "(mujoco (egl) view)" in auto.stdout or "(mujoco (osmesa) view)" in auto.stdout, auto.stdout
    else:
        assert "(projection view)" in auto.stdout and "no OpenGL backend" in auto.stderr, auto.stdout + auto.stderr
    # The robot moves from frame to frame (not one picture repeated), and frames differ from the projection's.
    assert np.abs(drawn[0] - drawn[-1]).mean() > 1.0
    projected = render(recording, tmp_path / "projection.gif", progress=False, view="projection")
    assert projected == states and projected.view == "projection"
    moved = _gif_frames(tmp_path / "projection.gif")
    assert np.abs(moved[0] - moved[-1]).mean() > 0.2
    with pytest.raises(RenderError, match="Ant moves in 3D: the side view draws planar robots"):
        render(recording, tmp_path / "side.gif", progress=False, view="side")


@pytest.mark.parametrize("name", ["Ant", "Humanoid"])
def test_the_robot_markers_pose_every_geom_in_3d(name):
    """sim/robot_markers for a floating-base robot: every geom (capsules as a cylinder and two spheres, spheres)
    where MuJoCo has it after a stretch of random steps, turned as MuJoCo turns it."""
    import mujoco
    from visualization_msgs.msg import Marker

    from implant_core.envs import Simulation
    from implant_ros.markers import RobotMarkers

    sim = Simulation(name, seed=4)
    sim.reset(4)
    rng = np.random.default_rng(4)
    for _ in range(15):
        sim.step(rng.uniform(sim.env.action_low, sim.env.action_high))
    data, model = sim.data, sim.env.model
    markers = RobotMarkers(sim.env).update(data, 123).markers
    solid = [g for g in range(model.ngeom) if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
    assert len(markers) == 1 + sum(3 if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 1 for g in solid)
    assert data.qpos[2] != sim.env.init_qpos[2] and abs(data.qpos[1]) > 1e-3, "the base moved in 3D"
    for g in solid:
        geom = model.geom(g).name
        body = next(m for m in markers if m.ns == f"robot/{geom}" and m.type in (Marker.CYLINDER, Marker.SPHERE)
                    and (m.type == Marker.CYLINDER) == (model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE))
        p, o = body.pose.position, body.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z], data.geom_xpos[g], atol=1e-12)
        rotation = np.empty(9)
        mujoco.mju_quat2Mat(rotation, np.array([o.w, o.x, o.y, o.z]))
        np.testing.assert_allclose(rotation, data.geom_xmat[g], atol=1e-9)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:  # the caps at both ends of the axis
            axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g][1]
            caps = sorted([m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in markers
                           if m.ns == f"robot/{geom}" and m.type == Marker.SPHERE)
            np.testing.assert_allclose(caps, sorted([list(data.geom_xpos[g] - axis), list(data.geom_xpos[g] + axis)]),
                                       atol=1e-12)


def test_the_foxglove_layout_shows_an_ant_run(ant_run):
    """docs/foxglove-layout.json works for Ant as for Hopper: every panel's topic and field is in its recording,
    the floating base's odometry among the 3D panel's topics."""
    from tests.test_visualization import check_layout_against

    recording = read_recording(ant_run)
    check_layout_against(recording, only_for_3d=())
    assert recording.counts()["/sim/odometry"] > 20


def test_foxgloves_readers_decode_an_ant_run(ant_run):
    """Foxglove's own readers (@mcap/core, @foxglove/rosmsg2-serialization) decode the floating base's odometry
    (fixed-size covariance arrays) and state complement as the Python readers do."""
    import json

    from tests.conftest import foxglove_scripts
    from tests.test_recording import _close, _plain

    script = foxglove_scripts() / "decode.mjs"
    result = subprocess.run(["node", str(script), str(ant_run)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    foxglove = [json.loads(line) for line in result.stdout.splitlines()]
    assert {"nav_msgs/msg/Odometry", "implant_msgs/msg/StateComplement"} <= {m["schema"] for m in foxglove}
    python = {(m.topic, m.log_time): _plain(decoded) for m, decoded in read_recording(ant_run).decoded()}
    checked = [m for m in foxglove if m["topic"] in ("/sim/odometry", "/sim/state_complement", "/joint_states")]
    assert len(checked) > 60
    mismatched = [(m["topic"], m["log_time"]) for m in checked
                  if not _close(m["message"], python[(m["topic"], int(m["log_time"]))])]
    assert not mismatched, f"{len(mismatched)} messages decode differently, first {mismatched[:3]}"
    odometry = next(m["message"] for m in checked if m["topic"] == "/sim/odometry")
    assert odometry["child_frame_id"] == "torso" and len(odometry["pose"]["covariance"]) == 36
