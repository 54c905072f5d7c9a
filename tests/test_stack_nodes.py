"""Planner and perturbation nodes in process, with the simulator: lockstep episodes, perturbations, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from implant_core.bundle import ModelBundle
from implant_core.envs import Environment, Simulation
from implant_core.perturbations import PerturbationConfig, Perturber
from implant_core.planner import Planner, PlannerConfig
from implant_msgs.msg import ActionCommand, AppliedPerturbation, NuisanceFeatures, PlannerDiagnostics
from implant_perturbation_node.perturbation_node import PerturbationNode
from implant_planner_node.planner_node import PlannerNode
from implant_ros import topics
from implant_ros.conversions import make_action_command, state_from_joint_state
from implant_ros.managed import ParameterError, bring_up
from implant_ros.qos import LOOP_QOS
from implant_sim_node.sim_node import SimNode
from tests.conftest import spin_until
from tests.ros_clients import SimClient


def params(**values) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


class Recorder(Node):
    """Collects the planner's and the perturbation node's outputs."""

    def __init__(self, context) -> None:
        super().__init__("test_recorder", context=context)
        self.diagnostics: list[PlannerDiagnostics] = []
        self.applied: list[AppliedPerturbation] = []
        self.nuisance: list[NuisanceFeatures] = []
        self.create_subscription(PlannerDiagnostics, topics.PLANNER_DIAGNOSTICS, self.diagnostics.append, LOOP_QOS)
        self.create_subscription(AppliedPerturbation, topics.APPLIED_PERTURBATION, self.applied.append, LOOP_QOS)
        self.create_subscription(NuisanceFeatures, topics.NUISANCE_FEATURES, self.nuisance.append, LOOP_QOS)


def start_stack(executor, ros_context, bundle_path, sim=None, planner=None, perturbation=None):
    # Brought up as the lifecycle manager does: the simulator last (its activation starts the loop).
    nodes = {
        "perturbation": bring_up(PerturbationNode(context=ros_context, parameter_overrides=params(
            **({"environment": "Hopper"} | (perturbation or {}))))),
        "planner": bring_up(PlannerNode(context=ros_context, parameter_overrides=params(
            **({"bundle": str(bundle_path), "budget": 6, "horizon": 5, "seed": 1} | (planner or {}))))),
        "client": SimClient(ros_context),
        "recorder": Recorder(ros_context),
    }
    nodes["sim"] = bring_up(SimNode(context=ros_context, parameter_overrides=params(
        **({"environment": "Hopper", "seed": 3, "expect_state_perturbation": True} | (sim or {})))))
    for node in nodes.values():
        executor.add_node(node)
    return nodes


def test_lockstep_episode_decisions_equal_the_direct_run(executor, ros_context, hopper_bundle):
    nodes = start_stack(executor, ros_context, hopper_bundle, sim={"max_episode_steps": 60})
    client, recorder = nodes["client"], nodes["recorder"]
    assert spin_until(executor, lambda: any(m.terminated or m.truncated for m in client.steps), timeout=60)
    ended = next(i for i, m in enumerate(client.steps) if m.terminated or m.truncated)
    episode_steps = [m for m in client.steps[:ended + 1] if m.episode == 0 and m.reason != "reset"]

    bundle = ModelBundle.load(hopper_bundle)
    planner = Planner(bundle, PlannerConfig(budget=6, horizon=5, seed=1))
    sim = Simulation("Hopper", seed=3, max_episode_steps=60)
    sim.reset()
    expected_actions, expected_rewards = [], []
    while True:
        decision = planner.decide(sim.qpos, sim.qvel)
        expected_actions.append(decision.action)
        result = sim.step(decision.action)
        expected_rewards.append(result.reward)
        if result.terminated or result.truncated:
            break
    assert len(episode_steps) == len(expected_actions) >= 5
    assert [list(m.action) for m in episode_steps] == [a.tolist() for a in expected_actions]
    assert [m.reward for m in episode_steps] == expected_rewards
    first = recorder.diagnostics[0]
    assert first.method == "implant" and first.budget == 6 and first.horizon == 5
    assert len(first.candidate_returns) == 6 and len(first.candidate_actions) == 6 * 3
    assert first.chosen_index == int(np.argmax(first.candidate_returns))
    assert first.planning_time_ms > 0 and first.deadline_met


def test_motor_noise_statistics_and_seeded_repeat(executor, ros_context, hopper_bundle):
    sigma = 0.2
    nodes = start_stack(executor, ros_context, hopper_bundle,
                        planner={"method": "policy"}, perturbation={"kind": "motor", "sigma": sigma, "seed": 5},
                        sim={"max_episode_steps": 1000})
    recorder = nodes["recorder"]
    assert spin_until(executor, lambda: len(recorder.applied) >= 400, timeout=60)
    noise = np.array([m.noise for m in recorder.applied[:400]])
    assert noise.shape == (400, 3)
    n = noise.size
    # mean within 4 standard errors of 0; std within 4 standard errors of sigma (se of std ~ sigma / sqrt(2n))
    assert abs(noise.mean()) < 4 * sigma / np.sqrt(n)
    assert abs(noise.std() - sigma) < 4 * sigma / np.sqrt(2 * n)
    applied = np.array([m.applied_action for m in recorder.applied[:400]])
    nominal = np.array([m.nominal_action for m in recorder.applied[:400]])
    np.testing.assert_array_equal(applied, np.clip(nominal + noise, -1, 1))
    # The noise of a step is a function of the seed and the state it was drawn for.
    perturber = Perturber(Environment.named("Hopper"), PerturbationConfig(kind="motor", sigma=sigma, seed=5))
    states = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m for m in nodes["client"].states}
    env = Environment.named("Hopper")
    for m, a in zip(recorder.applied[:20], nominal[:20]):
        qpos, qvel = state_from_joint_state(env, states[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec])
        np.testing.assert_array_equal(m.noise, perturber.perturb_step(a, qpos, qvel)[1])
    other = Perturber(env, PerturbationConfig(kind="motor", sigma=sigma, seed=6))
    assert not np.array_equal(other.perturb_step(nominal[0], qpos, qvel)[1], m.noise)


def test_pass_through_is_exact(executor, ros_context):
    pert = bring_up(PerturbationNode(context=ros_context, parameter_overrides=params(environment="Walker2d",
                                                                                   kind="none")))
    client = SimClient(ros_context)
    received = []
    client.create_subscription(ActionCommand, topics.SIM_ACTION, received.append, LOOP_QOS)
    planner_pub = client.create_publisher(ActionCommand, topics.PLANNER_ACTION, LOOP_QOS)
    for node in (pert, client):
        executor.add_node(node)
    assert spin_until(executor, lambda: planner_pub.get_subscription_count() > 0)
    sent = [make_action_command(np.random.default_rng(i).uniform(-3, 3, 6), 8_000_000 * i, 8_000_000 * (i + i % 3))
            for i in range(20)]
    for msg in sent:
        planner_pub.publish(msg)
    assert spin_until(executor, lambda: len(received) == 20)
    assert received == sent


def test_transition_noise_changes_the_simulated_trajectory(executor, ros_context, hopper_bundle):
    trajectories = []
    for sigma in (0.0, 0.01):
        nodes = start_stack(executor, ros_context, hopper_bundle, planner={"method": "policy"},
                            perturbation={"kind": "transition", "sigma": sigma, "seed": 2})
        client = nodes["client"]
        assert spin_until(executor, lambda: len(client.states) >= 30, timeout=30)
        trajectories.append([state_from_joint_state(Environment.named("Hopper"), m) for m in client.states[:30]])
        applied = nodes["recorder"].applied
        assert applied and all(len(m.noise) == 12 for m in applied)
        assert all((np.abs(m.noise) > 0).any() == (sigma > 0) for m in applied)
        for node in nodes.values():
            executor.remove_node(node)
            node.destroy_node()
    clean, noisy = trajectories
    assert np.array_equal(clean[0][0], noisy[0][0]), "same initial state"
    assert not np.allclose(clean[10][0], noisy[10][0]), "the noise changes the simulated state"


def test_rejected_parameters_leave_the_old_value(executor, ros_context):
    node = bring_up(PerturbationNode(context=ros_context, parameter_overrides=params(kind="motor", sigma=0.1)))
    result = node.set_parameters([Parameter("sigma", value=-1.0)])[0]
    assert not result.successful and "sigma" in result.reason
    assert node.perturber.config.sigma == 0.1 and node.get_parameter("sigma").value == 0.1
    result = node.set_parameters([Parameter("kind", value="gravity")])[0]
    assert not result.successful and node.perturber.kind == "motor"
    assert node.set_parameters([Parameter("kind", value="transition")])[0].successful
    assert node.perturber.kind == "transition"
    node.destroy_node()


def test_nuisance_features_match_training(executor, ros_context, tmp_path):
    """The node's features for each state equal implant_core's ObservationModel on the same states."""
    bundle_path = ModelBundle.random("Hopper", variant="action_nuisance", seed=1).save(tmp_path / "confounded")
    nodes = start_stack(executor, ros_context, bundle_path, planner={"method": "policy"},
                        perturbation={"kind": "action_nuisance", "mode": "train"})
    client, recorder = nodes["client"], nodes["recorder"]
    assert spin_until(executor, lambda: len(recorder.diagnostics) >= 20, timeout=30)
    actions = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: list(m.chosen_action)
               for m in recorder.diagnostics}
    features = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: list(m.features) for m in recorder.nuisance}
    stamps = sorted(features)[:20]
    assert features[stamps[0]] == [0.0, 0.0, 0.0], "the first state of an episode has no previous action"
    resets = 0
    for previous, current in zip(stamps, stamps[1:]):
        if current - previous == 8_000_000:  # the next step of the same episode: the action applied before it
            assert features[current] == actions[previous]
        else:  # a new episode (the simulator skips one period on reset) starts from zeros, as in training
            resets += 1
            assert features[current] == [0.0, 0.0, 0.0]
    assert resets < len(stamps) // 2
    assert len(client.states) >= 20


def test_state_nuisance_flag_in_train_and_test_mode(executor, ros_context, tmp_path):
    bundle_path = ModelBundle.random("Hopper", variant="state_nuisance", seed=1).save(tmp_path / "state")
    nodes = start_stack(executor, ros_context, bundle_path, planner={"method": "policy"},
                        perturbation={"kind": "state_nuisance", "mode": "train", "threshold": 0.0})
    client, recorder = nodes["client"], nodes["recorder"]
    assert spin_until(executor, lambda: len(recorder.nuisance) >= 15, timeout=30)
    by_stamp = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m.features[0] for m in recorder.nuisance}
    env = Environment.named("Hopper")
    for msg in client.states[:15]:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        _, qvel = state_from_joint_state(env, msg)
        assert by_stamp[stamp] == float(qvel[0] > 0.0)
    assert nodes["perturbation"].set_parameters([Parameter("mode", value="test")])[0].successful
    count = len(recorder.nuisance)
    assert spin_until(executor, lambda: len(recorder.nuisance) >= count + 5, timeout=30)
    assert all(m.features[0] == 0.0 for m in recorder.nuisance[count + 1:])


def test_planner_rejects_bad_joint_states_and_keeps_running(executor, ros_context, hopper_bundle):
    planner = bring_up(PlannerNode(context=ros_context, parameter_overrides=params(bundle=str(hopper_bundle),
                                                                                   method="policy")))
    source = Node("bad_source", context=ros_context)
    publisher = source.create_publisher(JointState, topics.JOINT_STATES, LOOP_QOS)
    recorder = Recorder(ros_context)
    for node in (planner, source, recorder):
        executor.add_node(node)
    assert spin_until(executor, lambda: publisher.get_subscription_count() > 0)
    env = Environment.named("Hopper")
    good = JointState(name=list(env.joint_names)[::-1], position=[0.0, 0.0, 0.0, 0.0, 1.25, 0.0],
                      velocity=[0.0] * 6)
    missing = JointState(name=list(env.joint_names[:5]), position=[0.0] * 5, velocity=[0.0] * 5)
    nan = JointState(name=list(env.joint_names), position=[float("nan")] * 6, velocity=[0.0] * 6)
    extra = JointState(name=list(env.joint_names) + ["camera_pan"], position=[0.0, 1.25, 0, 0, 0, 0, 9.0],
                       velocity=[0.0] * 7)
    for i, msg in enumerate((missing, nan, good, extra)):
        msg.header.stamp.nanosec = 8_000_000 * (i + 1)
        publisher.publish(msg)
    assert spin_until(executor, lambda: len(recorder.diagnostics) == 2 and planner.counters["rejected_states"] == 2)
    # Reordered and extra joints are matched by name: both describe the same state, so the same action.
    assert list(recorder.diagnostics[0].chosen_action) == list(recorder.diagnostics[1].chosen_action)
    bundle = ModelBundle.load(hopper_bundle)
    qpos = np.array([0.0, 1.25, 0, 0, 0, 0])
    expected = np.clip(bundle.mean_action(env.observation(qpos, np.zeros(6))), -1, 1)
    np.testing.assert_allclose(recorder.diagnostics[0].chosen_action, expected, rtol=1e-6)


def test_planner_refuses_a_bundle_for_another_environment(ros_context, hopper_bundle, tmp_path):
    with pytest.raises(ParameterError, match="trained on Hopper, not Walker2d"):
        bring_up(PlannerNode(context=ros_context, parameter_overrides=params(bundle=str(hopper_bundle),
                                                                             environment="Walker2d")))
    with pytest.raises(ParameterError, match="does not exist"):
        bring_up(PlannerNode(context=ros_context, parameter_overrides=params(bundle=str(tmp_path / "nothing"))))
    with pytest.raises(ParameterError, match="method"):
        bring_up(PlannerNode(context=ros_context, parameter_overrides=params(bundle=str(hopper_bundle),
                                                                             method="magic")))


def test_planner_node_never_waits_for_a_late_plan(executor, ros_context, hopper_bundle):
    nodes = start_stack(executor, ros_context, hopper_bundle,
                        planner={"budget": 20, "horizon": 400, "deadline_ms": 2.0, "deadline_fallback": "policy_mean"})
    recorder = nodes["recorder"]
    assert spin_until(executor, lambda: len(recorder.diagnostics) >= 5, timeout=60)
    for msg in recorder.diagnostics[:5]:
        assert not msg.deadline_met and msg.fallback == "policy_mean" and msg.chosen_index == -1
        assert msg.planning_time_ms < 200, "the plan was cut short at the deadline"
    assert nodes["planner"].counters["deadline_misses"] >= 5
    assert recorder.diagnostics[4].deadline_misses >= 5


def test_motor_noise_on_a_plan_gives_its_first_row_what_a_single_action_gets():
    env = Environment.named("Hopper")
    perturber = Perturber(env, PerturbationConfig(kind="motor", sigma=0.3, seed=4))
    qpos, qvel = np.linspace(0, 0.1, 6), np.linspace(-0.2, 0.2, 6)
    rows = np.random.default_rng(0).uniform(-0.5, 0.5, (5, 3))
    applied, noise, _, _ = perturber.perturb_plan(rows, qpos, qvel)
    single, single_noise, _, _ = perturber.perturb_step(rows[0], qpos, qvel)
    np.testing.assert_array_equal(applied[0], single)
    np.testing.assert_array_equal(noise[0], single_noise)
    assert noise.shape == (5, 3) and len({tuple(n) for n in noise}) == 5, "every row draws its own noise"
    np.testing.assert_array_equal(applied, env.clip_action(rows + noise))
