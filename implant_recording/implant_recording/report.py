"""``implant-bag report``: per-episode returns, planning latency, injected noise and timing, with plots."""

from __future__ import annotations

import csv
import json
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from implant_recording.reader import Recording
from implant_ros import topics


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def report(recording: Recording) -> dict[str, Any]:
    """Per-episode return and length, planning latency and deadline misses, chosen candidates, injected noise."""
    episodes: dict[int, dict[str, Any]] = {}
    timing = _TimingStats()
    for raw, msg in recording.decoded_relative(topics.EPISODE_STEP):
        if not (msg.reason == "reset" and msg.step == 0):
            timing.step(raw.log_time, _stamp(msg), msg.episode, msg.action_age, msg.action_lag)
        # "incomplete" until the episode's last step says how it ended: the recording may stop during one (Ctrl-C;
        # a simulator without an episodes limit steps into the next auto-reset episode before it is paused).
        e = episodes.setdefault(msg.episode, {"episode": msg.episode, "seed": msg.seed, "return": 0.0,
                                              "length": 0, "end": "incomplete"})
        if msg.reason == "reset" and msg.step == 0:
            continue
        e["return"], e["length"] = float(msg.episode_return), int(msg.step)
        if msg.terminated or msg.truncated:
            e["end"] = msg.reason
    latencies, misses, chosen, methods = [], 0, Counter(), set()
    for _, msg in recording.decoded_relative(topics.PLANNER_DIAGNOSTICS):
        latencies.append(msg.planning_time_ms)
        timing.decision(msg)
        misses += int(not msg.deadline_met)
        methods.add(msg.method)
        if msg.chosen_index >= 0:
            chosen[int(msg.chosen_index)] += 1
    noise_by_kind: dict[str, list[float]] = defaultdict(list)
    for _, msg in recording.decoded_relative(topics.APPLIED_PERTURBATION):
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
        # Per episode: it starts with the initial hold (zeros) until its first stamped action arrives, after which a
        # step without a planned action is a gap; and its clock starts again at zero, so the achieved rate is
        # simulated time over wall time within episodes.
        episodes = np.asarray(self.episodes)
        stamps, log_times = np.asarray(self.stamps), np.asarray(self.log_times)
        gaps = simulated = wall = 0
        for episode in np.unique(episodes):
            mine = episodes == episode
            held = planned[mine]
            if held.any():
                gaps += int((~held[int(np.argmax(held)):]).sum())
            if mine.sum() > 1:
                simulated += int(stamps[mine][-1] - stamps[mine][0])
                wall += int(log_times[mine][-1] - log_times[mine][0])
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
        if simulated > 0 and wall > 0:
            out["achieved_real_time_factor"] = simulated / wall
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
    for _, msg in recording.decoded_relative(topics.DIAGNOSTICS):
        for status in msg.status:
            if status.name == "implant_sim":
                last = {kv.key: kv.value for kv in status.values}
    return last


def write_report(recording: Recording, out_dir: Path, videos: bool = True) -> dict[str, Any]:
    """``report.json``, ``episodes.csv``, the PNG plots, a short GIF of the best and the worst episode (the
    last steps of each: where a fall happens) and ``report.md`` showing them all, into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    result = report(recording)
    with (out_dir / "episodes.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["episode", "seed", "return", "length", "end"])
        writer.writeheader()
        writer.writerows(result["episodes"])
    result["plots"] = [str(p) for p in _plots(recording, result, out_dir)]
    result["videos"] = {k: str(v) for k, v in _videos(recording, result, out_dir).items()} if videos else {}
    (out_dir / "report.json").write_text(json.dumps(result, indent=2) + "\n")
    (out_dir / "report.md").write_text(_markdown(result, out_dir))
    return result


VIDEO_STEPS, VIDEO_EVERY = 120, 3  # the last 120 steps of an episode, every third: 40 frames


def _videos(recording: Recording, result: dict[str, Any], out_dir: Path) -> dict[str, Path]:
    """best.gif and worst.gif (one episode.gif when there is one episode); none without joint states."""
    from implant_recording.render import RenderError, render

    episodes = [e for e in result["episodes"] if e["length"] > 0]
    if not episodes:
        return {}
    best, worst = max(episodes, key=lambda e: e["return"]), min(episodes, key=lambda e: e["return"])
    chosen = {"episode": best} if best is worst else {"best": best, "worst": worst}
    written = {}
    for name, episode in chosen.items():
        path = out_dir / f"{name}.gif"
        try:
            frames = _episode_frames_range(recording, episode["episode"])
            if frames is None:
                continue
            start_s, end_s = frames
            render(recording, path, start_s=start_s, end_s=end_s, every=VIDEO_EVERY, episode=episode["episode"],
                   progress=False, dpi=60)
        except RenderError:
            continue
        written[name] = path
        result.setdefault("video_lengths", {})[name] = episode["length"]
    return written


def _episode_frames_range(recording: Recording, episode: int) -> tuple[float, float] | None:
    """The sim-time window (from the first state) of an episode's last VIDEO_STEPS steps."""
    first, last_stamps = None, []
    for _, msg in recording.decoded_relative(topics.JOINT_STATES):
        first = _stamp(msg) if first is None else first
        break
    for _, msg in recording.decoded_relative(topics.EPISODE_STEP):
        if msg.episode == episode:
            last_stamps.append(_stamp(msg))
    if first is None or not last_stamps:
        return None
    period = (last_stamps[-1] - last_stamps[0]) / max(len(last_stamps) - 1, 1)
    end = (last_stamps[-1] - first) / 1e9
    return max(0.0, end - VIDEO_STEPS * period / 1e9), end


def _markdown(result: dict[str, Any], out_dir: Path) -> str:
    run = result.get("run", {})
    lines = [f"# Run report: {Path(result['file']).name}", "",
             f"{run.get('environment', '?')} / {run.get('method', '?')} / {run.get('perturbation_kind', '?')} "
             f"{run.get('perturbation_sigma', '')} / {run.get('mode', '?')}", "",
             "| episode | seed | return | length | end |", "|---|---|---|---|---|"]
    # An episode after an automatic reset continues the previous one's generator: it has no seed of its own (-1).
    lines += [f"| {e['episode']} | {e['seed'] if e['seed'] >= 0 else 'continued'} | {e['return']:.1f} | "
              f"{e['length']} | {e['end']} |" for e in result["episodes"]]
    for name, path in result.get("videos", {}).items():
        length = result.get("video_lengths", {}).get(name, VIDEO_STEPS + 1)
        what = f"{VIDEO_STEPS} last steps" if length > VIDEO_STEPS else f"all {length} steps"
        lines += ["", f"## {name} ({what})", "", f"![{name}]({Path(path).name})"]
    for path in result.get("plots", []):
        lines += ["", f"![{Path(path).stem}]({Path(path).name})"]
    return "\n".join(lines) + "\n"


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

    states = list(recording.decoded_relative(topics.JOINT_STATES))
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

    planned = {_stamp(m): list(m.chosen_action) for _, m in recording.decoded_relative(topics.PLANNER_DIAGNOSTICS)}
    executed = {_stamp(m): list(m.applied_action) for _, m in recording.decoded_relative(topics.APPLIED_PERTURBATION)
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

    latencies = [m.planning_time_ms for _, m in recording.decoded_relative(topics.PLANNER_DIAGNOSTICS)]
    if latencies:
        fig, ax = plt.subplots(figsize=(6, 3.2))
        ax.plot(latencies, linewidth=0.8)
        ax.set_xlabel("decision")
        ax.set_ylabel("planning time [ms]")
        ax.set_title("planning latency")
        save(fig, "planning_latency.png")
    return written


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
    reached, horizon = timing.get("horizon_reached"), result["run"].get("H")
    if reached and result["run"].get("mode") == "realtime":
        decisions = result["planning"]["decisions"]
        lines.append(f"horizon reached: p50 {reached['p50']:.0f}, mean {reached['mean']:.1f} of H={horizon}; "
                     f"{result['planning']['deadline_misses']} of {decisions} decisions missed their deadline")
    return "\n".join(lines)
