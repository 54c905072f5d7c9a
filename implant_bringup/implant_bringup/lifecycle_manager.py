"""The stack's lifecycle manager: brings the managed nodes up in order and down in reverse.

As navigation2's lifecycle_manager: an ordered list of nodes; every node is configured, then every node
activated, through each node's ``change_state`` service; a transition that fails names the node and stops the
bring-up with :class:`LifecycleError`. The launcher (nodes in processes) and :class:`InProcessStack` (nodes in one
process) drive it through :class:`~implant_bringup.lifecycle_manager_node.LifecycleManagerNode`'s services.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable
from typing import Any

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node

# Up in this order (the recorder first, so it records the first state, and the Foxglove bridge, so a viewer may
# watch from it; the simulator last, as its activation publishes the state that starts the loop); down in the
# reverse order.
BRINGUP_ORDER = ("recorder", "bridge", "perturbation", "planner", "sim")

_LABELS = {Transition.TRANSITION_CONFIGURE: "configure", Transition.TRANSITION_ACTIVATE: "activate",
           Transition.TRANSITION_DEACTIVATE: "deactivate", Transition.TRANSITION_CLEANUP: "clean up"}


class LifecycleError(RuntimeError):
    """A managed node refused a transition (or did not answer); the message names it."""

    def __init__(self, node: str, transition: str, detail: str = "") -> None:
        self.node, self.transition = node, transition
        super().__init__(f"node {node} failed to {transition}" + (f": {detail}" if detail else ""))

    @classmethod
    def from_message(cls, message: str, explain: Callable[[str], str] = lambda name: "") -> LifecycleError | None:
        """The error a lifecycle manager node reported in a service answer (its message is ``str(error)``), with
        ``explain(node)`` as the detail where the message has none; None if the message names no node."""
        match = re.fullmatch(r"node (\S+) failed to ([a-z ]+?)(?:: (.*))?", message, re.DOTALL)
        if match is None:
            return None
        node, transition, detail = match.groups()
        return cls(node, transition, detail or explain(node))


def not_found_hint() -> str:
    """Why lifecycle services may not be seen: the domain looked in (said wherever a wait for nodes times out)."""
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    return (f"looked in ROS_DOMAIN_ID {domain}: nodes started in another domain are not seen; set ROS_DOMAIN_ID or "
            "domain_id to theirs")


Waiter = Callable[[Any, float, str], Any]
"""wait(future, timeout_s, what) -> the future's result; raises TimeoutError."""


class LifecycleManager:
    """Drives the managed nodes ``node_names`` (in bring-up order) through their transitions.

    :param node: the node the service clients belong to (it must be spun by someone while waiting).
    :param node_names: node names, relative to ``node``'s namespace, in bring-up order.
    :param wait: how to wait for a service answer (see :data:`Waiter`).
    :param explain: node name -> why it failed, when the caller can tell (a log tail, a node's error).
    """

    def __init__(self, node: Node, node_names: list[str], wait: Waiter,
                 explain: Callable[[str], str] | None = None, timeout_s: float = 60.0) -> None:
        self.node_names = list(node_names)
        self.wait, self.explain, self.timeout_s = wait, explain or (lambda name: ""), timeout_s
        self.change_clients = {n: node.create_client(ChangeState, f"{n}/change_state") for n in node_names}
        self.state_clients = {n: node.create_client(GetState, f"{n}/get_state") for n in node_names}

    def wait_for_nodes(self, timeout_s: float, poll: Callable[[], None] = lambda: time.sleep(0.05)) -> None:
        """Wait until every node's lifecycle services are up (the node processes have started)."""
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [n for n, c in self.change_clients.items() if not c.service_is_ready()]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"the lifecycle services of {missing} did not come up in {timeout_s:.0f} s "
                                   f"({not_found_hint()})")
            poll()

    def state(self, name: str) -> str:
        """The node's lifecycle state label (unconfigured, inactive, active, finalized)."""
        response = self.wait(self.state_clients[name].call_async(GetState.Request()), self.timeout_s,
                             f"the state of {name}")
        return response.current_state.label

    def change(self, name: str, transition: int) -> None:
        label = _LABELS.get(transition, str(transition))
        request = ChangeState.Request()
        request.transition.id = transition
        try:
            response = self.wait(self.change_clients[name].call_async(request), self.timeout_s,
                                 f"{name} to {label}")
        except TimeoutError:
            raise LifecycleError(name, label, "no answer") from None
        if not response.success:
            raise LifecycleError(name, label, self.explain(name))

    def configure(self, names: list[str] | None = None) -> None:
        for name in names or self.node_names:
            self.change(name, Transition.TRANSITION_CONFIGURE)

    def activate(self, names: list[str] | None = None) -> None:
        for name in names or self.node_names:
            self.change(name, Transition.TRANSITION_ACTIVATE)

    def deactivate(self, names: list[str] | None = None) -> None:
        for name in names or list(reversed(self.node_names)):
            self.change(name, Transition.TRANSITION_DEACTIVATE)

    def startup(self) -> None:
        """Configure every node, then activate every node, in bring-up order."""
        self.configure()
        self.activate()

    def shutdown(self, skip: tuple[str, ...] | list[str] = ()) -> None:
        """Deactivate the active nodes and clean every configured one up, in reverse order; best effort (a node
        that is gone already is skipped, as are ``skip``: nodes known not to answer)."""
        for name in reversed(self.node_names):
            if name in skip:
                continue
            try:
                state = self.state(name)
                if state == "active":
                    self.change(name, Transition.TRANSITION_DEACTIVATE)
                    state = "inactive"
                if state == "inactive":
                    self.change(name, Transition.TRANSITION_CLEANUP)
            except (LifecycleError, TimeoutError):
                continue
