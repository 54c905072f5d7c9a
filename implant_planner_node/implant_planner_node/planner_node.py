"""Planner node: implant_core's :class:`Planner` behind ``joint_states`` in and ``planner/action`` out.

For every new state stamp it restores the full state from ``joint_states`` (joints matched by name), with the
same stamp's ``sim/state_complement`` for a floating base and observed MjData rows (Ant's contact forces), waits
for that stamp's nuisance features when the bundle was trained on a confounded observation
(:class:`~implant_ros.state_assembly.StateAssembler`), decides, and publishes
the action (tagged with the stamp) and a ``planner/diagnostics`` message. Each stamp is answered once (the
simulator may re-send a waiting state when a node joins).

``mode`` lockstep (default) decides in the subscription callback, one full plan per state: the paper's algorithm,
bit for bit what the sweeps compute. With ``deadline_ms`` > 0 a plan is cut at the deadline and the node publishes
the fallback (``deadline_fallback``: the best candidate scored so far, or the policy's mean action), and counts
the miss.

``mode`` realtime hands every state to implant_core's :class:`~implant_core.realtime.RealtimeAgent`, which plans on
a thread of its own, so the node never blocks its executor: a newer state preempts the plan in progress, and each
action is published within the per-state deadline (``deadline_ms``; 0 = ``deadline_fraction`` of the simulator's
period dt / ``real_time_factor``). Warm start, latency compensation and the adaptive horizon are switches.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from implant_core.bundle import BundleError, ModelBundle
from implant_core.envs import Environment, Simulation
from implant_core.networks import NUMERICS, resolve_numerics
from implant_core.observations import ObservationVariant
from implant_core.planner import FALLBACKS, METHODS, ROLLOUT_POLICIES, Decision, Planner, PlannerConfig
from implant_core.realtime import (
    DEADLINE_FRACTION_RANGE,
    REAL_TIME_FACTOR_RANGE,
    RealtimeAgent,
    RealtimeConfig,
    RealtimeDecision,
)
from implant_msgs.msg import ActionCommand, EpisodeStep, NuisanceFeatures, PlannerDiagnostics, StateComplement
from implant_ros import topics
from implant_ros.conversions import (
    ROS_ENVIRONMENTS,
    dt_ns,
    make_action_command,
    ns_from_time,
    ros_environment_problem,
    time_from_ns,
)
from implant_ros.managed import ManagedNode, ParameterError, ParameterSpec, RateMeter
from implant_ros.markers import candidate_markers
from implant_ros.qos import LOOP_QOS, STATE_QOS
from implant_ros.runner import run_node
from implant_ros.state_assembly import COMPLEMENT, JOINT_STATES, NUISANCE, StateAssembler, needs_complement

MODES = ("lockstep", "realtime")


PARAMETERS = [
    ParameterSpec("bundle", "", "model bundle folder (models/<env>/<agent>); required"),
    ParameterSpec("environment", "", "environment the bundle must be for ('' = the bundle's)",
                  accepts=lambda v: None if v == "" else ros_environment_problem(v), accepted=ROS_ENVIRONMENTS),
    ParameterSpec("method", "implant", "decision method", choices=METHODS),
    ParameterSpec("budget", 0, "B, candidate first actions (0 = the paper's default for the environment)", low=0),
    ParameterSpec("horizon", -1, "H, rollout steps (-1 = the paper's default; 0 = value only)", low=-1),
    ParameterSpec("gamma", -1.0, "discount of the return estimate (-1 = the bundle's training discount)", low=-1.0,
                  high=1.0),
    ParameterSpec("rollout_policy", "mean", "actions after the first", choices=ROLLOUT_POLICIES),
    ParameterSpec("mixture_prob", 0.5, "policy-sample probability of the mixture rollout policy", low=0.0, high=1.0),
    ParameterSpec("seed", 0, "seed of the candidate and rollout sampling", low=0),
    ParameterSpec("threads", 2, "MuJoCo batch threads (0 = all cores)", low=0),
    ParameterSpec("numerics", "auto", "how the networks are evaluated: portable (the same bits on every machine), "
                  "native (faster, machine-dependent last bits), auto = portable in lockstep, native in realtime",
                  choices=("auto", *NUMERICS)),
    ParameterSpec("deadline_ms", 0.0, "planning deadline in ms (0 = none in lockstep; deadline_fraction of the "
                  "period in real time)", low=0.0),
    ParameterSpec("deadline_fallback", "best_so_far", "what a late decision returns", choices=FALLBACKS),
    ParameterSpec("mode", "lockstep", "lockstep (one full plan per state) or realtime (anytime, on a thread of its "
                  "own)", choices=MODES),
    ParameterSpec("real_time_factor", 1.0, "realtime: the simulator's real-time factor (the period is dt / factor)",
                  *REAL_TIME_FACTOR_RANGE),
    ParameterSpec("deadline_fraction", 0.9, "realtime: the default deadline as a fraction of the period",
                  *DEADLINE_FRACTION_RANGE),
    ParameterSpec("warm_start", True, "realtime: candidate 0 is the previous best plan, shifted"),
    ParameterSpec("latency_compensation", True, "realtime: plan from the state predicted for when the action acts"),
    ParameterSpec("adaptive_horizon", True, "realtime: fit the horizon to the deadline (at most 'horizon')"),
    ParameterSpec("preempt", True, "realtime: a newer state stops the plan in progress (its best candidate is sent)"),
    ParameterSpec("policy_first", False, "realtime: send the policy's action for each state before planning (a plan "
                  "on time supersedes it; a late one leaves the simulator the policy's answer to the newest state "
                  "instead of the rest of the previous plan)"),
    ParameterSpec("degrade_when_late", True, "realtime: when most recent plans missed their deadline, answer with "
                  "the policy (planning again one decision in ten to see whether plans fit again)"),
    ParameterSpec("publish_candidates", True, "draw decisions' candidate rollouts on planner/candidates",
                  reconfigure=False),
    ParameterSpec("candidate_markers_period", 0.1, "seconds between two decisions drawn on planner/candidates "
                  "(0: every decision; published only while someone subscribes)", low=0.0, reconfigure=False),
    ParameterSpec("transport_ms", 3.0, "realtime: allowance for the state's and the action's trips, until the "
                  "simulator's measurements come in", low=0.0),
]


class PlannerNode(ManagedNode):
    """Decision-time planning (IMPLANT) and the baselines, one decision per simulator state.

    Managed: configure loads and checks the bundle and builds the planner (and the real-time agent, warmed up);
    activate starts answering states (and the agent's thread); deactivate stops; cleanup releases the planner.
    """

    PARAMETERS = PARAMETERS
    WARMUP_STEPS = 2

    def __init__(self, **kwargs) -> None:
        super().__init__("implant_planner", **kwargs)
        self.entities: list = []
        self.agent: RealtimeAgent | None = None

    def configure(self, p: dict) -> None:
        """The bundle and planner, the per-run bookkeeping, the real-time agent (in real time), then the topics."""
        self.planner = self._make_planner(p)
        self._reset_bookkeeping()
        self.agent = self._make_agent(p) if self.realtime else None
        self._make_topics(p)
        c = self.planner.config
        self.get_logger().info(
            f"{self.env.name}: method {c.method} with {self.bundle.kind} bundle {p['bundle']}, B={c.budget} "
            f"H={c.horizon} gamma={self.planner.gamma} rollout={c.rollout_policy} seed={c.seed}"
            + (f", deadline {self.deadline_s * 1e3:.2f} ms" if self.deadline_s else "")
            + (f", real time (warm start {p['warm_start']}, latency compensation {p['latency_compensation']}, "
               f"adaptive horizon {p['adaptive_horizon']})" if self.realtime else ""))
        if self.agent is not None:
            self._warm_up(p["seed"])

    def _make_planner(self, p: dict) -> Planner:
        """The bundle (checked against the environment) and the planner with the paper's defaults filled in."""
        if not p["bundle"]:
            raise ParameterError("parameter 'bundle' is required (a model bundle folder)")
        if not Path(p["bundle"]).exists():
            raise ParameterError(f"parameter 'bundle': {p['bundle']} does not exist")
        try:
            self.bundle = ModelBundle.load(p["bundle"], environment=p["environment"] or None)
            env = Environment.named(self.bundle.environment)
            config = PlannerConfig(
                method=p["method"],
                budget=p["budget"] if p["budget"] > 0 else env.spec.default_budget,
                horizon=p["horizon"] if p["horizon"] >= 0 else env.spec.default_horizon,
                gamma=None if p["gamma"] < 0 else p["gamma"], rollout_policy=p["rollout_policy"],
                mixture_prob=p["mixture_prob"], seed=p["seed"], threads=p["threads"],
                deadline_fallback=p["deadline_fallback"],
                numerics=resolve_numerics(p["numerics"], p["mode"] == "realtime"))
            planner = Planner(self.bundle, config)
        except BundleError as error:
            raise ParameterError(f"parameter 'bundle': {error}") from None
        except ValueError as error:
            raise ParameterError(f"planner parameter {error}") from None
        self.env = env
        self.hardware_id = env.name
        self.period_ns = dt_ns(env)
        self.realtime = p["mode"] == "realtime"
        self.deadline_s = p["deadline_ms"] / 1e3 if p["deadline_ms"] > 0 else None
        self.needs_nuisance = self.bundle.variant is not ObservationVariant.PLAIN
        return planner

    def _reset_bookkeeping(self) -> None:
        """What the node keeps between messages: states waiting for their parts (the state complement,
        nuisance features), the last answer (a resent state is answered the same), counters, latencies."""
        self.assembler = StateAssembler(self.env, self.needs_nuisance)
        self.last_answered: int | None = None
        self.last_command: ActionCommand | None = None
        self.last_received: int | None = None
        self.counters = {"decisions": 0, "deadline_misses": 0, "rejected_states": 0, "rejected_nuisance": 0,
                         "resent_commands": 0}
        self.decision_rate = RateMeter()
        self.recent_latencies_ms: list[float] = []  # appended on the deciding thread, taken by diagnostics()
        self._latencies_lock = threading.Lock()

    def _make_agent(self, p: dict) -> RealtimeAgent:
        """Real time: the anytime agent on its own thread, with the deadline it resolves."""
        try:
            realtime = RealtimeConfig(
                period_s=self.env.dt / p["real_time_factor"], deadline_s=self.deadline_s,
                deadline_fraction=p["deadline_fraction"], warm_start=p["warm_start"],
                latency_compensation=p["latency_compensation"], adaptive_horizon=p["adaptive_horizon"],
                preempt=p["preempt"], policy_first=p["policy_first"], degrade_when_late=p["degrade_when_late"],
                transport_s=p["transport_ms"] / 1e3)
            agent = RealtimeAgent(self.planner, realtime, self._publish_realtime)
        except ValueError as error:
            raise ParameterError(f"real-time parameter {error}") from None
        self.deadline_s = realtime.deadline
        return agent

    def _make_topics(self, p: dict) -> None:
        """The publishers (lifecycle: silent until activated) and the subscriptions this run needs."""
        self.action_pub = self.create_lifecycle_publisher(ActionCommand, topics.PLANNER_ACTION, LOOP_QOS)
        self.diagnostics_pub = self.create_lifecycle_publisher(PlannerDiagnostics, topics.PLANNER_DIAGNOSTICS,
                                                               LOOP_QOS)
        self.candidates_pub = self.create_lifecycle_publisher(MarkerArray, topics.PLANNER_CANDIDATES, LOOP_QOS)
        self.candidate_markers_period = p["candidate_markers_period"]
        self.publish_candidates = p["publish_candidates"]
        self.candidates_drawn_at = -np.inf
        self.entities += [self.action_pub, self.diagnostics_pub, self.candidates_pub]
        if self.agent is not None:
            # The simulator's word on when each action first acted: the delay latency compensation plans for.
            self.applied_stamp: int | None = None
            self.entities.append(self.create_subscription(EpisodeStep, topics.EPISODE_STEP, self.on_episode_step,
                                                          LOOP_QOS))
        self.entities.append(self.create_subscription(JointState, topics.JOINT_STATES, self.on_joint_states,
                                                      STATE_QOS))
        if needs_complement(self.env):
            self.entities.append(self.create_subscription(StateComplement, topics.STATE_COMPLEMENT,
                                                          self.on_state_complement, STATE_QOS))
        if self.needs_nuisance:
            self.entities.append(self.create_subscription(NuisanceFeatures, topics.NUISANCE_FEATURES,
                                                          self.on_nuisance, LOOP_QOS))

    def _warm_up(self, seed: int) -> None:
        """Real time: throw-away decisions from an initial state, so that the first one a run waits for is not the
        process's slow first (and the adaptive horizon has its first measure of a rollout step)."""
        sim = Simulation(self.env, seed=seed)
        sim.reset(seed)
        nuisance = np.zeros(self.planner.obs_model.nuisance_dim) if self.needs_nuisance else None
        features = sim.data_features() if self.env.data_dim else None
        self.agent.warm_up(sim.data.qpos.copy(), sim.data.qvel.copy(), nuisance, features=features)

    def activate(self) -> None:
        if self.agent is not None:
            self.agent.start()

    def deactivate(self) -> None:
        if self.agent is not None:
            self.agent.stop()

    def apply_parameter(self, name: str, value) -> None:
        setattr(self, name, value)

    def cleanup(self) -> None:
        self.agent = None
        self.destroy_entities(self.entities)
        self.planner = None

    def diagnostics(self) -> tuple[str, dict, bool]:
        with self._latencies_lock:  # in real time the agent's thread appends meanwhile
            latencies, self.recent_latencies_ms = np.asarray(self.recent_latencies_ms), []
        values = dict(self.counters)
        values["decision_rate_hz"] = round(self.decision_rate.rate(), 2)
        values["latency_p50_ms"] = round(float(np.percentile(latencies, 50)), 3) if latencies.size else 0.0
        values["latency_max_ms"] = round(float(latencies.max()), 3) if latencies.size else 0.0
        values["deadline_ms"] = round((self.deadline_s or 0.0) * 1e3, 3)
        c = self.planner.config
        message = f"{c.method} on {self.env.name}, {'real time' if self.realtime else 'lockstep'}"
        return message, values, bool(self.counters["deadline_misses"] or self.counters["rejected_states"])

    # ------------------------------------------------------------------ inputs
    def on_joint_states(self, msg: JointState) -> None:
        received_at = time.perf_counter()
        if not self.active:
            return
        stamp = ns_from_time(msg.header.stamp)
        if stamp == self.last_answered and self.last_command is not None and not self.realtime:
            # The simulator sent its waiting state again (see its resend_after): the same answer goes out again.
            self.counters["resent_commands"] += 1
            self.action_pub.publish(self.last_command)
            return
        if stamp == self.last_answered or self.assembler.has(stamp):
            return
        if self.agent is not None and self.last_received is not None and (
                stamp < self.last_received or stamp - self.last_received > self.period_ns):
            self.agent.reset()  # a new episode (the simulator skips a period at a reset): nothing in flight holds
        self.last_received = stamp
        self.assembler.add(stamp, JOINT_STATES, msg, received_at)
        self._decide_ready()

    def on_state_complement(self, msg: StateComplement) -> None:
        if self.active:
            self.assembler.add(ns_from_time(msg.header.stamp), COMPLEMENT, msg)
            self._decide_ready()

    def on_episode_step(self, msg: EpisodeStep) -> None:
        # The first actions of an episode can be slow (connections warming up): not what the loop costs.
        if msg.action_age < 0 or msg.step <= self.WARMUP_STEPS or msg.action_latency < 0:
            return
        state_stamp = ns_from_time(msg.header.stamp) - self.period_ns * (1 + msg.action_age)
        if state_stamp != self.applied_stamp:  # a new action acted at this step: how long its loop took
            self.applied_stamp = state_stamp
            # Arriving within k + 1 periods of its state, an action can act at step state + k.
            self.agent.observe_delay(int(msg.action_latency))

    def on_nuisance(self, msg: NuisanceFeatures) -> None:
        features = np.asarray(msg.features, dtype=np.float64)
        expected = self.planner.obs_model.nuisance_dim
        if msg.kind != self.bundle.variant.value or features.shape != (expected,) or not np.isfinite(features).all():
            self.counters["rejected_nuisance"] += 1
            self.get_logger().error(f"rejected nuisance features ({msg.kind}, {features.size} values): the bundle "
                                    f"needs {self.bundle.variant.value} with {expected}", throttle_duration_sec=1.0)
            return
        self.assembler.add(ns_from_time(msg.header.stamp), NUISANCE, features)
        self._decide_ready()

    def _decide_ready(self) -> None:
        try:
            state = self.assembler.take_newest()  # only the newest state: older ones were superseded meanwhile
        except ValueError as error:
            self.counters["rejected_states"] += 1
            self.get_logger().error(f"no action for the state at {self.assembler.taken}: {error}",
                                    throttle_duration_sec=1.0)
            return
        if state is None:
            return
        stamp = state.stamp
        self.last_answered = stamp
        if self.agent is not None:
            self.agent.set_state(stamp // self.period_ns, state.qpos, state.qvel, state.nuisance, state.received_at,
                                 features=state.features)
            return
        decision = self.planner.decide(state.qpos, state.qvel, state.nuisance, self.deadline_s,
                                       features=state.features)
        self._publish(decision, stamp, stamp)

    def _publish_realtime(self, result: RealtimeDecision) -> None:
        """The agent's callback, on the agent's thread."""
        if result.preliminary:  # the command alone: the decision counted and reported is the plan that follows
            stamp = result.state_step * self.period_ns
            self.action_pub.publish(make_action_command(result.decision.action, stamp,
                                                        result.target_step * self.period_ns, None))
            return
        self._publish(result.decision, result.state_step * self.period_ns, result.target_step * self.period_ns,
                      result)

    def _publish(self, decision: Decision, stamp: int, target: int, schedule: RealtimeDecision | None = None) -> None:
        self.counters["decisions"] += 1
        self.decision_rate.tick()
        with self._latencies_lock:
            self.recent_latencies_ms.append(decision.planning_time_s * 1e3)
        if not decision.deadline_met:
            self.counters["deadline_misses"] += 1
        # Real time: the rest of the chosen plan goes along, for the steps until the next command arrives.
        plan = decision.plan[1:] if schedule is not None else None
        self.last_command = make_action_command(decision.action, stamp, target, plan)
        self.action_pub.publish(self.last_command)
        self._draw_candidates(decision, stamp, schedule)
        self.diagnostics_pub.publish(self._diagnostics(stamp, decision, target, schedule))

    def _draw_candidates(self, decision: Decision, stamp: int, schedule: RealtimeDecision | None) -> None:
        """The decision's candidate rollouts as markers, at most every ``candidate_markers_period`` seconds."""
        now = time.monotonic()
        if not self.publish_candidates or not decision.root_paths.size \
                or now - self.candidates_drawn_at < self.candidate_markers_period \
                or not self.candidates_pub.get_subscription_count():
            return
        self.candidates_drawn_at = now
        started = schedule.horizon if schedule is not None else self.planner.config.horizon
        text = f"H {decision.horizon_reached}/{started}" + (f", {decision.fallback}" if decision.fallback else "")
        self.candidates_pub.publish(candidate_markers(decision.root_paths, decision.returns, decision.chosen_index,
                                                      stamp, text))

    def _diagnostics(self, msg_stamp: int, decision: Decision, target: int,
                     schedule: RealtimeDecision | None) -> PlannerDiagnostics:
        c = self.planner.config
        msg = PlannerDiagnostics()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(msg_stamp, 1_000_000_000)
        msg.method, msg.environment = c.method, self.env.name
        msg.budget, msg.horizon = (c.budget, c.horizon) if c.plans else (0, 0)
        msg.gamma = float(self.planner.gamma)
        msg.rollout_policy = ("uniform" if c.method == "reward_only" else c.rollout_policy) if c.plans else ""
        msg.action_dim = self.env.nu
        msg.chosen_action = decision.action.tolist()
        msg.candidate_actions = decision.candidates.ravel().tolist()
        msg.candidate_returns = decision.returns.tolist()
        msg.chosen_index = decision.chosen_index
        msg.horizon_reached = decision.horizon_reached if c.plans else 0
        msg.horizon_started = (schedule.horizon if schedule is not None else c.horizon) if c.plans else 0
        msg.target_stamp = time_from_ns(target)
        msg.compensated_steps = (target - msg_stamp) // self.period_ns
        msg.warm_started = schedule is not None and schedule.warm_started
        msg.planning_time_ms = decision.planning_time_s * 1e3
        msg.deadline_ms = (self.deadline_s or 0.0) * 1e3
        msg.deadline_met = decision.deadline_met
        msg.fallback = decision.fallback
        msg.decisions = self.counters["decisions"]
        msg.deadline_misses = self.counters["deadline_misses"]
        return msg


def main(args: list[str] | None = None) -> int:
    return run_node(PlannerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
