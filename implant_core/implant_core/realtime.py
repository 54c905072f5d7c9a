"""IMPLANT in real time: an anytime, asynchronous agent around :class:`~implant_core.planner.Planner`.

In lockstep the world waits for every plan; in real time it does not. The agent follows mujoco_mpc's agent/planner
split: decisions run on a thread of their own, the caller hands over each new state (:meth:`RealtimeAgent.set_state`,
never blocking) and receives each decision through a callback. One decision, in order:

1. take the newest state (states that arrived meanwhile are superseded);
2. **latency compensation**: the action will act ``d`` control periods after the state it answers (``d`` measured
   online: from the simulator's report of when each action first acted, where the caller passes it on with
   :meth:`RealtimeAgent.observe_delay`, else from the agent's own answer times), so plan from the state *predicted*
   for that step, by stepping a copy of the training dynamics through the actions already in flight (the agent sent
   them, so it knows which the simulator holds when);
3. **warm start**: candidate 0 follows the previous best plan shifted by the steps that elapsed (the other
   candidates are still drawn from the policy, as the paper does);
4. **adaptive horizon**: as many rollout steps as the measured time per rollout step fits in the deadline (at
   most the configured H);
5. plan against the deadline; the deadline, or a newer state (``preempt``), stops the plan with the best
   candidate at the depth every candidate reached (``best_so_far``).

Steps are integers (the simulator's step index); time is ``time.perf_counter()`` seconds. Each option can be
switched off, so that its effect can be measured (``bench/realtime_bench.py``).
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from implant_core.envs import Simulation
from implant_core.planner import Decision, Planner


def plan_row(plan: np.ndarray, target_step: int, step: int) -> np.ndarray:
    """The action a time-indexed plan (rows from ``target_step`` on) gives ``step``: its row for that step, the last
    row past its end (the simulator and the latency compensator read plans the same way)."""
    return plan[min(max(step - target_step, 0), len(plan) - 1)]


# The ranges the planner node's parameters take too (written once, here).
DEADLINE_FRACTION_RANGE = (0.01, 1.0)  # of the simulator's period
REAL_TIME_FACTOR_RANGE = (1e-3, 1e3)  # sim seconds per wall second


@dataclass(frozen=True)
class RealtimeConfig:
    """How the agent schedules its plans.

    :param period_s: wall-clock seconds between simulator steps (the environment's dt / real-time factor).
    :param deadline_s: seconds from receiving a state to publishing its action (None: ``deadline_fraction`` of the
        period, so the action reaches the simulator before its next step).
    :param deadline_fraction: the default deadline as a fraction of the period.
    :param warm_start: candidate 0 is the previous best plan, shifted.
    :param latency_compensation: plan from the state predicted for the step the action will act at.
    :param adaptive_horizon: fit the horizon to the deadline from the measured time per rollout step.
    :param preempt: a newer state stops the plan in progress (off: a plan runs to its deadline, and the states that
        arrive meanwhile are superseded by the newest).
    :param policy_first: before planning, send the policy's action for the (predicted) state, which a plan on time
        supersedes: a plan that comes too late then leaves the simulator the policy's answer to the newest state
        instead of the rest of the previous plan (the policy costs about a millisecond, a plan most of a period).
    :param degrade_when_late: when more than half of the last ``delay_window`` plans missed their deadline (the
        machine cannot give the planner its time: other work at the same priority), answer with the policy instead
        (a millisecond), planning one decision in ``probe_every`` to see whether plans fit again: the first probe
        that meets its deadline ends it.
    :param probe_every: while degraded, one decision in this many is a plan.
    :param transport_s: allowance for an action's trip to the simulator (through the perturbation node).
    :param delay_window: decisions over which the delay is measured.
    :param max_delay_steps: the longest delay compensated.
    """

    period_s: float
    deadline_s: float | None = None
    deadline_fraction: float = 0.9
    warm_start: bool = True
    latency_compensation: bool = True
    adaptive_horizon: bool = True
    preempt: bool = True
    policy_first: bool = False
    degrade_when_late: bool = True
    probe_every: int = 5
    transport_s: float = 0.003
    delay_window: int = 20
    max_delay_steps: int = 6

    def validate(self) -> None:
        """:raises ValueError: naming the first bad field."""
        if not self.period_s > 0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        if self.deadline_s is not None and not self.deadline_s > 0:
            raise ValueError(f"deadline_s must be > 0, got {self.deadline_s}")
        low, high = DEADLINE_FRACTION_RANGE
        if not low <= self.deadline_fraction <= high:
            raise ValueError(f"deadline_fraction must be in [{low:g}, {high:g}], got {self.deadline_fraction}")
        if self.transport_s < 0:
            raise ValueError(f"transport_s must be >= 0, got {self.transport_s}")
        if self.probe_every < 1:
            raise ValueError(f"probe_every must be >= 1, got {self.probe_every}")
        if self.delay_window < 1 or self.max_delay_steps < 0:
            raise ValueError("delay_window must be >= 1 and max_delay_steps >= 0")

    @property
    def deadline(self) -> float:
        return self.deadline_s if self.deadline_s is not None else self.deadline_fraction * self.period_s


@dataclass
class RealtimeDecision:
    """A decision and the schedule it was made under."""

    decision: Decision
    state_step: int  # the step of the newest state the decision used
    target_step: int  # the step it was planned for (state_step + compensated_steps)
    horizon: int  # the horizon it was started with (the deadline or a newer state may cut it short)
    warm_started: bool
    preliminary: bool = False  # policy_first's answer, sent before the plan (which supersedes it)

    @property
    def compensated_steps(self) -> int:
        return self.target_step - self.state_step


@dataclass
class _State:
    step: int
    qpos: np.ndarray
    qvel: np.ndarray
    nuisance: np.ndarray | None
    received_at: float
    episode: int = 0  # the agent's count of resets when the state arrived
    features: np.ndarray | None = None  # the state's MjData features (Ant's contact forces), where observed


class LatencyCompensator:
    """Predicts the state at the step an action will act at, through the actions already sent.

    :param planner: whose environment (the training dynamics) the prediction steps.
    :param history: actions remembered (by the step they were planned for).
    """

    def __init__(self, planner: Planner, history: int = 64) -> None:
        self.sim = Simulation(planner.env)
        self.env = planner.env
        self.sent: deque[tuple[int, np.ndarray]] = deque(maxlen=history)

    def record(self, target_step: int, plan: np.ndarray) -> None:
        """A command was sent for ``target_step``: ``plan`` rows for that step and the ones after it (the
        simulator follows them from then on, until a newer command, then holds the last)."""
        self.sent.append((target_step, np.atleast_2d(np.asarray(plan, dtype=np.float64))))

    def held_at(self, step: int) -> np.ndarray:
        """The action the simulator applies at ``step``: from the newest command sent for that step or before,
        its row for the step (zeros before the first)."""
        held = None
        for target, plan in self.sent:
            if target <= step and (held is None or target >= held[0]):
                held = (target, plan)
        return np.zeros(self.env.nu) if held is None else plan_row(held[1], held[0], step)

    def predict(self, step: int, qpos: np.ndarray, qvel: np.ndarray,
                steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The state ``steps`` steps after (qpos, qvel), the state of ``step``, and its MjData features: a function
        of the state and the actions alone (the solver's warm start is cleared, as the planner's rollouts clear
        theirs)."""
        mujoco.mj_resetData(self.env.model, self.sim.data)
        self.sim.set_state(qpos, qvel)
        for k in range(step, step + steps):
            self.sim.step(self.held_at(k))
        return self.sim.data.qpos.copy(), self.sim.data.qvel.copy(), self.sim.data_features()

    def reset(self) -> None:
        self.sent.clear()


@dataclass
class _Timing:
    """What the agent measures online: delays in control periods and the cost of a rollout step."""

    delays: deque = field(default_factory=lambda: deque(maxlen=20))  # the agent's own answer times, in periods
    applied: deque = field(default_factory=lambda: deque(maxlen=20))  # the simulator's word: when actions acted
    plans_late: deque = field(default_factory=lambda: deque(maxlen=20))  # recent plans: True if past the deadline
    step_time_s: float | None = None  # seconds per rollout step (all candidates), smoothed
    fixed_time_s: float = 0.0  # seconds a decision costs besides its rollout steps, smoothed

    def observe(self, fixed_s: float, planning_s: float, horizon_reached: int, smooth: float = 0.3) -> None:
        """One decision's cost: ``fixed_s`` before planning (compensation, warm start), ``planning_s`` in the
        planner for ``horizon_reached`` steps (its scoring is counted in, which errs on the safe side)."""
        self.fixed_time_s = (1 - smooth) * self.fixed_time_s + smooth * fixed_s
        if horizon_reached > 0:
            per_step = planning_s / horizon_reached
            self.step_time_s = per_step if self.step_time_s is None else \
                (1 - smooth) * self.step_time_s + smooth * per_step


class RealtimeAgent:
    """Plans on its own thread; each new state preempts the plan in progress; every decision is published.

    :param planner: the planner (a planning method, or ``policy``/``expert``, which answer at once).
    :param config: the schedule.
    :param publish: called on the agent's thread with every :class:`RealtimeDecision`, as soon as it is made.
    """

    def __init__(self, planner: Planner, config: RealtimeConfig,
                 publish: Callable[[RealtimeDecision], None]) -> None:
        config.validate()
        self.planner = planner
        self.config = config
        self.publish = publish
        self.compensator = LatencyCompensator(planner)
        self.timing = _Timing(delays=deque(maxlen=config.delay_window), applied=deque(maxlen=config.delay_window),
                              plans_late=deque(maxlen=config.delay_window))
        # Owned by the thread that decides (the agent's, or a test calling decide): the plan to warm-start from and
        # the compensator's commands in flight. A reset from another thread is queued and applied between decisions.
        self._previous: RealtimeDecision | None = None
        self._pending: _State | None = None
        self._episode = 0  # resets so far
        self._reset_due = False
        self._wake = threading.Condition()  # guards _pending, _episode, _reset_due, timing.applied, _running
        self._running = False
        self._thread: threading.Thread | None = None
        self.decisions = 0
        self.superseded = 0  # states never planned for, because a newer one came first
        self.degraded = 0  # decisions answered with the policy because plans did not fit (degrade_when_late)
        self._since_probe = 0  # decisions since the last plan, while degraded
        self._degraded_now = False  # degraded (this decision is a probe, if it plans)

    # ------------------------------------------------------------------ the caller's side
    # Python hands the GIL between threads every 5 ms by default: a planning thread inside a Python step would make
    # the thread that receives states (and, in one process, the simulator's timer) wait most of a control period.
    SWITCH_INTERVAL_S = 0.0005

    def warm_up(self, qpos: np.ndarray, qvel: np.ndarray, nuisance: np.ndarray | None = None,
                decisions: int = 5, features: np.ndarray | None = None) -> None:
        """Throw-away decisions from a state like the ones to come: the first decision of a process is slow
        (first MuJoCo batch steps, first network calls), and it would be the first one a run waits for. It also
        gives the adaptive horizon its first measure of a rollout step."""
        for _ in range(decisions):
            begin = time.perf_counter()
            decision = self.planner.decide(qpos, qvel, nuisance, features=features,
                                           horizon=min(self.planner.config.horizon, 5))
            if self.planner.config.plans:
                self.timing.observe(0.0, time.perf_counter() - begin, decision.horizon_reached)
        self.compensator.predict(0, qpos, qvel, 1)

    def start(self) -> None:
        """Start the planning thread (and shorten the interpreter's thread switch interval while it runs)."""
        if self._thread is None:
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch_interval, self.SWITCH_INTERVAL_S))
            self._running = True
            self._thread = threading.Thread(target=self._run, name="implant-realtime-planner", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        with self._wake:
            self._running = False
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
            sys.setswitchinterval(self._switch_interval)

    def set_state(self, step: int, qpos: np.ndarray, qvel: np.ndarray, nuisance: np.ndarray | None = None,
                  received_at: float | None = None, features: np.ndarray | None = None) -> None:
        """A new state (never blocks), with its MjData features where the task observes them. A state older than
        the one waiting is ignored."""
        state = _State(step, np.array(qpos, dtype=np.float64), np.array(qvel, dtype=np.float64),
                       None if nuisance is None else np.array(nuisance, dtype=np.float64),
                       time.perf_counter() if received_at is None else received_at,
                       features=None if features is None else np.array(features, dtype=np.float64))
        with self._wake:
            state.episode = self._episode
            if self._pending is not None:
                if step <= self._pending.step:
                    return
                self.superseded += 1
            self._pending = state
            self._wake.notify()

    def reset(self) -> None:
        """A new episode (from any thread; never blocks): the state waiting is dropped, a decision in progress is
        not published, and the next decision starts with nothing in flight and no previous plan."""
        with self._wake:
            self._pending = None
            self._episode += 1
            self._reset_due = True

    def observe_delay(self, steps: int) -> None:
        """An action reached the simulator in time to act ``steps`` steps after the state it answers, no earlier
        (its loop took between ``steps`` and ``steps + 1`` periods from the state's publication)."""
        with self._wake:
            self.timing.applied.append(int(steps))

    @property
    def delay_steps(self) -> int:
        """The delay the next decision compensates: the 75th percentile of the recent delays (robust to the odd
        slow one; an action that comes a step late is held a step longer), the simulator's observations when there
        are enough (they include the transport both ways), else the agent's own."""
        # A few of the simulator's observations first: the first actions of a run can be slow (new connections).
        with self._wake:
            applied = list(self.timing.applied)
        delays = applied if len(applied) >= 3 else list(self.timing.delays)
        if not self.config.latency_compensation:
            return 0
        if not delays:  # the first decision: the deadline and the transport allowance are all there is to go by
            return min(int((self.config.deadline + self.config.transport_s) / self.config.period_s),
                       self.config.max_delay_steps)
        return min(int(np.percentile(delays, 75, method="higher")), self.config.max_delay_steps)

    # ------------------------------------------------------------------ the agent's thread
    def _run(self) -> None:
        while True:
            with self._wake:
                while self._running and self._pending is None:
                    self._wake.wait()
                if not self._running:
                    return
                state, self._pending = self._pending, None
            result = self.decide(state)
            if state.episode == self._episode:  # a reset while it was planned: its episode is over
                self.publish(result)

    def _newer_state_waiting(self) -> bool:
        return self.config.preempt and self._pending is not None

    def decide(self, state: _State) -> RealtimeDecision:
        """One decision for ``state`` under the schedule (the thread calls this; tests may too)."""
        config, planner = self.config, self.planner
        begin = time.perf_counter()
        with self._wake:
            reset_due, self._reset_due = self._reset_due, False
        if reset_due:
            self.compensator.reset()
            self._previous = None
        delay = self.delay_steps
        qpos, qvel, features = state.qpos, state.qvel, state.features
        if delay:
            qpos, qvel, predicted = self.compensator.predict(state.step, qpos, qvel, delay)
            features = predicted if features is not None else None
        target = state.step + delay
        if config.policy_first and planner.config.plans:
            first = self._policy_answer(state, qpos, qvel, features, target, "policy_first")
            if state.episode == self._episode:
                self.publish(RealtimeDecision(first, state.step, target, 0, False, preliminary=True))
        if self._degrade():
            decision = self._policy_answer(state, qpos, qvel, features, target, "policy_degraded")
            self.timing.delays.append(int((time.perf_counter() - state.received_at + config.transport_s)
                                          / config.period_s))
            self.degraded += 1
            self.decisions += 1
            return RealtimeDecision(decision, state.step, target, 0, False)
        nominal = self._nominal(target) if config.warm_start else None
        horizon = self._horizon(state.received_at)
        fixed = time.perf_counter() - begin
        decision = planner.decide(qpos, qvel, state.nuisance, config.deadline, features=features, horizon=horizon,
                                  nominal=nominal,
                                  should_stop=self._newer_state_waiting, started_at=state.received_at)
        published_at = time.perf_counter()
        if planner.config.plans:
            self.timing.observe(fixed, published_at - begin - fixed, decision.horizon_reached)
            if self._since_probe == 0 and self._degraded_now and decision.deadline_met:
                self.timing.plans_late.clear()  # a probe that fits: plans fit again
            self._degraded_now = False
            self.timing.plans_late.append(not decision.deadline_met)
        lateness = (published_at - state.received_at + config.transport_s) / config.period_s
        self.timing.delays.append(int(lateness))
        self.compensator.record(target, decision.plan if len(decision.plan) else decision.action)
        result = RealtimeDecision(decision, state.step, target, horizon, nominal is not None)
        if len(decision.plan):
            self._previous = result
        self.decisions += 1
        return result

    def _policy_answer(self, state: _State, qpos: np.ndarray, qvel: np.ndarray, features: np.ndarray | None,
                       target: int, fallback: str) -> Decision:
        """The policy's action for the (predicted) state as a decision, recorded as sent for ``target``."""
        action = self.planner.policy_action(qpos, qvel, state.nuisance, features)
        decision = Decision(action=action, planning_time_s=time.perf_counter() - state.received_at,
                            fallback=fallback, plan=action[None])
        self.compensator.record(target, decision.plan)
        return decision

    def _degrade(self) -> bool:
        """Answer this state with the policy (degrade_when_late): most recent plans missed their deadline, and this
        decision is not the one in ``probe_every`` that plans to see whether plans fit again."""
        late = self.timing.plans_late
        if not (self.config.degrade_when_late and self.planner.config.plans) or len(late) < late.maxlen \
                or sum(late) * 2 <= len(late):
            self._since_probe, self._degraded_now = 0, False
            return False
        self._degraded_now = True
        self._since_probe += 1
        if self._since_probe >= self.config.probe_every:
            self._since_probe = 0
            return False
        return True

    def _nominal(self, target: int) -> np.ndarray | None:
        previous = self._previous
        if previous is None:
            return None
        shift = target - previous.target_step
        plan = previous.decision.plan
        return plan[shift:] if 0 <= shift < len(plan) else None

    def _horizon(self, received_at: float) -> int:
        configured = self.planner.config.horizon
        if not (self.config.adaptive_horizon and self.planner.config.plans) or self.timing.step_time_s is None:
            return configured
        left = self.config.deadline - (time.perf_counter() - received_at) - self.timing.fixed_time_s
        fits = int(0.9 * left / max(self.timing.step_time_s, 1e-6))
        return max(1, min(configured, fits)) if configured > 0 else 0
