"""Perturbation node: sits between the planner and the simulator and injects implant_core's perturbations.

Action path: ``planner/action`` -> (motor noise) -> ``sim/action`` (``implant_msgs/ActionCommand``, with the
same stamps). For every command it forwards it first publishes the ``sim/state_perturbation`` of the step the
command is for (transition noise, or zeros), so a simulator run with ``expect_state_perturbation`` never waits for
a perturbation that does not come, whatever the kind, also when the kind changes at run time. The noise of a
command is drawn for the state it answers (``joint_states``, with ``sim/state_complement`` for a floating base). For
every state, with a nuisance kind active, it publishes that state's ``perturbation/nuisance`` features.
Everything injected is also published on ``perturbation/applied``. With kind ``none`` (or ``enabled`` false)
commands are forwarded unchanged.
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState

from implant_core.envs import Environment
from implant_core.observations import NUISANCE_MODES
from implant_core.perturbations import KINDS, PerturbationConfig, Perturber
from implant_msgs.msg import ActionCommand, AppliedPerturbation, NuisanceFeatures, StateComplement, StatePerturbation
from implant_ros import topics
from implant_ros.conversions import (
    ROS_ENVIRONMENTS,
    dt_ns,
    make_action_command,
    ns_from_time,
    parse_action_command,
    ros_environment_problem,
    time_from_ns,
)
from implant_ros.managed import ManagedNode, ParameterError, ParameterSpec
from implant_ros.qos import LOOP_QOS, STATE_QOS
from implant_ros.runner import run_node
from implant_ros.state_assembly import COMPLEMENT, JOINT_STATES, StateAssembler, needs_complement

PARAMETERS = [
    ParameterSpec("environment", "Hopper", "the environment of the simulator", accepts=ros_environment_problem,
                  accepted=ROS_ENVIRONMENTS),
    ParameterSpec("kind", "none", "what to inject (changeable at run time)", choices=KINDS, reconfigure=False),
    ParameterSpec("sigma", 0.0, "noise standard deviation for motor and transition noise", low=0.0,
                  reconfigure=False),
    ParameterSpec("threshold", -1.0, "forward velocity of the state-nuisance flag (-1 = the environment's)",
                  reconfigure=False),
    ParameterSpec("mode", "test", "nuisance mode: train (confounded) or test (confounding removed)",
                  choices=NUISANCE_MODES, reconfigure=False),
    ParameterSpec("seed", 0, "seed of the noise generator", low=0, reconfigure=False),
    ParameterSpec("enabled", True, "false passes everything through unchanged", reconfigure=False),
    ParameterSpec("per_state_transition_noise", False, "real time: draw transition noise for every state the "
                  "simulator publishes (lockstep: one with each command, which the simulator waits for)"),
]
_RUNTIME = ("kind", "sigma", "threshold", "mode", "seed", "enabled")


class PerturbationNode(ManagedNode):
    """Injects motor noise, transition noise or causal-confusion nuisances between planner and simulator.

    Managed: configure checks the perturbation and makes the topics; activate starts forwarding (inactive, the
    node forwards nothing); kind, sigma, threshold, mode, seed and enabled change at run time.
    """

    PARAMETERS = PARAMETERS

    def __init__(self, **kwargs) -> None:
        super().__init__("implant_perturbation", **kwargs)
        self.entities: list = []

    def configure(self, values: dict) -> None:
        self.env = Environment.named(values["environment"])
        self.hardware_id = self.env.name
        self.per_state_transition_noise = bool(values["per_state_transition_noise"])
        try:
            self.perturber = Perturber(self.env, self._config({}))
        except ValueError as error:
            raise ParameterError(f"parameter {error}") from None
        self.period_ns = dt_ns(self.env)
        # The first draw of a process is slow (generator set-up); not on the first command of a run.
        self.perturber.perturb_plan(np.zeros((2, self.env.nu)), np.zeros(self.env.nq), np.zeros(self.env.nv))
        self.counters = {"forwarded": 0, "rejected_actions": 0, "rejected_states": 0, "nuisance_published": 0,
                         "state_draws": 0, "resent_commands": 0}
        self.last_command: tuple[int, np.ndarray] | None = None
        self.last_forwarded: tuple[int, int, ActionCommand, StatePerturbation | None] | None = None
        # Recent states by stamp: a step's noise is drawn for the state its command answers.
        self.states: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.assembler = StateAssembler(self.env)
        # Transition noise names the entries it perturbs: a free joint's qpos and qvel entries differ.
        self.velocity_names = [] if self.env.qpos_names == self.env.qvel_names else list(self.env.qvel_names)

        self.command_pub = self.create_lifecycle_publisher(ActionCommand, topics.SIM_ACTION, LOOP_QOS)
        self.state_perturbation_pub = self.create_lifecycle_publisher(StatePerturbation, topics.STATE_PERTURBATION,
                                                                      LOOP_QOS)
        self.nuisance_pub = self.create_lifecycle_publisher(NuisanceFeatures, topics.NUISANCE_FEATURES, LOOP_QOS)
        self.applied_pub = self.create_lifecycle_publisher(AppliedPerturbation, topics.APPLIED_PERTURBATION, LOOP_QOS)
        self.entities += [self.command_pub, self.state_perturbation_pub, self.nuisance_pub, self.applied_pub,
                          self.create_subscription(ActionCommand, topics.PLANNER_ACTION, self.on_action, LOOP_QOS),
                          self.create_subscription(JointState, topics.JOINT_STATES, self.on_joint_states, STATE_QOS)]
        if needs_complement(self.env):
            self.entities.append(self.create_subscription(StateComplement, topics.STATE_COMPLEMENT,
                                                          self.on_state_complement, STATE_QOS))
        self.get_logger().info(f"{self.env.name}: {self._describe(self.perturber.config)}")

    def cleanup(self) -> None:
        self.destroy_entities(self.entities)

    def _config(self, changes: dict) -> PerturbationConfig:
        values = {name: changes.get(name, self.get_parameter(name).value) for name in _RUNTIME}
        threshold = float(values["threshold"])
        return PerturbationConfig(kind=values["kind"], sigma=float(values["sigma"]),
                                  threshold=None if threshold == -1.0 else threshold, mode=values["mode"],
                                  seed=int(values["seed"]), enabled=bool(values["enabled"]))

    @staticmethod
    def _describe(config: PerturbationConfig) -> str:
        return (f"kind {config.active_kind}, sigma {config.sigma}, mode {config.mode}, seed {config.seed}"
                + ("" if config.enabled else " (disabled)"))

    def apply_parameter(self, name: str, value) -> None:
        """A run-time change of the perturbation; a refused one leaves the old configuration in force."""
        config = self._config({name: value})
        self.perturber.reconfigure(config)
        self.get_logger().info(f"perturbation now {self._describe(config)}")

    def diagnostics(self) -> tuple[str, dict, bool]:
        values = dict(self.counters)
        values["kind"] = self.perturber.kind
        values["sigma"] = self.perturber.config.sigma
        warn = bool(self.counters["rejected_actions"] or self.counters["rejected_states"])
        return self._describe(self.perturber.config), values, warn

    # ------------------------------------------------------------------ action path
    def on_action(self, msg: ActionCommand) -> None:
        if not self.active:
            return
        try:
            stamp, target, rows = parse_action_command(msg, self.env.nu)
        except ValueError as error:
            self.counters["rejected_actions"] += 1
            self.get_logger().error(f"rejected planner action: {error}", throttle_duration_sec=1.0)
            return
        if self.last_forwarded is not None and self.last_forwarded[:2] == (stamp, target) \
                and not self.per_state_transition_noise:
            # A re-sent command (the simulator re-sent its waiting state): the same perturbation and command again.
            _, _, command, perturbation = self.last_forwarded
            if perturbation is not None:
                self.state_perturbation_pub.publish(perturbation)
            self.command_pub.publish(command)
            self.counters["resent_commands"] += 1
            return
        kind = self.perturber.kind
        state = self.states.get(stamp)
        if state is None:
            if kind in ("motor", "transition"):
                self.get_logger().warning(f"no joint_states seen for stamp {stamp}: noise keyed by zeros",
                                          throttle_duration_sec=1.0)
            state = (np.zeros(self.env.nq), np.zeros(self.env.nv))
        action = rows[0]
        applied_rows, noise_rows, dqpos, dqvel = self.perturber.perturb_plan(rows, *state)
        applied, noise = applied_rows[0], noise_rows[0] if noise_rows.size else noise_rows
        perturbation = None
        if not self.per_state_transition_noise:
            # The perturbation goes first: the simulator steps once it holds both, and must never miss it.
            perturbation = self._publish_state_perturbation(target, dqpos, dqvel)
        command = msg if kind == "none" else make_action_command(applied, stamp, target, applied_rows[1:])
        self.command_pub.publish(command)
        self.last_forwarded = (stamp, target, command, perturbation)
        self.counters["forwarded"] += 1
        self.last_command = (target, applied)
        if kind == "transition":  # reported where it is drawn
            noise = np.zeros(0) if self.per_state_transition_noise else np.concatenate((dqpos, dqvel))
        self._publish_applied(stamp, action, applied, noise)

    def _publish_state_perturbation(self, stamp: int, dqpos: np.ndarray, dqvel: np.ndarray) -> StatePerturbation:
        perturbation = StatePerturbation()
        perturbation.header.stamp = time_from_ns(stamp)
        perturbation.joint_names = list(self.env.qpos_names)
        perturbation.velocity_names = self.velocity_names
        perturbation.delta_position = dqpos.tolist()
        perturbation.delta_velocity = dqvel.tolist()
        self.state_perturbation_pub.publish(perturbation)
        return perturbation

    def _publish_applied(self, stamp: int, nominal: np.ndarray | None, applied: np.ndarray | None,
                         noise: np.ndarray) -> None:
        msg = AppliedPerturbation()
        msg.header.stamp = time_from_ns(stamp)
        msg.kind = self.perturber.kind
        msg.sigma = float(self.perturber.config.sigma) if msg.kind in ("motor", "transition") else 0.0
        if nominal is not None:
            msg.nominal_action = nominal.tolist()
            msg.applied_action = applied.tolist()
        msg.noise = [float(x) for x in noise]
        self.applied_pub.publish(msg)

    # ------------------------------------------------------------------ observation path
    def on_joint_states(self, msg: JointState) -> None:
        if self.active:
            self.assembler.add(ns_from_time(msg.header.stamp), JOINT_STATES, msg)
            self._take_state()

    def on_state_complement(self, msg: StateComplement) -> None:
        if self.active:
            self.assembler.add(ns_from_time(msg.header.stamp), COMPLEMENT, msg)
            self._take_state()

    def _take_state(self) -> None:
        try:
            state = self.assembler.take_newest()
        except ValueError as error:
            self.counters["rejected_states"] += 1
            self.get_logger().error(f"rejected the state at {self.assembler.taken}: {error}",
                                    throttle_duration_sec=1.0)
            return
        if state is None:
            return
        stamp, qpos, qvel = state.stamp, state.qpos, state.qvel
        self.states[stamp] = (qpos, qvel)
        if len(self.states) > 64:
            self.states.pop(min(self.states))
        kind = self.perturber.kind
        if self.per_state_transition_noise and kind == "transition":
            # Real time: every simulated step gets its draw, however many commands come.
            _, _, dqpos, dqvel = self.perturber.perturb_step(np.zeros(self.env.nu), qpos, qvel)
            self.counters["state_draws"] += 1
            self._publish_state_perturbation(stamp, dqpos, dqvel)
            self._publish_applied(stamp, None, None, np.concatenate((dqpos, dqvel)))
        if kind not in ("action_nuisance", "state_nuisance"):
            return
        # The previous action belongs to this state only if it was applied in the step that led here; a reset
        # (the simulator skips one period) or the first state of a run starts from zeros, as in training.
        previous = None
        if self.last_command is not None and stamp - self.last_command[0] == self.period_ns:
            previous = self.last_command[1]
        features = self.perturber.nuisance(qpos, qvel, previous)
        out = NuisanceFeatures(kind=kind, mode=self.perturber.config.mode, features=features.tolist())
        out.header.stamp = time_from_ns(stamp)
        self.nuisance_pub.publish(out)
        self.counters["nuisance_published"] += 1
        self._publish_applied(stamp, None, None, features)


def main(args: list[str] | None = None) -> int:
    return run_node(PerturbationNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

