"""Real time through the nodes: a planner slower than the control period still drives the simulator, with the
newest planned action held, its age reported, the simulator's rate kept; the real-time planner answers each
state once within its deadline. Lockstep behaviour is covered (unchanged) by test_stack_nodes and test_evaluation.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from implant_bringup.run_config import RunConfig
from implant_bringup.stack import InProcessStack
from implant_core.bundle import ModelBundle
from implant_core.envs import Environment, Simulation
from implant_core.perturbations import PerturbationConfig
from implant_core.planner import Planner, PlannerConfig
from implant_core.realtime import RealtimeAgent, RealtimeConfig, _State
from implant_recording.reader import read_recording
from implant_recording.report import report
from implant_ros.conversions import dt_ns
from tests.conftest import next_domain_id

ROOT = Path(__file__).resolve().parents[1]


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _with_retries(check, tmp_path: Path, attempts: int = 3) -> None:
    """A real-time check measures one process's timing: each attempt runs in a process of its own (not beside the
    threads earlier tests leave in pytest's), and on a 2-core machine other work can still hold a deadline up, so
    a check fails when it fails three times running."""
    failures = []
    for attempt in range(attempts):
        folder = tmp_path / f"attempt{attempt}"
        folder.mkdir()
        code = (f"from pathlib import Path\nfrom tests.test_realtime import {check.__name__}\n"
                f"{check.__name__}(Path({str(folder)!r}))\n")
        result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=280,
                                env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
        if result.returncode == 0:
            return
        failures.append(result.stderr[-2500:])
    pytest.fail(f"{check.__name__} failed {attempts} times running; the last time:\n{failures[-1]}")


@pytest.mark.timeout(900)
def test_a_planner_slower_than_the_period_drives_the_simulator_with_its_newest_action(tmp_path):
    _with_retries(_plan_following, tmp_path)


def _plan_following(tmp_path: Path) -> None:
    # Hopper at half real time has a 16 ms period; a 60 ms deadline with the full H=50 (no adaptive horizon, no
    # preemption by newer states) makes every decision several periods long (and late: the policy is not asked
    # instead): B=10, H=50 takes 65 ms where mj_step takes 32 us, 150 ms where it takes 74 us (two CPUs this ran
    # on). Half real time leaves the in-process simulator room on the slower one (at full speed it kept 0.4-0.65 of
    # real time there, 0.8-0.9 on the faster). An episode can fall within a few dozen steps: several are pooled so
    # that the counts below do not hang on one short one.
    config = RunConfig(environment="Hopper", method="implant", budget=10, horizon=50, mode="realtime",
                       real_time_factor=0.5, deadline_ms=60.0, adaptive_horizon=False, preempt=False,
                       max_episode_steps=150,
                       output=str(tmp_path / "run"), nodes={"planner": {"degrade_when_late": False}},
                       perturbation=PerturbationConfig(kind="none"))
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        results = stack.run_episodes(4, timeout=120)
    assert len(results) == 4 and all(r.length > 0 for r in results)
    recording = read_recording(tmp_path / "run" / "run.mcap")
    assert not recording.damage
    period = dt_ns(Environment.named("Hopper"))
    decisions = {_stamp(m): m for _, m in recording.decoded("/planner/diagnostics")}
    steps = [m for _, m in recording.decoded("/sim/episode_step") if not (m.reason == "reset" and m.step == 0)]
    commands = {_stamp(m): m for _, m in recording.decoded("/planner/action")}
    held, followed, lags, lengths = [], 0, [], []
    for result in results:
        episode = [m for m in steps if m.episode == result.episode]
        assert len(episode) == result.length
        first = next(i for i, m in enumerate(episode) if m.action_age >= 0)
        assert first <= 10, "the first planned action arrives within a few periods"
        assert all(m.action_age >= 0 for m in episode[first:]), "after the first decision every step applies a plan"
        held += episode[first:]
    for m in held:  # the action applied is the newest command's row for this step: its plan, followed
        state_step = _stamp(m) - period
        command = commands[state_step - m.action_age * period]
        rows = np.vstack([command.action, np.reshape(command.plan, (-1, 3))])
        np.testing.assert_array_equal(m.action, rows[min(m.action_lag, len(rows) - 1)])
        np.testing.assert_array_equal(rows[0], decisions[_stamp(command)].chosen_action)
        followed += 0 < m.action_lag < len(rows)
        lags.append(m.action_lag)
        lengths.append(len(rows))
    # How many steps a plan covers depends on when its state came (without preemption a state waits for the plan
    # in progress, and its deadline runs meanwhile), so only the fact is asserted: later rows are applied too.
    assert followed >= 3, f"between commands the simulator follows the plan: lags {lags}, rows {lengths}"
    ages = np.array([m.action_age for m in held])
    assert np.median(ages) >= 3, f"60 ms decisions at a 16 ms period: ages {np.bincount(ages)}"
    assert np.mean([d.compensated_steps > 0 for d in decisions.values()]) > 0.5, "latency compensation engaged"
    timing = report(recording)["timing"]
    # A simulator that waited for each 60 ms decision would run at about 0.27 of its rate. In one process the
    # planning thread and the simulator's timer share the interpreter, and the bag's receive times jitter: a few
    # ticks come late.
    assert timing["achieved_real_time_factor"] > 0.75 * 0.5, timing
    assert timing["steps_without_after_the_first_decision"] == 0


@pytest.mark.timeout(900)
def test_the_realtime_planner_answers_every_state_once_within_its_deadline(tmp_path):
    _with_retries(_answers_within_deadline, tmp_path)


def _answers_within_deadline(tmp_path: Path) -> None:
    bundle = ModelBundle.random("HalfCheetah", seed=1, kind="gail").save(tmp_path / "bundle")
    # HalfCheetah at half real time has a 100 ms period: a deadline of 0.7 of it is 70 ms, and B=20, H=150 would
    # take longer on two cores (90 ms where mj_step takes 11 us, 200 where it takes 25 us), so the adaptive horizon
    # has to cut it. Half real time leaves the in-process simulator room on the slower CPU.
    config = RunConfig(environment="HalfCheetah", bundle=str(bundle), method="implant", budget=20, horizon=150,
                       mode="realtime", real_time_factor=0.5, max_episode_steps=60, output=str(tmp_path / "run"),
                       nodes={"planner": {"deadline_fraction": 0.7}},
                       perturbation=PerturbationConfig(kind="none"))
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        results = stack.run_episodes(1, timeout=120)
    assert results[0].length == 60
    recording = read_recording(tmp_path / "run" / "run.mcap")
    states = [_stamp(m) for _, m in recording.decoded("/joint_states")]
    decisions = [m for _, m in recording.decoded("/planner/diagnostics")]
    answered = [_stamp(m) for m in decisions]
    assert len(answered) == len(set(answered)), "each state is answered once"
    assert len(answered) >= 0.95 * len(states), sorted(set(states) - set(answered))
    deadline = decisions[0].deadline_ms
    assert deadline == pytest.approx(70.0)
    # The first decisions measure what a rollout step costs (the adaptive horizon starts from the warm-up's guess).
    # After them a plan can still overrun when another thread of the process holds the interpreter at its deadline
    # check; the full H = 150 would overrun every time.
    late = [(i, m.planning_time_ms) for i, m in enumerate(decisions) if m.planning_time_ms > deadline + 5.0]
    assert len([i for i, _ in late if i >= 5]) <= 0.1 * len(decisions), f"published past the deadline: {late}"
    assert all(m.planning_time_ms < deadline + 100.0 for m in decisions[5:]), "none a period late"
    assert min(m.horizon_started for m in decisions[5:]) < 150, "the adaptive horizon fits the plan in the deadline"


def test_latency_compensation_predicts_through_the_actions_in_flight():
    """The compensator steps the training dynamics through exactly the actions the simulator will hold."""
    bundle = ModelBundle.random("Hopper", seed=5, kind="gail")
    planner = Planner(bundle, PlannerConfig(budget=4, horizon=5, threads=1))
    # A generous deadline: this test is about what is planned from where, not about time.
    agent = RealtimeAgent(planner, RealtimeConfig(period_s=0.008, deadline_s=10.0), publish=lambda result: None)
    sim = Simulation("Hopper", seed=3)
    sim.reset()
    qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()
    held = {10: np.array([0.2, -0.1, 0.3]), 12: np.array([-0.4, 0.4, 0.0])}
    for target, action in held.items():
        agent.compensator.record(target, action)
    predicted = agent.compensator.predict(10, qpos, qvel, 4)  # steps 10, 11 (held), 12, 13 (held)
    for action in (held[10], held[10], held[12], held[12]):
        sim.step(action)
    np.testing.assert_array_equal(predicted[0], sim.data.qpos)
    np.testing.assert_array_equal(predicted[1], sim.data.qvel)
    # With a measured delay of two periods the decision is planned for two steps ahead, from the predicted state.
    agent.timing.delays.extend([2] * 10)
    ahead = agent.compensator.predict(10, qpos, qvel, 2)
    result = agent.decide(_State(10, qpos, qvel, None, received_at=time.perf_counter()))
    assert result.target_step == 12 and result.compensated_steps == 2 and result.decision.deadline_met
    np.testing.assert_array_equal(result.decision.action, planner.decide(*ahead[:2]).action)
    assert not np.array_equal(planner.decide(*ahead[:2]).action, planner.decide(qpos, qvel).action)
    agent.config = RealtimeConfig(period_s=0.008, latency_compensation=False)
    assert agent.delay_steps == 0


def test_resets_interleaved_with_decisions_never_break_the_agent_or_carry_a_plan_into_the_next_episode():
    """2000 resets, each while the planning thread is deciding for the episode's last state, with the simulator's
    delay reports arriving meanwhile (as the node's executor thread gives them): no exception on the thread, no
    decision of an earlier episode published after its reset, and no episode's first plan warm-started from an
    earlier episode's (its steps continue the earlier ones, as the simulator's clock does, so a stale plan fits)."""
    import threading

    bundle = ModelBundle.random("Hopper", seed=5, kind="gail")
    planner = Planner(bundle, PlannerConfig(budget=2, horizon=3, threads=1))
    decisions: list = []
    decided = threading.Condition()
    errors: list[BaseException] = []
    episode = {"current": 0}
    stale: list = []

    def publish(result) -> None:
        with decided:
            if result.state_step < 4 * episode["current"] + 1:
                stale.append(result.state_step)
            decisions.append(result)
            decided.notify_all()

    agent = RealtimeAgent(planner, RealtimeConfig(period_s=0.008, deadline_s=10.0, adaptive_horizon=False), publish)
    deciding = threading.Event()
    decide = planner.decide

    def slow_decide(*args, **kwargs):  # a decision long enough for the caller's reset to land inside it
        deciding.set()
        time.sleep(0.001)
        return decide(*args, **kwargs)

    planner.decide = slow_decide
    original_excepthook = threading.excepthook
    threading.excepthook = lambda args: errors.append(args.exc_value)
    sim = Simulation("Hopper", seed=3)
    sim.reset()
    qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()
    firsts = []

    def decision_for(step: int):
        with decided:
            assert decided.wait_for(lambda: errors or any(d.state_step == step for d in decisions), timeout=10)
            return next((d for d in decisions if d.state_step == step), None)

    agent.start()
    try:
        for k in range(2000):
            first = 4 * k + 1
            agent.set_state(first, qpos, qvel)
            firsts.append(decision_for(first))
            agent.set_state(first + 1, qpos, qvel)
            decision_for(first + 1)
            deciding.clear()
            agent.set_state(first + 2, qpos, qvel)  # the episode's last state: reset while it is planned
            assert deciding.wait(10)
            for _ in range(5):
                agent.observe_delay(k % 3)
            agent.reset()
            with decided:
                episode["current"] = k + 1
            if errors:
                break
    finally:
        agent.stop()
        threading.excepthook = original_excepthook
    assert not errors, f"the planning thread raised {errors[0]!r}"
    assert not stale, f"{len(stale)} decisions of earlier episodes published after their reset"
    assert len(firsts) == 2000 and not any(f.warm_started for f in firsts[1:]), \
        f"{sum(f.warm_started for f in firsts[1:])} episodes' first plans warm-started from an earlier episode's"


def test_an_agent_whose_plans_do_not_fit_answers_with_the_policy_and_probes_again():
    """degrade_when_late: once more than half of a full window of plans missed their deadline, states are answered
    by the policy (its action for the state, at once), one decision in probe_every still plans; the first probe
    that fits ends it."""
    bundle = ModelBundle.random("Hopper", seed=5, kind="gail")
    planner = Planner(bundle, PlannerConfig(budget=8, horizon=20, threads=1))
    config = RealtimeConfig(period_s=0.008, deadline_s=1e-6, adaptive_horizon=False, latency_compensation=False,
                            degrade_when_late=True, probe_every=4, delay_window=10)
    agent = RealtimeAgent(planner, config, publish=lambda result: None)
    sim = Simulation("Hopper", seed=3)
    sim.reset()
    qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()

    def decide(step: int):
        return agent.decide(_State(step, qpos, qvel, None, received_at=time.perf_counter())).decision

    kinds = [decide(step).fallback for step in range(30)]
    # A full window of late plans before the first answer by the policy; then three in four by the policy.
    assert kinds[:10] == ["best_so_far"] * 10 and kinds[10:13] == ["policy_degraded"] * 3, kinds
    assert kinds[13] == "best_so_far" and kinds[14:17] == ["policy_degraded"] * 3 and kinds[17] == "best_so_far"
    degraded = decide(30)
    assert degraded.fallback == "policy_degraded" and degraded.deadline_met
    np.testing.assert_array_equal(degraded.action, planner.policy_action(qpos, qvel))
    assert agent.degraded == kinds.count("policy_degraded") + 1
    # The machine has time again: the next probe meets its deadline, and from it on every decision plans.
    agent.config = RealtimeConfig(period_s=0.008, deadline_s=10.0, adaptive_horizon=False,
                                  latency_compensation=False, degrade_when_late=True, probe_every=4, delay_window=10)
    kinds = [decide(step).fallback for step in range(31, 60)]
    probe = kinds.index("")
    assert probe < 4 and kinds[:probe] == ["policy_degraded"] * probe and kinds[probe:] == [""] * (29 - probe), kinds
    # Off: every decision plans, however late.
    agent.config = config.__class__(**{**config.__dict__, "degrade_when_late": False})
    assert all(decide(step).fallback == "best_so_far" for step in range(60, 70))


def test_policy_first_sends_the_policys_action_before_the_plan_for_the_same_step():
    """policy_first: each state is answered twice, the policy's action first (preliminary) and then the plan, both
    for the same target step (the simulator keeps the later of two commands for one state)."""
    bundle = ModelBundle.random("Hopper", seed=5, kind="gail")
    planner = Planner(bundle, PlannerConfig(budget=4, horizon=5, threads=1))
    sent = []
    agent = RealtimeAgent(planner, RealtimeConfig(period_s=0.008, deadline_s=10.0, policy_first=True), sent.append)
    sim = Simulation("Hopper", seed=3)
    sim.reset()
    qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()
    agent.timing.delays.extend([1] * 10)
    result = agent.decide(_State(7, qpos, qvel, None, received_at=time.perf_counter()))
    assert len(sent) == 1 and sent[0].preliminary and not result.preliminary
    assert sent[0].target_step == result.target_step == 8 and sent[0].state_step == 7
    # The policy's answer is for the state predicted for step 8, as the plan is.
    ahead = agent.compensator.predict(7, qpos, qvel, 1)
    np.testing.assert_array_equal(sent[0].decision.action, planner.policy_action(*ahead[:2]))
    assert not np.array_equal(sent[0].decision.action, result.decision.action)
    # The plan's command, recorded last, is the one the compensator expects to act at step 8.
    np.testing.assert_array_equal(agent.compensator.held_at(8), result.decision.plan[0])
