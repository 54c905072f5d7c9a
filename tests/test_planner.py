"""The batched IMPLANT planner against hand-made rewards/values and the plain reference implementation."""

from __future__ import annotations

import numpy as np
import pytest

from implant_core.bundle import BundleError, ModelBundle
from implant_core.envs import ENV_NAMES, Environment, Simulation
from implant_core.networks import MLP
from implant_core.planner import Planner, PlannerConfig
from implant_core.planner_reference import reference_returns


def linear(weights: np.ndarray, bias: float = 0.0) -> MLP:
    """A one-layer network: weights . x + bias."""
    return MLP([np.asarray(weights, dtype=np.float64)[None, :]], [np.array([bias])], "tanh")


def some_simulation(name: str, steps: int = 10, seed: int = 0) -> Simulation:
    sim = Simulation(name, seed=seed)
    sim.reset()
    for action in np.random.default_rng(seed).uniform(-0.3, 0.3, (steps, sim.env.nu)):
        sim.step(action)
    return sim


def some_state(name: str, steps: int = 10, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    sim = some_simulation(name, steps, seed)
    return sim.qpos, sim.qvel


def test_argmax_follows_a_hand_made_reward():
    env = Environment("Hopper")
    bundle = ModelBundle.random("Hopper", seed=1)
    # reward logit = 10 * a[0]: the best candidate is the one with the largest first action component.
    bundle.reward = linear(np.r_[np.zeros(env.obs_dim), 10.0, 0.0, 0.0])
    bundle.value = linear(np.zeros(env.obs_dim))
    planner = Planner(bundle, PlannerConfig(budget=16, horizon=1, gamma=0.9, threads=1))
    qpos, qvel = some_state("Hopper")
    decision = planner.decide(qpos, qvel)
    assert decision.chosen_index == int(np.argmax(decision.candidates[:, 0]))
    np.testing.assert_allclose(decision.returns, np.logaddexp(0, 10 * decision.candidates[:, 0]), rtol=1e-5)
    assert np.array_equal(decision.action, decision.candidates[decision.chosen_index])


@pytest.mark.parametrize("name", ENV_NAMES)
@pytest.mark.parametrize("horizon", [0, 1, 7])
def test_returns_match_the_reference_implementation(name, horizon):
    bundle = ModelBundle.random(name, seed=3)
    planner = Planner(bundle, PlannerConfig(budget=6, horizon=horizon, gamma=0.97, threads=2))
    sim = some_simulation(name, steps=30)  # Ant's feet on the ground: its contact forces observed
    qpos, qvel, features = sim.qpos, sim.qvel, sim.data_features()
    decision = planner.decide(qpos, qvel, features=features)
    expected = reference_returns(bundle, qpos, qvel, decision.candidates, horizon, 0.97, features=features)
    np.testing.assert_allclose(decision.returns, expected, rtol=2e-5, atol=2e-5)
    assert decision.chosen_index == int(np.argmax(expected))


def test_horizon_zero_uses_the_value_alone():
    env = Environment("Walker2d")
    bundle = ModelBundle.random("Walker2d", seed=2)
    bundle.value = linear(np.eye(env.obs_dim)[env.nq - 1])  # V(s) = root forward velocity (first qvel entry)
    qpos, qvel = some_state("Walker2d")
    decisions = []
    for reward_weight in (0.0, 50.0):
        bundle.reward = linear(np.r_[np.zeros(env.obs_dim), np.full(env.nu, reward_weight)])
        decisions.append(Planner(bundle, PlannerConfig(budget=10, horizon=0, seed=5, threads=1))
                         .decide(qpos, qvel))
    assert np.array_equal(decisions[0].returns, decisions[1].returns), "the reward must not matter at H = 0"
    sim = Simulation(env)
    velocities = []
    for action in decisions[0].candidates:
        sim.set_state(qpos, qvel)
        sim.step(action)
        velocities.append(sim.qvel[0])
    np.testing.assert_allclose(decisions[0].returns, velocities, rtol=1e-5, atol=1e-6)
    assert decisions[0].chosen_index == int(np.argmax(velocities))


def test_no_value_bootstrap_past_termination():
    env = Environment("Hopper")
    bundle = ModelBundle.random("Hopper", seed=0)
    bundle.reward = linear(np.zeros(env.obs_dim + env.nu), bias=-50.0)  # softplus(-50) ~ 0
    bundle.value = linear(np.zeros(env.obs_dim), bias=1000.0)
    qpos, qvel = some_state("Hopper")
    qvel[2] = -1.5  # pitching: with random actions about half the rollouts fall within the horizon
    planner = Planner(bundle, PlannerConfig(budget=20, horizon=20, gamma=1.0, threads=1, rollout_policy="uniform"))
    returns = planner.decide(qpos, qvel).returns
    fell, survived = returns < 1.0, np.isclose(returns, 1000.0, rtol=1e-4)
    assert fell.any() and survived.any(), returns
    assert np.all(fell | survived)


def test_planning_changes_nothing_outside_its_copy():
    sim = Simulation("Hopper", seed=0)
    sim.reset()
    sim.step(np.full(3, 0.2))
    qpos, qvel = sim.qpos, sim.qvel
    before = (sim.data.qpos.copy(), sim.data.qvel.copy(), sim.data.time, sim.data.qacc_warmstart.copy())
    planner = Planner(ModelBundle.random("Hopper"), PlannerConfig(budget=8, horizon=10, threads=2))
    planner.decide(sim.data.qpos, sim.data.qvel)
    after = (sim.data.qpos.copy(), sim.data.qvel.copy(), sim.data.time, sim.data.qacc_warmstart.copy())
    assert all(np.array_equal(a, b) for a, b in zip(before, after))
    assert np.array_equal(qpos, sim.qpos) and np.array_equal(qvel, sim.qvel)


@pytest.mark.parametrize("rollout_policy", ["mean", "sample", "uniform", "mixture"])
def test_same_seed_same_decision(rollout_policy):
    bundle = ModelBundle.random("HalfCheetah", seed=4)
    qpos, qvel = some_state("HalfCheetah")
    runs = []
    for _ in range(2):
        planner = Planner(bundle, PlannerConfig(budget=5, horizon=5, seed=9, rollout_policy=rollout_policy))
        runs.append([planner.decide(qpos, qvel) for _ in range(3)])
    for a, b in zip(*runs):
        assert np.array_equal(a.action, b.action) and np.array_equal(a.returns, b.returns)
    other = Planner(bundle, PlannerConfig(budget=5, horizon=5, seed=10, rollout_policy=rollout_policy))
    assert not np.array_equal(other.decide(qpos, qvel).candidates, runs[0][0].candidates)


def test_policy_and_reward_only_methods():
    bundle = ModelBundle.random("Hopper", seed=6)
    qpos, qvel = some_state("Hopper")
    env = Environment("Hopper")
    policy = Planner(bundle, PlannerConfig(method="policy")).decide(qpos, qvel)
    expected = env.clip_action(bundle.mean_action(env.observation(qpos, qvel)).astype(np.float64))
    assert np.array_equal(policy.action, expected) and policy.chosen_index == -1
    reward_only = Planner(bundle, PlannerConfig(method="reward_only", budget=30, horizon=3, seed=1))
    decision = reward_only.decide(qpos, qvel)
    from implant_core.seeding import PLANNER_STREAM, state_rng

    rng = state_rng(1, PLANNER_STREAM, qpos, qvel)
    np.testing.assert_array_equal(decision.candidates, rng.uniform(env.action_low, env.action_high, (30, 3)))
    assert decision.chosen_index == int(np.argmax(decision.returns))


def test_planning_needs_reward_and_value():
    bundle = ModelBundle.random("Hopper")
    bundle.reward = None
    with pytest.raises(BundleError, match="learned reward"):
        Planner(bundle, PlannerConfig(method="implant"))
    Planner(bundle, PlannerConfig(method="policy"))  # a policy-only bundle is fine for the policy method


@pytest.mark.parametrize("field,value", [("method", "mpc"), ("budget", 0), ("horizon", -1), ("gamma", 1.5),
                                         ("rollout_policy", "greedy"), ("deadline_fallback", "wait")])
def test_bad_configuration_is_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        Planner(ModelBundle.random("Hopper"), PlannerConfig(**{field: value}))


@pytest.mark.parametrize("fallback", ["best_so_far", "policy_mean"])
def test_deadline_is_never_waited_for(fallback):
    bundle = ModelBundle.random("Walker2d")
    planner = Planner(bundle, PlannerConfig(budget=20, horizon=200, deadline_fallback=fallback))
    qpos, qvel = some_state("Walker2d")
    decision = planner.decide(qpos, qvel, deadline_s=0.002)
    assert not decision.deadline_met and decision.fallback == fallback
    assert decision.horizon_reached < 200
    if fallback == "policy_mean":
        policy = Planner(bundle, PlannerConfig(method="policy")).decide(qpos, qvel)
        assert np.array_equal(decision.action, policy.action)
    else:
        assert np.array_equal(decision.action, decision.candidates[decision.chosen_index])
    assert planner.decide(qpos, qvel, deadline_s=60).deadline_met


@pytest.mark.parametrize("horizon", [0, 1, 2])
def test_a_deadline_passed_in_the_last_step_or_the_scoring_is_reported_missed(horizon):
    planner = Planner(ModelBundle.random("Hopper"), PlannerConfig(budget=20, horizon=horizon))
    qpos, qvel = some_state("Hopper")
    decision = planner.decide(qpos, qvel, deadline_s=1e-6)
    assert decision.planning_time_s > 1e-6
    assert not decision.deadline_met


def test_a_newer_state_preempts_the_plan_with_the_best_candidate_so_far():
    planner = Planner(ModelBundle.random("Hopper", seed=3), PlannerConfig(budget=8, horizon=40))
    qpos, qvel = some_state("Hopper")
    checks = []
    decision = planner.decide(qpos, qvel, should_stop=lambda: checks.append(1) or len(checks) >= 5)
    assert decision.fallback == "preempted" and decision.deadline_met
    assert decision.horizon_reached == 5 and decision.plan.shape == (5, 3)
    # Cut at depth 5, it is the plan an H=5 decision makes (the same draws, value bootstrapped at depth 5).
    short = planner.decide(qpos, qvel, horizon=5)
    np.testing.assert_array_equal(decision.returns, short.returns)
    np.testing.assert_array_equal(decision.action, short.action)


def test_warm_start_puts_the_shifted_plan_in_candidate_zero_and_leaves_the_others():
    bundle = ModelBundle.random("Hopper", seed=4)
    planner = Planner(bundle, PlannerConfig(budget=6, horizon=8, gamma=0.99, threads=1))
    qpos, qvel = some_state("Hopper")
    cold = planner.decide(qpos, qvel)
    nominal = np.full((8, 3), 0.3)
    warm = planner.decide(qpos, qvel, nominal=nominal)
    np.testing.assert_array_equal(warm.candidates[0], nominal[0])
    np.testing.assert_array_equal(warm.candidates[1:], cold.candidates[1:])
    np.testing.assert_array_equal(warm.returns[1:], cold.returns[1:])
    # Candidate 0's score is that of the nominal sequence itself.
    expected = reference_returns(bundle, qpos, qvel, warm.candidates[:1], 8, 0.99, nominal=nominal)
    np.testing.assert_allclose(warm.returns[0], expected[0], rtol=2e-5, atol=2e-5)
    if warm.chosen_index == 0:
        np.testing.assert_array_equal(warm.plan, nominal)


def test_confounded_bundle_plans_with_its_own_observation():
    env = Environment("Hopper")
    bundle = ModelBundle.random("Hopper", variant="action_nuisance", seed=2)
    planner = Planner(bundle, PlannerConfig(budget=4, horizon=6, gamma=0.99, threads=1))
    qpos, qvel = some_state("Hopper")
    with pytest.raises(ValueError, match="nuisance"):
        planner.decide(qpos, qvel)
    decision = planner.decide(qpos, qvel, nuisance=np.zeros(env.nu))
    expected = reference_returns(bundle, qpos, qvel, decision.candidates, 6, 0.99)
    np.testing.assert_allclose(decision.returns, expected, rtol=2e-5, atol=2e-5)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_rollouts_observe_what_the_simulator_observes(name):
    """The planner's batch steps as the simulator steps, and reads the same MjData features after each step
    (Ant's contact forces: mj_rnePostConstraint on what mj_step left, as Gymnasium reads them)."""
    from implant_core.planner import RolloutDynamics

    env = Environment(name)
    start = some_simulation(name, steps=30)
    dynamics = RolloutDynamics(env, nsim=3, threads=2)
    dynamics.restore(start.qpos, start.qvel)
    sim = Simulation(env)
    sim.reset()
    sim.set_state(start.qpos, start.qvel)
    touched = 0
    for action in np.random.default_rng(5).uniform(-1, 1, (40, env.nu)):
        dynamics.step(np.broadcast_to(action, (3, env.nu)))
        sim.step(action)
        assert np.array_equal(dynamics.qpos[2], sim.qpos) and np.array_equal(dynamics.qvel[1], sim.qvel)
        assert np.array_equal(dynamics.features[0], sim.data_features())
        touched += bool(np.any(sim.data_features()))
    if env.data_dim:
        assert touched >= 5, "the feet touched the ground: contact forces were compared, not zeros"


@pytest.mark.parametrize("name,threads", [("Hopper", 2), ("Ant", 2), ("Ant", 1)])
def test_rollouts_that_ended_are_not_stepped(name, threads):
    """Stepping only some simulations (the rollouts still alive) steps those as the simulator would and leaves
    the others' state and MjData features as they were (Ant's: one MjData per rollout on threads; Hopper's: the
    batch; on the caller alone with one thread)."""
    from implant_core.planner import RolloutDynamics

    env = Environment(name)
    start = some_simulation(name, steps=30)
    dynamics = RolloutDynamics(env, nsim=5, threads=threads)
    dynamics.restore(start.qpos, start.qvel)
    sim = Simulation(env)
    sim.reset()
    sim.set_state(start.qpos, start.qvel)
    actions = np.random.default_rng(7).uniform(-1, 1, (25, env.nu))
    for action in actions[:5]:
        dynamics.step(np.broadcast_to(action, (5, env.nu)))
        sim.step(action)
    frozen = dynamics.qpos[[0, 3]].copy(), dynamics.qvel[[0, 3]].copy(), dynamics.features[[0, 3]].copy()
    for action in actions[5:]:
        dynamics.step(np.broadcast_to(action, (5, env.nu)), ids=np.array([1, 2, 4], dtype=np.int32))
        sim.step(action)
    for i in (1, 2, 4):
        assert np.array_equal(dynamics.qpos[i], sim.qpos) and np.array_equal(dynamics.qvel[i], sim.qvel)
        assert np.array_equal(dynamics.features[i], sim.data_features())
    assert not np.array_equal(frozen[0][0], sim.qpos), "the stepped simulations moved on"
    for before, now in zip(frozen, (dynamics.qpos[[0, 3]], dynamics.qvel[[0, 3]], dynamics.features[[0, 3]])):
        assert np.array_equal(before, now)


def test_an_error_in_a_rollout_thread_reaches_the_caller():
    """Whichever thread steps a bad simulation index (the caller or a worker), the error reaches the caller,
    and only after every thread has finished its share."""
    from implant_core.planner import RolloutDynamics

    env = Environment("Ant")
    start = some_simulation("Ant", steps=5)
    dynamics = RolloutDynamics(env, nsim=6, threads=2)
    dynamics.restore(start.qpos, start.qvel)
    for _ in range(3):
        with pytest.raises(IndexError):
            dynamics.step(np.zeros((6, env.nu)), ids=np.array([0, 1, 2, 99, 3, 4], dtype=np.int32))
    dynamics.restore(start.qpos, start.qvel)
    assert not dynamics.step(np.zeros((6, env.nu))).any()
