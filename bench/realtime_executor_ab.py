"""Does the executor's lighter wait cost real-time IMPLANT anything? An alternated A/B of real-time runs.

    .venv/bin/python bench/realtime_executor_ab.py [--seeds 0 1 ... 9] [--rounds 2] [--arms lean no-cold previous]
                                                   [--out results/transport/realtime_executor_ab]

Every run is ``implant-run --mode realtime`` on Hopper, motor noise 0.2 (the real-time benchmark's headline cell,
as ``bench/realtime_bench.py`` starts it), with the node processes' executor chosen per arm:

- ``lean``: :class:`implant_ros.executor.LeanExecutor` as shipped (a busy loop leaves services and QoS events out
  of its waits except once every ``COLD_PERIOD_NS``);
- ``no-cold``: the same executor with that period 0 (every wait includes everything);
- ``previous``: the executor of commit ``PREVIOUS`` (before the lighter wait), read with ``git show``.

The arm reaches the node processes through a ``sitecustomize`` module on their ``PYTHONPATH`` that swaps the class
before the node's ``main`` imports it; nothing in the stack reads it. Runs alternate arm by arm within each seed and
the arms' order rotates, so drift of the machine spreads over all arms. Run it on an idle machine: it measures time.
Prints per arm the returns, the falls (episodes that ended before their 1000 steps: the hopper fell) and Fisher's
exact test of the falls between arms; ``--from-runs`` prints that again from a finished run's ``runs.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from math import comb
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from realtime_bench import ROOT, realtime_run  # noqa: E402

from implant_core.envs import ENV_SPECS  # noqa: E402
from implant_ros.domain import reserve_domain_id  # noqa: E402

PREVIOUS = "b225287"

SITECUSTOMIZE = {
    "lean": "",
    "no-cold": "import implant_ros.executor as e\ne.LeanExecutor.COLD_PERIOD_NS = 0\n",
    "previous": ("import importlib.util, sys, implant_ros.executor as e\n"
                 "spec = importlib.util.spec_from_file_location('previous_executor', {path!r})\n"
                 "m = sys.modules['previous_executor'] = importlib.util.module_from_spec(spec)\n"
                 "spec.loader.exec_module(m)\n"
                 "e.LeanExecutor = m.LeanExecutor\n"),
}


def arm_environment(arm: str, workdir: Path) -> dict[str, str]:
    """The environment variables that make the node processes of ``implant-run`` use the executor of ``arm``."""
    folder = workdir / arm
    folder.mkdir(parents=True, exist_ok=True)
    code = SITECUSTOMIZE[arm]
    if arm == "previous":
        source = subprocess.run(["git", "show", f"{PREVIOUS}:implant_ros/implant_ros/executor.py"], cwd=ROOT,
                                check=True, capture_output=True, text=True).stdout
        (folder / "previous_executor.py").write_text(source)
        code = code.format(path=str(folder / "previous_executor.py"))
    (folder / "sitecustomize.py").write_text(code)
    return {"PYTHONPATH": str(folder)}


def fisher_exact(a_falls: int, a_runs: int, b_falls: int, b_runs: int) -> float:
    """Two-sided Fisher's exact test of a 2x2 table (falls, runs) of two arms: the p-value (as scipy's
    ``fisher_exact``; scipy is not among the stack's dependencies)."""
    falls, total = a_falls + b_falls, a_runs + b_runs

    def probability(k: int) -> float:
        return comb(a_runs, k) * comb(b_runs, falls - k) / comb(total, falls)

    observed = probability(a_falls)
    ks = range(max(0, falls - b_runs), min(falls, a_runs) + 1)
    return min(1.0, sum(p for p in map(probability, ks) if p <= observed * (1 + 1e-9)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(10)))
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--arms", nargs="+", choices=sorted(SITECUSTOMIZE), default=["lean", "no-cold", "previous"])
    parser.add_argument("--from-runs", action="store_true", help="summarize the runs.json of --out, run nothing")
    parser.add_argument("--out", default=str(ROOT / "results" / "transport" / "realtime_executor_ab"))
    args = parser.parse_args()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = json.loads((out / "runs.json").read_text()) if args.from_runs else []
    if not args.from_runs:
        run_arms(args, out, rows)
    print(summary(rows, args.arms, args.seeds, args.rounds, out))
    return 0


def run_arms(args, out: Path, rows: list[dict]) -> None:
    """Run every (round, seed, arm), appending each run's row to ``rows`` and to ``out``/runs.json as it ends."""
    domain_id = reserve_domain_id()  # held by this process for the whole benchmark
    with tempfile.TemporaryDirectory() as tmp:
        environments = {arm: arm_environment(arm, Path(tmp)) for arm in args.arms}
        turn = 0
        for round_ in range(args.rounds):
            for seed in args.seeds:
                order = args.arms[turn % len(args.arms):] + args.arms[: turn % len(args.arms)]
                turn += 1
                for arm in order:
                    row = realtime_run(out, "Hopper", "implant", "motor", 0.2, seed, domain_id, max_steal=2.0,
                                       label=f", {arm}, round {round_}", env_extra=environments[arm])
                    row.update(arm=arm, round=round_)
                    rows.append(row)
                    print(f"round {round_} seed {seed} {arm:8s}: return {row['return']:7.1f} over {row['length']} "
                          f"steps, age p50 {row['age_p50']}, RTF {row['rtf']:.3f}, steal {row['steal_pct']:.1f}%",
                          flush=True)
                    (out / "runs.json").write_text(json.dumps(rows, indent=1))


EPISODE_STEPS = ENV_SPECS["Hopper"].max_episode_steps


def summary(rows: list[dict], arms: list[str], seeds: list[int], rounds: int, out: Path) -> str:
    """The table per arm, Fisher's exact test of the falls between every two arms, and which runs fell; also
    written to ``out``/summary.md."""
    lines = [f"Hopper, motor 0.2, real-time IMPLANT; seeds {seeds}, {rounds} rounds; a fall = an episode that ended "
             f"before its {EPISODE_STEPS} steps", "",
             "| arm | runs | falls | return mean | return median | return min | age p50 mean | RTF min |",
             "|---|---|---|---|---|---|---|---|"]
    by_arm = {arm: [r for r in rows if r["arm"] == arm] for arm in arms}
    falls = {arm: sum(r["length"] < EPISODE_STEPS for r in group) for arm, group in by_arm.items()}
    for arm, group in by_arm.items():
        returns = np.array([r["return"] for r in group])
        lines.append(f"| {arm} | {len(group)} | {falls[arm]} | {returns.mean():.0f} | {np.median(returns):.0f} | "
                     f"{returns.min():.0f} | {np.mean([r['age_p50'] for r in group]):.2f} | "
                     f"{min(r['rtf'] for r in group):.3f} |")
    lines.append("")
    for i, a in enumerate(arms):
        for b in arms[i + 1:]:
            p = fisher_exact(falls[a], len(by_arm[a]), falls[b], len(by_arm[b]))
            lines.append(f"falls {a} {falls[a]}/{len(by_arm[a])} vs {b} {falls[b]}/{len(by_arm[b])}: "
                         f"Fisher's exact p = {p:.3f}")
    fell = [f"{r['arm']} seed {r['seed']} round {r['round']}: {r['return']:.0f} ({r['length']} steps)"
            for r in rows if r["length"] < EPISODE_STEPS]
    lines += ["", "falls: " + ("; ".join(fell) or "none")]
    text = "\n".join(lines)
    (out / "summary.md").write_text(text + "\n")
    return text


if __name__ == "__main__":
    sys.exit(main())
