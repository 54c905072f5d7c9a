"""Real time that plans: real-time IMPLANT versus the real-time GAIL policy versus lockstep IMPLANT.

    .venv/bin/python bench/realtime_bench.py [--envs Hopper Walker2d] [--settings motor:0.2 transition:0.005]
                                             [--seeds 0 1 2 3 4] [--out results/realtime] [--unrecorded]
                                             [--normal-priority] [--contention-seeds 0 1 2 3 4] [--max-steal 2]
                                             [--beside-training-seeds 0 1 2] [--fallback-seeds 0 1 2]

Every real-time run is the stack as users start it: ``implant-run --mode realtime`` (simulator, perturbation,
planner and recorder as separate processes, real-time factor 1.0, the shipped GAIL bundle, B and H the paper's),
one 1000-step episode per seed (seed = initial state, planner and noise seed, as in the sweeps). Its recording gives,
per run: return, the share of steps whose action was computed for that step or the one before, the action age
(steps between the newest state a decision used and the step it acts at) p50/p95, the horizon reached p50, the
achieved real-time factor and the missed simulator ticks. Lockstep IMPLANT is the sweep's cell for the same seed
(results/<env>/cells: implant_core episodes, shown equal to lockstep node runs by tests/test_evaluation.py).

Then the decision time of one B=20, H=50 plan versus the planner's MuJoCo threads (1 .. cores), and real-time
IMPLANT on Hopper, motor 0.2, with each thread count. Run it on an idle machine: it measures time. On a virtual
machine the hypervisor may still take CPU time from it (steal, in /proc/stat): each run measures its share, and a
run above ``--max-steal`` is run again (the table lists the runs it replaced). The loop's nodes run under
SCHED_FIFO where this user may (``realtime_priority``'s default); ``--normal-priority`` adds real-time IMPLANT with
them at normal priority, and ``--contention-seeds`` runs Hopper motor 0.2 beside a busy loop, both ways;
``--beside-training-seeds`` beside a training job; ``--fallback-seeds`` compares what real-time IMPLANT falls back
to when its plans cannot be had in time (normal priority beside a busy loop) with the policy it plans with.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import names
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RUN = str(Path(sys.prefix) / "bin" / "implant-run")


def cpu_ticks() -> tuple[int, int]:
    """(steal, total) CPU ticks of the machine so far, from /proc/stat: the time a hypervisor ran something else
    on this virtual machine's CPUs, which no setting of the stack can win back."""
    fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:9]]
    return fields[7], sum(fields)


def realtime_run(out: Path, env: str, method: str, kind: str, sigma: float, seed: int, domain_id: int,
                 extra: list[str] | None = None, record: bool = True, max_steal: float | None = None,
                 tries: int = 3, label: str = "", env_extra: dict[str, str] | None = None) -> dict:
    """One real-time episode through the nodes; the summary of its recording (without one: the return only), and
    the share of the machine's CPU time stolen by the hypervisor meanwhile. A run with more than ``max_steal``
    (percent) is run again, up to ``tries`` times: the runs it replaces are kept under ``disturbed``. ``env_extra``:
    variables added to the environment of ``implant-run`` (and so of its node processes)."""
    disturbed = []
    for attempt in range(tries):
        row = _realtime_run(out, env, method, kind, sigma, seed, domain_id, extra, record, label, env_extra)
        row["still_disturbed"] = max_steal is not None and row["steal_pct"] > max_steal
        if not row["still_disturbed"] or attempt == tries - 1:
            break
        print(f"  {env} {method} seed {seed}: {row['steal_pct']:.1f}% of the CPU time stolen by the hypervisor "
              f"(return {row['return']:.0f}): run again", flush=True)
        disturbed.append({k: row[k] for k in ("return", "length", "steal_pct")})
    row["disturbed"] = disturbed
    return row


def _realtime_run(out: Path, env: str, method: str, kind: str, sigma: float, seed: int, domain_id: int,
                  extra: list[str] | None, record: bool, label: str, env_extra: dict[str, str] | None = None) -> dict:
    extra = list(extra or []) + ([] if record else ["record=false"])
    variant = "_".join(extra or []).replace("=", "") + label.replace(", ", "_").replace(" ", "-")
    folder = out / "runs" / f"{env}__{method}__{kind}_{sigma:g}__seed{seed}" / variant
    command = [RUN, "--mode", "realtime", "--env", env, "--method", method, "--perturbation", kind, "--sigma",
               str(sigma), "--seed", str(seed), "--set", f"perturbation.seed={seed}", "--set",
               f"domain_id={domain_id}", "--output", str(folder), "--no-progress"]
    for item in extra or []:
        command += ["--set", item]
    started, (steal0, total0) = time.monotonic(), cpu_ticks()
    result = subprocess.run(command, capture_output=True, text=True, timeout=600,
                            env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", **(env_extra or {})))
    steal1, total1 = cpu_ticks()
    steal_pct = 100.0 * (steal1 - steal0) / max(1, total1 - total0)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{result.stdout[-2000:]}\n{result.stderr[-2000:]}")
    if not record:
        found = re.search(r"episode \d+: return (-?[\d.]+) over (\d+) steps", result.stdout)
        return {"env": env, "method": f"{method} (real time, not recorded{label})", "setting": f"{kind} {sigma:g}",
                "seed": seed, "return": float(found.group(1)), "length": int(found.group(2)),
                "wall_s": time.monotonic() - started, "extra": extra, "steal_pct": steal_pct}
    report = json.loads((folder / "report" / "report.json").read_text())
    episode, timing = report["episodes"][0], report["timing"]
    return {"env": env, "method": f"{method} (real time{label})", "setting": f"{kind} {sigma:g}", "seed": seed,
            "steal_pct": steal_pct,
            "return": episode["return"], "length": episode["length"],
            "on_time_share": timing["share_computed_for_this_or_the_previous_step"],
            "age_p50": timing["action_age"].get("p50"), "age_p95": timing["action_age"].get("p95"),
            "horizon_p50": timing["horizon_reached"].get("p50"),
            "steps_without_planned_action": timing["steps_without_after_the_first_decision"],
            "rtf": timing.get("achieved_real_time_factor"), "missed_ticks": timing.get("missed_ticks"),
            "planning_p50_ms": report["planning"]["latency_ms"].get("p50"), "wall_s": time.monotonic() - started,
            "extra": extra or []}


def lockstep_cell(env: str, kind: str, sigma: float, seed: int) -> dict:
    """Lockstep IMPLANT's episode for the seed: the grid's cell, else results/realtime/lockstep's (seeds the grid
    has not: ``implant-eval sweep --envs Hopper --methods IMPLANT --settings "motor 0.2" --seeds 5 6 7 8 9
    --results results/realtime/lockstep``)."""
    name = f"{env}__IMPLANT__{kind}_{sigma:g}__seed{seed}.json"
    path = ROOT / "results" / env.lower() / "cells" / name
    if not path.exists():
        path = ROOT / "results" / "realtime" / "lockstep" / "cells" / name
    cell = json.loads(path.read_text())
    return {"env": env, "method": "implant (lockstep)", "setting": f"{kind} {sigma:g}", "seed": seed,
            "return": cell["episode_return"], "length": cell["length"]}


BUSY_LOOP = [sys.executable, "-c", "while True: pass"]  # one core's worth of other work


def training_job(out: Path) -> list[str]:
    """A training job as a robot's computer might run one beside the planner: SAC on HalfCheetah, one thread, normal
    priority (its checkpoints under ``out``/training_job, restarted from scratch each time)."""
    return [str(Path(sys.prefix) / "bin" / "implant-train"), "expert", "--env", "HalfCheetah", "--algorithm", "sac",
            "--steps", "1000000", "--threads", "1", "--checkpoint-every", "1000000", "--out",
            str(out / "training_job")]


def beside(load: list[str], seeds: list[int], variants: list[tuple[str, list[str], str]], out: Path,
           args: argparse.Namespace) -> list[dict]:
    """Hopper motor 0.2, real time, each (method, settings, label) for each seed, with ``load`` running beside the
    runs (started once, killed after); the lockstep cells of those seeds first, for the ratio."""
    if not seeds:
        return []
    rows = [lockstep_cell("Hopper", "motor", 0.2, seed) for seed in seeds]
    (out / "training_job").mkdir(parents=True, exist_ok=True)
    process = subprocess.Popen(load, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               env=dict(os.environ, OMP_NUM_THREADS="1"))
    try:
        time.sleep(5.0)  # the load is under way (a training job has imported torch and started stepping)
        for seed in seeds:
            for method, extra, label in variants:
                row = realtime_run(out, "Hopper", method, "motor", 0.2, seed, args.domain_id, extra,
                                   max_steal=args.max_steal, label=label)
                rows.append(row)
                print(f"{row['method']} seed {seed}: return {row['return']:.0f} ({row['length']} steps), "
                      f"age p50 {row['age_p50']}, planning p50 {row['planning_p50_ms']:.1f} ms", flush=True)
    finally:
        process.kill()
        process.wait()
    return rows


def against_lockstep(rows: list[dict]) -> str:
    """Each real-time method's mean return over the seeds as a share of lockstep IMPLANT's on the same seeds, and
    how many of its episodes held (ran their 1000 steps)."""
    lockstep = {r["seed"]: r["return"] for r in rows if r["method"] == "implant (lockstep)"}
    lines = []
    for method in dict.fromkeys(r["method"] for r in rows if r["method"] != "implant (lockstep)"):
        group = [r for r in rows if r["method"] == method and r["seed"] in lockstep]
        if group:
            share = np.mean([r["return"] for r in group]) / np.mean([lockstep[r["seed"]] for r in group])
            held = sum(r["length"] == 1000 for r in group)
            lines.append(f"- {method}: {share:.1%} of lockstep IMPLANT over seeds "
                         f"{', '.join(str(r['seed']) for r in group)}; {held} of {len(group)} episodes held")
    return "\n".join(lines)


def decision_times(threads: list[int], repeats: int) -> list[tuple[int, float]]:
    """Median time of one Hopper B=20, H=50 decision (shipped GAIL bundle, a state 100 steps in) per thread count."""
    from implant_core.bundle import ModelBundle, shipped_bundle_path
    from implant_core.envs import Simulation
    from implant_core.planner import Planner, PlannerConfig

    bundle = ModelBundle.load(shipped_bundle_path(ROOT / "models", "Hopper", "gail"))
    sim = Simulation("Hopper", seed=0)
    sim.reset(0)
    policy = Planner(bundle, PlannerConfig(method="policy"))
    for _ in range(100):
        sim.step(policy.decide(sim.qpos, sim.qvel).action)
    rows = []
    for n in threads:
        planner = Planner(bundle, PlannerConfig(budget=20, horizon=50, threads=n))
        planner.decide(sim.qpos, sim.qvel)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            planner.decide(sim.qpos, sim.qvel)
            times.append(time.perf_counter() - start)
        rows.append((n, 1e3 * statistics.median(times)))
    return rows


def _mean(rows: list[dict], key: str) -> float:
    values = [r[key] for r in rows if r.get(key) is not None]
    return float(np.mean(values)) if values else float("nan")


def table(rows: list[dict]) -> str:
    lines = ["| env | setting | method | return (mean ± sd over seeds) | per seed | on-time share | age p50 / p95 "
             "| H reached p50 | RTF | missed ticks | steal % max | runs repeated |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["env"], r["setting"], r["method"]), []).append(r)
    for (env, setting, method), group in groups.items():
        returns = [g["return"] for g in group]
        realtime = "real time" in method and "not recorded" not in method
        lines.append(
            f"| {env} | {setting} | {method} | {np.mean(returns):.0f} ± {np.std(returns):.0f} | "
            f"{', '.join(f'{x:.0f}' for x in returns)} | "
            + (f"{_mean(group, 'on_time_share'):.1%} | {_mean(group, 'age_p50'):.1f} / {_mean(group, 'age_p95'):.1f} | "
               f"{_mean(group, 'horizon_p50'):.1f} | {_mean(group, 'rtf'):.3f} | "
               f"{sum(g['missed_ticks'] or 0 for g in group)} |" if realtime else
               "— | — | 50 | — | — |" if "lockstep" in method else "— | — | — | — | — |")
            + (f" {max(g['steal_pct'] for g in group):.1f} | {_repeated(group)} |" if "lockstep" not in method
               else " — | — |"))
    return "\n".join(lines)


def _repeated(group: list[dict]) -> str:
    """The runs that were repeated because the hypervisor took CPU time: seed, return and steal of each."""
    text = [f"seed {g['seed']}: {d['return']:.0f} at {d['steal_pct']:.0f}%"
            for g in group for d in g.get("disturbed", [])]
    text += [f"seed {g['seed']} kept at {g['steal_pct']:.0f}% (every try disturbed)"
             for g in group if g.get("still_disturbed")]
    return "; ".join(text) or "none"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = sorted({(r["env"], r["setting"]) for r in rows})
    methods = sorted({r["method"] for r in rows}, key=lambda m: ("lockstep" not in m, "policy" in m, m))
    fig, ax = plt.subplots(figsize=(8, 3.6))
    width = 0.8 / len(methods)
    for m, method in enumerate(methods):
        means = [np.mean([r["return"] for r in rows if (r["env"], r["setting"]) == c and r["method"] == method] or
                         [np.nan]) for c in cells]
        offset = (m - (len(methods) - 1) / 2) * width
        ax.bar(np.arange(len(cells)) + offset, means, width, label=method)
        for i, c in enumerate(cells):
            points = [r["return"] for r in rows if (r["env"], r["setting"]) == c and r["method"] == method]
            ax.scatter(np.full(len(points), i + offset), points, s=8, color="k", zorder=3)
    ax.set_xticks(np.arange(len(cells)), [f"{e}\n{s}" for e, s in cells])
    ax.set_ylabel("return (1000-step episode)")
    ax.set_title("real-time IMPLANT vs real-time GAIL policy vs lockstep IMPLANT")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", type=names.environment, default=["Hopper", "Walker2d"])
    parser.add_argument("--settings", nargs="+", type=names.setting, default=["motor:0.2", "transition:0.005"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--threads-seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", default=str(ROOT / "results" / "realtime"))
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one)")
    parser.add_argument("--unrecorded", action="store_true",
                        help="also run real-time IMPLANT without the recorder (returns only)")
    parser.add_argument("--max-steal", type=float, default=2.0,
                        help="a run during which the hypervisor took more than this %% of the CPU time is run "
                             "again (up to twice; the replaced runs are listed)")
    parser.add_argument("--normal-priority", action="store_true",
                        help="also run real-time IMPLANT with realtime_priority=0 (the loop's nodes at normal "
                             "priority; the default puts them under SCHED_FIFO where this user may)")
    parser.add_argument("--contention-seeds", nargs="*", type=int, default=[],
                        help="Hopper motor 0.2 with a busy loop beside the run: real-time IMPLANT as default and at "
                             "normal priority")
    parser.add_argument("--beside-training-seeds", nargs="*", type=int, default=[],
                        help="Hopper motor 0.2 with a training job beside the run (SAC, one thread, normal priority)")
    parser.add_argument("--fallback-seeds", nargs="*", type=int, default=[],
                        help="Hopper motor 0.2 at normal priority beside a busy loop (plans miss their deadlines): "
                             "the policy and real-time IMPLANT with each fallback")
    args = parser.parse_args()
    if args.domain_id is None:
        from implant_ros.domain import reserve_domain_id

        args.domain_id = reserve_domain_id()  # held by this process for the whole benchmark
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cores = os.cpu_count() or 1
    started = time.monotonic()

    rows = []
    for env in args.envs:
        for setting in args.settings:
            kind, sigma = setting.kind, setting.sigma
            for seed in args.seeds:
                rows.append(lockstep_cell(env, kind, float(sigma), seed))
                variants = [("implant", [], ""), ("policy", [], "")]
                if args.normal_priority:
                    variants.append(("implant", ["realtime_priority=0"], ", normal priority"))
                for method, extra, label in variants:
                    row = realtime_run(out, env, method, kind, float(sigma), seed, args.domain_id, extra,
                                       max_steal=args.max_steal, label=label)
                    rows.append(row)
                    print(f"{env} {setting.label} {row['method']} seed {seed}: return {row['return']:.0f} "
                          f"({row['length']} steps), on time {row['on_time_share']:.1%}, age p50 {row['age_p50']}, "
                          f"H p50 {row['horizon_p50']}, RTF {row['rtf']:.3f}, {row['wall_s']:.0f} s", flush=True)
                if args.unrecorded:  # the recorder's share of two cores, measured by leaving it out
                    row = realtime_run(out, env, "implant", kind, float(sigma), seed, args.domain_id, record=False,
                                       max_steal=args.max_steal)
                    rows.append(row)
                    print(f"{env} {setting.label} {row['method']} seed {seed}: return {row['return']:.0f} "
                          f"({row['length']} steps)", flush=True)

    normal = ["realtime_priority=0"]
    contention_rows = beside(BUSY_LOOP, args.contention_seeds, [
        ("implant", [], ", beside a busy loop"),
        ("implant", normal, ", normal priority, beside a busy loop")], out, args)
    training_rows = beside(training_job(out), args.beside_training_seeds, [
        ("implant", [], ", beside a training job")], out, args)
    # Plans that cannot be had in time: the loop's nodes at normal priority beside a busy loop. What each fallback
    # makes of it, against the policy it plans with.
    fallback_rows = beside(BUSY_LOOP, args.fallback_seeds, [
        ("policy", normal, ", normal priority, beside a busy loop"),
        ("implant", [*normal, "planner.degrade_when_late=false"], ", normal priority, beside a busy loop, "
                                                                    "fallback: the rest of the plan in hand"),
        ("implant", [*normal, "planner.degrade_when_late=false", "planner.policy_first=true"],
         ", normal priority, beside a busy loop, fallback: the policy's action for the newest state first"),
        ("implant", normal, ", normal priority, beside a busy loop, fallback: the policy while plans do not fit "
                            "(degrade_when_late, the default)")], out, args)

    timing = decision_times(list(range(1, cores + 1)), args.repeats)
    thread_rows = []
    for n in range(1, cores + 1):
        for seed in args.threads_seeds:
            row = realtime_run(out, "Hopper", "implant", "motor", 0.2, seed, args.domain_id, [f"threads={n}"],
                               max_steal=args.max_steal)
            row["threads"] = n
            thread_rows.append(row)
            print(f"threads {n} seed {seed}: return {row['return']:.0f}, age p50 {row['age_p50']}, "
                  f"H p50 {row['horizon_p50']}, planning p50 {row['planning_p50_ms']:.1f} ms", flush=True)

    text = [f"# Real-time benchmark ({time.strftime('%Y-%m-%d')}, {cores} cores, "
            f"{time.monotonic() - started:.0f} s)", "",
            "Command: `.venv/bin/python bench/realtime_bench.py " + " ".join(sys.argv[1:]) + "`", "",
            table(rows), "",
            *(["## Beside a busy loop (one core's worth of other work)", "", table(contention_rows), "",
               against_lockstep(contention_rows), ""] if contention_rows else []),
            *(["## Beside a training job (SAC on HalfCheetah, one thread, normal priority)", "", table(training_rows),
               "", against_lockstep(training_rows), ""] if training_rows else []),
            *(["## When plans cannot be had in time (normal priority beside a busy loop): the fallbacks", "",
               table(fallback_rows), "", against_lockstep(fallback_rows), ""] if fallback_rows else []),
            "## Decision time and planner threads (Hopper, B=20, H=50)", "",
            "| threads | one decision (ms, median) | real-time IMPLANT, motor 0.2: returns | age p50 | H reached p50 |"
            " planning p50 (ms) |", "|---|---|---|---|---|---|"]
    for n, ms in timing:
        group = [r for r in thread_rows if r["threads"] == n]
        returns = ", ".join(f"{r['return']:.0f}" for r in group)
        text.append(f"| {n} | {ms:.1f} | {returns} | "
                    f"{_mean(group, 'age_p50'):.1f} | {_mean(group, 'horizon_p50'):.1f} | "
                    f"{_mean(group, 'planning_p50_ms'):.1f} |")
    report = "\n".join(text) + "\n"
    (out / "realtime.md").write_text(report)
    (out / "realtime.json").write_text(json.dumps(
        {"rows": rows, "contention": contention_rows, "training": training_rows, "fallback": fallback_rows,
         "threads": thread_rows, "decision_ms": timing}, indent=1) + "\n")
    plot(rows, out / "realtime.png")
    print(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
