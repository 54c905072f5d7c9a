"""The whole stack from one run configuration: node parameters, the run monitor, and an in-process form.

``node_parameters`` turns a :class:`RunConfig` into each node's parameters, checked against the nodes'
parameter specs (the launcher writes them to a ROS parameter file, the in-process stack passes them as
overrides). ``RunMonitor`` is the small node that drives the lifecycle manager, waits until the nodes have found
each other, starts the episodes, follows their progress and tells when they are done; the launcher runs it in its
own process, :class:`InProcessStack` next to the nodes.

In-process use, e.g. as a pytest fixture in a user's integration tests::

    from implant_bringup.run_config import RunConfig
    from implant_bringup.stack import InProcessStack

    config = RunConfig(method="policy", max_episode_steps=200, record=False)
    with InProcessStack(config) as stack:
        results = stack.run_episodes(1)
    assert results[0].length > 0
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import QoSProfile

from implant_bringup.lifecycle_manager import BRINGUP_ORDER, LifecycleError, not_found_hint
from implant_bringup.lifecycle_manager_node import COMMANDS, MANAGER_NAME, ManagerThread

__all__ = ["NODE_NAMES", "EpisodeResult", "InProcessStack", "LifecycleError", "NodeSilent", "RunMonitor",
           "RunSequence", "node_parameters", "node_specs"]
from implant_bringup.run_config import RunConfig, run_domain_id, run_metadata
from implant_bringup.schema import NODE_NAMES, RUN_SETTINGS, node_specs, run_roles
from implant_core.bundle import ModelBundle
from implant_core.envs import Environment
from implant_msgs.msg import EpisodeStep, PlannerDiagnostics
from implant_msgs.srv import ManageLifecycleNodes, ResetEpisode
from implant_ros import topics
from implant_ros.executor import LeanExecutor, tighten_timer_slack
from implant_ros.managed import check_parameters
from implant_ros.qos import DIAGNOSTICS_QOS, LOOP_QOS
from implant_ros.state_assembly import needs_complement
from implant_ros.tap import TAP_SUFFIX, Tap


def node_parameters(config: RunConfig) -> dict[str, dict]:
    """Each node's parameters for a resolved run configuration (role -> name -> value): what the run-level settings
    imply (implant_bringup.schema.RUN_SETTINGS), then the run's own values of the nodes' parameters
    (``config.nodes``), checked against the nodes' parameter specs.

    :raises ValueError: when a value is one a node would refuse (a bug here, or a spec that changed).
    """
    roles = run_roles(config)
    parameters: dict[str, dict] = {role: {"autostart": False} for role in roles}
    for setting, targets in RUN_SETTINGS.items():
        for role, name in targets:
            if role in parameters:
                parameters[role][name] = getattr(config, setting)
    p = config.perturbation
    parameters["perturbation"].update(kind=p.kind, sigma=float(p.sigma), threshold=float(p.threshold), mode=p.mode,
                                      seed=p.seed, enabled=p.enabled)
    # What the mode implies, unless the run says otherwise: in lockstep the simulator waits for each step's state
    # perturbation (so that runs repeat exactly); in real time transition noise is drawn per state.
    parameters["sim"].update(auto_reset=True, start_on_reset=True,
                             expect_state_perturbation=config.mode == "lockstep")
    parameters["perturbation"]["per_state_transition_noise"] = config.mode == "realtime"
    if config.record:
        parameters["recorder"].update(output=str(Path(config.output) / "run.mcap"),
                                      run_metadata=json.dumps(run_metadata(config), default=str))
    for role, values in config.nodes.items():
        if role in parameters:
            parameters[role].update(values)
    specs = node_specs()
    for role, values in parameters.items():
        for spec in specs[role]:  # a whole number given for a float parameter (ROS refuses an integer there)
            value = values.get(spec.name)
            if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
                values[spec.name] = float(value)
        problems = check_parameters(specs[role], values)
        if problems:
            raise ValueError(f"{NODE_NAMES[role]}: {'; '.join(problems)}")
    return parameters


def expected_connections(config: RunConfig) -> dict[str, set[str]]:
    """Topic (relative, as in implant_ros.topics) -> the nodes that must subscribe to it before the run starts."""
    expected = {
        topics.JOINT_STATES: {"implant_planner", "implant_perturbation"},
        topics.PLANNER_ACTION: {"implant_perturbation"},
        topics.SIM_ACTION: {"implant_sim"},
        topics.STATE_PERTURBATION: {"implant_sim"},
        topics.EPISODE_STEP: {MONITOR_NAME + TAP_SUFFIX},  # a terminal step the monitor never saw would hang a run
    }
    bundle = ModelBundle.load(config.bundle)
    if bundle.variant.value != "plain":
        expected[topics.NUISANCE_FEATURES] = {"implant_planner"}
    # The rest of a state where the robot has it: a floating base, observed MjData rows.
    env = Environment.named(bundle.environment)
    state_parts = ([topics.ODOMETRY] if env.free_joints else []) + ([topics.STATE_COMPLEMENT] if needs_complement(env)
                                                                   else [])
    if needs_complement(env):
        expected[topics.STATE_COMPLEMENT] = {"implant_planner", "implant_perturbation"}
    if config.record:
        for topic in (topics.JOINT_STATES, *state_parts, topics.PLANNER_ACTION, topics.SIM_ACTION,
                      topics.STATE_PERTURBATION, topics.EPISODE_STEP, topics.PLANNER_DIAGNOSTICS,
                      topics.APPLIED_PERTURBATION, topics.CLOCK):
            expected.setdefault(topic, set()).add(NODE_NAMES["recorder"] + TAP_SUFFIX)
    if config.foxglove and config.wait_for_viewer:  # the bridge subscribes to what a client watches
        for topic in (topics.JOINT_STATES, topics.ROBOT_MARKERS) if config.markers else (topics.JOINT_STATES,):
            expected.setdefault(topic, set()).add(NODE_NAMES["bridge"] + TAP_SUFFIX)
    return expected


@dataclass
class EpisodeResult:
    episode: int
    seed: int
    episode_return: float
    length: int
    reason: str


MONITOR_NAME = "implant_run_monitor"
# Polled ten times a second; a lockstep policy run makes up to ~2600 steps a second: room for several seconds.
STEPS_QOS = QoSProfile(depth=20000, reliability=LOOP_QOS.reliability, history=LOOP_QOS.history,
                       durability=LOOP_QOS.durability)


class RunMonitor(Node):
    """Starts the run once everything is connected, follows it, and collects the finished episodes.

    It reads the episode steps and planner diagnostics (125 a second each in real time) in batches, through a
    :class:`~implant_ros.tap.Tap`: whoever waits for the run calls :meth:`poll` a few times a second.
    """

    def __init__(self, config: RunConfig, **kwargs) -> None:
        super().__init__(MONITOR_NAME, **kwargs)
        self.config = config
        self.expected = expected_connections(config)
        self.first_episode: int | None = None
        self.results: list[EpisodeResult] = []
        self.step = 0
        self.episode_return = 0.0
        self.planning_ms = 0.0  # the newest decision's planning time (the progress bar shows it)
        self.lock = threading.Lock()
        self.tap = Tap(self)
        self.steps = self.tap.subscribe(EpisodeStep, topics.EPISODE_STEP, STEPS_QOS)
        self.planner_diagnostics = self.tap.subscribe(PlannerDiagnostics, topics.PLANNER_DIAGNOSTICS, LOOP_QOS)
        # Every node's /diagnostics is its heartbeat: one that falls silent is dead or hung, whatever its process.
        self.heartbeats = self.tap.subscribe(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.heard: dict[str, float] = {}  # node name -> when its /diagnostics were last seen (while watched)
        self.reset_client = self.create_client(ResetEpisode, topics.RESET_SERVICE)
        self.roles = [role for role in BRINGUP_ORDER if role in run_roles(config)]

    def connected(self) -> bool:
        """True once the graph shows every subscription the run needs (a message sent before DDS has matched
        the two ends is re-sent by the lockstep loop: see the simulator's ``resend_after``)."""
        return not self.missing_connections()

    def missing_connections(self) -> list[str]:
        missing = []
        for topic, nodes in self.expected.items():
            present = {info.node_name for info in self.get_subscriptions_info_by_topic(self.resolve_topic_name(topic))}
            missing += [f"a Foxglove client watching {topic} (wait_for_viewer)" if node.startswith(NODE_NAMES["bridge"])
                        else f"{node} on {topic}" for node in sorted(nodes - present)]
        if not self.reset_client.service_is_ready():
            missing.append("service sim/reset")
        return missing

    def poll(self) -> None:
        """Take the steps and diagnostics that arrived since the last call."""
        for msg, _, _ in Tap.take(self.steps):
            self.on_step(msg)
        for msg, _, _ in Tap.take(self.planner_diagnostics):
            self.planning_ms = msg.planning_time_ms
        now = time.monotonic()
        for msg, _, _ in Tap.take(self.heartbeats):
            for status in msg.status:
                if status.name in self.heard:
                    self.heard[status.name] = now

    def watch_heartbeats(self) -> None:
        """From now on, a node of the run whose /diagnostics fall silent is reported by :meth:`silent_nodes`."""
        self.heard = dict.fromkeys((NODE_NAMES[role] for role in self.roles), time.monotonic())

    def silent_nodes(self, timeout_s: float) -> list[str]:
        now = time.monotonic()
        return [name for name, heard in self.heard.items() if now - heard > timeout_s]

    def destroy_node(self) -> None:
        self.tap.destroy()
        super().destroy_node()

    def on_step(self, msg: EpisodeStep) -> None:
        with self.lock:
            if self.first_episode is None or msg.episode < self.first_episode:
                return
            self.step, self.episode_return = msg.step, msg.episode_return
            if msg.terminated or msg.truncated:
                self.results.append(EpisodeResult(msg.episode, msg.seed, msg.episode_return, msg.step, msg.reason))

    @property
    def done(self) -> bool:
        return len(self.results) >= self.config.episodes


class NodeSilent(RuntimeError):
    """A node of the run stopped answering: no /diagnostics (its heartbeat) for ``timeout_s``."""

    def __init__(self, name: str, timeout_s: float) -> None:
        self.name = name
        super().__init__(f"node {name} stopped answering: no /diagnostics for {timeout_s:g} s (hung or dead); "
                         "the others were brought down")


class RunSequence:
    """The one run sequence of the stack once its nodes exist: bring them up in order, run seeded episodes, bring
    them down, every transition asked of the run's lifecycle manager node (``/lifecycle_manager``, hosted here on a
    thread of its own, so a script or ``ros2 service call`` can drive the same manager). ``implant-run`` (nodes in
    processes; compose's ``run`` service is ``implant-run --attach``) and :class:`InProcessStack` (nodes in this
    process) differ only in how time passes while the nodes work.

    The simulator is configured with ``start_on_reset``: the manager activates every node, the simulator holding,
    and each :meth:`run_episodes` starts the loop with a seeded reset; after its ``episodes`` the simulator holds
    again.

    :param config: the resolved run configuration.
    :param monitor: the run's monitor node (its service clients drive the nodes).
    :param idle: ``idle(seconds)`` lets the nodes work for at most that long and raises if the caller sees a node
        fail: the launcher spins its executor and checks its processes; the in-process stack, whose executors spin
        on their own threads, waits until a service answer wakes it.
    :param explain: node name -> why it failed, for the lifecycle manager's errors (the manager knows only that a
        transition failed; the caller can read the node's log or its error).
    """

    def __init__(self, config: RunConfig, monitor: RunMonitor, idle: Callable[[float], None],
                 explain: Callable[[str], str] | None = None) -> None:
        from lifecycle_msgs.srv import GetState

        self.config, self.monitor, self.idle = config, monitor, idle
        self.explain = explain or (lambda name: "")
        self.woken = threading.Event()  # set when a service answer arrives (idle may wait on it)
        self.node_names = [NODE_NAMES[r] for r in monitor.roles]
        self.manager = ManagerThread(monitor.context, self.node_names, startup_timeout=config.startup_timeout_s)
        self.manage_client = monitor.create_client(ManageLifecycleNodes, f"{MANAGER_NAME}/manage_nodes")
        self.state_clients = {n: monitor.create_client(GetState, f"{n}/get_state") for n in self.node_names}

    def until(self, condition: Callable[[], bool], timeout: float, what: str | Callable[[], str]) -> None:
        """Let the nodes work until ``condition()`` holds.

        :raises TimeoutError: naming ``what`` (or what ``what()`` says then) after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while not condition():
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what() if callable(what) else what}")
            self.idle(min(0.05, left))

    def wait(self, future, timeout: float, what: str):
        """The result of a service call (a :data:`implant_bringup.lifecycle_manager.Waiter`)."""
        future.add_done_callback(lambda _: self.woken.set())
        self.until(future.done, timeout, what)
        return future.result()

    def manage(self, command: int) -> str:
        """Ask the lifecycle manager for one ManageLifecycleNodes command; what it did.

        :raises LifecycleError: naming the node that refused a transition, with ``explain``'s reason."""
        # Each transition has the manager's own time limit; this one only bounds a manager that never answers.
        timeout = self.config.startup_timeout_s + 120.0 * len(self.node_names)
        response = self.wait(self.manage_client.call_async(ManageLifecycleNodes.Request(command=command)), timeout,
                             f"the lifecycle manager to {COMMANDS[command]}")
        if not response.success:
            raise LifecycleError.from_message(response.message, self.explain) or \
                LifecycleError(MANAGER_NAME, COMMANDS[command], response.message)
        return response.message

    def wait_for_nodes(self) -> None:
        """Until every node's lifecycle services and the manager's are up (the node processes have started)."""
        def missing() -> list[str]:
            return [n for n, c in self.state_clients.items() if not c.service_is_ready()] + \
                (["the lifecycle manager"] if not self.manage_client.service_is_ready() else [])

        self.until(lambda: not missing(), self.config.startup_timeout_s,
                   lambda: f"the lifecycle services of {missing()} to come up ({not_found_hint()})")

    def bring_up(self, before_configure: Callable[[], None] | None = None) -> None:
        """Wait for the nodes' lifecycle services, have the manager configure and activate every node in order (the
        simulator holds until :meth:`run_episodes` resets it), then wait until they have found each other."""
        self.wait_for_nodes()
        if before_configure is not None:
            before_configure()
        self.manage(ManageLifecycleNodes.Request.STARTUP)
        self.until(self.monitor.connected, self.config.startup_timeout_s,
                   lambda: f"the nodes to connect (missing: {', '.join(self.monitor.missing_connections())})")

    def run_episodes(self, timeout: float = float("inf"),
                     progress: Callable[[RunMonitor], None] | None = None) -> list[EpisodeResult]:
        """A seeded reset (which starts the loop), then ``config.episodes`` episodes, after which the simulator
        holds (every node stays active for the next call)."""
        response = self.wait(self.monitor.reset_client.call_async(
            ResetEpisode.Request(use_seed=True, seed=self.config.seed)), 30.0, "service sim/reset")
        if not response.success:
            raise LifecycleError(NODE_NAMES["sim"], "reset", response.message)
        # Steps that came before the answer wait in the monitor's tap, read from here on (poll).
        with self.monitor.lock:
            self.monitor.results.clear()
            self.monitor.first_episode = response.episode
        self.monitor.watch_heartbeats()
        deadline = time.monotonic() + timeout
        while not self.monitor.done:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.config.episodes} episodes did not finish in {timeout:.0f} s")
            self.idle(0.05)  # the tap is read in batches, a few times a second
            self.monitor.poll()
            silent = self.monitor.silent_nodes(self.config.heartbeat_timeout_s) \
                if self.config.heartbeat_timeout_s > 0 else []
            if silent:
                raise NodeSilent(silent[0], self.config.heartbeat_timeout_s)
            if progress is not None:
                progress(self.monitor)
        return list(self.monitor.results[: self.config.episodes])

    def bring_down(self) -> None:
        """The manager's RESET: deactivate and clean up every node in reverse order (the recorder finishes its
        file); the nodes are unconfigured, ready for another run."""
        self.manage(ManageLifecycleNodes.Request.RESET)

    def close(self) -> None:
        """Stop the lifecycle manager's thread (the nodes stay in whatever state they are)."""
        self.manager.stop()


class InProcessStack:
    """Simulator, perturbation, planner (and recorder) nodes in one process, spun on background threads.

    On entry the nodes are made unconfigured and brought up by the run's lifecycle manager node (configured, then
    activated in order; the simulator holds until :meth:`run_episodes` resets it): :class:`RunSequence`. A node
    that refuses its configure stops the entry with :class:`LifecycleError` naming it and its reason.

    Lockstep: one executor for every node (the loop is sequential anyway). Real time: an executor and a thread per
    node, so that a slow callback of one node (a recorder flush, a planner's bookkeeping) never delays the
    simulator's timer; the planner plans on its agent's own thread in either case.

    :param config: the run configuration (resolved on entry).
    :param domain_id: ROS_DOMAIN_ID for the stack's context (default: the config's, else the environment's, else
        a free one: implant_ros.domain).
    """

    def __init__(self, config: RunConfig, domain_id: int | None = None) -> None:
        self.config = config.resolved()
        self.domain_id = domain_id if domain_id is not None else run_domain_id(self.config)
        self.nodes: dict[str, Node] = {}
        self.threads: list[threading.Thread] = []
        self.executors: list = []
        self.monitor: RunMonitor | None = None
        self.sequence: RunSequence | None = None

    def __enter__(self) -> InProcessStack:
        import rclpy
        from rclpy.context import Context
        from rclpy.parameter import Parameter

        from implant_perturbation_node.perturbation_node import PerturbationNode
        from implant_planner_node.planner_node import PlannerNode
        from implant_recording.bridge import FoxgloveBridgeNode
        from implant_recording.recorder import RecorderNode
        from implant_sim_node.sim_node import SimNode

        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        classes = {"sim": SimNode, "perturbation": PerturbationNode, "planner": PlannerNode,
                   "recorder": RecorderNode, "bridge": FoxgloveBridgeNode}
        self._stop = threading.Event()
        try:
            for name, values in node_parameters(self.config).items():
                overrides = [Parameter(k, value=v) for k, v in values.items()]
                self.nodes[name] = classes[name](context=self.context, parameter_overrides=overrides)
            self.monitor = RunMonitor(self.config, context=self.context)
            groups = [[*self.nodes.values(), self.monitor]] if self.config.mode == "lockstep" else \
                [[node] for node in [*self.nodes.values(), self.monitor]]
            for group in groups:
                executor = LeanExecutor(context=self.context)
                for node in group:
                    executor.add_node(node)
                self.executors.append(executor)
            self.threads = [threading.Thread(target=self._spin, args=(e,), daemon=True, name=f"implant-spin-{i}")
                            for i, e in enumerate(self.executors)]
            for thread in self.threads:
                thread.start()
            by_name = {NODE_NAMES[role]: node for role, node in self.nodes.items()}
            self.sequence = RunSequence(self.config, self.monitor, self._idle,
                                        explain=lambda name: by_name[name].configure_error)
            self.sequence.bring_up()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _spin(self, executor) -> None:
        tighten_timer_slack()  # this thread's waits only; the caller's threads keep theirs
        while not self._stop.is_set() and self.context.ok():
            executor.spin_once(timeout_sec=0.05)

    def _idle(self, seconds: float) -> None:
        """The executors spin on their own threads: wait until a service answer arrives, or ``seconds``."""
        if self.sequence.woken.wait(seconds):
            self.sequence.woken.clear()

    def wait_connected(self, timeout: float | None = None) -> None:
        self.sequence.until(self.monitor.connected, timeout or self.config.startup_timeout_s,
                            lambda: f"the stack to connect: missing {self.monitor.missing_connections()}")

    def run_episodes(self, episodes: int | None = None, timeout: float = 3600.0) -> list[EpisodeResult]:
        """Start from a fresh seeded episode and run ``episodes`` (default: the config's)."""
        from rclpy.parameter import Parameter

        self.config.episodes = episodes or self.config.episodes
        self.monitor.config = self.config
        # The simulator holds after the last of them, so the run (and its recording) ends on that episode.
        self.nodes["sim"].set_parameters([Parameter("episodes", value=self.config.episodes)])
        return self.sequence.run_episodes(timeout)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        for thread in self.threads:
            thread.join(timeout=10)
        self._shutdown()

    def _shutdown(self) -> None:
        import rclpy

        if self.sequence is not None:
            self.sequence.close()
        for node in self.nodes.values():
            node.destroy_node()  # a managed node deactivates and releases first (the recorder finishes its file)
        if self.monitor is not None:
            self.monitor.destroy_node()
        for executor in self.executors:
            executor.shutdown()
        if self.context.ok():
            rclpy.shutdown(context=self.context)
