"""Simulator node: one implant_core :class:`Simulation` behind ROS topics and services.

Lockstep (default): publish the state of step t, wait for the command of step t (and, with
``expect_state_perturbation``, the state perturbation of step t, in any order), step exactly once, publish the
state of step t+1.

Real time: step every dt / real_time_factor seconds of wall time (a late timer catches up, so sim time keeps pace
with the wall clock), applying the newest command received, whatever state it was computed from (zero-order hold);
only a command older than the one already held is dropped. A command planned for a later step than the current one
(a latency-compensated plan) waits for that step, so that it acts on the state it was planned for; a command's plan
(the actions for the steps after its target) is followed, one row a step, until a newer command arrives. Every step
reports the held action's age (steps since the state it answers) and lag (steps since the step it was computed for)
on ``sim/episode_step``; late, dropped and initial-hold steps are counted on ``/diagnostics``. A state perturbation
is applied at the step it is stamped for, or, when it arrives after that step, at the next one (counted as late):
never lost. With ``start_on_command`` (the default) an episode's clock starts with its first command, as a robot
waits for its controller, instead of stepping the initial hold of zeros.

The state: ``joint_states`` (the slide and hinge joints by name), ``sim/odometry`` for a floating base (Ant's and
Humanoid's root: nav_msgs/Odometry, frame ``world``, REP 105), and ``sim/state_complement`` for the stack's nodes
(the floating base to the bit and the MjData rows a task observes, Ant's contact forces), all with the state's
stamp.

Commands: ``implant_msgs/ActionCommand`` on ``sim/action`` (stamped; what the stack sends) or an untagged
``std_msgs/Float64MultiArray`` on ``sim/commands`` (for the current step, as forward-command clients send it).

A managed node (implant_ros.managed): configure compiles the model and makes the topics; activate publishes the
waiting state and starts stepping; deactivate pauses; cleanup releases. In lockstep a state nobody answered for
``resend_after`` seconds is published again (the planner and the perturbation node answer it identically).

Bad input never stops the node: NaN/Inf or wrong-length commands are rejected and counted, out-of-bound values
are clipped to the action bounds and counted, lockstep commands stamped for another step are dropped and counted,
and an unstable simulation ends the episode as truncated (auto-reset starts the next one).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from visualization_msgs.msg import MarkerArray

from implant_core.envs import Environment, Simulation, StepResult
from implant_core.realtime import REAL_TIME_FACTOR_RANGE, plan_row
from implant_msgs.msg import ActionCommand, EpisodeStep, StateComplement, StatePerturbation
from implant_msgs.srv import ResetEpisode, StepSimulation
from implant_ros import topics
from implant_ros.conversions import (
    ROS_ENVIRONMENTS,
    check_action,
    dt_ns,
    joint_state_from_state,
    odometry_from_state,
    parse_action_command,
    ros_environment_problem,
    state_complement,
    time_from_ns,
)
from implant_ros.managed import ManagedNode, ParameterError, ParameterSpec
from implant_ros.markers import RobotMarkers
from implant_ros.qos import CLOCK_QOS, LOOP_QOS, STATE_QOS
from implant_ros.runner import run_node

MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class HeldAction:
    """The action the simulator holds: its values, the state it answers and the step it was computed for (both
    None for the initial hold and for untagged commands)."""

    action: np.ndarray
    stamp: int | None = None
    target: int | None = None
    untagged: bool = False
    latency: float = -1.0  # periods from its state's publication to its arrival (real time)
    plan: np.ndarray | None = None  # rows for the target step and the steps after it (real time)

    def action_at(self, stamp_ns: int, period_ns: int) -> np.ndarray:
        """The action for the step of ``stamp_ns``: the plan's row for it, the last row past the plan's end."""
        if self.plan is None or self.target is None:
            return self.action
        return plan_row(self.plan, self.target // period_ns, stamp_ns // period_ns)

    def age_at(self, stamp_ns: int, period_ns: int) -> tuple[int, int]:
        """(age, lag) in steps at the step of ``stamp_ns``; (-1, -1) when unknown."""
        if self.stamp is None:
            return -1, -1
        return (stamp_ns - self.stamp) // period_ns, (stamp_ns - self.target) // period_ns


class LockstepStepper:
    """Lockstep: the state of step t waits for the command of step t (and, with ``expect_state_perturbation``, its
    state perturbation); then exactly one step. A state nobody answered for ``resend_after`` seconds goes out
    again."""

    mode = "lockstep"
    follows_plans = False  # a command's plan rows are ignored: each step waits for its own command

    def __init__(self, node: SimNode) -> None:
        self.node = node
        self.timer = None

    def start(self) -> None:
        self.timer = self.node.create_timer(self.node.resend_after / 2, self.on_resend_check)
        self.step_if_ready()

    def stop(self) -> None:
        if self.timer is not None:
            self.node.destroy_timer(self.timer)
            self.timer = None

    def on_episode_start(self) -> None:
        self.node.waiting_for_command = False

    def on_state_published(self) -> None:
        pass

    def answers_late_joiners(self) -> bool:
        return True  # a node that joins while the loop waits would never see the state it must answer

    def admits(self, stamp: int | None) -> bool:
        node = self.node
        if stamp is not None and stamp != node.stamp_ns:
            node.counters["stale_commands"] += 1
            node.get_logger().warning(f"dropped command for stamp {stamp} (current {node.stamp_ns})",
                                      throttle_duration_sec=1.0)
            return False
        return True

    def latency(self, stamp: int | None) -> float:
        return -1.0

    def take(self, command: HeldAction) -> None:
        node = self.node
        node.held, node.scheduled = command, []
        node.pending_action = command.action
        self.step_if_ready()

    def take_perturbation(self, stamp: int, delta: tuple[np.ndarray, np.ndarray]) -> None:
        node = self.node
        if stamp < node.stamp_ns:
            node.counters["stale_perturbations"] += 1
            return
        if stamp < node.episode_start_ns:
            return  # drawn for the previous episode
        node.pending_perturbations[stamp] = delta
        self.step_if_ready()

    def resume(self) -> None:
        self.step_if_ready()

    def step_if_ready(self) -> None:
        node = self.node
        if not node.active or node.paused or node.episode_over or node.pending_action is None:
            return
        if node.expect_state_perturbation and node.stamp_ns not in node.pending_perturbations:
            return  # the action waits for its perturbation
        perturbation = node.pending_perturbations.pop(node.stamp_ns, None)
        action, node.pending_action = node.pending_action, None
        node.advance(action, perturbation, node.held.age_at(node.stamp_ns, node.period_ns))

    def on_resend_check(self) -> None:
        """The planner answers a stamp it has answered with the same command, and the perturbation node forwards
        it with the same perturbation, so a re-send changes nothing but the wait."""
        node = self.node
        if node.paused or node.episode_over or time.monotonic() - node.state_published_at < node.resend_after:
            return
        node.counters["resent_states"] += 1
        node.publish_state()

    def real_time_factor_target(self) -> float:
        return 0.0


class RealtimeStepper:
    """Real time: a step every dt / real_time_factor seconds of wall time with the newest command (zero-order hold,
    a command's plan followed row by row); a late timer catches up; a command planned for a later step waits for
    it; a state perturbation is applied at its step or, late, at the next one."""

    mode = "realtime"
    follows_plans = True  # a command's plan is followed row by row until a newer command arrives
    MAX_CATCH_UP = 5  # steps one tick may take to catch up with the wall clock; further behind, time is lost

    def __init__(self, node: SimNode) -> None:
        self.node = node
        self.timer = None
        self.published_at: dict[int, float] = {}  # when each recent state was published
        self.clock_anchor, self.anchor_steps = time.monotonic(), 1
        self.rtf_window: tuple[float, int] = (self.clock_anchor, 0)

    def start(self) -> None:
        self.anchor_clock()
        self.timer = self.node.create_timer(self.node.wall_period, self.on_tick)

    def stop(self) -> None:
        if self.timer is not None:
            self.node.destroy_timer(self.timer)
            self.timer = None

    def on_episode_start(self) -> None:
        self.node.waiting_for_command = bool(self.node.start_on_command)

    def on_state_published(self) -> None:
        self.published_at[self.node.stamp_ns] = time.monotonic()
        if len(self.published_at) > 256:
            del self.published_at[min(self.published_at)]

    def answers_late_joiners(self) -> bool:
        return self.node.waiting_for_command

    def admits(self, stamp: int | None) -> bool:
        node = self.node
        if stamp is not None and (stamp < node.episode_start_ns or (node.held.stamp is not None
                                                                    and stamp < node.held.stamp)):
            node.counters["dropped_commands"] += 1  # older than what is held (or from the previous episode)
            return False
        return True

    def latency(self, stamp: int | None) -> float:
        if stamp in self.published_at:
            return (time.monotonic() - self.published_at[stamp]) / self.node.wall_period
        return -1.0

    def take(self, command: HeldAction) -> None:
        node = self.node
        if command.target is not None and command.target < node.stamp_ns:
            node.counters["late_actions"] += 1  # its step is already simulated: held from the next one on
        if command.target is not None and command.target > node.stamp_ns:
            node.scheduled.append(command)
            return
        node.held = command
        node.scheduled = [c for c in node.scheduled if c.stamp > command.stamp] if command.stamp is not None else []

    def take_perturbation(self, stamp: int, delta: tuple[np.ndarray, np.ndarray]) -> None:
        node = self.node
        if stamp < node.episode_start_ns:
            return  # drawn for the previous episode
        if stamp in node.pending_perturbations:  # two for one step: both are applied
            delta = tuple(a + b for a, b in zip(node.pending_perturbations[stamp], delta))
        node.pending_perturbations[stamp] = delta

    def resume(self) -> None:
        pass  # the timer steps on its own

    def anchor_clock(self, now: float | None = None) -> None:
        """Step k is due at clock_anchor + k periods; the step due at the anchor itself counts as taken."""
        self.clock_anchor, self.anchor_steps = time.monotonic() if now is None else now, 1
        self.rtf_window = (self.clock_anchor, self.node.counters["steps"])

    def on_tick(self) -> None:
        node = self.node
        now = time.monotonic()
        if node.paused or node.episode_over or node.waiting_for_command:
            self.anchor_clock(now)
            return
        # A tick up to half a period early or late is on time; one later than that owes a step more.
        due = int((now - self.clock_anchor) / node.wall_period + 0.5) + 1 - self.anchor_steps
        if due <= 0:
            return
        if due > 1:
            node.counters["missed_ticks"] += due - 1
        if due > self.MAX_CATCH_UP:  # too far behind to catch up: restart the clock from here
            self.anchor_clock(now - node.wall_period)
            due = 1
        for _ in range(due):
            self.step()
            self.anchor_steps += 1
            if node.paused or node.episode_over:
                break
        start, steps = self.rtf_window
        if now - start >= 1.0:
            node.realtime_factor_achieved = (node.counters["steps"] - steps) * node.env.dt / (now - start)
            self.rtf_window = (now, node.counters["steps"])

    def step(self) -> None:
        """One step with the held action and every state perturbation due (late ones included)."""
        node = self.node
        due = [s for s in node.pending_perturbations if s <= node.stamp_ns]
        perturbation = None
        for s in sorted(due):
            delta = node.pending_perturbations.pop(s)
            if s < node.stamp_ns:
                node.counters["late_perturbations"] += 1
            perturbation = delta if perturbation is None else tuple(a + b for a, b in zip(perturbation, delta))
        due = [c for c in node.scheduled if c.target <= node.stamp_ns]
        if due:  # the newest command planned for this step or before (of two for one state, the later); later
            node.held = max(reversed(due), key=lambda c: c.stamp)  # ones keep waiting
            node.scheduled = [c for c in node.scheduled if c.target > node.stamp_ns and c.stamp > node.held.stamp]
        if node.held.stamp is None and node.held.untagged is False:
            node.counters["initial_hold_steps"] += 1
        node.advance(node.held.action_at(node.stamp_ns, node.period_ns), perturbation,
                     node.held.age_at(node.stamp_ns, node.period_ns))

    def real_time_factor_target(self) -> float:
        return self.node.real_time_factor


PARAMETERS = [
    ParameterSpec("environment", "Hopper", "the environment to simulate", accepts=ros_environment_problem,
                  accepted=ROS_ENVIRONMENTS),
    ParameterSpec("seed", 0, "seed of the first episode's initial state (later episodes continue it)", low=0),
    ParameterSpec("mode", "lockstep", "lockstep (step once per command) or realtime (wall-clock rate)", choices=MODES),
    ParameterSpec("real_time_factor", 1.0, "realtime mode: sim seconds per wall second", *REAL_TIME_FACTOR_RANGE),
    ParameterSpec("max_episode_steps", 1000, "steps after which an episode is truncated", low=1, reconfigure=False),
    ParameterSpec("auto_reset", True, "start the next episode when one ends", reconfigure=False),
    ParameterSpec("episodes", 0, "episodes to run from the last reset request: once that many have ended the "
                  "simulator holds instead of starting another, so a run ends on its last episode's last step "
                  "(0: no limit)", low=0, reconfigure=False),
    ParameterSpec("command_joints", [""], "actuator names in command order ([''] = model order)"),
    ParameterSpec("expect_state_perturbation", False, "lockstep: also wait for each step's state perturbation",
                  reconfigure=False),
    ParameterSpec("resend_after", 1.0, "lockstep: seconds without a command after which the waiting state is "
                  "published again (a message lost to a late discovery match costs this much, never the run)",
                  low=0.05, reconfigure=False),
    ParameterSpec("publish_markers", True, "publish the robot as visualization_msgs/MarkerArray on "
                  "sim/robot_markers every step (only while someone subscribes: a viewer, the recorder)",
                  reconfigure=False),
    ParameterSpec("start_on_reset", False, "the first episode starts with a sim/reset request, not at activation: "
                  "the simulator activates holding, as after a run's last episode (a lifecycle manager may then "
                  "bring every node up before the run's seeded reset)", reconfigure=False),
    ParameterSpec("start_on_command", True, "realtime: an episode's clock starts with its first command (the robot "
                  "waits for its controller) instead of at once with the initial hold of zeros", reconfigure=False),
]


class SimNode(ManagedNode):
    """MuJoCo simulator of a robot (a shipped environment or a task file) that publishes its state and takes
    commands.

    Managed: configure compiles the model and makes the topics and services; activate publishes the waiting
    state and starts stepping (lockstep: on commands; real time: on the wall clock); deactivate pauses; cleanup
    releases the model.
    """

    PARAMETERS = PARAMETERS

    def __init__(self, **kwargs) -> None:
        super().__init__("implant_sim", **kwargs)
        self.entities: list = []
        self.stepper: LockstepStepper | RealtimeStepper | None = None

    # ---------------------------------------------------------------- lifecycle
    def configure(self, values: dict) -> None:
        self.environment: str = values["environment"]
        self.seed: int = values["seed"]
        self.mode: str = values["mode"]
        self.real_time_factor: float = values["real_time_factor"]
        self.max_episode_steps: int = values["max_episode_steps"]
        self.auto_reset: bool = values["auto_reset"]
        self.episodes: int = values["episodes"]
        self.command_joints: list[str] = values["command_joints"]
        self.expect_state_perturbation: bool = values["expect_state_perturbation"]
        self.start_on_command: bool = values["start_on_command"]
        self.start_on_reset: bool = values["start_on_reset"]
        self.resend_after: float = values["resend_after"]
        self.publish_markers: bool = values["publish_markers"]
        self.env = Environment(self.environment)
        self.hardware_id = self.env.name
        self.sim = Simulation(self.env, seed=self.seed, max_episode_steps=self.max_episode_steps)
        self.command_order = self._command_order()
        self.period_ns = dt_ns(self.env)
        self.wall_period = self.env.dt / self.real_time_factor
        self.stepper = RealtimeStepper(self) if self.mode == "realtime" else LockstepStepper(self)

        self.tick = 0  # simulator steps since start, over all episodes; stamp = tick * dt
        self.episode = -1
        self.episode_seed = self.seed
        self.episode_over = False
        self.episodes_ended = 0  # since the last reset request (the "episodes" limit counts these)
        self.paused = False
        self.held = HeldAction(np.zeros(self.env.nu))
        self.scheduled: list[HeldAction] = []  # commands planned for later steps, waiting for them
        self.waiting_for_command = False
        self.episode_start_ns = 0
        self.pending_action: np.ndarray | None = None
        self.pending_perturbations: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.counters = {"rejected_commands": 0, "clipped_commands": 0, "stale_commands": 0,
                         "dropped_commands": 0, "late_actions": 0, "initial_hold_steps": 0,
                         "rejected_perturbations": 0, "stale_perturbations": 0, "late_perturbations": 0,
                         "missed_ticks": 0, "unstable_episodes": 0, "resent_states": 0, "steps": 0}
        self.state_published_at = time.monotonic()
        self.realtime_factor_achieved = 0.0

        # The stack's QoS profiles are fixed, so the default incompatible-QoS event handlers are left out of the
        # hot path: each one is an extra entity in every executor wait (about 0.1 ms a step).
        quiet_pub, quiet_sub = PublisherEventCallbacks(use_default_callbacks=False), \
            SubscriptionEventCallbacks(use_default_callbacks=False)
        self.joint_state_pub = self.create_lifecycle_publisher(
            JointState, topics.JOINT_STATES, STATE_QOS,
            event_callbacks=PublisherEventCallbacks(matched=self.on_state_subscriber_matched,
                                                    use_default_callbacks=False))
        self.episode_pub = self.create_lifecycle_publisher(EpisodeStep, topics.EPISODE_STEP, LOOP_QOS,
                                                           event_callbacks=quiet_pub)
        self.clock_pub = self.create_lifecycle_publisher(Clock, topics.CLOCK, CLOCK_QOS, event_callbacks=quiet_pub)
        self.robot_markers = RobotMarkers(self.env)
        self.marker_pub = self.create_lifecycle_publisher(MarkerArray, topics.ROBOT_MARKERS, LOOP_QOS,
                                                          event_callbacks=quiet_pub)
        self.entities += [self.joint_state_pub, self.episode_pub, self.clock_pub, self.marker_pub]
        # The rest of the state where a JointState does not hold it: a floating base, observed MjData rows.
        # A subscriber that joins late gets the waiting state's part again (as joint_states' do).
        part_matched = PublisherEventCallbacks(matched=self.on_part_subscriber_matched, use_default_callbacks=False)
        self.odometry_pub = self.create_lifecycle_publisher(Odometry, topics.ODOMETRY, STATE_QOS,
                                                            event_callbacks=part_matched) \
            if self.env.free_joints else None
        self.complement_pub = self.create_lifecycle_publisher(StateComplement, topics.STATE_COMPLEMENT, STATE_QOS,
                                                              event_callbacks=part_matched) \
            if self.env.free_joints or self.env.data_dim else None
        self.entities += [pub for pub in (self.odometry_pub, self.complement_pub) if pub is not None]
        # Each actuator's effort goes to the slide or hinge joint it drives (JointState's effort).
        scalar = {name: i for i, name in enumerate(self.env.scalar_joints)}
        driven = [self.env.model.joint(int(j)).name for j in self.env.model.actuator_trnid[:, 0]]
        slots = [(a, scalar[name]) for a, name in enumerate(driven) if name in scalar]
        self.effort_actuators = np.array([a for a, _ in slots], dtype=int)
        self.effort_joints = np.array([j for _, j in slots], dtype=int)
        self.entities += [
            self.create_subscription(ActionCommand, topics.SIM_ACTION, self.on_action_command, LOOP_QOS,
                                     event_callbacks=quiet_sub),
            self.create_subscription(Float64MultiArray, topics.SIM_COMMANDS, self.on_untagged_command, LOOP_QOS,
                                     event_callbacks=quiet_sub),
            self.create_subscription(StatePerturbation, topics.STATE_PERTURBATION, self.on_perturbation, LOOP_QOS,
                                     event_callbacks=quiet_sub),
            self.create_service(ResetEpisode, topics.RESET_SERVICE, self.on_reset),
            self.create_service(SetBool, topics.PAUSE_SERVICE, self.on_pause),
            self.create_service(StepSimulation, topics.STEP_SERVICE, self.on_step_service),
        ]
        self.start_episode(self.seed)
        self.episode_over = self.start_on_reset  # holding: the first reset request starts the loop
        self.get_logger().info(
            f"{self.env.name} in {self.mode} mode, seed {self.seed}, dt {self.env.dt * 1e3:.1f} ms, "
            f"command order {list(self.env.actuator_names[i] for i in self.command_order)}")

    def await_matched_subscribers(self, timeout_s: float = 2.0) -> None:
        """Wait (at most ``timeout_s``) until the episode's publishers have matched every subscriber the graph
        shows: the graph can list a recorder's subscription before DDS has matched it to a new publisher, and an
        episode's first step message, published once, would then be missing from the bag."""
        publishers = [self.episode_pub, self.joint_state_pub, self.odometry_pub, self.complement_pub]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(
                pub is not None and pub.get_subscription_count() < self.count_subscribers(pub.topic_name)
                for pub in publishers):
            time.sleep(0.005)

    def activate(self) -> None:
        # The waiting state (and its episode's start) go out now that the publishers are enabled; a simulator
        # that holds (start_on_reset, or its episodes are over) publishes nothing until a reset request.
        if not self.episode_over:
            self.await_matched_subscribers()
            self.publish_state()
            if self.sim.step_index == 0:
                self.publish_episode_step(None, reason="reset")
        self.stepper.start()

    def deactivate(self) -> None:
        self.stepper.stop()

    def cleanup(self) -> None:
        self.destroy_entities(self.entities)
        self.sim = None
        self.stepper = None

    def apply_parameter(self, name: str, value) -> None:
        setattr(self, name, value)
        if name == "max_episode_steps":
            self.sim.max_episode_steps = value

    def _command_order(self) -> list[int]:
        names = [n for n in self.command_joints if n]
        if not names:
            return list(range(self.env.nu))
        if sorted(names) != sorted(self.env.actuator_names):
            raise ParameterError(f"parameter 'command_joints': {names} is not an ordering of "
                                 f"{list(self.env.actuator_names)}")
        return [self.env.actuator_names.index(n) for n in names]

    # ---------------------------------------------------------------- episode
    @property
    def stamp_ns(self) -> int:
        return self.tick * self.period_ns

    def start_episode(self, seed: int | None) -> None:
        self.sim.reset(seed)
        self.episode += 1
        self.episode_seed = -1 if seed is None else seed
        self.episode_over = False
        self.pending_action = None
        self.pending_perturbations.clear()
        self.held = HeldAction(np.zeros(self.env.nu))
        self.scheduled = []
        self.episode_start_ns = self.stamp_ns
        self.stepper.on_episode_start()
        self.publish_state()
        self.publish_episode_step(None, reason="reset")

    def joint_state(self) -> JointState:
        data = self.sim.data
        effort = np.zeros(len(self.env.scalar_joints))
        effort[self.effort_joints] = data.actuator_force[self.effort_actuators]
        return joint_state_from_state(self.env, data.qpos, data.qvel, effort, self.stamp_ns)

    def publish_state(self) -> None:
        # The parts of the state a JointState does not hold go first: a node that has the joint_states has
        # usually the rest by then.
        self.publish_state_parts()
        self.state_published_at = time.monotonic()
        self.joint_state_pub.publish(self.joint_state())
        self.stepper.on_state_published()
        # Messages nobody subscribes to are not built (a lockstep step costs a few tenths of a millisecond).
        if self.clock_pub.get_subscription_count():
            self.clock_pub.publish(Clock(clock=time_from_ns(self.stamp_ns)))
        if self.publish_markers and self.marker_pub.get_subscription_count():
            self.marker_pub.publish(self.robot_markers.update(self.sim.data, self.stamp_ns))

    def publish_episode_step(self, result: StepResult | None, reason: str = "", action=None,
                             age: tuple[int, int] = (-1, -1)) -> None:
        if not self.episode_pub.get_subscription_count():
            return
        msg = EpisodeStep()
        msg.header.stamp = time_from_ns(self.stamp_ns)
        msg.environment = self.env.name
        msg.episode = self.episode
        msg.seed = int(self.episode_seed)
        msg.step = self.sim.step_index
        msg.total_steps = self.counters["steps"]
        msg.episode_return = float(self.sim.episode_return)
        msg.x_position = float(self.sim.data.qpos[0])
        if result is not None:
            msg.reward = result.reward
            msg.x_velocity = result.info["x_velocity"]
            msg.terminated, msg.truncated = result.terminated, result.truncated
            msg.reason = result.info.get("reason", "") if (result.terminated or result.truncated) else ""
        else:
            msg.reason = reason
        if action is not None:
            msg.action = [float(a) for a in action]
        msg.action_age, msg.action_lag = age
        msg.action_latency = float(self.held.latency) if age[0] >= 0 else -1.0
        self.episode_pub.publish(msg)

    def advance(self, action: np.ndarray, perturbation: tuple[np.ndarray, np.ndarray] | None,
                age: tuple[int, int] = (-1, -1)) -> None:
        """Step the simulation once with ``action`` (and a state perturbation), then publish the new state.

        :param age: the action's (age, lag) in steps, for ``sim/episode_step``.
        """
        result = self.sim.perturbed_step(action, perturbation)
        self.tick += 1
        self.counters["steps"] += 1
        self.publish_episode_step(result, action=action, age=age)
        if result.truncated and result.info.get("reason", "").startswith("unstable"):
            self.counters["unstable_episodes"] += 1
            self.get_logger().warning(f"episode {self.episode} ended: {result.info['reason']}")
        if result.terminated or result.truncated:
            self.episodes_ended += 1
            if self.auto_reset and (not self.episodes or self.episodes_ended < self.episodes):
                self.tick += 1  # the reset state gets a stamp of its own
                self.start_episode(None)
                return
            self.episode_over = True
        self.publish_state()

    def publish_state_parts(self) -> None:
        """The current state's floating base (odometry) and complement, where the robot has them."""
        data = self.sim.data
        if self.odometry_pub is not None:
            self.odometry_pub.publish(odometry_from_state(self.env, data.qpos, data.qvel, self.stamp_ns))
        if self.complement_pub is not None:
            features = self.sim.data_features() if self.env.data_dim else None
            self.complement_pub.publish(state_complement(self.env, data.qpos, data.qvel, features, self.stamp_ns))

    def on_part_subscriber_matched(self, status) -> None:
        if status.current_count_change > 0 and self.active and not self.episode_over \
                and self.stepper.answers_late_joiners():
            self.publish_state_parts()

    def on_state_subscriber_matched(self, status) -> None:
        if status.current_count_change > 0 and self.active and not self.episode_over \
                and self.stepper.answers_late_joiners():
            self.publish_state()

    # ---------------------------------------------------------------- inputs
    def on_action_command(self, msg: ActionCommand) -> None:
        try:
            stamp, target, rows = parse_action_command(msg, self.env.nu)
        except ValueError as error:
            self._reject(error)
            return
        self._take_command(rows[0], stamp, target, rows if self.stepper.follows_plans else None)

    def on_untagged_command(self, msg: Float64MultiArray) -> None:
        try:
            values = check_action(msg.data, self.env.nu)
        except ValueError as error:
            self._reject(error)
            return
        self._take_command(values, None, None)

    def _reject(self, error: ValueError) -> None:
        self.counters["rejected_commands"] += 1
        self.get_logger().error(f"rejected command: {error}", throttle_duration_sec=1.0)

    def _take_command(self, values: np.ndarray, stamp: int | None, target: int | None,
                      plan: np.ndarray | None = None) -> None:
        """A command in the simulator's command order, stamped (the state it answers, the step it is for) or not;
        the stepper says whether it is taken and when it acts."""
        if not self.stepper.admits(stamp):
            return
        action = np.empty(self.env.nu)
        action[self.command_order] = values
        clipped = self.env.clip_action(action)
        if not np.array_equal(clipped, action):
            self.counters["clipped_commands"] += 1
        if plan is not None:
            ordered = np.empty_like(plan)
            ordered[:, self.command_order] = plan
            plan = self.env.clip_action(ordered)
            plan[0] = clipped
        self.waiting_for_command = False
        self.stepper.take(HeldAction(clipped, stamp, target, untagged=stamp is None,
                                     latency=self.stepper.latency(stamp), plan=plan))

    def on_perturbation(self, msg: StatePerturbation) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        try:
            delta = self._perturbation_delta(msg)
        except ValueError as error:
            self.counters["rejected_perturbations"] += 1
            self.get_logger().error(f"rejected state perturbation: {error}", throttle_duration_sec=1.0)
            return
        self.stepper.take_perturbation(stamp, delta)

    def _perturbation_delta(self, msg: StatePerturbation) -> tuple[np.ndarray, np.ndarray]:
        names = list(msg.joint_names)
        velocity_names = list(msg.velocity_names) or names
        if len(msg.delta_position) != len(names) or len(msg.delta_velocity) != len(velocity_names):
            raise ValueError("joint_names and delta_position, or velocity_names (joint_names when empty) and "
                             "delta_velocity, differ in length")
        dqpos, dqvel = np.zeros(self.env.nq), np.zeros(self.env.nv)
        for what, entries, given, deltas, out in (("qpos", self.env.qpos_names, names, msg.delta_position, dqpos),
                                                  ("qvel", self.env.qvel_names, velocity_names, msg.delta_velocity,
                                                   dqvel)):
            for name, delta in zip(given, deltas):
                if name not in entries:
                    raise ValueError(f"unknown {what} entry {name!r} (entries: {', '.join(entries)})")
                out[entries.index(name)] = delta
        if not (np.all(np.isfinite(dqpos)) and np.all(np.isfinite(dqvel))):
            raise ValueError("non-finite deltas")
        return dqpos, dqvel

    # ---------------------------------------------------------------- services
    def on_reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        if request.use_seed and request.seed < 0:
            response.success, response.message = False, f"seed must be >= 0, got {request.seed}"
            return response
        self.tick += 2  # a period is skipped, as at an auto-reset: no node takes the new state for a successor
        self.episodes_ended = 0
        self.await_matched_subscribers()
        self.start_episode(int(request.seed) if request.use_seed else None)
        response.success = True
        response.message = f"episode {self.episode} started"
        response.episode = self.episode
        response.initial_state = self.joint_state()
        return response

    def on_pause(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self.paused = bool(request.data)
        response.success, response.message = True, "paused" if self.paused else "running"
        if not self.paused:
            self.stepper.resume()
        return response

    def on_step_service(self, request: StepSimulation.Request,
                        response: StepSimulation.Response) -> StepSimulation.Response:
        if not self.paused or request.steps == 0:
            response.success = False
            response.message = "not paused" if not self.paused else "steps must be > 0"
            return response
        taken = 0
        while taken < request.steps and not self.episode_over:
            self.pending_action = None
            self.pending_perturbations.clear()
            self.advance(self.held.action, None, self.held.age_at(self.stamp_ns, self.period_ns))
            taken += 1
        response.success, response.steps_taken = True, taken
        response.message = f"stepped {taken}"
        return response

    def diagnostics(self) -> tuple[str, dict, bool]:
        values = dict(self.counters)
        values["real_time_factor_target"] = self.stepper.real_time_factor_target()
        values["real_time_factor_achieved"] = round(self.realtime_factor_achieved, 4)
        values["paused"] = self.paused or not self.active
        warn = bool(self.counters["rejected_commands"] or self.counters["missed_ticks"])
        return f"{self.mode}, episode {self.episode}, step {self.sim.step_index}", values, warn

def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
