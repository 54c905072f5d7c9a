"""What every node of the stack shares: a parameter spec, the managed (lifecycle) life, and /diagnostics.

Each node lists its parameters once, as :class:`ParameterSpec` entries (name, default, description, range or
choices, and whether a change needs a reconfigure). :class:`ManagedNode` declares them with descriptors that
``ros2 param describe`` shows (ranges as ``FloatingPointRange``/``IntegerRange``), checks them at configure, and
answers ``ros2 param set``: a value out of range or not among the choices is refused with the reason; a parameter
read at configure is refused while the node is configured ("deactivate and clean up first"), and takes effect at
the next configure; the others are applied at once by the node's :meth:`ManagedNode.apply_parameter`.

The life of a node follows ros2/demos' lifecycle talker: the constructor only declares parameters;
``on_configure`` checks them and makes the node's resources (model, planner, publishers, subscriptions,
services), ``on_activate`` starts publishing and stepping, ``on_deactivate`` pauses, ``on_cleanup`` and
``on_shutdown`` release everything. With ``autostart`` (the default, for ``ros2 run``) the node configures and
activates itself; a lifecycle manager (implant_bringup) starts it with ``autostart:=false`` and drives the
transitions in order.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from implant_ros import topics
from implant_ros.qos import DIAGNOSTICS_QOS


class ParameterError(ValueError):
    """A node parameter has a bad value; the message names it."""


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter of a node.

    :param name: the parameter's name.
    :param default: its default (its type is the parameter's type).
    :param description: what it does, as ``ros2 param describe`` shows it.
    :param low: smallest accepted value (numbers).
    :param high: largest accepted value (numbers; None: unbounded).
    :param choices: the accepted values (strings).
    :param reconfigure: read at configure, so a change while configured is refused (False: applied at once).
    :param accepts: where the accepted values are no fixed list (an environment: a shipped name or a task file),
        a function that says why a value is refused, or None.
    :param accepted: what ``accepts`` accepts, in words (for ``ros2 param describe`` and the params file).
    """

    name: str
    default: Any
    description: str
    low: float | int | None = None
    high: float | int | None = None
    choices: tuple[str, ...] = ()
    reconfigure: bool = True
    accepts: Callable[[Any], str | None] | None = field(default=None, compare=False)
    accepted: str = ""

    def descriptor(self) -> ParameterDescriptor:
        constraints = []
        if self.choices:
            constraints.append(f"one of {', '.join(self.choices)}")
        if self.accepted:
            constraints.append(self.accepted)
        if self.reconfigure:
            constraints.append("read at configure: a change needs deactivate, cleanup, configure")
        descriptor = ParameterDescriptor(name=self.name, description=self.description,
                                         additional_constraints="; ".join(constraints))
        # A range that fits the type: rclpy enforces it on every set, and tools show it.
        if isinstance(self.default, float) and self.low is not None:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(self.low), to_value=float(self.high if self.high is not None else 1e300), step=0.0)]
        elif isinstance(self.default, int) and not isinstance(self.default, bool) and self.low is not None:
            descriptor.integer_range = [IntegerRange(
                from_value=int(self.low), to_value=int(self.high if self.high is not None else 2**63 - 1), step=0)]
        return descriptor

    def check(self, value: Any, label: str | None = None) -> str | None:
        """Why ``value`` is refused, or None when it is accepted (``label``: how the message names the parameter)."""
        label = label or f"parameter '{self.name}'"
        if self.choices and value not in self.choices:
            return f"{label}: {value!r} is not one of {list(self.choices)}"
        if self.accepts is not None:
            reason = self.accepts(value)
            if reason:
                return f"{label}: {reason}"
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if self.low is not None and self.high is not None and not self.low <= value <= self.high:
                return f"{label} must be in [{self.low:g}, {self.high:g}], got {value}"
            if self.low is not None and value < self.low:
                return f"{label} must be >= {self.low}, got {value}"
            if self.high is not None and value > self.high:
                return f"{label} must be <= {self.high}, got {value}"
        return None


def check_parameters(specs: list[ParameterSpec], values: dict[str, Any], prefix: str | None = None) -> list[str]:
    """Every problem of ``values`` against ``specs``: unknown names, wrong types, refused values (for launchers
    and tests that write a node's parameters without starting it). ``prefix`` names them ``<prefix><name>``
    (``planner.mixture_prob``) instead of ``parameter '<name>'``."""
    by_name = {s.name: s for s in specs}
    label = (lambda name: f"parameter '{name}'") if prefix is None else (lambda name: f"{prefix}{name}")
    problems = [f"unknown {label(name)}" for name in values if name not in by_name]
    for name, value in values.items():
        spec = by_name.get(name)
        if spec is None:
            continue
        expected = type(spec.default)
        same = isinstance(value, expected) and (expected is bool) == isinstance(value, bool)
        if not same and not (expected is float and isinstance(value, int) and not isinstance(value, bool)):
            kind = {bool: "true or false", list: "a list", float: "a number", int: "an integer",
                    str: "a string"}.get(expected, f"a {expected.__name__}")
            problems.append(f"{label(name)} must be {kind}, got {value!r}")
            continue
        reason = spec.check(value, label(name))
        if reason:
            problems.append(reason)
    return problems


AUTOSTART = ParameterSpec("autostart", True, "configure and activate at start (false: wait for a lifecycle "
                          "manager)")
DIAGNOSTICS_PERIOD = ParameterSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages", low=0.01)


class ManagedNode(LifecycleNode):
    """A lifecycle node with a parameter spec and /diagnostics.

    Subclasses set ``PARAMETERS`` (their specs; ``autostart`` and ``diagnostics_period`` are added) and override
    :meth:`configure` (make resources from the checked values; raise :class:`ParameterError` or ``ValueError``
    to refuse), :meth:`activate`, :meth:`deactivate`, :meth:`cleanup`, :meth:`apply_parameter` and
    :meth:`diagnostics`.
    """

    PARAMETERS: list[ParameterSpec] = []

    def __init__(self, node_name: str, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.specs = {s.name: s for s in [*self.PARAMETERS, AUTOSTART, DIAGNOSTICS_PERIOD]}
        self.configured = False
        self.active = False
        self.configure_error = ""
        self.hardware_id = ""  # what /diagnostics names as the hardware: the environment, once configured
        self._diagnostics_pub = None
        self._diagnostics_timer = None
        for spec in self.specs.values():
            try:
                self.declare_parameter(spec.name, spec.default, spec.descriptor())
            except (InvalidParameterValueException, InvalidParameterTypeException) as error:
                self.destroy_node()
                raise ParameterError(f"parameter '{spec.name}': {error}") from None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._guard_change_state()

    def _guard_change_state(self) -> None:
        """Refuse a ChangeState request by a transition id the current state does not have, instead of letting
        rclpy's state machine raise in the service callback (which ends the process); by label rclpy refuses."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        for service in self.services:
            if service.srv_name.endswith("/change_state"):
                handle = service.callback

                def guarded(request, response, handle=handle):
                    try:
                        return handle(request, response)
                    except _rclpy.RCLError as error:
                        self.get_logger().warning(f"refused ChangeState (transition id {request.transition.id}, "
                                                  f"label {request.transition.label!r}) in state "
                                                  f"{self._state_machine.current_state[1]}: "
                                                  f"{str(error).splitlines()[0]}")
                        response.success = False
                        return response

                service.callback = guarded

    # ------------------------------------------------------------------ parameters
    def parameter_values(self) -> dict[str, Any]:
        return {name: self.get_parameter(name).value for name in self.specs}

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        for parameter in parameters:
            spec = self.specs.get(parameter.name)
            if spec is None:
                continue  # use_sim_time and the like: rclpy's own
            reason = spec.check(parameter.value)
            if reason is None and spec.reconfigure and self.configured:
                reason = (f"parameter '{spec.name}' is read at configure: deactivate and clean up the node, set it, "
                          f"then configure")
            if reason is None and not spec.reconfigure and self.configured:
                try:
                    self.apply_parameter(spec.name, parameter.value)
                except (ValueError, TypeError) as error:
                    reason = f"parameter '{spec.name}': {error}"
            if reason is not None:
                self.get_logger().warning(f"refused: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def apply_parameter(self, name: str, value: Any) -> None:
        """Apply a run-time change of a parameter whose spec has ``reconfigure=False``.

        :raises ValueError: to refuse it (the old value stays in force).
        """

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        values = self.parameter_values()
        try:
            problems = [r for name, v in values.items() if (r := self.specs[name].check(v))]
            if problems:
                raise ParameterError(problems[0])
            self.configure(values)
        except Exception as error:  # any reason at all: FAILURE with it, and whatever was made released
            self.configure_error = str(error) if isinstance(error, ValueError) else f"{type(error).__name__}: {error}"
            self.get_logger().error(f"configure failed: {self.configure_error}")
            self._release()
            return TransitionCallbackReturn.FAILURE
        self.configure_error = ""
        self._diagnostics_pub = self.create_lifecycle_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._diagnostics_timer = self.create_timer(values["diagnostics_period"], self.publish_diagnostics)
        self.configured = True
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)  # enables the lifecycle publishers
        self.active = True
        try:
            self.activate()
        except Exception as error:  # back to inactive, with what activate started stopped again
            self.get_logger().error(f"activate failed: {type(error).__name__}: {error}")
            self.active = False
            try:
                self.deactivate()
            finally:
                super().on_deactivate(state)
            return TransitionCallbackReturn.FAILURE
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.publish_diagnostics()  # the last word before the pause, whatever the period
        self.active = False
        self.deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        if self.active:  # deactivate runs once, whichever way the node goes down; cleanup() never repeats it
            self.active = False
            self.deactivate()
        if self._diagnostics_timer is not None:
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = None
        if self._diagnostics_pub is not None:
            self.destroy_lifecycle_publisher(self._diagnostics_pub)
            self._diagnostics_pub = None
        if self.configured or self.configure_error:
            self.cleanup()
        self.configured = False

    def destroy_node(self) -> None:
        if self.configured or self.active:
            self._release()
        super().destroy_node()

    def configure(self, values: dict[str, Any]) -> None:
        """Make the node's resources from its checked parameter values."""

    def activate(self) -> None:
        """Start publishing and stepping (the lifecycle publishers are enabled already)."""

    def deactivate(self) -> None:
        """Pause."""

    def cleanup(self) -> None:
        """Release what :meth:`configure` made (also after a configure that failed half way)."""

    # ------------------------------------------------------------------ helpers for subclasses
    def destroy_entities(self, entities: list) -> None:
        """Destroy publishers, subscriptions, services and timers made at configure."""
        for entity in entities:
            if entity is None:
                continue
            kind = type(entity).__name__
            if kind == "LifecyclePublisher":
                self.destroy_lifecycle_publisher(entity)
            elif kind == "Publisher":
                self.destroy_publisher(entity)
            elif kind == "Subscription":
                self.destroy_subscription(entity)
            elif kind == "Service":
                self.destroy_service(entity)
            elif kind == "Timer":
                self.destroy_timer(entity)
            elif kind == "Client":
                self.destroy_client(entity)
        entities.clear()

    # ------------------------------------------------------------------ /diagnostics
    def diagnostics(self) -> tuple[str, dict[str, Any], bool]:
        """(message, values, warn): what /diagnostics says about the node now."""
        return "", {}, False

    def publish_diagnostics(self) -> None:
        if self._diagnostics_pub is None:
            return
        message, values, warn = self.diagnostics()
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if warn else DiagnosticStatus.OK,
                                  name=self.get_name(), hardware_id=self.hardware_id, message=message)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()  # sim time when use_sim_time is set
        self._diagnostics_pub.publish(msg)


def bring_up(node: ManagedNode) -> ManagedNode:
    """Configure and activate ``node`` in place, as ``autostart`` does (for in-process use and tests).

    :raises ParameterError: with the reason the configure failed (the node is destroyed).
    """
    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        reason = node.configure_error or f"{node.get_name()} failed to configure"
        node.destroy_node()
        raise ParameterError(reason)
    if node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
        node.destroy_node()
        raise RuntimeError(f"{node.get_name()} failed to activate")
    return node


class RateMeter:
    """Events per second over the last window (a decision rate, a message rate)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.count = 0
        self._since, self._counted = clock(), 0

    def tick(self, n: int = 1) -> None:
        self.count += n

    def rate(self) -> float:
        now = self.clock()
        rate = (self.count - self._counted) / max(now - self._since, 1e-9)
        self._since, self._counted = now, self.count
        return rate
