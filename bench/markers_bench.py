"""What the markers cost: a recorded lockstep Hopper IMPLANT run (B=20, H=50) with the robot and candidate markers
on versus off, alternated in one process (off, on, off, on, ...), so that the machine's drift hits both alike.

Per run: wall time per lockstep step (the whole loop: simulator, perturbation, planner, recorder) and the
planner's mean planning time; the result is the ratio on/off of each (target: at most 5 % added to a step).

    .venv/bin/python bench/markers_bench.py                 # 3 pairs of 300 steps, writes results/markers/
    .venv/bin/python bench/markers_bench.py --pairs 1 --steps 100
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from implant_bringup.run_config import RunConfig  # noqa: E402
from implant_bringup.stack import InProcessStack  # noqa: E402
from implant_recording.reader import read_recording  # noqa: E402
from implant_ros.domain import reserve_domain_id  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def one_run(markers: bool, steps: int, folder: Path, domain_id: int) -> dict:
    config = RunConfig(environment="Hopper", method="implant", max_episode_steps=steps, markers=markers,
                       output=str(folder), seed=3)
    with InProcessStack(config, domain_id=domain_id) as stack:
        start = time.perf_counter()
        result = stack.run_episodes(1)[0]
        wall = time.perf_counter() - start
    recording = read_recording(folder / "run.mcap")
    planning = [m.planning_time_ms for _, m in recording.decoded("/planner/diagnostics")]
    counts = recording.counts()
    return {"markers": markers, "steps": result.length, "return": result.episode_return,
            "step_ms": 1e3 * wall / max(result.length, 1), "planning_ms": float(np.mean(planning)),
            "robot_marker_messages": counts.get("/sim/robot_markers", 0),
            "candidate_messages": counts.get("/planner/candidates", 0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--out", default=str(ROOT / "results" / "markers"))
    args = parser.parse_args()
    domain_id = reserve_domain_id()
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for pair in range(args.pairs):
            for markers in (False, True):
                row = one_run(markers, args.steps, Path(scratch) / f"{pair}-{markers}", domain_id)
                rows.append(row)
                print(f"markers {'on ' if markers else 'off'}: {row['step_ms']:.2f} ms/step, planning "
                      f"{row['planning_ms']:.2f} ms, return {row['return']:.1f}, {row['robot_marker_messages']} "
                      f"robot / {row['candidate_messages']} candidate marker messages", flush=True)
    on = [r for r in rows if r["markers"]]
    off = [r for r in rows if not r["markers"]]
    step_ratio = float(np.mean([r["step_ms"] for r in on]) / np.mean([r["step_ms"] for r in off]))
    planning_ratio = float(np.mean([r["planning_ms"] for r in on]) / np.mean([r["planning_ms"] for r in off]))
    same = len({r["return"] for r in rows}) == 1
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    summary = {"command": f"bench/markers_bench.py --pairs {args.pairs} --steps {args.steps}", "commit": commit,
               "machine": f"{platform.machine()}, {os.cpu_count()} cores", "rows": rows,
               "step_time_ratio_on_over_off": step_ratio, "planning_time_ratio_on_over_off": planning_ratio,
               "returns_identical": same}
    print(f"step time on/off {step_ratio:.3f} (+{100 * (step_ratio - 1):.1f} %), planning time on/off "
          f"{planning_ratio:.3f}; returns identical with and without markers: {same}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "markers.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [f"# Markers on versus off ({summary['command']}, commit {commit}, {summary['machine']})", "",
             "| markers | ms/step | planning ms | return | robot marker msgs | candidate msgs |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {'on' if r['markers'] else 'off'} | {r['step_ms']:.2f} | {r['planning_ms']:.2f} | "
              f"{r['return']:.1f} | {r['robot_marker_messages']} | {r['candidate_messages']} |" for r in rows]
    lines += ["", f"Step time on/off: **{step_ratio:.3f}** (+{100 * (step_ratio - 1):.1f} %); planning time on/off: "
              f"{planning_ratio:.3f}; returns identical: {same}."]
    (out / "markers.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
