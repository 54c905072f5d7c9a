"""What the live view costs: the stack with the Foxglove bridge on (one viewer subscribed to every channel) versus
off, alternated (off, on, off, on, ...) so that the machine's drift hits both alike.

Lockstep: a recorded Hopper IMPLANT run (B=20, H=50, markers on) in one process (InProcessStack), as
bench/markers_bench.py measures; per run the wall time per step and the planner's planning time, and the ratio
on/off of each (target: at most 5 % added to a step). Real time (``--realtime-pairs``): ``implant-run --mode
realtime`` on Hopper, motor 0.2, as bench/realtime_bench.py runs it; per run the loop's figures from its recording
(on-time share, action age p50/p95, missed simulator ticks), which should not move. The viewer is a separate
process speaking the Foxglove WebSocket protocol (this file with ``--viewer URL``: subscribes to everything,
reads and counts every message); each run waits for it (``wait_for_viewer``) so that it watches the whole run.

    .venv/bin/python bench/foxglove_bench.py                      # 3 lockstep pairs of 300 steps, 2 real-time pairs
    .venv/bin/python bench/foxglove_bench.py --pairs 1 --steps 100 --realtime-pairs 0

Writes results/foxglove/foxglove.{json,md}. Run it on an idle machine: it measures time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------------------ the viewer
def viewer(url: str, retry_s: float = 120.0) -> None:
    """Watch ``url`` until SIGTERM: subscribe to every channel advertised, read every message; print the counts."""
    from websockets.asyncio.client import connect

    counts = {"messages": 0, "bytes": 0, "channels": 0}
    stop = asyncio.Event()

    async def watch() -> None:
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
        deadline = time.monotonic() + retry_s
        while True:
            try:
                ws = await connect(url, subprotocols=["foxglove.websocket.v1"], max_size=None)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        next_id = 0

        async def read() -> None:
            nonlocal next_id
            async for frame in ws:
                if isinstance(frame, bytes):
                    counts["messages"] += 1
                    counts["bytes"] += len(frame)
                    continue
                message = json.loads(frame)
                if message["op"] == "advertise":
                    subscriptions = [{"id": next_id + n, "channelId": c["id"]} for n, c in
                                     enumerate(message["channels"])]
                    next_id += len(subscriptions)
                    counts["channels"] += len(subscriptions)
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

        reader = asyncio.create_task(read())
        await asyncio.wait([reader, asyncio.create_task(stop.wait())], return_when=asyncio.FIRST_COMPLETED)
        reader.cancel()
        await ws.close()

    asyncio.run(watch())
    print(json.dumps(counts), flush=True)


def start_viewer(port: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--viewer", f"ws://127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, text=True)


def stop_viewer(process: subprocess.Popen) -> dict:
    process.send_signal(signal.SIGTERM)
    out, _ = process.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


# ------------------------------------------------------------------------------------------------ the runs
def lockstep_run(watched: bool, steps: int, folder: Path, domain_id: int) -> dict:
    from implant_bringup.run_config import RunConfig
    from implant_bringup.stack import InProcessStack
    from implant_recording.reader import read_recording

    port = free_port()
    live = {"foxglove": True, "wait_for_viewer": True, "nodes": {"bridge": {"port": port}}} if watched else {}
    config = RunConfig(environment="Hopper", method="implant", max_episode_steps=steps, output=str(folder), seed=3,
                       **live)
    client = start_viewer(port) if watched else None
    with InProcessStack(config, domain_id=domain_id) as stack:
        start = time.perf_counter()
        result = stack.run_episodes(1)[0]
        wall = time.perf_counter() - start
        bridge = stack.nodes["bridge"].diagnostics()[1] if watched else {}
        seen = stop_viewer(client) if client else {}
    recording = read_recording(folder / "run.mcap")
    planning = [m.planning_time_ms for _, m in recording.decoded("/planner/diagnostics")]
    return {"bridge": watched, "steps": result.length, "return": result.episode_return,
            "step_ms": 1e3 * wall / max(result.length, 1), "planning_ms": float(np.mean(planning)),
            "viewer_messages": seen.get("messages", 0), "viewer_mb": seen.get("bytes", 0) / 1e6,
            "dropped": bridge.get("messages_dropped", 0)}


def realtime_run(watched: bool, folder: Path, seed: int, domain_id: int) -> dict:
    sys.path.insert(0, str(ROOT / "bench"))
    from realtime_bench import realtime_run as run

    port = free_port()
    client = start_viewer(port) if watched else None
    extra = ["foxglove=true", "wait_for_viewer=true", f"bridge.port={port}"] if watched else []
    row = run(folder / ("on" if watched else "off"), "Hopper", "implant", "motor", 0.2, seed, domain_id, extra=extra)
    seen = stop_viewer(client) if client else {}
    return {"bridge": watched, "seed": seed, **{k: row[k] for k in ("return", "length", "on_time_share", "age_p50",
                                                                     "age_p95", "missed_ticks", "steal_pct")},
            "viewer_messages": seen.get("messages", 0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=3, help="lockstep off/on pairs")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--realtime-pairs", type=int, default=2, help="real-time off/on pairs (seeds 0, 1, ...)")
    parser.add_argument("--out", default=str(ROOT / "results" / "foxglove"))
    parser.add_argument("--viewer", metavar="URL", help=argparse.SUPPRESS)  # the viewer process
    args = parser.parse_args()
    if args.viewer:
        viewer(args.viewer)
        return
    if args.pairs < 1 or args.realtime_pairs < 0:
        parser.error("--pairs must be at least 1 and --realtime-pairs at least 0")
    from implant_ros.domain import reserve_domain_id

    domain_id = reserve_domain_id()
    rows, realtime_rows = [], []
    with tempfile.TemporaryDirectory() as scratch:
        for pair in range(args.pairs):
            for watched in (False, True):
                row = lockstep_run(watched, args.steps, Path(scratch) / f"{pair}-{watched}", domain_id)
                rows.append(row)
                print(f"lockstep, bridge {'on ' if watched else 'off'}: {row['step_ms']:.2f} ms/step, planning "
                      f"{row['planning_ms']:.2f} ms, return {row['return']:.1f}, viewer got "
                      f"{row['viewer_messages']} messages ({row['viewer_mb']:.1f} MB), dropped {row['dropped']}",
                      flush=True)
        # A domain of their own: the lockstep stacks' nodes (gone) may linger a while in this one's DDS graph.
        realtime_domain_id = reserve_domain_id()
        for pair in range(args.realtime_pairs):
            for watched in (False, True):
                row = realtime_run(watched, Path(scratch) / f"rt{pair}", pair, realtime_domain_id)
                realtime_rows.append(row)
                print(f"real time seed {pair}, bridge {'on ' if watched else 'off'}: on time "
                      f"{row['on_time_share']:.1%}, age p50/p95 {row['age_p50']:.1f}/{row['age_p95']:.1f}, "
                      f"missed ticks {row['missed_ticks']}, return {row['return']:.0f}, steal "
                      f"{row['steal_pct']:.1f} %, viewer got {row['viewer_messages']} messages", flush=True)
    on, off = [r for r in rows if r["bridge"]], [r for r in rows if not r["bridge"]]
    step_ratio = float(np.mean([r["step_ms"] for r in on]) / np.mean([r["step_ms"] for r in off]))
    planning_ratio = float(np.mean([r["planning_ms"] for r in on]) / np.mean([r["planning_ms"] for r in off]))
    # Each pair's own ratio too: one pair that a burst of other work hit shows as such, not as a mean that moved.
    pair_ratios = [on[i]["step_ms"] / off[i]["step_ms"] for i in range(len(on))]
    same = len({r["return"] for r in rows}) == 1
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    command = (f"bench/foxglove_bench.py --pairs {args.pairs} --steps {args.steps} "
               f"--realtime-pairs {args.realtime_pairs}")
    summary = {"command": command, "commit": commit, "machine": f"{platform.machine()}, {os.cpu_count()} cores",
               "lockstep": rows, "realtime": realtime_rows, "step_time_ratio_on_over_off": step_ratio,
               "planning_time_ratio_on_over_off": planning_ratio, "step_time_ratio_per_pair": pair_ratios,
               "step_time_ratio_median_of_pairs": float(np.median(pair_ratios)), "lockstep_returns_identical": same}
    print(f"lockstep step time on/off {step_ratio:.3f} ({100 * (step_ratio - 1):+.1f} %; per pair "
          f"{', '.join(f'{r:.3f}' for r in pair_ratios)}, median {np.median(pair_ratios):.3f}), planning time on/off "
          f"{planning_ratio:.3f}; returns identical with and without the bridge: {same}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "foxglove.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [f"# The live view on versus off ({command}, commit {commit}, {summary['machine']})", "",
             "Lockstep Hopper IMPLANT (B=20, H=50, markers on, recorded), one viewer subscribed to every channel:", "",
             "| bridge | ms/step | planning ms | return | viewer messages | viewer MB | dropped |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {'on' if r['bridge'] else 'off'} | {r['step_ms']:.2f} | {r['planning_ms']:.2f} | {r['return']:.1f} | "
              f"{r['viewer_messages']} | {r['viewer_mb']:.1f} | {r['dropped']} |" for r in rows]
    lines += ["", f"Step time on/off: **{step_ratio:.3f}** ({100 * (step_ratio - 1):+.1f} %; per pair "
              f"{', '.join(f'{r:.3f}' for r in pair_ratios)}, median {np.median(pair_ratios):.3f}); planning time "
              f"on/off: {planning_ratio:.3f} (the planner shares the two cores with the bridge and the viewer, and "
              f"the process with the bridge); returns identical: {same}."]
    if realtime_rows:
        lines += ["", "Real-time Hopper IMPLANT, motor 0.2 (`implant-run --mode realtime`):", "",
                  "| seed | bridge | on time | action age p50 / p95 | missed ticks | return | steal % | viewer msgs |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['seed']} | {'on' if r['bridge'] else 'off'} | {r['on_time_share']:.1%} | {r['age_p50']:.1f} / "
                  f"{r['age_p95']:.1f} | {r['missed_ticks']} | {r['return']:.0f} | {r['steal_pct']:.1f} | "
                  f"{r['viewer_messages']} |" for r in realtime_rows]
    (out / "foxglove.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
