"""``implant-bag info``: what ``ros2 bag info`` tells about a recording, in its layout, plus the run's metadata."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from implant_recording.reader import Recording


def info(recording: Recording) -> dict[str, Any]:
    """What ``ros2 bag info`` tells (file, size, duration, start and end, counts, compression, topics with their
    type and serialization format), plus the run's metadata and any damage."""
    times = [m.log_time for m in recording.messages]
    counts = recording.counts()
    topics = {}
    for m in recording.messages:
        if m.topic not in topics:
            topics[m.topic] = {"type": m.type_name, "count": counts[m.topic],
                               "serialization_format": m.channel.message_encoding}
    return {
        "file": str(recording.path),
        "size_bytes": recording.path.stat().st_size,
        "storage": "mcap",
        "messages": len(recording.messages),
        "duration_s": (max(times) - min(times)) / 1e9 if times else 0.0,
        "start_ns": min(times) if times else None,
        "end_ns": max(times) if times else None,
        "compression": recording.compression or ["unknown (no summary)"],
        "topics": dict(sorted(topics.items())),
        "run": recording.run_metadata(),
        "damage": recording.damage,
    }


def _human_size(size: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.1f} {unit}" if unit != "B" else f"{int(size)} B"
        size /= 1024
    raise AssertionError("unreachable")


def _human_time(ns: int | None) -> str:
    if ns is None:
        return "-"
    stamp = datetime.fromtimestamp(ns / 1e9, tz=UTC)
    return f"{stamp:%b %d %Y %H:%M:%S}.{ns % 1_000_000_000 // 1_000_000:03d} UTC ({ns / 1e9:.9f})"


def format_info(summary: dict[str, Any]) -> str:
    """``implant-bag info``'s table, laid out as ``ros2 bag info``'s."""
    rows = [("Files", Path(summary["file"]).name), ("Bag size", _human_size(summary["size_bytes"])),
            ("Storage id", summary["storage"]), ("Duration", f"{summary['duration_s']:.3f}s"),
            ("Start", _human_time(summary["start_ns"])), ("End", _human_time(summary["end_ns"])),
            ("Messages", str(summary["messages"])), ("Compression", ", ".join(summary["compression"]))]
    width = max(len(name) for name, _ in rows + [("Topic information", "")]) + 2
    lines = [f"{name + ':':<{width}}{value}" for name, value in rows]
    topic_width = max((len(t) for t in summary["topics"]), default=0)
    type_width = max((len(t["type"]) for t in summary["topics"].values()), default=0)
    count_width = max((len(str(t["count"])) for t in summary["topics"].values()), default=0)
    for i, (topic, t) in enumerate(summary["topics"].items()):
        label = "Topic information:" if i == 0 else ""
        lines.append(f"{label:<{width}}Topic: {topic:<{topic_width}} | Type: {t['type']:<{type_width}} | "
                     f"Count: {t['count']:>{count_width}} | Serialization Format: {t['serialization_format']}")
    if not summary["topics"]:
        lines.append(f"{'Topic information:':<{width}}(none)")
    for i, (key, value) in enumerate(summary["run"].items()):
        label = "Run:" if i == 0 else ""
        text = value if isinstance(value, str) else json.dumps(value)
        lines.append(f"{label:<{width}}{key}: {text}")
    if summary["damage"]:
        lines.append(f"{'Damage:':<{width}}{summary['damage']}")
    return "\n".join(lines)
