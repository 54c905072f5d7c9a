"""Several of the stack's nodes in one process: what ``implant-run`` starts for ``composition: loop``.

    python -m implant_bringup.container --roles sim perturbation planner [--thread-per-node] \\
        --ros-args --params-file params.yaml

A ROS 2 component container in the sense of navigation2's ``use_composition``: the nodes are the same classes,
with the same parameters (each takes its section of the params file by node name) and the same lifecycle, but a
message between them never leaves the process, which saves the wake-ups of a hop between processes on every
step (bench/run_overhead.py). One executor runs them all in turn (lockstep: the loop is sequential anyway);
``--thread-per-node`` gives each its own executor and thread.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from implant_ros.runner import run_nodes

ROLE_CLASSES = {"sim": ("implant_sim_node.sim_node", "SimNode"),
                "perturbation": ("implant_perturbation_node.perturbation_node", "PerturbationNode"),
                "planner": ("implant_planner_node.planner_node", "PlannerNode"),
                "recorder": ("implant_recording.recorder", "RecorderNode"),
                "bridge": ("implant_recording.bridge", "FoxgloveBridgeNode")}


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else args
    split = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    parser = argparse.ArgumentParser(prog="python -m implant_bringup.container", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--roles", nargs="+", required=True, choices=list(ROLE_CLASSES),
                        help="the nodes to run, created (and configured, with autostart) in this order")
    parser.add_argument("--thread-per-node", action="store_true",
                        help="an executor and a thread for each node instead of one executor for all")
    options = parser.parse_args(argv[1:split])
    if len(set(options.roles)) != len(options.roles):
        parser.error(f"--roles names a node twice: {options.roles}")
    classes = [getattr(importlib.import_module(module), name)
               for module, name in (ROLE_CLASSES[role] for role in options.roles)]
    return run_nodes(classes, [argv[0], *argv[split:]], thread_per_node=options.thread_per_node)


if __name__ == "__main__":
    raise SystemExit(main())
