"""Recorder node: every topic of the stack (or a chosen set) to one MCAP file in the rosbag2 layout.

Generic: topics are discovered from the ROS graph, subscribed raw (the CDR bytes, as rosbag2 records them),
and their schema comes from the installed message definitions, with no per-type code. The subscription's
reliability and durability follow what the publishers offer. Receive time is the log time and the
publisher's source timestamp the publish time. Every ``flush_period`` the chunk in progress is written out, so a
recorder killed with SIGKILL loses at most that much; SIGINT/SIGTERM finish the file with its index.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from implant_recording.bag_writer import COMPRESSIONS, BagWriter
from implant_recording.interfaces import message_class, qos_yaml
from implant_ros.runner import ParameterError, run_node

ALWAYS_EXCLUDED = ("/parameter_events",)


class RecorderNode(Node):
    """Records topics to ``output`` (an .mcap file) until shut down."""

    def __init__(self, **kwargs) -> None:
        super().__init__("implant_recorder", **kwargs)

        def declare(name, default, text):
            return self.declare_parameter(name, default, ParameterDescriptor(description=text)).value

        output = declare("output", "run.mcap", "the .mcap file to write (its folder becomes a rosbag2 bag)")
        self.wanted = [t for t in declare("topics", [""], "topics to record ([''] = every topic)") if t]
        self.excluded = set(declare("exclude", [""], "topics not to record")) | set(ALWAYS_EXCLUDED)
        compression = declare("compression", "zstd", f"chunk compression: {', '.join(COMPRESSIONS)}")
        self.flush_period = declare("flush_period", 0.5, "seconds between chunk flushes (the most a kill loses)")
        discovery_period = declare("discovery_period", 0.1, "seconds between looks for new topics")
        run_metadata = declare("run_metadata", "{}", "JSON object stored as the MCAP metadata record implant_run")
        if compression not in COMPRESSIONS:
            raise ParameterError(f"parameter 'compression': {compression!r} is not one of {list(COMPRESSIONS)}")
        if not self.flush_period > 0 or not discovery_period > 0:
            raise ParameterError("parameters 'flush_period' and 'discovery_period' must be > 0")
        try:
            self.run_metadata = json.loads(run_metadata)
            assert isinstance(self.run_metadata, dict)
        except (json.JSONDecodeError, AssertionError):
            raise ParameterError(f"parameter 'run_metadata' is not a JSON object: {run_metadata!r}") from None
        self.writer = BagWriter(Path(output), compression)
        self.subscriptions_by_topic: dict[str, object] = {}
        self.create_timer(discovery_period, self.discover)
        self.create_timer(self.flush_period, self.writer.flush)
        self.discover()
        self.get_logger().info(f"recording {'every topic' if not self.wanted else self.wanted} to {output}")

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscriptions_by_topic or topic in self.excluded:
                continue
            if self.wanted and topic not in self.wanted:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            type_name = types[0]
            try:
                message_class(type_name)
                offered = [p.qos_profile for p in publishers]
                self.writer.add_topic(topic, type_name, qos_yaml(offered))
            except ValueError as error:
                self.get_logger().warning(f"not recording {topic}: {error}")
                self.excluded.add(topic)
                continue
            reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
            latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
            qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            self.subscriptions_by_topic[topic] = self.create_subscription(
                message_class(type_name), topic, self._callback(topic), qos, raw=True)

    def _callback(self, topic: str):
        def record(data: bytes, info: dict) -> None:
            received = info.get("received_timestamp") or time.time_ns()
            self.writer.write(topic, data, received, info.get("source_timestamp") or received)
        return record

    def recorded_topics(self) -> list[str]:
        return list(self.subscriptions_by_topic)

    def counts(self) -> dict[str, int]:
        return {topic: t.count for topic, t in self.writer.topics.items()}

    def close(self) -> None:
        """Finish the file (summary, index, metadata)."""
        self.writer.close(self.run_metadata)

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
