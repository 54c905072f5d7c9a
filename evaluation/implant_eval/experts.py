"""How far the shipped experts are from the paper's: their learning curves against the paper's expert return and
#16's target (0.95 × the paper's), and each expert on evaluation seeds used for nothing else.

The measure is the one the target is stated in: the mean over fresh evaluation seeds (``implant-eval sweep
--methods Expert --seeds 7000 ... --results results/fresh``), and no episode under half of that mean. The card's
own evaluation (run at export) is shown beside it but does not decide.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from implant_core.envs import ENV_NAMES, ENV_SPECS
from implant_core.files import atomic_save
from implant_eval.tables import figure_legend, paper_value

TARGET_FRACTION = 0.95


def _curve(path: Path) -> list[tuple[int, float, float]]:
    """(step, evaluation return, wall time) sorted by step; a resumed run can log a step twice: the last wins."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        points = {int(float(r["step"])): (float(r["return_mean"]), float(r.get("wall_time_s") or "nan"))
                  for r in csv.DictReader(f)}
    return [(step, *points[step]) for step in sorted(points)]


def expert_status(models: Path, fresh_results: list[dict]) -> list[dict]:
    """One row per environment that has ``<models>/<env>/expert`` (in ENV_NAMES' order): card, learning curve,
    fresh-seed returns of the shipped checkpoint (training run 0's, the only expert)."""
    rows = []
    for bundle in models.glob("*/expert/bundle.json"):
        meta = json.loads(bundle.read_text())
        environment, card = meta["environment"], meta.get("card") or {}
        evaluation = card.get("evaluation") or {}
        paper = paper_value("clean", environment, "Expert")
        curve = _curve(bundle.parent / "curves" / "eval.csv")
        fresh = sorted((r["seed"], r["episode_return"], r.get("reason")) for r in fresh_results
                       if r["environment"] == environment and r["method"] == "Expert" and r["setting"] == "clean"
                       and r.get("training_seed", 0) == 0)
        returns = [value for _, value, _ in fresh]
        steps = card.get("steps")
        # The wall time to the shipped checkpoint, from its run's log (a card's is the whole run's).
        wall = next((w for s, _, w in curve if s == steps and np.isfinite(w)), None)
        row = {"environment": environment, "algorithm": card.get("algorithm", "?"), "steps": steps,
               "run_steps": curve[-1][0] if curve else None, "wall_time_to_checkpoint_s": wall,
               "card_return": evaluation.get("return_mean"), "card_seeds": evaluation.get("seeds"),
               "fresh_seeds": [seed for seed, _, _ in fresh], "fresh_returns": returns,
               # Episodes that ended by the termination rule (the robot fell) rather than at the step limit.
               "fresh_falls": sum(reason == "unhealthy" for _, _, reason in fresh),
               "paper": paper[0] if paper else None, "curve": curve}
        if paper:
            row["target"] = TARGET_FRACTION * paper[0]
        if returns:
            row["fresh_mean"], row["fresh_min"] = float(np.mean(returns)), float(np.min(returns))
        if paper and returns:
            row["fraction_of_paper"] = row["fresh_mean"] / paper[0]
            row["meets_target"] = bool(row["fresh_mean"] >= row["target"]
                                       and row["fresh_min"] >= 0.5 * row["fresh_mean"])
        known = ENV_SPECS[environment].reference_returns if environment in ENV_SPECS else None
        if not paper and known is not None:
            # No paper's number: the task file's published returns, the expert's own algorithm's first.
            name, value = known.closest(row["algorithm"])
            row["reference"] = {"algorithm": name, "return": value, "source": known.source}
            if returns:
                row["fraction_of_reference"] = row["fresh_mean"] / value
        rows.append(row)
    order = {name: i for i, name in enumerate(ENV_NAMES)}
    return sorted(rows, key=lambda r: (order.get(r["environment"], len(order)), r["environment"]))


def _seeds(seeds: list[int]) -> str:
    if len(seeds) > 1 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]}"
    return " ".join(map(str, seeds))


def experts_table(rows: list[dict]) -> str:
    lines = ["| env | expert | checkpoint (of the run) | wall time to it | card's evaluation (seeds) | "
             "fresh seeds: mean (lowest episode; seeds) | falls | paper | target (0.95 ×) | of the paper's | "
             "target met |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        steps = f"{r['steps'] / 1000:.0f}k" if r.get("steps") else "?"
        if r.get("run_steps"):
            steps += f" (of {r['run_steps'] / 1000:.0f}k)"
        wall = f"{r['wall_time_to_checkpoint_s'] / 60:.0f} min" if r.get("wall_time_to_checkpoint_s") else "?"
        card = (f"{r['card_return']:.0f} ({r.get('card_seeds') or '?'})" if r.get("card_return") is not None
                else "?")
        fresh = (f"{r['fresh_mean']:.0f} ({r['fresh_min']:.0f}; {_seeds(r['fresh_seeds'])})"
                 if "fresh_mean" in r else "not evaluated")
        falls = f"{r['fresh_falls']} of {len(r['fresh_returns'])}" if r["fresh_returns"] else "–"
        paper = f"{r['paper']:.0f}" if r.get("paper") is not None else "?"
        target = f"{r['target']:.0f}" if "target" in r else "?"
        fraction = f"{100 * r['fraction_of_paper']:.0f} %" if "fraction_of_paper" in r else "?"
        if r.get("reference"):  # an environment the paper has no number for
            known = r["reference"]
            paper = f"none ({known['algorithm']} {known['return']:.0f}: {known['source']})"
            if "fraction_of_reference" in r:
                fraction = f"{100 * r['fraction_of_reference']:.0f} % of {known['algorithm']}'s"
        met = {True: "yes", False: "no"}.get(r.get("meets_target"), "?")
        lines.append(f"| {r['environment']} | {r['algorithm']} | {steps} | {wall} | {card} | {fresh} | {falls} | "
                     f"{paper} | {target} | {fraction} | {met} |")
    return "\n".join(lines) + "\n"


def experts_plot(rows: list[dict], out: Path) -> Path | None:
    """One panel per environment: the evaluation return over training steps, the paper's expert, the target,
    and the shipped checkpoint's fresh-seed mean at its step."""
    rows = [r for r in rows if r["curve"]]
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(rows), figsize=(4.6 * len(rows), 3.6), squeeze=False)
    for ax, r in zip(axes[0], rows):
        steps, returns, _ = zip(*r["curve"])
        ax.plot(np.array(steps) / 1000, returns, label="evaluation during training")
        if r.get("paper") is not None:
            ax.axhline(r["paper"], color="k", linestyle="--", linewidth=1, label="paper's expert")
            ax.axhline(r["target"], color="tab:red", linestyle=":", linewidth=1.2, label="target (0.95 × paper)")
        elif r.get("reference"):
            ax.axhline(r["reference"]["return"], color="tab:gray", linestyle="--", linewidth=1,
                       label="published return of its algorithm (task file)")
        if "fresh_mean" in r and r.get("steps"):
            ax.plot([r["steps"] / 1000], [r["fresh_mean"]], marker="*", markersize=13, color="tab:green",
                    linestyle="none", label="shipped checkpoint, fresh seeds")
        ax.set_title(f"{r['environment']}: {r['algorithm']}", fontsize=10)
        ax.set_xlabel("environment steps (thousands)")
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
    figure_legend(fig, axes[0])
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    out.mkdir(parents=True, exist_ok=True)
    path = out / "experts.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_experts(models: Path, fresh_results: list[dict], out: Path) -> Path:
    """``experts.md``, ``experts.json`` and ``experts.png`` in ``out``; returns the Markdown's path.

    :raises ValueError: no expert bundle under ``models``, or no clean Expert cell in ``fresh_results`` (a wrong
        folder would otherwise give a table of "not evaluated")."""
    rows = expert_status(models, fresh_results)
    if not rows:
        raise ValueError(f"no expert bundle (<env>/expert/bundle.json) under {models}")
    if not any("fresh_mean" in r for r in rows):
        raise ValueError("no clean Expert cells among the fresh results: run implant-eval sweep --methods Expert "
                         "--settings clean --seeds <fresh seeds> --results <that folder> first")
    out.mkdir(parents=True, exist_ok=True)
    plot = experts_plot(rows, out)
    text = ("# The shipped experts against the paper's\n\n" + experts_table(rows)
            + ("\n![experts](experts.png)\n" if plot else ""))
    path = out / "experts.md"
    path.write_text(text)
    # experts.json last and through a temporary name: where it is, the report is whole (the lanes of
    # scripts/train_experts.sh take it for a finished check).
    report = json.dumps([{k: v for k, v in r.items() if k != "curve"} for r in rows], indent=2) + "\n"
    atomic_save(out / "experts.json", lambda tmp: tmp.write_text(report))
    return path
