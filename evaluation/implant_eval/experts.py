"""How far the shipped experts are from the paper's: their learning curves against the paper's expert return and
#16's target (0.95 × the paper's), and each expert on evaluation seeds used for nothing else.

The measure is the one the target is stated in: the mean over fresh evaluation seeds (``implant-eval sweep
--methods Expert --seeds 7000 ... --results results/fresh``), and no episode under half of that mean. The card's
own evaluation (seeds 100–109, run at export) is shown beside it but does not decide.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from implant_eval.tables import paper_value

TARGET_FRACTION = 0.95


def expert_status(models: Path, fresh_results: list[dict]) -> list[dict]:
    """One row per environment that has ``<models>/<env>/expert``: card, learning curve, fresh-seed returns."""
    rows = []
    for bundle in sorted(models.glob("*/expert/bundle.json")):
        meta = json.loads(bundle.read_text())
        environment, card = meta["environment"], meta.get("card", {})
        paper = paper_value("clean", environment, "Expert")
        curve_path = bundle.parent / "curves" / "eval.csv"
        curve = []
        if curve_path.exists():
            with curve_path.open(newline="") as f:
                curve = [(int(float(r["step"])), float(r["return_mean"])) for r in csv.DictReader(f)]
        fresh = sorted((r["seed"], r["episode_return"]) for r in fresh_results
                       if r["environment"] == environment and r["method"] == "Expert" and r["setting"] == "clean"
                       and r.get("training_seed", 0) == 0)
        returns = [value for _, value in fresh]
        row = {"environment": environment, "algorithm": card.get("algorithm", "?"), "steps": card.get("steps"),
               "wall_time_s": card.get("training_wall_time_s"),
               "card_return": card.get("evaluation", {}).get("return_mean"),
               "fresh_seeds": [seed for seed, _ in fresh], "fresh_returns": returns,
               "paper": paper[0] if paper else None, "curve": curve}
        if returns:
            row["fresh_mean"], row["fresh_min"] = float(np.mean(returns)), float(np.min(returns))
        if paper and returns:
            row["target"] = TARGET_FRACTION * paper[0]
            row["fraction_of_paper"] = row["fresh_mean"] / paper[0]
            row["meets_target"] = bool(row["fresh_mean"] >= row["target"]
                                       and row["fresh_min"] >= 0.5 * row["fresh_mean"])
        rows.append(row)
    return rows


def _seeds(seeds: list[int]) -> str:
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]}"
    return " ".join(map(str, seeds))


def experts_table(rows: list[dict]) -> str:
    lines = ["| env | expert | steps | training wall time | card (seeds 100–109) | fresh seeds: mean (lowest) | "
             "paper | target (0.95 ×) | of the paper's | target met |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        wall = f"{r['wall_time_s'] / 60:.0f} min" if r.get("wall_time_s") else "?"
        fresh = (f"{r['fresh_mean']:.0f} ({r['fresh_min']:.0f}; seeds {_seeds(r['fresh_seeds'])})"
                 if "fresh_mean" in r else "not evaluated")
        card = f"{r['card_return']:.0f}" if r.get("card_return") is not None else "?"
        steps = f"{r['steps'] / 1000:.0f}k" if r.get("steps") else "?"
        paper = f"{r['paper']:.0f}" if r.get("paper") is not None else "?"
        if "target" in r:
            target, fraction = f"{r['target']:.0f}", f"{100 * r['fraction_of_paper']:.0f} %"
            met = "yes" if r["meets_target"] else "no"
        else:
            target, fraction, met = "?", "?", "?"
        lines.append(f"| {r['environment']} | {r['algorithm']} | {steps} | {wall} | {card} | {fresh} | {paper} | "
                     f"{target} | {fraction} | {met} |")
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
        steps, returns = zip(*r["curve"])
        ax.plot(np.array(steps) / 1000, returns, label=f"{r['algorithm']} (evaluation during training)")
        if r.get("paper") is not None:
            ax.axhline(r["paper"], color="k", linestyle="--", linewidth=1, label="paper's expert")
            ax.axhline(TARGET_FRACTION * r["paper"], color="tab:red", linestyle=":", linewidth=1.2,
                       label="target (0.95 × paper)")
        if "fresh_mean" in r and r.get("steps"):
            ax.plot([r["steps"] / 1000], [r["fresh_mean"]], marker="*", markersize=13, color="tab:green",
                    linestyle="none", label="shipped checkpoint, fresh seeds")
        ax.set_title(r["environment"])
        ax.set_xlabel("environment steps (thousands)")
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    out.mkdir(parents=True, exist_ok=True)
    path = out / "experts.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_experts(models: Path, fresh_results: list[dict], out: Path) -> Path:
    """``experts.md``, ``experts.json`` and ``experts.png`` in ``out``; returns the Markdown's path."""
    rows = expert_status(models, fresh_results)
    out.mkdir(parents=True, exist_ok=True)
    plot = experts_plot(rows, out)
    text = ("# The shipped experts against the paper's\n\n" + experts_table(rows)
            + ("\n![experts](experts.png)\n" if plot else ""))
    path = out / "experts.md"
    path.write_text(text)
    (out / "experts.json").write_text(json.dumps([{k: v for k, v in r.items() if k != "curve"} for r in rows],
                                                 indent=2) + "\n")
    return path
