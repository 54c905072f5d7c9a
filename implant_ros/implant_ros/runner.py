"""The ``main()`` every node shares: init, spin (a :class:`~implant_ros.executor.LeanExecutor`), shut down cleanly
on Ctrl-C or external shutdown."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from implant_ros.executor import LeanExecutor, tighten_timer_slack
from implant_ros.managed import ManagedNode, ParameterError, bring_up

__all__ = ["ParameterError", "ensure_localhost_discovery", "run_node"]


def ensure_localhost_discovery() -> None:
    """Keep DDS discovery on loopback unless the user chose a range (the stack's default)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def _wants_help(args: list[str]) -> bool:
    own = args[: args.index("--ros-args")] if "--ros-args" in args else args
    return any(a in ("-h", "--help") for a in own[1:])


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Create the node from ``factory`` and spin it until shutdown; returns the process exit code.

    ``--help`` (before any ``--ros-args``) prints how to start the node and what it does, and exits. A managed
    node with ``autostart`` (the default) configures and activates itself; one whose configure fails exits with
    code 2 and the reason. With ``autostart:=false`` it waits, unconfigured, for a lifecycle manager.
    """
    argv = sys.argv if args is None else args
    if _wants_help(argv):
        doc = sys.modules[factory.__module__].__doc__ or ""
        print(f"usage: {Path(argv[0]).name} [--ros-args -p NAME:=VALUE ... -r FROM:=TO ...]\n\n{doc.strip()}\n\n"
              "Parameters, topics and services: docs/ (simulator.md, planner.md, perturbations.md, recording.md).")
        return 0
    ensure_localhost_discovery()
    # rclpy's own handlers (SignalHandlerOptions.ALL, the default) take SIGTERM (docker stop, a supervisor) as they
    # take Ctrl-C: the context shuts down from C, spin raises, and the recorder finishes its file. A Python handler
    # calling rclpy.try_shutdown() instead can run while the main thread holds rclpy's locks, and hang.
    tighten_timer_slack()  # before init: DDS's threads inherit it
    rclpy.init(args=args)
    node = None
    executor = LeanExecutor()
    try:
        node = factory()
        if isinstance(node, ManagedNode) and node.get_parameter("autostart").value:
            bring_up(node)  # destroys the node and raises ParameterError when configure fails
        executor.add_node(node)
        executor.spin()
    except ParameterError as error:
        print(f"error: {error}", file=sys.stderr)
        node = None
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()  # lets go of the entities it waits on, so that destroying the node frees them
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
