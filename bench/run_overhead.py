"""What ROS adds to a lockstep step of the whole stack, by how its nodes share processes (``composition``).

    .venv/bin/python bench/run_overhead.py [--envs HalfCheetah Hopper] [--steps 1000] [--repeats 3]
                                           [--method policy] [--out results/transport/run_overhead]

Each run is the user's command, ``implant-run`` (lockstep, motor noise 0.1, recorded), with ``composition`` none (a
process per node) or loop (simulator, perturbation and planner in one process) and the markers on or off, the four
set-ups interleaved ``--repeats`` times so that the machine's drift hits all alike. Time per step comes from the
run's own report (simulated time over wall time within episodes, read back from the recording); ``direct`` is the
same policy and episode through implant_core alone (no ROS), so the difference is what the stack adds per step.
The last column is the median per-repeat ratio loop / none of that overhead.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import names  # noqa: E402
from implant_eval.episode import run_episode  # noqa: E402

from implant_bringup.run_config import RunConfig  # noqa: E402
from implant_core.bundle import ModelBundle  # noqa: E402
from implant_core.envs import Environment  # noqa: E402
from implant_core.perturbations import PerturbationConfig  # noqa: E402

COMPOSITIONS = ("none", "loop")
MARKERS = (True, False)
SIGMA = 0.1


def through_stack(env: str, method: str, steps: int, composition: str, markers: bool, folder: Path) -> float:
    """Wall milliseconds per step of one recorded ``implant-run`` episode."""
    command = [sys.executable, "-m", "implant_bringup.launcher", "--env", env, "--method", method,
               "--perturbation", "motor", "--sigma", str(SIGMA), "--steps", str(steps), "--no-progress",
               "--output", str(folder), "--set", f"composition={composition}",
               "--set", f"markers={str(markers).lower()}"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    if done.returncode:
        raise RuntimeError(f"{' '.join(command)} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    report = json.loads((folder / "report" / "report.json").read_text())
    return Environment(env).dt * 1e3 / report["timing"]["achieved_real_time_factor"]


def direct(env: str, method: str, steps: int) -> float:
    """Wall milliseconds per step of the same episode through implant_core alone."""
    bundle = ModelBundle.load(RunConfig(environment=env, method=method).resolved().bundle)
    start = time.perf_counter()
    result = run_episode(bundle, method, PerturbationConfig("motor", SIGMA, seed=0), seed=0, max_steps=steps)
    return (time.perf_counter() - start) * 1e3 / result.length


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", type=names.environment, default=["HalfCheetah", "Hopper"])
    parser.add_argument("--method", type=names.method, default="policy")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", help="also write <out>.md and <out>.json")
    args = parser.parse_args()
    header = (f"{'env':<12}{'markers':>8}{'direct':>9}{'none':>9}{'loop':>9}{'overhead none':>15}"
              f"{'overhead loop':>15}{'loop / none':>13}")
    lines, rows = [header], []
    print(header, flush=True)
    with tempfile.TemporaryDirectory(prefix="run-overhead-") as scratch:
        for env in args.envs:
            per_step = {(c, m): [] for c in COMPOSITIONS for m in MARKERS}
            plain = []
            for repeat in range(args.repeats):
                plain.append(direct(env, args.method, args.steps))
                for composition in COMPOSITIONS:
                    for markers in MARKERS:
                        folder = Path(scratch) / f"{env}-{composition}-{markers}-{repeat}"
                        per_step[composition, markers].append(
                            through_stack(env, args.method, args.steps, composition, markers, folder))
            for markers in MARKERS:
                none, loop = per_step["none", markers], per_step["loop", markers]
                over_none = [n - d for n, d in zip(none, plain)]
                over_loop = [lo - d for lo, d in zip(loop, plain)]
                row = {"env": env, "markers": markers, "method": args.method, "steps": args.steps,
                       "direct_ms": statistics.median(plain), "none_ms": statistics.median(none),
                       "loop_ms": statistics.median(loop), "overhead_none_ms": statistics.median(over_none),
                       "overhead_loop_ms": statistics.median(over_loop),
                       "loop_over_none": statistics.median(lo / n for lo, n in zip(over_loop, over_none)),
                       "runs_ms": {"direct": plain, "none": none, "loop": loop}}
                rows.append(row)
                line = (f"{env:<12}{'on' if markers else 'off':>8}{row['direct_ms']:>9.3f}{row['none_ms']:>9.3f}"
                        f"{row['loop_ms']:>9.3f}{row['overhead_none_ms']:>15.3f}{row['overhead_loop_ms']:>15.3f}"
                        f"{row['loop_over_none']:>13.0%}")
                lines.append(line)
                print(line, flush=True)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        command = " ".join(["bench/run_overhead.py", *sys.argv[1:]])
        out.with_suffix(".md").write_text(f"`{command}` (ms per lockstep step, medians of {args.repeats} repeats)\n\n"
                                          "```\n" + "\n".join(lines) + "\n```\n")
        out.with_suffix(".json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
