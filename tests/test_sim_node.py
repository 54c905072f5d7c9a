"""Simulator node, in process: lockstep stepping, services, determinism, bad input, real time."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool

from implant_core.envs import Environment, Simulation
from implant_msgs.srv import ResetEpisode, StepSimulation
from implant_ros import topics
from implant_ros.conversions import (
    ROS_ENV_NAMES,
    dt_ns,
    features_from_complement,
    joint_state_from_state,
    ns_from_time,
    ros_environment_problem,
    state_from_joint_state,
    state_from_messages,
)
from implant_ros.managed import ParameterError, bring_up
from implant_ros.state_assembly import needs_complement
from implant_sim_node.sim_node import SimNode
from tests.conftest import call_service, spin_until
from tests.ros_clients import SimClient


def start(executor, ros_context, **parameters):
    sim = bring_up(SimNode(context=ros_context,
                           parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()]))
    client = SimClient(ros_context)
    executor.add_node(sim)
    executor.add_node(client)
    assert spin_until(executor, lambda: client.connected() and client.states)
    return sim, client


def drive(executor, client, actions, perturb=None) -> None:
    """Answer each state with the next action (lockstep), as a planner would."""
    for i, action in enumerate(actions):
        count = len(client.states)
        client.send(action)
        if perturb is not None:
            perturb(i)
        assert spin_until(executor, lambda: len(client.states) > count), f"no state after command {i}"


@pytest.mark.parametrize("name", ROS_ENV_NAMES)
def test_lockstep_200_steps_match_the_direct_run_bit_for_bit(executor, ros_context, name):
    sim, client = start(executor, ros_context, environment=name, seed=11, max_episode_steps=150)
    env = Environment(name)
    actions = np.random.default_rng(5).uniform(-1, 1, (200, env.nu))
    drive(executor, client, actions)

    direct = Simulation(env, seed=11, max_episode_steps=150)
    direct.reset()
    expected = [(direct.qpos, direct.qvel)]
    for action in actions:
        result = direct.step(action)
        if result.terminated or result.truncated:
            direct.reset()
        expected.append((direct.qpos, direct.qvel))
    assert len(client.states) == 201, "exactly one state per command, none skipped or doubled"
    # Every state's other parts, with its stamp (a part whose subscriber joined late is sent again).
    parts = (201 if env.free_joints else 0, 201 if needs_complement(env) else 0)
    spin_until(executor, lambda: (len({ns_from_time(m.header.stamp) for m in client.odometry}),
                                  len({ns_from_time(m.header.stamp) for m in client.complements})) >= parts,
               timeout=3)
    odometry = {ns_from_time(m.header.stamp): m for m in client.odometry}
    complements = {ns_from_time(m.header.stamp): m for m in client.complements}
    assert (len(odometry), len(complements)) == parts
    # With the complement, a floating base comes back to the bit; from the odometry (REP 105: the twist in the
    # body's frame) its linear velocity comes back to rounding.
    linear = [d for f in env.free_joints for d in range(f.dof_address, f.dof_address + 3)]
    for t, (msg, (qpos, qvel)) in enumerate(zip(client.states, expected)):
        stamp = ns_from_time(msg.header.stamp)
        assert msg.name == list(env.scalar_joints)
        got_qpos, got_qvel = state_from_messages(env, msg, complement=complements.get(stamp))
        assert np.array_equal(got_qpos, qpos) and np.array_equal(got_qvel, qvel), f"state {t} differs"
        if env.free_joints:
            odometry_qpos, odometry_qvel = state_from_messages(env, msg, odometry=odometry[stamp])
            assert odometry[stamp].header.frame_id == "world" and odometry[stamp].child_frame_id == "torso"
            assert np.array_equal(odometry_qpos, qpos) and np.array_equal(np.delete(odometry_qvel, linear),
                                                                          np.delete(qvel, linear))
            np.testing.assert_allclose(odometry_qvel[linear], qvel[linear], rtol=1e-14, atol=1e-15, err_msg=str(t))
    if env.data_dim:  # the observed rows of each state, as the direct run's simulator read them
        direct.reset(seed=11)
        for t, action in enumerate(actions[:40]):
            stamp = ns_from_time(client.states[t].header.stamp)
            assert np.array_equal(features_from_complement(env, complements[stamp]), direct.data_features()), t
            if direct.step(action).terminated:
                break

    stamps = [ns_from_time(m.header.stamp) for m in client.states]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "state stamps strictly increase"
    assert spin_until(executor, lambda: len([m for m in client.steps if m.reason != "reset"]) == 200)
    steps = [m for m in client.steps if m.reason != "reset"]
    assert [round(m.reward, 12) for m in steps[:3]] != [0.0, 0.0, 0.0]
    assert any(m.terminated or m.truncated for m in steps), "episodes must end (and reset) within 200 steps"
    assert any(m.reason == "reset" and m.episode == 1 for m in client.steps)
    episode_of = {0: 0}
    for m in client.steps:  # within an episode the step index counts 0, 1, 2, ... without gaps
        assert m.step == episode_of.get(m.episode, -1) + 1
        episode_of[m.episode] = m.step
    assert spin_until(executor, lambda: client.clock and client.clock[-1] == stamps[-1], timeout=2)


def test_clock_is_monotonic_and_matches_sim_time(executor, ros_context):
    sim, client = start(executor, ros_context, environment="Hopper", seed=0)
    drive(executor, client, np.zeros((30, 3)))
    spin_until(executor, lambda: client.clock and client.clock[-1] == client.last_stamp, timeout=2)
    assert client.clock == sorted(client.clock) and len(set(client.clock)) == len(client.clock)
    assert client.last_stamp == 30 * dt_ns(sim.env)


def test_reset_service_restarts_with_the_seed(executor, ros_context):
    sim, client = start(executor, ros_context, environment="Walker2d", seed=1)
    drive(executor, client, np.full((10, 6), 0.3))
    reset = client.create_client(ResetEpisode, topics.RESET_SERVICE)
    response = call_service(executor, reset, ResetEpisode.Request(use_seed=True, seed=42))
    assert response.success and response.episode == 1
    direct = Simulation("Walker2d", seed=42)
    direct.reset()
    qpos, qvel = state_from_joint_state(sim.env, response.initial_state)
    assert np.array_equal(qpos, direct.qpos) and np.array_equal(qvel, direct.qvel)
    assert spin_until(executor, lambda: client.steps[-1].reason == "reset" and client.steps[-1].seed == 42)
    bad = call_service(executor, reset, ResetEpisode.Request(use_seed=True, seed=-3))
    assert not bad.success and "seed" in bad.message


def test_pause_and_step_while_paused(executor, ros_context):
    sim, client = start(executor, ros_context, environment="HalfCheetah", seed=0)
    pause = client.create_client(SetBool, topics.PAUSE_SERVICE)
    step = client.create_client(StepSimulation, topics.STEP_SERVICE)
    refused = call_service(executor, step, StepSimulation.Request(steps=3))
    assert not refused.success and "not paused" in refused.message
    assert call_service(executor, pause, SetBool.Request(data=True)).success
    before = len(client.states)
    client.send(np.full(6, 0.5))
    spin_until(executor, lambda: False, timeout=0.3)
    assert len(client.states) == before, "a paused simulation does not step on a command"
    response = call_service(executor, step, StepSimulation.Request(steps=5))
    assert response.success and response.steps_taken == 5
    assert spin_until(executor, lambda: len(client.states) == before + 5)
    assert list(client.steps[-1].action) == [0.5] * 6, "stepping while paused holds the last command"
    assert call_service(executor, pause, SetBool.Request(data=False)).success


def test_bad_commands_are_rejected_clipped_or_dropped_and_the_node_keeps_running(executor, ros_context):
    sim, client = start(executor, ros_context, environment="Hopper", seed=0)
    count = len(client.states)
    client.send([np.nan, 0.0, 0.0])
    client.send([0.0, 0.0])
    client.send_raw([np.inf, 0, 0, 0])
    client.send([0.0, 0.0, 0.0], stamp=client.last_stamp + 10 ** 9)  # not the current step
    assert spin_until(executor, lambda: sim.counters["rejected_commands"] == 3 and sim.counters["stale_commands"] == 1)
    spin_until(executor, lambda: False, timeout=0.2)
    assert len(client.states) == count, "rejected commands are not stepped"

    client.send([5.0, -5.0, 0.5])
    assert spin_until(executor, lambda: len(client.states) == count + 1 and client.steps and client.steps[-1].step)
    assert list(client.steps[-1].action) == [1.0, -1.0, 0.5] and sim.counters["clipped_commands"] == 1

    stale_stamp = ns_from_time(client.states[-2].header.stamp)
    client.send([0.0, 0.0, 0.0], stamp=stale_stamp)
    assert spin_until(executor, lambda: sim.counters["stale_commands"] == 2)
    client.send([0.1, 0.1, 0.1], tagged=False)  # an untagged command answers the current step
    assert spin_until(executor, lambda: len(client.states) == count + 2)


def test_unstable_simulation_truncates_and_auto_resets(executor, ros_context):
    sim, client = start(executor, ros_context, environment="Hopper", seed=0, expect_state_perturbation=True)
    client.perturb(sim.env.joint_names, np.zeros(6), np.full(6, 1e12))
    client.send([0.0, 0.0, 0.0])
    assert spin_until(executor, lambda: len(client.states) == 2)
    client.perturb(sim.env.joint_names, np.zeros(6), np.zeros(6))
    client.send([0.0, 0.0, 0.0])
    assert spin_until(executor, lambda: any(m.truncated for m in client.steps))
    ended = next(m for m in client.steps if m.truncated)
    assert ended.reason.startswith("unstable simulation")
    assert spin_until(executor, lambda: client.steps[-1].reason == "reset" and client.steps[-1].episode == 1)
    assert sim.counters["unstable_episodes"] == 1
    drive(executor, client, np.zeros((3, 3)),  # and it keeps running
          perturb=lambda i: client.perturb(sim.env.joint_names, np.zeros(6), np.zeros(6)))


@pytest.mark.parametrize("perturbation_first", [False, True])
def test_lockstep_applies_action_and_perturbation_together(executor, ros_context, perturbation_first):
    sim, client = start(executor, ros_context, environment="Hopper", seed=4, expect_state_perturbation=True)
    env = sim.env
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (20, 3))
    deltas = rng.normal(0, 0.01, (20, 2, 6))
    for i in range(20):
        count = len(client.states)
        first, second = (("p", "a") if perturbation_first else ("a", "p"))
        for what in (first, second):
            if what == "a":
                client.send(actions[i])
            else:
                client.perturb(reversed(env.joint_names), deltas[i, 0][::-1], deltas[i, 1][::-1])
            if what == first:
                spin_until(executor, lambda: False, timeout=0.02)
                assert len(client.states) == count, "one without the other must not step"
        assert spin_until(executor, lambda: len(client.states) == count + 1)
    direct = Simulation(env, seed=4)
    direct.reset()
    for i in range(20):
        direct.step(actions[i])
        direct.add_state_delta(deltas[i, 0], deltas[i, 1])
    qpos, qvel = state_from_joint_state(env, client.states[-1])
    assert np.array_equal(qpos, direct.qpos) and np.array_equal(qvel, direct.qvel)


def test_command_joint_order_parameter(executor, ros_context):
    env = Environment("Hopper")
    order = list(reversed(env.actuator_names))
    sim, client = start(executor, ros_context, environment="Hopper", seed=0, command_joints=order)
    client.send([0.1, 0.2, 0.3])
    assert spin_until(executor, lambda: client.steps and client.steps[-1].step == 1)
    assert list(client.steps[-1].action) == [0.3, 0.2, 0.1]


@pytest.mark.parametrize("parameter,value", [("environment", "Pendulum"), ("mode", "fast"),
                                             ("real_time_factor", 0.0), ("max_episode_steps", 0),
                                             ("command_joints", ["a", "b", "c"])])
def test_bad_parameters_stop_the_node_with_a_message_naming_them(ros_context, parameter, value):
    with pytest.raises(ParameterError, match=parameter):
        bring_up(SimNode(context=ros_context, parameter_overrides=[Parameter(parameter, value=value)]))


def test_realtime_mode_holds_the_last_command_and_reports_its_rate(executor, ros_context):
    sim, client = start(executor, ros_context, environment="HalfCheetah", mode="realtime", real_time_factor=2.0,
                        seed=0)
    spin_until(executor, lambda: False, timeout=0.3)
    assert sim.counters["steps"] == 0, "an episode's clock starts with its first command"
    client.send([0.2] * 6, tagged=False)
    start_time = time.monotonic()
    spin_until(executor, lambda: time.monotonic() - start_time > 1.6, timeout=3)
    steps = sim.counters["steps"]
    expected = 1.6 * 2.0 / sim.env.dt  # 64 steps at dt = 50 ms and twice real time
    assert 0.6 * expected <= steps <= 1.2 * expected, steps
    assert all(list(m.action) == [0.2] * 6 for m in client.steps[3:] if m.action)
    assert sim.realtime_factor_achieved > 1.0


def test_realtime_holds_the_newest_stamped_command_reports_its_age_and_never_loses_a_perturbation(
        executor, ros_context):
    """Real time: a command computed from an older state is applied (not dropped as stale), its age and lag are
    reported every step; only a command older than the one held is dropped; a late state perturbation is applied
    at the next step."""
    sim, client = start(executor, ros_context, environment="HalfCheetah", mode="realtime", seed=0,
                        start_on_command=False)
    period = dt_ns(sim.env)
    assert spin_until(executor, lambda: len(client.steps) >= 4, timeout=5)
    assert all(m.action_age == -1 and m.action_lag == -1 for m in client.steps[1:4]), "the initial hold"
    assert sim.counters["initial_hold_steps"] >= 3

    old = ns_from_time(client.states[-3].header.stamp)  # two steps behind, at least
    client.send([0.3] * 6, stamp=old)
    assert spin_until(executor, lambda: client.steps[-1].action_age >= 2, timeout=5)
    applied = client.steps[-1]
    assert list(applied.action) == [0.3] * 6
    state_step = ns_from_time(applied.header.stamp) - period  # the step from which this step started
    assert applied.action_age == (state_step - old) // period == applied.action_lag
    assert sim.counters["late_actions"] == 1 and sim.counters["stale_commands"] == 0

    client.send([-0.5] * 6, stamp=old - period)  # older than the one held
    assert spin_until(executor, lambda: sim.counters["dropped_commands"] == 1, timeout=5)
    count = len(client.steps)
    assert spin_until(executor, lambda: len(client.steps) >= count + 2, timeout=5)
    assert all(list(m.action) == [0.3] * 6 for m in client.steps[count:])

    newest = ns_from_time(client.states[-1].header.stamp)
    client.send([0.1] * 6, stamp=newest, target=newest + 3 * period)  # planned for a later step: waits for it
    assert spin_until(executor, lambda: list(client.steps[-1].action) == [0.1] * 6, timeout=5)
    first = next(m for m in client.steps if list(m.action) == [0.1] * 6)
    assert ns_from_time(first.header.stamp) - period == newest + 3 * period, "applied at the step it was planned for"
    assert (first.action_age, first.action_lag) == (3, 0)
    assert all(list(m.action) == [0.3] * 6 for m in client.steps[count + 2:client.steps.index(first)])

    # A transition-noise delta for a step already simulated: applied at the next step, counted late.
    x_before = client.steps[-1].x_position
    client.perturb(["rootx"], [100.0], [0.0], stamp=ns_from_time(client.states[-2].header.stamp))
    assert spin_until(executor, lambda: sim.counters["late_perturbations"] == 1, timeout=5)
    assert spin_until(executor, lambda: client.steps[-1].x_position > x_before + 90, timeout=5)
    assert sim.counters["rejected_perturbations"] == 0


def test_realtime_of_two_commands_for_one_state_the_later_acts(executor, ros_context):
    """The planner's policy_first: the policy's action, then the plan, both for the same state and the same later
    step; the one that came last is what acts at that step (both wait for it)."""
    sim, client = start(executor, ros_context, environment="HalfCheetah", mode="realtime", seed=0,
                        start_on_command=False)
    period = dt_ns(sim.env)
    assert spin_until(executor, lambda: len(client.steps) >= 3, timeout=5)
    newest = ns_from_time(client.states[-1].header.stamp)
    client.send([0.4] * 6, stamp=newest, target=newest + 3 * period)
    client.send([-0.2] * 6, stamp=newest, target=newest + 3 * period)
    assert spin_until(executor, lambda: any(m.action and ns_from_time(m.header.stamp) - period == newest + 3 * period
                                            for m in client.steps), timeout=5)
    acted = next(m for m in client.steps if ns_from_time(m.header.stamp) - period == newest + 3 * period)
    assert list(acted.action) == [-0.2] * 6 and acted.action_age == 3
    assert not any(list(m.action) == [0.4] * 6 for m in client.steps)


def test_a_stamped_command_with_a_malformed_plan_is_rejected_and_nothing_else_changes(executor, ros_context):
    from implant_msgs.msg import ActionCommand

    sim, client = start(executor, ros_context, environment="Hopper", mode="realtime", start_on_command=True)
    bad = ActionCommand(action=[0.1, 0.2, 0.3], plan=[0.1, 0.2, 0.3, 0.4])  # not whole rows
    bad.header.stamp = bad.target_stamp = client.states[-1].header.stamp
    client.command_pub.publish(bad)
    nan_plan = ActionCommand(action=[0.1, 0.2, 0.3], plan=[0.1, float("nan"), 0.3])
    nan_plan.header.stamp = nan_plan.target_stamp = client.states[-1].header.stamp
    client.command_pub.publish(nan_plan)
    assert spin_until(executor, lambda: sim.counters["rejected_commands"] == 2)
    spin_until(executor, lambda: False, timeout=0.2)
    assert sim.counters["steps"] == 0 and sim.waiting_for_command, "a rejected command does not start the clock"
    client.send([0.1, 0.2, 0.3])
    assert spin_until(executor, lambda: sim.counters["steps"] > 0)


def test_a_robot_the_messages_cannot_carry_is_refused_with_the_reason(tmp_path, ros_context):
    """Ant and Humanoid (a floating base: sim/odometry) go through the nodes; a ball joint has no message yet: the
    conversions and the nodes' parameters say so rather than send a state that leaves it out."""
    from tests.test_your_robot import write_robot

    assert {"Ant", "Humanoid"} <= set(ROS_ENV_NAMES)
    xml = tmp_path / "robot" / "inchworm.xml"
    task = write_robot(tmp_path / "robot", "BallTail")
    xml.write_text(xml.read_text().replace(
        '      <body name="front_leg"',
        '      <body name="tail" pos="0.3 0 0.05"><joint name="tail_ball" type="ball" limited="false"/>'
        '<geom name="tail_geom" type="sphere" size="0.03"/></body>\n      <body name="front_leg"'))
    robot = Environment.named(str(task))
    assert robot.ball_joints == ("tail_ball",)
    with pytest.raises(ValueError, match="has ball joints \\(tail_ball\\), which no message of the nodes carries"):
        joint_state_from_state(robot, robot.init_qpos, robot.init_qvel, None, 0)
    assert "not through the nodes: BallTail has ball joints" in ros_environment_problem(str(task))
    with pytest.raises(ParameterError, match="tail_ball"):
        bring_up(SimNode(context=ros_context, parameter_overrides=[Parameter("environment", value=str(task))]))
