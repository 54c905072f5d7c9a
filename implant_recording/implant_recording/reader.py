"""Reading recordings: every message of a ROS 2 MCAP file, or of a damaged one up to the damage.

Uses the mcap library and mcap-ros2-support's decoder (no rclpy needed). A truncated or damaged file (a killed
recorder, a cut download) is read up to the damage, with a message saying what was lost; a file that is not a
ROS 2 MCAP gets a clear error. Topics are looked up by their name relative to the stack's namespace, so a run
recorded under ``/robot1`` reads as one recorded at the root.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from implant_recording.bag_writer import RUN_METADATA


class BagError(ValueError):
    """The file cannot be read as a ROS 2 MCAP recording."""


@dataclass
class RawMessage:
    topic: str
    type_name: str
    log_time: int
    publish_time: int
    data: bytes
    schema: Schema | None
    channel: Channel


@dataclass
class Recording:
    """What a (possibly damaged) recording holds."""

    path: Path
    messages: list[RawMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    damage: str = ""
    indexed: bool = True
    compression: list[str] = field(default_factory=list)  # of the chunks, from the summary (empty: unknown)

    def decoded(self, topic: str | None = None) -> Iterator[tuple[RawMessage, Any]]:
        """Decoded messages (of one topic, or all) in log-time order."""
        factory = DecoderFactory()
        decoders: dict[int, Any] = {}
        for m in self.messages:
            if topic is not None and m.topic != topic:
                continue
            if m.channel.id not in decoders:
                decoders[m.channel.id] = factory.decoder_for(m.channel.message_encoding, m.schema)
            yield m, decoders[m.channel.id](m.data)

    def topic(self, name: str) -> str | None:
        """The recorded topic ``name`` (relative, as in implant_ros.topics) resolves to: itself at the root or
        under a namespace; None when nothing of that name was recorded."""
        recorded = {m.topic for m in self.messages}
        if name.startswith("/"):  # absolute (/clock, /diagnostics): no namespace moves it
            return name if name in recorded else None
        wanted = "/" + name
        if wanted in recorded:
            return wanted
        under_namespace = sorted(t for t in recorded if t.endswith(wanted))
        return under_namespace[0] if under_namespace else None

    def decoded_relative(self, name: str) -> Iterator[tuple[RawMessage, Any]]:
        """Decoded messages of the topic ``name`` resolves to (none when it was not recorded)."""
        topic = self.topic(name)
        return self.decoded(topic) if topic is not None else iter(())

    def counts(self) -> Counter:
        return Counter(m.topic for m in self.messages)

    def types(self) -> dict[str, str]:
        return {m.topic: m.type_name for m in self.messages}

    def run_metadata(self) -> dict[str, Any]:
        out = {}
        for key, value in self.metadata.get(RUN_METADATA, {}).items():
            try:
                out[key] = json.loads(value)
            except json.JSONDecodeError:
                out[key] = value
        return out


def read_recording(path: str | Path) -> Recording:
    """Read every message of a recording; a damaged file is read up to the damage (see ``Recording.damage``).

    :raises BagError: when the file is missing, not MCAP, or not a ROS 2 (cdr/ros2msg) recording.
    """
    path = Path(path)
    if path.is_dir():
        candidates = sorted(path.glob("*.mcap"))
        if not candidates:
            raise BagError(f"{path} holds no .mcap file")
        path = candidates[0]
    if not path.is_file():
        raise BagError(f"{path} does not exist")
    with path.open("rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise BagError(f"{path} is not an MCAP file (bad magic)")
    recording = Recording(path)
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary")
            _check_ros2(path, header.profile, summary.schemas.values(), summary.channels.values())
            recording.compression = sorted({c.compression or "none" for c in summary.chunk_indexes})
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                recording.messages.append(_raw(schema, channel, message))
            recording.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        return recording
    except BagError:
        raise
    except Exception:  # no or damaged summary: fall back to reading the records in file order
        recording = Recording(path, indexed=False)
    _scan(recording)
    return recording


def _check_ros2(path: Path, profile: str, schemas, channels) -> None:
    if profile != "ros2":
        raise BagError(f"{path} is an MCAP file but not a ROS 2 recording (profile {profile!r}, expected 'ros2')")
    bad = [c.topic for c in channels if c.message_encoding != "cdr"]
    bad += [s.name for s in schemas if s.encoding != "ros2msg"]
    if bad:
        raise BagError(f"{path} is not a ROS 2 recording: {bad} are not cdr/ros2msg")


def _raw(schema: Schema | None, channel: Channel, message: Message) -> RawMessage:
    return RawMessage(channel.topic, schema.name if schema else "", message.log_time, message.publish_time,
                      message.data, schema, channel)


def _scan(recording: Recording) -> None:
    """Linear read of the records that are intact (chunks are CRC-checked)."""
    from mcap.records import Header, Metadata

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with recording.path.open("rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Header) and record.profile != "ros2":
                    raise BagError(f"{recording.path} is an MCAP file but not a ROS 2 recording "
                                   f"(profile {record.profile!r})")
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    recording.messages.append(_raw(schemas.get(channel.schema_id), channel, record))
                elif isinstance(record, Metadata):
                    recording.metadata[record.name] = dict(record.metadata)
        except BagError:
            raise
        except Exception as error:  # truncated record, bad CRC, garbage
            recording.damage = (f"the file is damaged at or after byte {f.tell()} ({type(error).__name__}: "
                                f"{error}); {len(recording.messages)} messages before it were read, anything "
                                f"after it is lost")
    if not recording.damage:
        recording.damage = "the file has no summary (not closed cleanly); every intact record was read"
    _check_ros2(recording.path, "ros2", schemas.values(), channels.values())
    recording.messages.sort(key=lambda m: m.log_time)
