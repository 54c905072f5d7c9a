"""Lockstep steps through ROS (simulator node + a trivial client) versus implant_core directly, per executor.

    .venv/bin/python bench/sim_step_overhead.py [--steps 3000] [--repeats 5] [--envs Hopper HalfCheetah Walker2d]
                                                [--processes 1 2] [--priority 0]

The client answers every joint_states message with a zero command tagged with its stamp. ``--processes 1``: client
and simulator in one executor in one process; ``2``: the client in a process of its own, as the planner is in
``implant-run`` (each process spins its own executor of the same kind). Messages go over DDS on loopback.
Per-step overhead = (ROS time - direct time) / steps, in ms, for three set-ups run interleaved ``--repeats`` times
each (medians): rclpy's SingleThreadedExecutor with Linux's default timer slack (the nodes before), the same with
the 1 µs timer slack the stack's node processes now ask for, and the stack's LeanExecutor with it (the nodes now).
The last column, now / before, is the ratio of the first and last set-ups' overheads in each repeat (median): the
figure that holds however busy the machine is.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import time

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from implant_ros.domain import reserve_domain_id  # noqa: E402

os.environ.setdefault("ROS_DOMAIN_ID", str(reserve_domain_id()))

import names  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from implant_core.envs import PAPER_ENV_NAMES, Simulation  # noqa: E402
from implant_msgs.msg import ActionCommand  # noqa: E402
from implant_ros import topics  # noqa: E402
from implant_ros.conversions import make_action_command, ns_from_time  # noqa: E402
from implant_ros.executor import LeanExecutor, tighten_timer_slack  # noqa: E402
from implant_ros.managed import bring_up  # noqa: E402
from implant_ros.qos import LOOP_QOS, STATE_QOS  # noqa: E402
from implant_sim_node.sim_node import SimNode  # noqa: E402

EXECUTORS = {"SingleThreadedExecutor": SingleThreadedExecutor, "LeanExecutor": LeanExecutor}
DEFAULT_SLACK_NS = 50_000  # Linux's default timer slack
STALL_S = 20.0  # a loop without a step for this long is reported, not waited on
# (column, executor, timer slack): rclpy's default, as the nodes ran before; the same with the stack's timer slack;
# the stack's nodes now (implant_ros.runner, InProcessStack).
CONFIGS = [("rclpy default", "SingleThreadedExecutor", DEFAULT_SLACK_NS),
           ("rclpy, 1 us slack", "SingleThreadedExecutor", 1000),
           ("Lean, 1 us slack", "LeanExecutor", 1000)]


class ZeroClient(Node):
    def __init__(self, context, nu: int) -> None:
        super().__init__("zero_client", context=context)
        self.zeros = np.zeros(nu)
        self.states = 0
        # Like the simulator's hot path, without the default QoS-event handlers (extra wait-set entities).
        self.pub = self.create_publisher(ActionCommand, topics.SIM_ACTION, LOOP_QOS,
                                         event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self.create_subscription(JointState, topics.JOINT_STATES, self.answer, STATE_QOS,
                                 event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))

    def answer(self, msg: JointState) -> None:
        self.states += 1
        self.pub.publish(make_action_command(self.zeros, ns_from_time(msg.header.stamp)))


def set_priority(priority: int) -> None:
    """SCHED_FIFO at ``priority`` for this thread and the threads it starts (0: normal scheduling)."""
    if priority:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    else:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def client_process(executor_name: str, nu: int, domain_id: int, slack_ns: int, priority: int, stop) -> None:
    """The zero client alone in a process, spinning its own executor until ``stop`` is set."""
    set_priority(priority)
    tighten_timer_slack(slack_ns)
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    client = ZeroClient(context, nu)
    executor = EXECUTORS[executor_name](context=context)
    executor.add_node(client)
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.1)
    executor.remove_node(client)
    client.destroy_node()
    executor.shutdown()
    rclpy.shutdown(context=context)


def through_ros(name: str, steps: int, executor_name: str = "SingleThreadedExecutor", processes: int = 1,
                slack_ns: int = DEFAULT_SLACK_NS, priority: int = 0) -> float:
    """Seconds for ``steps`` lockstep steps of ``name`` through the simulator node and a zero client."""
    tighten_timer_slack(slack_ns)  # before init, as implant_ros.runner does: DDS's threads inherit it
    context = Context()
    domain_id = int(os.environ["ROS_DOMAIN_ID"])
    rclpy.init(context=context, domain_id=domain_id)
    sim = bring_up(SimNode(context=context, parameter_overrides=[Parameter("environment", value=name),
                                                                 Parameter("max_episode_steps", value=steps + 10)]))
    executor = EXECUTORS[executor_name](context=context)
    executor.add_node(sim)
    nodes, remote, stop = [sim], None, None
    if processes == 1:
        client = ZeroClient(context, sim.env.nu)
        executor.add_node(client)
        nodes.append(client)
    else:
        spawn = multiprocessing.get_context("spawn")
        stop = spawn.Event()
        remote = spawn.Process(target=client_process,
                               args=(executor_name, sim.env.nu, domain_id, slack_ns, priority, stop))
        remote.start()
    deadline = time.monotonic() + 60
    while sim.counters["steps"] < 20 and time.monotonic() < deadline:  # discovery, then a few warm-up steps
        executor.spin_once(timeout_sec=0.01)
    start_steps, start = sim.counters["steps"], time.perf_counter()
    last_steps, last_progress = start_steps, time.monotonic()
    while sim.counters["steps"] - start_steps < steps:
        executor.spin_once(timeout_sec=1.0)
        if sim.counters["steps"] != last_steps:
            last_steps, last_progress = sim.counters["steps"], time.monotonic()
        elif time.monotonic() - last_progress > STALL_S:
            raise RuntimeError(f"{name}, {executor_name}, {processes} process(es): no step for {STALL_S} s "
                               f"after {last_steps - start_steps} steps")
    elapsed = time.perf_counter() - start
    if remote is not None:
        stop.set()
        remote.join(timeout=30)
    for node in nodes:
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown()
    rclpy.shutdown(context=context)
    return elapsed


def direct(name: str, steps: int) -> float:
    sim = Simulation(name, seed=0, max_episode_steps=steps + 10)
    sim.reset()
    zeros = np.zeros(sim.env.nu)
    start = time.perf_counter()
    for _ in range(steps):
        result = sim.step(zeros)
        if result.terminated or result.truncated:
            sim.reset()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--envs", nargs="+", type=names.environment, default=list(PAPER_ENV_NAMES))
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2], choices=[1, 2])
    parser.add_argument("--priority", type=int, default=0,
                        help="run the loop under SCHED_FIFO at this priority, the scheduling implant-run's "
                             "realtime_priority gives the loop in real-time mode (0: normal scheduling, the default; "
                             "needs CAP_SYS_NICE or an rtprio limit)")
    args = parser.parse_args()
    set_priority(args.priority)  # direct stepping, the simulator's process and the client's alike
    print(f"{'env':<12}{'processes':>10}{'direct':>9}" + "".join(f"{label:>19}" for label, _, _ in CONFIGS)
          + f"{'now / before':>14}")
    for name in args.envs:
        for processes in args.processes:
            overheads: dict[str, list[float]] = {label: [] for label, _, _ in CONFIGS}
            ratios, plain_ms = [], []
            for _ in range(args.repeats):
                plain = direct(name, args.steps)
                plain_ms.append(plain / args.steps * 1e3)
                for label, executor_name, slack_ns in CONFIGS:  # interleaved, so that all see the same machine
                    ros = through_ros(name, args.steps, executor_name, processes, slack_ns, args.priority)
                    overheads[label].append((ros - plain) / args.steps * 1e3)
                ratios.append(overheads[CONFIGS[-1][0]][-1] / overheads[CONFIGS[0][0]][-1])
            tighten_timer_slack(DEFAULT_SLACK_NS)
            print(f"{name:<12}{processes:>10}{statistics.median(plain_ms):>9.3f}"
                  + "".join(f"{statistics.median(o):>19.3f}" for o in overheads.values())
                  + f"{statistics.median(ratios):>14.0%}", flush=True)

if __name__ == "__main__":
    main()
