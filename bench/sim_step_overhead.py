"""Lockstep steps per second through ROS (simulator node + a trivial client) versus implant_core directly.

    .venv/bin/python bench/sim_step_overhead.py [--steps 2000] [--envs Hopper HalfCheetah Walker2d]

The client answers every joint_states message with a zero command tagged with its stamp, in the same executor
as the simulator node (one process, messages over DDS on loopback). Per-step overhead = (ROS time - direct time)
/ steps, measured in the same run. Target: at most 0.5 ms per step.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from implant_ros.domain import reserve_domain_id  # noqa: E402

os.environ.setdefault("ROS_DOMAIN_ID", str(reserve_domain_id()))

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from implant_core.envs import ENV_NAMES, Simulation  # noqa: E402
from implant_msgs.msg import ActionCommand  # noqa: E402
from implant_ros import topics  # noqa: E402
from implant_ros.conversions import make_action_command, ns_from_time  # noqa: E402
from implant_ros.managed import bring_up  # noqa: E402
from implant_ros.qos import LOOP_QOS, STATE_QOS  # noqa: E402
from implant_sim_node.sim_node import SimNode  # noqa: E402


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


def through_ros(name: str, steps: int) -> float:
    context = Context()
    rclpy.init(context=context)
    sim = bring_up(SimNode(context=context, parameter_overrides=[Parameter("environment", value=name),
                                                                 Parameter("max_episode_steps", value=steps + 10)]))
    client = ZeroClient(context, sim.env.nu)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(sim)
    executor.add_node(client)
    while client.states == 0:
        executor.spin_once(timeout_sec=0.01)
    start_steps, start = sim.counters["steps"], time.perf_counter()
    while sim.counters["steps"] - start_steps < steps:
        executor.spin_once(timeout_sec=0.1)
    elapsed = time.perf_counter() - start
    for node in (sim, client):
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
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--envs", nargs="+", default=list(ENV_NAMES))
    args = parser.parse_args()
    print(f"{'env':<12}{'ROS steps/s':>13}{'direct steps/s':>16}{'overhead ms/step':>18}")
    for name in args.envs:
        plain, ros = direct(name, args.steps), through_ros(name, args.steps)
        print(f"{name:<12}{args.steps / ros:>13.0f}{args.steps / plain:>16.0f}"
              f"{(ros - plain) / args.steps * 1e3:>18.3f}", flush=True)


if __name__ == "__main__":
    main()
