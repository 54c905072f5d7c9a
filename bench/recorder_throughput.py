"""Recorder throughput: messages/s and MB/s of the recording path versus the raw mcap writer.

    .venv/bin/python bench/recorder_throughput.py [--messages 20000] [--payload joint_states|diagnostics]

Three numbers from one run: (1) the raw ``mcap`` Writer writing pre-serialised CDR messages (the ceiling of
the file format library), (2) our ``BagWriter`` (rosbag2 layout, periodic flushes) on the same messages, and
(3) the recorder node end to end: a publisher node and the recorder in one process over DDS on loopback.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from implant_ros.domain import reserve_domain_id  # noqa: E402

os.environ.setdefault("ROS_DOMAIN_ID", str(reserve_domain_id()))

import rclpy  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from implant_msgs.msg import PlannerDiagnostics  # noqa: E402
from implant_recording.bag_writer import BagWriter  # noqa: E402
from implant_recording.interfaces import qos_yaml, ros2msg_schema  # noqa: E402
from implant_recording.recorder import RecorderNode  # noqa: E402
from implant_ros.managed import bring_up  # noqa: E402
from implant_ros.qos import LOOP_QOS  # noqa: E402


def sample(kind: str):
    if kind == "diagnostics":
        msg = PlannerDiagnostics(method="implant", budget=20, horizon=50, candidate_actions=[0.1] * 60,
                                 candidate_returns=[1.0] * 20, chosen_action=[0.1] * 3)
        return msg, "implant_msgs/msg/PlannerDiagnostics"
    return JointState(name=[f"j{i}" for i in range(6)], position=[0.1] * 6, velocity=[0.2] * 6,
                      effort=[0.0] * 6), "sensor_msgs/msg/JointState"


def raw_mcap(path: Path, data: bytes, type_name: str, n: int) -> float:
    start = time.perf_counter()
    with path.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="ros2")
        schema = writer.register_schema(type_name, "ros2msg", ros2msg_schema(type_name).encode())
        channel = writer.register_channel("/t", "cdr", schema)
        for i in range(n):
            writer.add_message(channel, i, data, i)
        writer.finish()
    return time.perf_counter() - start


def bag_writer(path: Path, data: bytes, type_name: str, n: int) -> float:
    start = time.perf_counter()
    writer = BagWriter(path)
    writer.add_topic("/t", type_name, qos_yaml([LOOP_QOS]))
    last_flush = time.monotonic()
    for i in range(n):
        writer.write("/t", data, i, i)
        if time.monotonic() - last_flush > 0.5:
            writer.flush()
            last_flush = time.monotonic()
    writer.close()
    return time.perf_counter() - start


def recorder_node(path: Path, msg, n: int) -> tuple[float, int]:
    context = Context()
    rclpy.init(context=context)
    recorder = bring_up(RecorderNode(context=context, parameter_overrides=[Parameter("output", value=str(path)),
                                                                           Parameter("topics", value=["/t"])]))
    source = rclpy.create_node("bench_source", context=context)
    pub = source.create_publisher(type(msg), "/t", LOOP_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(recorder)
    executor.add_node(source)
    while "/t" not in recorder.recorded_topics() or pub.get_subscription_count() == 0:
        executor.spin_once(timeout_sec=0.05)
    start = time.perf_counter()
    sent = 0
    while recorder.counts().get("/t", 0) < n and time.perf_counter() - start < 120:
        if sent < n and sent - recorder.counts().get("/t", 0) < 500:  # stay within the QoS depth
            pub.publish(msg)
            sent += 1
        else:
            executor.spin_once(timeout_sec=0.001)
    elapsed = time.perf_counter() - start
    got = recorder.counts().get("/t", 0)
    recorder.destroy_node()
    source.destroy_node()
    executor.shutdown()
    rclpy.shutdown(context=context)
    return elapsed, got


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--messages", type=int, default=20000)
    parser.add_argument("--payload", choices=["joint_states", "diagnostics"], default="joint_states")
    args = parser.parse_args()
    msg, type_name = sample(args.payload)
    data = serialize_message(msg)
    n = args.messages
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t_raw = raw_mcap(tmp / "raw.mcap", data, type_name, n)
        t_bag = bag_writer(tmp / "bag" / "run.mcap", data, type_name, n)
        t_node, got = recorder_node(tmp / "node" / "run.mcap", msg, n)
    mb = len(data) * n / 1e6
    print(f"payload {args.payload}: {len(data)} bytes x {n} messages")
    print(f"{'path':<28}{'messages/s':>12}{'MB/s':>8}{'vs raw':>8}")
    for name, t, count in (("raw mcap Writer", t_raw, n), ("BagWriter (rosbag2 layout)", t_bag, n),
                           ("recorder node over DDS", t_node, got)):
        print(f"{name:<28}{count / t:>12.0f}{mb * count / n / t:>8.2f}{t_raw / t * count / n:>8.2f}")


if __name__ == "__main__":
    main()
