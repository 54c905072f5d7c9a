"""Environments are task files (#30): the three shipped ones load from implant_core/assets/*.yaml, a copy of one
anywhere behaves the same, and a task file that is wrong is refused with the file, the key and the reason."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import implant_core
from implant_core.envs import ENV_NAMES, ENV_SPECS, Environment, Simulation, TaskFileError, load_task

ASSETS = Path(implant_core.__file__).parent / "assets"


@pytest.mark.parametrize("name", ENV_NAMES)
def test_each_shipped_environment_is_its_task_file(name):
    spec = ENV_SPECS[name]
    assert Path(spec.task_file).parent == ASSETS and Path(spec.task_file).suffix == ".yaml"
    assert load_task(spec.task_file) == spec
    env = Environment(name)
    assert env.nu == spec.actuators
    assert env.obs_dim == env.nq - len(spec.exclude_qpos) + env.nv + env.data_dim  # the root's x (and y) left out


def user_task(tmp_path: Path, base: str = "hopper.yaml", **changes) -> Path:
    """A copy of a shipped task file in a folder of the user's, its model given by absolute path, with
    ``changes`` ('reward.ctrl_cost_weight': 0.5, a value of None deletes the key)."""
    task = yaml.safe_load((ASSETS / base).read_text())
    task["model"] = str(ASSETS / task["model"])
    for key, value in changes.items():
        *parents, last = key.split(".")
        node = task
        for part in parents:
            node = node[part]
        if value is None:
            del node[last]
        else:
            node[last] = value
    path = tmp_path / "my_robot.yaml"
    path.write_text(yaml.safe_dump(task, sort_keys=False))
    return path


def test_a_task_file_anywhere_makes_the_same_environment(tmp_path):
    spec = load_task(user_task(tmp_path, name="MyHopper"))
    ours, shipped = Simulation(Environment(spec), seed=4), Simulation("Hopper", seed=4)
    assert np.array_equal(ours.reset(), shipped.reset())
    for action in np.random.default_rng(0).uniform(-1, 1, (60, 3)):
        a, b = ours.step(action), shipped.step(action)
        assert np.array_equal(a.observation, b.observation) and a.reward == b.reward
        assert (a.terminated, a.truncated) == (b.terminated, b.truncated)
        if a.terminated:
            break
    # A value changed in the file changes the environment: the control cost weighs 500 times more.
    heavier = Simulation(Environment(load_task(user_task(tmp_path, **{"reward.ctrl_cost_weight": 0.5}))), seed=4)
    heavier.reset()
    assert heavier.step(np.ones(3)).reward < Simulation("Hopper", seed=4).step(np.ones(3)).reward - 1.0


@pytest.mark.parametrize("changes, key, reason", [
    ({"frame_skip": None}, "frame_skip", "missing"),
    ({"frame_skip": 0}, "frame_skip", "must be >= 1"),
    ({"reward.ctrl_cost_weight": "a lot"}, "reward.ctrl_cost_weight", "must be a finite number"),
    ({"rewrd": {}}, "rewrd", "unknown key"),
    ({"reset.qvel_noise": "gaussian"}, "reset.qvel_noise", "must be one of uniform, normal"),
    ({"termination.healthy": [{"qpos": "rootz", "range": [0.7, 0.2]}]}, "termination.healthy[0].range",
     "cannot hold: low 0.7 is not below high 0.2"),
    ({"termination.healthy": [{"qpos": "rootz"}]}, "termination.healthy[0]", "must be {qpos: <entry>"),
    ({"model": "/nowhere/robot.xml"}, "model", "no such file /nowhere/robot.xml"),
    ({"observation.data": [{"field": "xpos"}]}, "observation.data[0].field", "must be one of cfrc_ext, cfrc_int"),
    ({"reward.forward": {"center_of_mass": True, "body": "torso"}}, "reward.forward",
     "must be a slide joint's name, {body: <body>, axis: x|y|z} or {center_of_mass: true, axis: x|y|z}"),
    ({"reward.ctrl_cost_of": "force"}, "reward.ctrl_cost_of", "must be one of action, ctrl"),
    ({"reward.contact_cost": {"weight": 1.0, "force_range": [1, -1]}}, "reward.contact_cost.force_range",
     "cannot hold: low 1 is not below high -1"),
    ({"reward.contact_cost": {"weight": 1.0, "cap": 3}}, "reward.contact_cost.cap", "unknown key"),
    ({"reference_returns": {"source": "a paper", "returns": {"SAC": "high"}}}, "reference_returns.returns.SAC",
     "must be a finite number"),
    ({"reference_returns": {"source": "a paper", "returns": {"SAC": -5}}}, "reference_returns.returns.SAC",
     "must be above 0"),
    ({"reference_returns": {"source": "a paper", "returns": [4616]}}, "reference_returns.returns",
     "must map algorithms to their returns"),
    ({"reference_returns": {"returns": {"SAC": 4616}}}, "reference_returns.source", "missing"),
    ({"reference_returns": {"source": "a paper", "returns": {"SAC": 1}, "steps": 5}}, "reference_returns.steps",
     "unknown key"),
])
def test_a_wrong_task_file_is_refused_naming_the_file_the_key_and_the_reason(tmp_path, changes, key, reason):
    path = user_task(tmp_path, **changes)
    with pytest.raises(TaskFileError) as error:
        load_task(path)
    assert error.value.key == key and reason in error.value.reason, str(error.value)
    assert str(error.value).startswith(f"{path}: {key}: ")


@pytest.mark.parametrize("changes, key, reason", [
    ({"actuators": 4}, "actuators", "the task file says 4, hopper.xml has 3"),
    ({"reward.forward": "rootq"}, "reward.forward", "no joint 'rootq' in hopper.xml; joints: rootx, rootz"),
    ({"reward.forward": "rooty"}, "reward.forward", "'rooty' is not a slide joint"),
    ({"observation.exclude_qpos": ["tail"]}, "observation.exclude_qpos",
     "no qpos entry 'tail' in hopper.xml; entries: rootx, rootz, rooty, thigh_joint"),
    ({"termination.healthy": [{"qpos": "neck", "range": [0, 1]}]}, "termination.healthy[0].qpos",
     "no qpos entry 'neck'"),
    ({"termination.healthy": [{"state_from": 40, "range": [0, 1]}]}, "termination.healthy[0].state_from",
     "40 is past the state's 12 entries"),
    ({"observation.data": [{"field": "cfrc_ext", "from_row": 9}]}, "observation.data[0].from_row",
     "9 is past cfrc_ext's 5 rows in hopper.xml"),
    ({"reward.forward": {"body": "tail"}}, "reward.forward.body",
     "no body 'tail' in hopper.xml; bodies: world, torso, thigh, leg, foot"),
])
def test_a_task_file_the_model_cannot_hold_is_refused_when_compiled(tmp_path, changes, key, reason):
    path = user_task(tmp_path, **changes)
    with pytest.raises(TaskFileError) as error:
        Environment(load_task(path))
    assert error.value.key == key and reason in error.value.reason, str(error.value)
    assert error.value.path == str(path.resolve())


def test_a_model_that_does_not_compile_or_is_not_yaml_is_refused(tmp_path):
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body><joint type='hinge'/></body></worldbody></mujo>")
    with pytest.raises(TaskFileError, match=r"model: broken.xml does not compile: "):
        Environment(load_task(user_task(tmp_path, model=str(broken))))
    not_yaml = tmp_path / "robot.yaml"
    not_yaml.write_text("name: [unclosed\n")
    with pytest.raises(TaskFileError, match=r"robot.yaml: \(file\): is not YAML"):
        load_task(not_yaml)
    with pytest.raises(TaskFileError, match=r"cannot be read"):
        load_task(tmp_path / "missing.yaml")


def test_a_floating_base_is_named_entry_by_entry():
    """Ant's free joint: its seven qpos and six qvel entries are named <joint>:<part>, which task files use."""
    ant = Environment("Ant")
    assert ant.qpos_names[:7] == ("root:x", "root:y", "root:z", "root:qw", "root:qx", "root:qy", "root:qz")
    assert ant.qvel_names[:6] == ("root:vx", "root:vy", "root:vz", "root:wx", "root:wy", "root:wz")
    assert ant.qpos_names[7:] == ant.joint_names[1:] == ant.scalar_joints and not ant.ball_joints
    assert [(f.joint, f.body, f.on_world, f.qpos_address, f.dof_address) for f in ant.free_joints] == \
        [("root", "torso", True, 0, 0)]
    assert list(ant.scalar_qpos) == list(range(7, 15)) and list(ant.scalar_qvel) == list(range(6, 14))
    assert ant.obs_dim == 13 + 14 + 13 * 6 == 105 and ant.needs_post_constraint
    # Ant's health is a closed interval on the root's height and a finite state: both edges healthy, NaN not.
    qpos, qvel = ant.init_qpos.copy(), ant.init_qvel.copy()
    heights = np.array([0.2, 1.0, 0.19, 1.01])
    states = np.repeat(qpos[None], 5, axis=0)
    states[:4, 2] = heights
    states[4, 3] = np.nan
    assert ant.is_healthy(states, np.repeat(qvel[None], 5, axis=0)).tolist() == [True, True, False, False, False]
    humanoid = Environment("Humanoid")
    assert humanoid.obs_dim == 348 and humanoid.spec.forward_center_of_mass and humanoid.nu == 17


def test_a_bundles_card_holds_its_return_against_the_tasks_published_ones(tmp_path):
    """Ant has no paper's numbers: its task file's reference returns are what a card measures a bundle by."""
    from implant_core.bundle import ModelBundle
    from implant_core.envs import ENV_SPECS

    known = ENV_SPECS["Ant"].reference_returns
    assert dict(known.returns) == {"SAC": 4616.0, "TQC": 3339.0, "TD3": 5813.0} and "Ant-v3" in known.source
    assert known.closest("TQC (SBX, JAX)") == ("TQC", 3339.0) and known.closest("GAIL (TRPO)") == ("SAC", 4616.0)
    bundle = ModelBundle.random("Ant", seed=1, kind="gail")
    bundle.card = {"evaluation": {"return_mean": 2308.0, "seeds": "100..109"}}
    card = (bundle.save(tmp_path / "ant") / "card.md").read_text()
    assert ("- known returns: SAC 4616, TQC 3339, TD3 5813 (rl-baselines3-zoo benchmark.md, Ant-v3, 1M steps, one "
            "run each); this evaluation, 2308: 50 % of SAC's, 69 % of TQC's, 40 % of TD3's") in card, card
    # A task without them (the paper's three: its Table 1 is theirs) has no such line; nor a card without a return.
    hopper = ModelBundle.random("Hopper", seed=1, kind="gail")
    hopper.card = {"evaluation": {"return_mean": 3000.0}}
    assert "known returns" not in (hopper.save(tmp_path / "hopper") / "card.md").read_text()
    bundle.card = {}
    assert (bundle.save(tmp_path / "ant_untested") / "card.md").read_text().splitlines()[-1] == (
        "- known returns: SAC 4616, TQC 3339, TD3 5813 (rl-baselines3-zoo benchmark.md, Ant-v3, 1M steps, one "
        "run each)")
