"""Write ROS 2 messages to MCAP the way rosbag2 does, so ros2 bag, Foxglove, rosbags and mcap-ros2-support read it.

rosbag2's MCAP conventions: header profile ``ros2``; one schema per type, encoding
``ros2msg`` (the .msg text with its dependencies); channels in ``cdr`` with ``offered_qos_profiles`` and
``topic_type_hash`` metadata; a ``rosbag2`` Metadata record carrying the BagMetadata YAML (version 9), plus a
``metadata.yaml`` beside the file so the folder is a rosbag2 bag directory; chunked and compressed; log time =
receive time, publish time = send time. :meth:`BagWriter.flush` closes the chunk in progress, so a periodic
flush bounds what a killed recorder can lose to the data since the last one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from implant_recording.interfaces import ros2msg_schema, type_hash

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
RUN_METADATA = "implant_run"


@dataclass
class _Topic:
    channel_id: int
    type_name: str
    qos: str
    count: int = 0


class BagWriter:
    """An MCAP file in the rosbag2 layout.

    :param path: the ``.mcap`` file to write (its folder is created).
    :param compression: ``zstd``, ``lz4`` or ``none``.
    :param chunk_size: bytes after which a chunk is closed even between flushes.
    """

    def __init__(self, path: str | Path, compression: str = "zstd", chunk_size: int = 1 << 20) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {list(COMPRESSIONS)}, got {compression!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.compression = compression
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        self._writer.start(profile="ros2", library="implant_recording bag_writer")
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, _Topic] = {}
        self.start_ns: int | None = None
        self.end_ns = 0
        self.closed = False

    def add_topic(self, topic: str, type_name: str, qos_yaml: str) -> None:
        """Register a topic (its schema once per type) before writing its messages."""
        if topic in self.topics:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=ros2msg_schema(type_name).encode())
        channel = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": qos_yaml, "topic_type_hash": type_hash(type_name)})
        self.topics[topic] = _Topic(channel, type_name, qos_yaml)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Write one serialized (CDR) message of a registered topic."""
        entry = self.topics[topic]
        self._writer.add_message(channel_id=entry.channel_id, log_time=log_time_ns, data=data,
                                 publish_time=publish_time_ns, sequence=entry.count)
        entry.count += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = max(self.end_ns, log_time_ns)

    def flush(self) -> None:
        """Close the chunk in progress and hand everything written so far to the operating system."""
        self._writer.flush()

    def close(self, run_metadata: dict | None = None) -> None:
        """Write the run metadata, the rosbag2 metadata and the summary/index, and close the file."""
        if self.closed:
            return
        if run_metadata:
            self._writer.add_metadata(RUN_METADATA, {k: v if isinstance(v, str) else json.dumps(v)
                                                     for k, v in run_metadata.items()})
        metadata = self.bag_metadata_yaml()
        self._writer.add_metadata("rosbag2", {"serialized_metadata": metadata})
        self._writer.finish()
        self._file.close()
        (self.path.parent / "metadata.yaml").write_text(metadata)
        self.closed = True

    def bag_metadata_yaml(self) -> str:
        """BagMetadata (version 9) as rosbag2 serialises it."""
        start = self.start_ns or 0
        duration = max(0, self.end_ns - start)
        total = sum(t.count for t in self.topics.values())
        lines = ["rosbag2_bagfile_information:", "  version: 9", "  storage_identifier: mcap",
                 "  duration:", f"    nanoseconds: {duration}", "  starting_time:",
                 f"    nanoseconds_since_epoch: {start}", f"  message_count: {total}",
                 "  topics_with_message_count:"]
        for topic, t in self.topics.items():
            qos = "\n".join("        " + line for line in t.qos.rstrip("\n").splitlines())
            lines += ["    - topic_metadata:", f"        name: {topic}", f"        type: {t.type_name}",
                      "        serialization_format: cdr", "        offered_qos_profiles:", qos,
                      f"        type_description_hash: {type_hash(t.type_name)}",
                      f"      message_count: {t.count}"]
        # MCAP's own chunk compression is transparent to readers; rosbag2's compression_* fields describe its
        # separate compression plugin, which is not used.
        lines += ["  compression_format: ''", "  compression_mode: ''",
                  "  relative_file_paths:", f"    - {self.path.name}", "  files:",
                  f"    - path: {self.path.name}", "      starting_time:",
                  f"        nanoseconds_since_epoch: {start}", "      duration:", f"        nanoseconds: {duration}",
                  f"      message_count: {total}", "  custom_data: ~", "  ros_distro: jazzy"]
        return "\n".join(lines) + "\n"
