"""Recorder node: every topic of the stack (or a chosen set) to one MCAP file in the rosbag2 layout.

Generic: topics are discovered from the ROS graph, subscribed raw (the CDR bytes, as rosbag2 records them),
and their schema comes from the installed message definitions, with no per-type code. The subscription's
reliability and durability follow what the publishers offer. The middleware's receive time is the log time and
the publisher's source timestamp the publish time. Every ``flush_period`` the chunk in progress is written out, so
a recorder killed with SIGKILL loses at most that much; SIGINT/SIGTERM finish the file with its index.

Batched (implant_ros.tap): the subscriptions belong to a second node of the process that no executor spins, and
every ``poll_period`` the recorder takes what waits in each of them (their queues hold 1000 messages) and writes it
in receive-time order. A real-time stack publishes about a thousand messages a second; one executor callback each
cost the recorder 0.4 of this machine's two cores, and woke it a thousand times a second beside the simulator's
timer. The log times are the middleware's, so batching moves no message in time.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from implant_recording.bag_writer import COMPRESSIONS, BagWriter
from implant_recording.interfaces import message_class, qos_yaml, subscription_qos
from implant_ros.managed import ManagedNode, ParameterError, ParameterSpec, RateMeter
from implant_ros.runner import run_node
from implant_ros.tap import Tap

ALWAYS_EXCLUDED = ("/parameter_events",)


PARAMETERS = [
    ParameterSpec("output", "run.mcap", "the .mcap file to write (its folder becomes a rosbag2 bag)"),
    ParameterSpec("topics", [""], "topics to record ([''] = every topic)"),
    ParameterSpec("exclude", [""], "topics not to record"),
    ParameterSpec("compression", "zstd", "chunk compression", choices=tuple(COMPRESSIONS)),
    ParameterSpec("flush_period", 0.5, "seconds between chunk flushes (the most a kill loses)", low=0.01),
    ParameterSpec("discovery_period", 0.1, "seconds between looks for new topics", low=0.01),
    ParameterSpec("poll_period", 0.02, "seconds between takes of what waits in the subscriptions", low=0.001,
                  high=1.0),
    ParameterSpec("run_metadata", "{}", "JSON object stored as the MCAP metadata record implant_run"),
    ParameterSpec("drain_period", 0.1, "at deactivate, seconds without a new message that end the recording (what "
                  "the nodes brought down just before sent may still be on its way; at most 2 s in all; 0: none)",
                  low=0.0, high=2.0),
]


class RecorderNode(ManagedNode):
    """Records topics to ``output`` (an .mcap file) until shut down.

    Managed: configure checks the parameters and opens the file; activate discovers topics and records them;
    deactivate stops recording (the file stays open); cleanup and shutdown finish the file (summary, index,
    metadata).
    """

    PARAMETERS = PARAMETERS

    def __init__(self, **kwargs) -> None:
        super().__init__("implant_recorder", **kwargs)
        self.writer: BagWriter | None = None
        self.tap: Tap | None = None  # holds the subscriptions; never spun (see the module's docstring)
        self.subscriptions_by_topic: dict[str, object] = {}
        self.recording_timers: list = []
        self.held_back: list[tuple[int, int, str, bytes]] = []

    def configure(self, values: dict) -> None:
        self.wanted = [t for t in values["topics"] if t]
        self.excluded = set(values["exclude"]) | set(ALWAYS_EXCLUDED)
        self.flush_period, self.discovery_period = values["flush_period"], values["discovery_period"]
        self.poll_period, self.drain_period = values["poll_period"], values["drain_period"]
        try:
            self.run_metadata = json.loads(values["run_metadata"])
            assert isinstance(self.run_metadata, dict)
        except (json.JSONDecodeError, AssertionError):
            raise ParameterError(f"parameter 'run_metadata' is not a JSON object: {values['run_metadata']!r}") \
                from None
        self.output = values["output"]
        try:
            self.writer = BagWriter(Path(self.output), values["compression"])
        except OSError as error:
            raise ParameterError(f"parameter 'output': cannot write {self.output}: {error}") from None
        self.failed_writes = 0
        self.message_rate = RateMeter()
        self.tap = Tap(self)

    def activate(self) -> None:
        self.recording_timers = [self.create_timer(self.discovery_period, self.discover),
                                 self.create_timer(self.poll_period, self.take_waiting),
                                 self.create_timer(self.flush_period, self.writer.flush)]
        self.discover()
        self.get_logger().info(f"recording {'every topic' if not self.wanted else self.wanted} to {self.output}")

    def deactivate(self) -> None:
        self.destroy_entities(self.recording_timers)
        # The last words of the nodes brought down just before the recorder (the simulator's last state goes out
        # after the episode step that ends a run) are written before the subscriptions go, those still on the
        # wire too: taken until none has come for drain_period.
        self.drain()
        self.take_waiting(everything=True)
        for subscription in self.subscriptions_by_topic.values():
            self.tap.unsubscribe(subscription)  # only a configured recorder has any
        self.subscriptions_by_topic.clear()
        if self.writer is not None:
            self.writer.flush()

    def cleanup(self) -> None:
        self.close()
        if self.tap is not None:
            self.tap.destroy()
            self.tap = None

    def diagnostics(self) -> tuple[str, dict, bool]:
        written = sum(self.counts().values()) if self.writer is not None else 0
        self.message_rate.count = written
        values = {"messages_written": written, "messages_dropped": self.failed_writes,
                  "message_rate_hz": round(self.message_rate.rate(), 1), "topics": len(self.subscriptions_by_topic)}
        return f"recording to {self.output}", values, bool(self.failed_writes)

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
            self.subscriptions_by_topic[topic] = self.tap.subscribe(message_class(type_name), topic,
                                                                    subscription_qos(offered), raw=True)

    def take_waiting(self, everything: bool = False) -> None:
        """Write what waits in the subscriptions, in receive-time order. A message received after the take began
        may sit behind one of another topic not taken yet: those are held back for the next take, so that the
        file stays in log-time order (``everything``: none held back, at the end)."""
        began = time.time_ns()
        taken = self.held_back
        for topic, subscription in self.subscriptions_by_topic.items():
            taken += [(received, published, topic, data)
                      for data, received, published in Tap.take(subscription, raw=True)]
        taken.sort(key=lambda m: m[0])
        cut = len(taken) if everything else next((i for i, m in enumerate(taken) if m[0] > began), len(taken))
        self.held_back = taken[cut:]
        for received, published, topic, data in taken[:cut]:
            try:
                self.writer.write(topic, data, received, published)
            except Exception as error:  # a full disk, a closed file: counted on /diagnostics, the node goes on
                self.failed_writes += 1
                self.get_logger().error(f"could not write a message of {topic}: {error}", throttle_duration_sec=1.0)

    def drain(self, limit_s: float = 2.0) -> None:
        """Take what reaches the subscriptions, holding it back for the next write, until none has come for
        ``drain_period`` seconds (or ``limit_s`` have passed: a publisher that goes on)."""
        start = last_arrival = time.monotonic()
        while (now := time.monotonic()) - last_arrival < self.drain_period and now - start < limit_s:
            arrived = [(received, published, topic, data)
                       for topic, subscription in self.subscriptions_by_topic.items()
                       for data, received, published in Tap.take(subscription, raw=True)]
            if arrived:
                self.held_back += arrived
                last_arrival = time.monotonic()
            else:
                time.sleep(0.005)

    def recorded_topics(self) -> list[str]:
        return list(self.subscriptions_by_topic)

    def counts(self) -> dict[str, int]:
        return {topic: t.count for topic, t in self.writer.topics.items()} if self.writer is not None else {}

    def close(self) -> None:
        """Finish the file (summary, index, metadata); closing twice does nothing."""
        if self.writer is not None:
            self.writer.close(self.run_metadata)
            self.writer = None


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
