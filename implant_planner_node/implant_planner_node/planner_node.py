"""Planner node: implant_core's :class:`Planner` behind ``joint_states`` in and ``planner/action`` out.

For every new state stamp it restores the full state from ``joint_states`` (joints matched by name), waits for
that stamp's nuisance features when the bundle was trained on a confounded observation, decides, and publishes
the action (tagged with the stamp) and a ``planner/diagnostics`` message. Each stamp is answered once (the
simulator may re-send a waiting state when a node joins).

With ``deadline_ms`` > 0 (real time) a plan is never waited for: past the deadline the planner stops and the
node publishes the fallback (``deadline_fallback``: the best candidate scored so far, or the policy's mean
action), and counts the miss.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from implant_core.bundle import BundleError, ModelBundle
from implant_core.envs import ENV_NAMES, Environment
from implant_core.observations import ObservationVariant
from implant_core.planner import FALLBACKS, METHODS, ROLLOUT_POLICIES, Decision, Planner, PlannerConfig
from implant_msgs.msg import NuisanceFeatures, PlannerDiagnostics
from implant_ros import topics
from implant_ros.conversions import make_command, ns_from_time, state_from_joint_state
from implant_ros.qos import LOOP_QOS, STATE_QOS
from implant_ros.runner import ParameterError, run_node


class PlannerNode(Node):
    """Decision-time planning (IMPLANT) and the baselines, one decision per simulator state."""

    def __init__(self, **kwargs) -> None:
        super().__init__("implant_planner", **kwargs)
        p = self._declare_parameters()
        try:
            self.bundle = ModelBundle.load(p["bundle"], environment=p["environment"])
            env = Environment.named(self.bundle.environment)
            config = PlannerConfig(
                method=p["method"],
                budget=p["budget"] if p["budget"] > 0 else env.spec.default_budget,
                horizon=p["horizon"] if p["horizon"] >= 0 else env.spec.default_horizon,
                gamma=None if p["gamma"] < 0 else p["gamma"], rollout_policy=p["rollout_policy"],
                mixture_prob=p["mixture_prob"], seed=p["seed"], threads=p["threads"],
                deadline_fallback=p["deadline_fallback"])
            self.planner = Planner(self.bundle, config)
        except BundleError as error:
            raise ParameterError(f"parameter 'bundle': {error}") from None
        except ValueError as error:
            raise ParameterError(f"planner parameter {error}") from None
        self.env = env
        self.deadline_s = p["deadline_ms"] / 1e3 if p["deadline_ms"] > 0 else None
        self.needs_nuisance = self.bundle.variant is not ObservationVariant.PLAIN
        self.pending_states: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.pending_nuisance: dict[int, np.ndarray] = {}
        self.last_answered: int | None = None
        self.counters = {"decisions": 0, "deadline_misses": 0, "rejected_states": 0, "rejected_nuisance": 0}

        self.action_pub = self.create_publisher(Float64MultiArray, topics.PLANNER_ACTION, LOOP_QOS)
        self.diagnostics_pub = self.create_publisher(PlannerDiagnostics, topics.PLANNER_DIAGNOSTICS, LOOP_QOS)
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_joint_states, STATE_QOS)
        if self.needs_nuisance:
            self.create_subscription(NuisanceFeatures, topics.NUISANCE_FEATURES, self.on_nuisance, LOOP_QOS)
        c = self.planner.config
        self.get_logger().info(
            f"{self.env.name}: method {c.method} with {self.bundle.kind} bundle {p['bundle']}, B={c.budget} "
            f"H={c.horizon} gamma={self.planner.gamma} rollout={c.rollout_policy} seed={c.seed}"
            + (f", deadline {p['deadline_ms']} ms" if self.deadline_s else ""))

    def _declare_parameters(self) -> dict:
        specs = {
            "bundle": ("", "model bundle folder (models/<env>/<agent>)"),
            "environment": ("", f"environment the bundle must be for ({', '.join(ENV_NAMES)}; '' = the bundle's)"),
            "method": ("implant", f"one of {', '.join(METHODS)}"),
            "budget": (0, "B, candidate first actions (0 = the paper's default for the environment)"),
            "horizon": (-1, "H, rollout steps (-1 = the paper's default; 0 = value only)"),
            "gamma": (-1.0, "discount of the return estimate (-1 = the bundle's training discount)"),
            "rollout_policy": ("mean", f"actions after the first: {', '.join(ROLLOUT_POLICIES)}"),
            "mixture_prob": (0.5, "policy-sample probability of the mixture rollout policy"),
            "seed": (0, "seed of the candidate and rollout sampling"),
            "threads": (2, "MuJoCo batch threads (0 = all cores)"),
            "deadline_ms": (0.0, "planning deadline in ms (0 = none, as in lockstep)"),
            "deadline_fallback": ("best_so_far", f"what a late decision returns: {', '.join(FALLBACKS)}"),
        }
        values = {name: self.declare_parameter(name, default, ParameterDescriptor(description=text)).value
                  for name, (default, text) in specs.items()}
        if not values["bundle"]:
            raise ParameterError("parameter 'bundle' is required (a model bundle folder)")
        if not Path(values["bundle"]).exists():
            raise ParameterError(f"parameter 'bundle': {values['bundle']} does not exist")
        if values["environment"] and values["environment"] not in ENV_NAMES:
            raise ParameterError(f"parameter 'environment': {values['environment']!r} is not one of {ENV_NAMES}")
        values["environment"] = values["environment"] or None
        if values["deadline_ms"] < 0:
            raise ParameterError(f"parameter 'deadline_ms' must be >= 0, got {values['deadline_ms']}")
        return values

    # ------------------------------------------------------------------ inputs
    def on_joint_states(self, msg: JointState) -> None:
        stamp = ns_from_time(msg.header.stamp)
        if stamp == self.last_answered or stamp in self.pending_states:
            return
        try:
            self.pending_states[stamp] = state_from_joint_state(self.env, msg)
        except ValueError as error:
            self.counters["rejected_states"] += 1
            self.get_logger().error(f"no action for joint_states at {stamp}: {error}", throttle_duration_sec=1.0)
            return
        self._decide_ready()

    def on_nuisance(self, msg: NuisanceFeatures) -> None:
        features = np.asarray(msg.features, dtype=np.float64)
        expected = self.planner.obs_model.nuisance_dim
        if msg.kind != self.bundle.variant.value or features.shape != (expected,) or not np.isfinite(features).all():
            self.counters["rejected_nuisance"] += 1
            self.get_logger().error(f"rejected nuisance features ({msg.kind}, {features.size} values): the bundle "
                                    f"needs {self.bundle.variant.value} with {expected}", throttle_duration_sec=1.0)
            return
        self.pending_nuisance[ns_from_time(msg.header.stamp)] = features
        self._decide_ready()

    def _decide_ready(self) -> None:
        if not self.pending_states:
            return
        # Only the newest state is worth answering; older ones were superseded while we waited.
        stamp = max(self.pending_states)
        nuisance = None
        if self.needs_nuisance:
            nuisance = self.pending_nuisance.get(stamp)
            if nuisance is None:
                return
        qpos, qvel = self.pending_states[stamp]
        self.pending_states = {s: v for s, v in self.pending_states.items() if s > stamp}
        self.pending_nuisance = {s: v for s, v in self.pending_nuisance.items() if s > stamp}
        decision = self.planner.decide(qpos, qvel, nuisance, self.deadline_s)
        self.last_answered = stamp
        self.counters["decisions"] += 1
        if not decision.deadline_met:
            self.counters["deadline_misses"] += 1
        self.action_pub.publish(make_command(decision.action, stamp))
        self.diagnostics_pub.publish(self._diagnostics(msg_stamp=stamp, decision=decision))

    def _diagnostics(self, msg_stamp: int, decision: Decision) -> PlannerDiagnostics:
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
