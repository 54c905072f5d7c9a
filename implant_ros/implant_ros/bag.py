"""Replay and analysis of recorded runs: ``implant-bag info | report | play``.

Reading uses the mcap library and mcap-ros2-support's decoder (no rclpy needed for ``info`` and ``report``).
A truncated or damaged file (a killed recorder, a cut download) is read up to the damage, with a message saying
what was lost; a file that is not a ROS 2 MCAP gets a clear error.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from implant_ros.bag_writer import RUN_METADATA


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


# ---------------------------------------------------------------------------------------------------- info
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


# -------------------------------------------------------------------------------------------------- report
def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def report(recording: Recording) -> dict[str, Any]:
    """Per-episode return and length, planning latency and deadline misses, chosen candidates, injected noise."""
    episodes: dict[int, dict[str, Any]] = {}
    timing = _TimingStats()
    for raw, msg in recording.decoded("/sim/episode_step"):
        if not (msg.reason == "reset" and msg.step == 0):
            timing.step(raw.log_time, _stamp(msg), msg.episode, msg.action_age, msg.action_lag)
        # "incomplete" until the episode's last step says how it ended: the recording may stop during one (a
        # lockstep run records the first step of the auto-reset episode before the pause; Ctrl-C stops any).
        e = episodes.setdefault(msg.episode, {"episode": msg.episode, "seed": msg.seed, "return": 0.0,
                                              "length": 0, "end": "incomplete"})
        if msg.reason == "reset" and msg.step == 0:
            continue
        e["return"], e["length"] = float(msg.episode_return), int(msg.step)
        if msg.terminated or msg.truncated:
            e["end"] = msg.reason
    latencies, misses, chosen, methods = [], 0, Counter(), set()
    for _, msg in recording.decoded("/planner/diagnostics"):
        latencies.append(msg.planning_time_ms)
        timing.decision(msg)
        misses += int(not msg.deadline_met)
        methods.add(msg.method)
        if msg.chosen_index >= 0:
            chosen[int(msg.chosen_index)] += 1
    noise_by_kind: dict[str, list[float]] = defaultdict(list)
    for _, msg in recording.decoded("/perturbation/applied"):
        if msg.kind in ("motor", "transition"):
            noise_by_kind[msg.kind].extend(msg.noise)
    lat = np.asarray(latencies)
    return {
        "file": str(recording.path),
        "run": recording.run_metadata(),
        "damage": recording.damage,
        # An episode announced by a reset but never stepped (the run ended there) is not an episode.
        "episodes": [episodes[k] for k in sorted(episodes) if episodes[k]["length"] > 0],
        "planning": {
            "methods": sorted(methods), "decisions": len(lat),
            "latency_ms": {"p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95)),
                           "max": float(lat.max()), "mean": float(lat.mean())} if len(lat) else {},
            "deadline_misses": misses,
            "chosen_index_histogram": {str(k): v for k, v in sorted(chosen.items())},
        },
        "injected_noise": {k: {"count": len(v), "mean": float(np.mean(v)), "std": float(np.std(v))}
                           for k, v in noise_by_kind.items()},
        "timing": timing.summary(_last_sim_diagnostics(recording)),
    }


@dataclass
class _TimingStats:
    """How the actions met the steps: ages and lags of the applied actions, horizons, the achieved rate."""

    ages: list[int] = field(default_factory=list)
    lags: list[int] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)
    log_times: list[int] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)
    horizons: list[int] = field(default_factory=list)
    compensated: list[int] = field(default_factory=list)
    warm: int = 0

    def step(self, log_time: int, stamp: int, episode: int, age: int, lag: int) -> None:
        self.episodes.append(int(episode))
        self.log_times.append(log_time)
        self.stamps.append(stamp)
        self.ages.append(int(age))
        self.lags.append(int(lag))

    def decision(self, msg) -> None:
        if msg.budget:
            self.horizons.append(int(msg.horizon_reached))
        self.compensated.append(int(msg.compensated_steps))
        self.warm += int(msg.warm_started)

    def summary(self, sim_diagnostics: dict[str, str]) -> dict[str, Any]:
        ages, lags = np.asarray(self.ages), np.asarray(self.lags)
        planned = ages >= 0
        # Each episode starts with the initial hold (zeros) until its first stamped action arrives; after that,
        # a step without a planned action is a gap.
        episodes = np.asarray(self.episodes)
        gaps = 0
        for episode in np.unique(episodes):
            mine = planned[episodes == episode]
            if mine.any():
                gaps += int((~mine[int(np.argmax(mine)):]).sum())
        out: dict[str, Any] = {
            "steps": len(ages),
            "steps_with_a_planned_action": int(planned.sum()),
            "steps_without_after_the_first_decision": gaps,
            "action_age": _percentiles(ages[planned]),
            "share_computed_for_this_or_the_previous_step": float(np.mean((lags[planned] >= 0)
                                                                          & (lags[planned] <= 1)))
            if planned.any() else 0.0,
            "horizon_reached": _percentiles(np.asarray(self.horizons)),
            "compensated_steps": _percentiles(np.asarray(self.compensated)),
            "warm_started_decisions": self.warm,
        }
        if len(self.stamps) > 1 and self.log_times[-1] > self.log_times[0]:
            out["achieved_real_time_factor"] = (self.stamps[-1] - self.stamps[0]) / (self.log_times[-1]
                                                                                     - self.log_times[0])
        for key in ("missed_ticks", "late_actions", "dropped_commands", "initial_hold_steps", "late_perturbations"):
            if key in sim_diagnostics:
                out[key] = int(sim_diagnostics[key])
        return out


def _percentiles(values: np.ndarray) -> dict[str, float]:
    if not len(values):
        return {}
    return {"p50": float(np.percentile(values, 50)), "p95": float(np.percentile(values, 95)),
            "max": float(values.max()), "mean": float(values.mean())}


def _last_sim_diagnostics(recording: Recording) -> dict[str, str]:
    last: dict[str, str] = {}
    for _, msg in recording.decoded("/diagnostics"):
        for status in msg.status:
            if status.name == "implant_sim":
                last = {kv.key: kv.value for kv in status.values}
    return last


def write_report(recording: Recording, out_dir: Path) -> dict[str, Any]:
    """``report.json``, ``episodes.csv`` and the PNG plots into ``out_dir``; returns the report."""
    out_dir.mkdir(parents=True, exist_ok=True)
    result = report(recording)
    (out_dir / "report.json").write_text(json.dumps(result, indent=2) + "\n")
    with (out_dir / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["episode", "seed", "return", "length", "end"])
        writer.writeheader()
        writer.writerows(result["episodes"])
    result["plots"] = [str(p) for p in _plots(recording, result, out_dir)]
    return result


def _plots(recording: Recording, result: dict[str, Any], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)
        written.append(out_dir / name)

    episodes = result["episodes"]
    if episodes:
        fig, ax = plt.subplots(figsize=(6, 3.2))
        ax.bar([e["episode"] for e in episodes], [e["return"] for e in episodes])
        ax.set_xlabel("episode")
        ax.set_ylabel("true return")
        ax.set_title("return per episode")
        save(fig, "returns.png")

    states = list(recording.decoded("/joint_states"))
    if states:
        t0 = _stamp(states[0][1])
        times = np.array([(_stamp(m) - t0) / 1e9 for _, m in states])
        positions = np.array([list(m.position) for _, m in states])
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for j, name in enumerate(states[0][1].name):
            ax.plot(times, positions[:, j], label=name, linewidth=0.8)
        ax.set_xlabel("sim time [s]")
        ax.set_ylabel("joint position")
        ax.legend(fontsize=7, ncol=3)
        ax.set_title("joint positions")
        save(fig, "joint_positions.png")

    planned = {_stamp(m): list(m.chosen_action) for _, m in recording.decoded("/planner/diagnostics")}
    executed = {_stamp(m): list(m.applied_action) for _, m in recording.decoded("/perturbation/applied")
                if len(m.applied_action)}
    common = sorted(set(planned) & set(executed))
    if common:
        p, e = np.array([planned[s] for s in common]), np.array([executed[s] for s in common])
        t = (np.array(common) - common[0]) / 1e9
        dims = p.shape[1]
        fig, axes = plt.subplots(dims, 1, figsize=(7, 1.6 * dims), sharex=True, squeeze=False)
        for d in range(dims):
            axes[d, 0].plot(t, p[:, d], label="planned", linewidth=0.8)
            axes[d, 0].plot(t, e[:, d], label="executed", linewidth=0.8, alpha=0.7)
            axes[d, 0].set_ylabel(f"a[{d}]")
        axes[0, 0].legend(fontsize=7)
        axes[-1, 0].set_xlabel("sim time [s]")
        axes[0, 0].set_title("planned versus executed action")
        save(fig, "actions.png")

    latencies = [m.planning_time_ms for _, m in recording.decoded("/planner/diagnostics")]
    if latencies:
        fig, ax = plt.subplots(figsize=(6, 3.2))
        ax.plot(latencies, linewidth=0.8)
        ax.set_xlabel("decision")
        ax.set_ylabel("planning time [ms]")
        ax.set_title("planning latency")
        save(fig, "planning_latency.png")
    return written


# ---------------------------------------------------------------------------------------------------- play
def play(recording: Recording, rate: float = 1.0, loop: bool = False, topics: list[str] | None = None,
         node=None, stop=None, discovery_wait: float = 2.0) -> int:
    """Republish the recording's messages at their recorded timing (``rate`` x); returns messages sent.

    Waits up to ``discovery_wait`` seconds for every topic to have a subscriber first, so the start of the
    recording is not published into the void.
    """
    from implant_ros.interfaces import message_class
    from implant_ros.qos import LOOP_QOS

    if rate <= 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    selected = [m for m in recording.messages if not topics or m.topic in topics]
    publishers = {}
    for m in selected:
        if m.topic not in publishers:
            publishers[m.topic] = node.create_publisher(message_class(m.type_name), m.topic, LOOP_QOS)
    deadline = time.monotonic() + discovery_wait
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in publishers.values()):
        time.sleep(0.02)
    sent = 0
    while selected:
        start_wall, start_log = time.monotonic(), selected[0].log_time
        for m in selected:
            if stop is not None and stop():
                return sent
            delay = (m.log_time - start_log) / 1e9 / rate - (time.monotonic() - start_wall)
            if delay > 0:
                time.sleep(delay)
            publishers[m.topic].publish(m.data)
            sent += 1
        if not loop:
            break
    return sent


# ----------------------------------------------------------------------------------------------------- CLI
def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except BrokenPipeError:  # `implant-bag info ... | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1


def _main(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(prog="implant-bag", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p_info = sub.add_parser("info", help="size, duration, topics, types, counts, run metadata (as ros2 bag info)")
    p_info.add_argument("bag")
    p_info.add_argument("--json", action="store_true", help="print the summary as JSON (for scripts)")
    p_report = sub.add_parser("report", help="returns, planning latency, noise statistics; JSON, CSV and PNG")
    p_report.add_argument("bag")
    p_report.add_argument("--out", help="output folder (default: <bag folder>/report)")
    p_play = sub.add_parser("play", help="republish onto ROS topics at recorded timing")
    p_play.add_argument("bag")
    p_play.add_argument("--rate", type=float, default=1.0)
    p_play.add_argument("--loop", action="store_true")
    p_play.add_argument("--topics", nargs="*", default=None)
    args = parser.parse_args(argv)
    try:
        recording = read_recording(args.bag)
    except BagError as error:
        print(f"implant-bag: {error}", file=sys.stderr)
        return 2
    if recording.damage:
        print(f"warning: {recording.damage}", file=sys.stderr)
    if args.command == "info":
        summary = info(recording)
        print(json.dumps(summary, indent=2) if args.json else format_info(summary))
        sys.stdout.flush()
    elif args.command == "report":
        out = Path(args.out) if args.out else recording.path.parent / "report"
        result = write_report(recording, out)
        print(format_report(result))
        print(f"report written to {out}")
    else:
        import rclpy

        from implant_ros.runner import ensure_localhost_discovery

        ensure_localhost_discovery()
        rclpy.init()
        node = rclpy.create_node("implant_bag_play")
        try:
            print(f"played {play(recording, args.rate, args.loop, args.topics, node)} messages")
        except KeyboardInterrupt:
            pass
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    return 0


def format_report(result: dict[str, Any]) -> str:
    """A short human summary of a report."""
    lines = []
    for e in result["episodes"]:
        lines.append(f"episode {e['episode']}: return {e['return']:.1f} over {e['length']} steps ({e['end']})")
    lat = result["planning"].get("latency_ms")
    if lat:
        lines.append(f"planning ({', '.join(result['planning']['methods'])}): {result['planning']['decisions']} "
                     f"decisions, latency p50 {lat['p50']:.1f} ms, p95 {lat['p95']:.1f} ms, max {lat['max']:.1f} ms,"
                     f" {result['planning']['deadline_misses']} deadline misses")
    for kind, stats in result["injected_noise"].items():
        lines.append(f"{kind} noise: {stats['count']} draws, mean {stats['mean']:.4f}, std {stats['std']:.4f}")
    timing = result.get("timing", {})
    if timing.get("action_age") and result["run"].get("mode") == "realtime":
        age = timing["action_age"]
        rtf = timing.get("achieved_real_time_factor")
        lines.append(f"real time: action age p50 {age['p50']:.0f}, p95 {age['p95']:.0f} steps; "
                     f"{timing['share_computed_for_this_or_the_previous_step']:.1%} of the actions computed for "
                     f"their step or the one before; {timing['steps_without_after_the_first_decision']} steps "
                     f"without a planned action after the first decision"
                     + (f"; achieved real-time factor {rtf:.3f}" if rtf else "")
                     + (f"; {timing['missed_ticks']} missed ticks" if "missed_ticks" in timing else ""))
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
