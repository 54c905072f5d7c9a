"""The ``main()`` every node shares: init, spin (a :class:`~implant_ros.executor.LeanExecutor`), shut down cleanly
on Ctrl-C or external shutdown."""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from implant_ros.executor import LeanExecutor, tighten_timer_slack
from implant_ros.managed import ManagedNode, ParameterError, bring_up

__all__ = ["ParameterError", "ensure_localhost_discovery", "run_node", "run_nodes"]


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
    return run_nodes([factory], args)


def run_nodes(factories: list[Callable[[], Node]], args: list[str] | None = None,
              thread_per_node: bool = False) -> int:
    """Create a node from each factory in this one process and spin them until shutdown; the exit code.

    Nodes in one process talk without a hop between processes (what a ROS 2 component container is for).
    ``thread_per_node``: each node gets an executor and a thread of its own, so that one node's slow callback
    never delays another's timer (real time); otherwise one executor runs them all, in turn (lockstep).
    """
    ensure_localhost_discovery()
    # rclpy's own handlers (SignalHandlerOptions.ALL, the default) take SIGTERM (docker stop, a supervisor) as they
    # take Ctrl-C: the context shuts down from C, spin raises, and the recorder finishes its file. A Python handler
    # calling rclpy.try_shutdown() instead can run while the main thread holds rclpy's locks, and hang.
    missing = _missing_params_files(sys.argv if args is None else args)
    if missing:
        print(f"error: --params-file {missing[0]}: no such file", file=sys.stderr)
        return 2
    tighten_timer_slack()  # before init: DDS's threads inherit it
    rclpy.init(args=args)
    nodes: list[Node] = []
    threads: list[threading.Thread] = []
    failures: list[BaseException] = []  # raised in a node's own thread: ends the process as it would a lone node
    executors = [LeanExecutor() for _ in (factories if thread_per_node else factories[:1])]
    try:
        for factory in factories:
            node = factory()
            if isinstance(node, ManagedNode) and node.get_parameter("autostart").value:
                bring_up(node)  # destroys the node and raises ParameterError when configure fails
            nodes.append(node)
        for i, node in enumerate(nodes):
            executors[i if thread_per_node else 0].add_node(node)
        for executor, node in zip(executors[1:], nodes[1:]):
            threads.append(threading.Thread(target=_spin, args=(executor, failures), daemon=True,
                                            name=f"spin-{node.get_name()}"))
        for thread in threads:
            thread.start()
        executors[0].spin()
    except ParameterError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for executor in executors:
            executor.shutdown()  # lets go of the entities it waits on, so that destroying the node frees them
        for thread in threads:
            thread.join(timeout=10)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    if failures:
        raise failures[0]
    return 0


def _missing_params_files(argv: list[str]) -> list[str]:
    """The ``--params-file`` arguments of ``--ros-args`` that name no file (rcl's own error is a traceback)."""
    return [argv[i + 1] for i, arg in enumerate(argv[:-1])
            if arg == "--params-file" and not Path(argv[i + 1]).is_file()]


def _spin(executor: LeanExecutor, failures: list[BaseException]) -> None:
    tighten_timer_slack()  # this thread's own waits
    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    except BaseException as error:
        failures.append(error)
        rclpy.try_shutdown()  # the main thread's spin ends, and the process with this error
