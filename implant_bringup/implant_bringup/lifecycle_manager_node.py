"""A lifecycle manager node, as navigation2's nav2_lifecycle_manager: other tools bring the stack up and down
through its services.

Parameters:

- ``node_names`` (string array): the managed nodes, in bring-up order (default: the stack's recorder,
  perturbation, planner, simulator);
- ``autostart`` (bool): bring them up as soon as their lifecycle services are there;
- ``heartbeat_timeout`` (seconds; 0: off): an active node whose /diagnostics fall silent this long is taken as
  dead or hung, and the manager brings the others down, saying which one;
- ``startup_timeout`` (seconds): how long STARTUP waits for the nodes' lifecycle services.

Services (relative to the node, e.g. ``/lifecycle_manager/manage_nodes``):

- ``~/manage_nodes`` (implant_msgs/srv/ManageLifecycleNodes): STARTUP, PAUSE, RESUME, RESET, SHUTDOWN;
- ``~/is_active`` (std_srvs/srv/Trigger): true while every node is active.

From a shell::

    python -m implant_bringup.lifecycle_manager_node --ros-args -p autostart:=true
    ros2 service call /lifecycle_manager/manage_nodes implant_msgs/srv/ManageLifecycleNodes "{command: 4}"

The transitions themselves are :class:`implant_bringup.lifecycle_manager.LifecycleManager`'s, the same that
``implant-run`` and :class:`InProcessStack` drive.
"""

from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from implant_bringup.lifecycle_manager import BRINGUP_ORDER, LifecycleError, LifecycleManager
from implant_bringup.schema import NODE_NAMES
from implant_msgs.srv import ManageLifecycleNodes
from implant_ros import topics
from implant_ros.qos import DIAGNOSTICS_QOS

MANAGER_NAME = "lifecycle_manager"

COMMANDS = {ManageLifecycleNodes.Request.STARTUP: "startup", ManageLifecycleNodes.Request.PAUSE: "pause",
            ManageLifecycleNodes.Request.RESUME: "resume", ManageLifecycleNodes.Request.RESET: "reset",
            ManageLifecycleNodes.Request.SHUTDOWN: "shutdown"}


def _wait(future, timeout_s: float, what: str):
    """Wait for a service answer that another executor thread delivers (the node needs a multi-threaded
    executor: its services block on the managed nodes' answers)."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    if not done.wait(timeout_s):
        raise TimeoutError(f"no answer for {what} in {timeout_s:.0f} s")
    return future.result()


class LifecycleManagerNode(Node):
    """The stack's lifecycle manager as a node of its own: ``manage_nodes`` and ``is_active`` services, and a
    heartbeat watch over the nodes it brought up."""

    def __init__(self, node_name: str = MANAGER_NAME, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        default_names = [NODE_NAMES[role] for role in BRINGUP_ORDER if role != "bridge"]  # a viewer's, optional
        self.declare_parameter("node_names", default_names, ParameterDescriptor(
            description="the managed nodes, in bring-up order"))
        self.declare_parameter("autostart", False, ParameterDescriptor(
            description="bring the nodes up as soon as their lifecycle services are there"))
        self.declare_parameter("heartbeat_timeout", 4.0, ParameterDescriptor(
            description="seconds of silence on /diagnostics after which an active node is taken as dead or hung "
                        "(0: off)"))
        self.declare_parameter("startup_timeout", 30.0, ParameterDescriptor(
            description="seconds STARTUP waits for the nodes' lifecycle services"))
        self.node_names = list(self.get_parameter("node_names").value)
        self.heartbeat_timeout = float(self.get_parameter("heartbeat_timeout").value)
        self.startup_timeout = float(self.get_parameter("startup_timeout").value)
        self.manager = LifecycleManager(self, self.node_names, _wait)
        self.active = False
        self.failure = ""  # why the manager brought the nodes down by itself, if it did
        self._lock = threading.Lock()  # one command at a time (a service call, autostart, the heartbeat watch)
        self._last_heard: dict[str, float] = {}
        services = ReentrantCallbackGroup()
        self.create_service(ManageLifecycleNodes, "~/manage_nodes", self._on_manage, callback_group=services)
        self.create_service(Trigger, "~/is_active", self._on_is_active, callback_group=services)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, DIAGNOSTICS_QOS,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        watch = MutuallyExclusiveCallbackGroup()
        if self.heartbeat_timeout > 0:
            self.create_timer(min(0.5, self.heartbeat_timeout / 4), self._watch_heartbeats, callback_group=watch)
        if self.get_parameter("autostart").value:
            self._autostart_timer = self.create_timer(0.0, self._autostart, callback_group=watch)

    # ------------------------------------------------------------------ commands
    def manage(self, command: int) -> tuple[bool, str]:
        """Run one ManageLifecycleNodes command; (success, what happened)."""
        name = COMMANDS.get(command)
        if name is None:
            return False, f"unknown command {command}; commands: " + ", ".join(
                f"{c} = {n.upper()}" for c, n in COMMANDS.items())
        with self._lock:
            try:
                if name == "startup":
                    self.manager.wait_for_nodes(self.startup_timeout, poll=lambda: time.sleep(0.02))
                    self.manager.startup()
                elif name == "pause":
                    self.manager.deactivate([n for n in reversed(self.node_names)
                                             if self.manager.state(n) == "active"])
                elif name == "resume":
                    self.manager.activate([n for n in self.node_names if self.manager.state(n) == "inactive"])
                else:
                    self.manager.shutdown()
                    if name == "shutdown":
                        for node in reversed(self.node_names):
                            self.manager.change(node, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
            except (LifecycleError, TimeoutError) as error:
                self.active = False
                self.get_logger().error(f"{name}: {error}")
                return False, str(error)
            self.active = name in ("startup", "resume")
            now = time.monotonic()
            self._last_heard = dict.fromkeys(self.node_names, now) if self.active else {}
            if self.active:
                self.failure = ""
        message = f"{name}: {', '.join(self.node_names)} " + ("active" if self.active else {
            "pause": "inactive", "reset": "unconfigured", "shutdown": "finalized"}[name])
        self.get_logger().info(message)
        return True, message

    def _on_manage(self, request, response):
        response.success, response.message = self.manage(request.command)
        return response

    def _on_is_active(self, _request, response):
        response.success = self.active
        response.message = "every node is active" if self.active else (self.failure or "not active")
        return response

    def _autostart(self) -> None:
        self.destroy_timer(self._autostart_timer)
        self.manage(ManageLifecycleNodes.Request.STARTUP)

    # ------------------------------------------------------------------ liveliness
    def _on_diagnostics(self, message: DiagnosticArray) -> None:
        now = time.monotonic()
        for status in message.status:
            if status.name in self._last_heard:
                self._last_heard[status.name] = now

    def _watch_heartbeats(self) -> None:
        if not self.active or not self._lock.acquire(blocking=False):
            return
        try:
            now = time.monotonic()
            silent = [n for n, t in self._last_heard.items() if now - t > self.heartbeat_timeout]
            if not silent:
                return
            self.active = False
            self.get_logger().error(f"{silent[0]} stopped answering (no /diagnostics for {self.heartbeat_timeout:g} "
                                    f"s): bringing the others down")
            self._last_heard = {}
            self.manager.shutdown(skip=silent)
            self.failure = (f"{silent[0]} stopped answering (no /diagnostics for {self.heartbeat_timeout:g} s): the "
                            f"others were brought down")
        finally:
            self._lock.release()


class ManagerThread:
    """A :class:`LifecycleManagerNode` in ``context``, spun on a thread of its own by a multi-threaded executor (its
    services wait on the managed nodes' answers): how a run (``implant-run``, :class:`InProcessStack`) hosts the
    manager it drives the nodes through.

    :param heartbeat_timeout: 0 in a run, whose monitor watches the heartbeats itself and stops the run.
    """

    def __init__(self, context, node_names: list[str], heartbeat_timeout: float = 0.0,
                 startup_timeout: float = 30.0) -> None:
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter

        self.node = LifecycleManagerNode(context=context, parameter_overrides=[
            Parameter("node_names", value=list(node_names)),
            Parameter("heartbeat_timeout", value=float(heartbeat_timeout)),
            Parameter("startup_timeout", value=float(startup_timeout))])
        self.executor = MultiThreadedExecutor(num_threads=3, context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True, name="implant-lifecycle-manager")
        self.thread.start()

    def stop(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()


def main(args: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    from implant_ros.runner import ensure_localhost_discovery

    ensure_localhost_discovery()
    rclpy.init(args=args)
    node = LifecycleManagerNode()
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
