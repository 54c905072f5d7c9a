"""implant_core's environment definitions reproduce Gymnasium's v5 environments step for step."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from implant_core.envs import ENV_NAMES, ENV_SPECS, Environment, Simulation
from implant_core.gym_env import ImplantEnv
from implant_core.observations import ObservationModel

_GYMNASIUM_ONLY_XML = {"HalfCheetah": ' settotalmass="14"'}  # applied by implant_core.envs instead (no warning)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_vendored_xml_is_gymnasiums(name):
    import gymnasium.envs.mujoco as gym_mujoco

    import implant_core

    ours = (Path(implant_core.__file__).parent / "assets" / ENV_SPECS[name].xml_file).read_text()
    theirs = (Path(gym_mujoco.__file__).parent / "assets" / ENV_SPECS[name].xml_file).read_text()
    ours = "\n".join(line for line in ours.splitlines() if "implant_core.envs applies" not in line)
    assert ours == "\n".join(theirs.replace(_GYMNASIUM_ONLY_XML.get(name, ""), "").splitlines())


@pytest.mark.parametrize("name", ENV_NAMES)
def test_compiled_model_is_gymnasiums_array_for_array(name):
    theirs = gym.make(ENV_SPECS[name].gym_id).unwrapped.model
    ours = Environment(name).model
    fields = [f for f in dir(ours) if not f.startswith("_") and isinstance(getattr(ours, f), np.ndarray)]
    assert "body_mass" in fields and "body_inertia" in fields
    differing = [f for f in fields if not np.array_equal(getattr(ours, f), getattr(theirs, f), equal_nan=True)]
    assert differing == []


@pytest.mark.parametrize("seed", [7, 8, 9])
@pytest.mark.parametrize("name", ENV_NAMES)
def test_matches_gymnasium_for_1000_steps(name, seed):
    """Same seed, same actions: identical observation, reward and termination, resets included."""
    reference = gym.make(ENV_SPECS[name].gym_id)
    sim = Simulation(name)
    obs_ref, _ = reference.reset(seed=seed)
    assert np.array_equal(obs_ref, sim.reset(seed=seed))
    rng = np.random.default_rng(seed - 6)
    # Larger-than-bounds actions too: both must pass them to MuJoCo unclipped in the same way.
    actions = rng.uniform(-1.2, 1.2, size=(1000, sim.env.nu)).astype(np.float32)
    episodes = 0
    for t, action in enumerate(actions):
        obs_ref, reward_ref, terminated_ref, truncated_ref, _ = reference.step(action)
        result = sim.step(action)
        assert np.array_equal(obs_ref, result.observation), f"observation differs at step {t}"
        assert reward_ref == result.reward, f"reward differs at step {t}"
        assert terminated_ref == result.terminated, f"termination differs at step {t}"
        assert truncated_ref == result.truncated, f"truncation differs at step {t}"
        if terminated_ref or truncated_ref:
            episodes += 1
            obs_ref, _ = reference.reset()
            assert np.array_equal(obs_ref, sim.reset())
    if ENV_SPECS[name].terminates:
        assert episodes > 1, "random actions should end several episodes, exercising termination and reset"


@pytest.mark.parametrize("name", ENV_NAMES)
def test_gym_adapter_matches_gymnasium(name):
    ours, reference = ImplantEnv(name), gym.make(ENV_SPECS[name].gym_id)
    obs, _ = ours.reset(seed=3)
    obs_ref, _ = reference.reset(seed=3)
    assert np.array_equal(obs, obs_ref)
    for action in np.random.default_rng(0).uniform(-1, 1, (50, ours.action_space.shape[0])).astype(np.float32):
        a, b = ours.step(action), reference.step(action)
        assert np.array_equal(a[0], b[0]) and a[1:4] == b[1:4]
        if a[2] or a[3]:
            break


@pytest.mark.parametrize("name", ENV_NAMES)
def test_batched_state_functions_match_single_states(name):
    env = Environment(name)
    sim = Simulation(env, seed=0)
    sim.reset()
    states = []
    for action in np.random.default_rng(2).uniform(-1, 1, (40, env.nu)):
        x_before = env.forward_position(sim.data)
        result = sim.step(action)
        states.append((x_before, env.forward_position(sim.data), sim.qpos, sim.qvel, sim.data.cfrc_ext.copy(),
                       sim.data_features(), action, result.reward, result.terminated, result.observation))
        if result.terminated:
            break
    x_before, x_after, qpos, qvel, forces, features, actions, rewards, terminated, obs = map(np.array, zip(*states))
    reward, _ = env.reward(x_before, qpos, qvel, actions, x_after=x_after, contact_forces=forces)
    np.testing.assert_allclose(reward, rewards, rtol=0, atol=1e-12)
    assert np.array_equal(env.terminated(qpos, qvel), terminated)
    assert np.array_equal(env.observation(qpos, qvel, features), obs)
    assert env.observation(qpos, qvel, features).shape == (len(states), env.obs_dim)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_health_of_one_state_is_the_batched_rule(name):
    """is_healthy of one state (Python floats, the simulator's per-step path) agrees with the batched rule the
    planner uses, near each range's edges, at them, and with NaN and infinite entries."""
    env = Environment(name)
    rng = np.random.default_rng(3)
    base = np.concatenate([env.init_qpos, env.init_qvel])
    edges = [b for r in env.spec.healthy for b in (r.low, r.high) if np.isfinite(b)] or [0.0]
    states = []
    for _ in range(600):
        state = base + rng.normal(0, rng.choice([0.01, 0.3, 3.0, 300.0]), base.size)
        for _ in range(rng.integers(0, 3)):  # entries put on an edge, or made NaN or infinite
            state[rng.integers(state.size)] = rng.choice([*edges, np.nan, np.inf, -np.inf])
        states.append(state)
    states = np.array(states)
    qpos, qvel = states[:, :env.nq], states[:, env.nq:]
    batched = env.is_healthy(qpos, qvel)
    one = np.array([env.is_healthy(p, v) for p, v in zip(qpos, qvel)])
    assert np.array_equal(one, batched)
    if env.spec.healthy:
        assert 0.05 < batched.mean() < 0.95, "both healthy and unhealthy states were compared"


def test_unstable_simulation_ends_the_episode_as_truncated():
    sim = Simulation("Hopper", seed=0)
    sim.reset()
    sim.set_state(sim.qpos, np.full(sim.env.nv, 1e12))
    result = sim.step(np.zeros(3))
    assert result.truncated and result.info["reason"].startswith("unstable simulation")


def test_wrong_action_shape_is_an_error():
    with pytest.raises(ValueError, match="shape"):
        Simulation("Walker2d", seed=0).step(np.zeros(3))


def test_unknown_environment_is_an_error():
    with pytest.raises(ValueError, match="unknown environment"):
        Environment("Pendulum")


@pytest.mark.parametrize("name", ENV_NAMES)
def test_nuisance_features(name):
    env = Environment(name)
    qvel = np.zeros((2, env.nv))
    qvel[0, 0] = env.spec.velocity_threshold + 0.5
    state = ObservationModel(env, "state_nuisance")
    assert state.nuisance(qvel, None).ravel().tolist() == [1.0, 0.0]
    assert state.nuisance(qvel, None, "test").ravel().tolist() == [0.0, 0.0]
    action = ObservationModel(env, "action_nuisance")
    previous = np.linspace(-1, 1, env.nu)
    assert np.array_equal(action.nuisance(qvel[0], previous), previous)
    noise = action.nuisance(qvel[0], previous, "test", np.random.default_rng(0))
    assert noise.shape == (env.nu,) and not np.array_equal(noise, previous)
    assert np.all(noise >= env.action_low) and np.all(noise <= env.action_high)
    with pytest.raises(ValueError, match="unknown observation variant"):
        ObservationModel(env, "pixels")
