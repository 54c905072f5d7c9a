"""Learning curves: every run directory's CSV logs as PNG plots, and several runs' curves overlaid in one."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CURVES = {
    "eval.csv": ("step", ["return_mean"], "evaluation return (true reward)"),
    "learning_curve.csv": ("step", ["true_return", "disc_reward", "expert_accuracy", "generator_accuracy"],
                           "GAIL"),
    "bc_loss.csv": ("step", ["loss"], "BC training loss (MSE)"),
}


def _read(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _draw(series: list[tuple[str | None, list[dict]]], x_key: str, y_keys: list[str], title: str, out: Path) -> Path:
    """One panel per y key, one line per (label, CSV rows) series; a legend where the lines are labelled."""
    fig, axes = plt.subplots(len(y_keys), 1, figsize=(7, 2.4 * len(y_keys)), sharex=True, squeeze=False)
    for label, rows in series:
        for ax, key in zip(axes[:, 0], y_keys):
            points = [(float(r[x_key]), float(r[key])) for r in rows if r.get(key) not in ("", None)]
            if points:
                xs, ys = zip(*points)
                ax.plot(xs, ys, label=label, linewidth=1 if label else None)
    for ax, key in zip(axes[:, 0], y_keys):
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(title)
    if any(label for label, _ in series):
        axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel(x_key)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_run(run: Path) -> list[Path]:
    """Write ``<csv stem>.png`` beside each known CSV in ``run``; returns the PNG paths."""
    written = []
    for name, (x_key, y_keys, title) in CURVES.items():
        path = run / name
        rows = _read(path) if path.exists() else []
        if rows:
            written.append(_draw([(None, rows)], x_key, y_keys, f"{title} — {run.name}", path.with_suffix(".png")))
    return written


def plot_runs(runs: list[Path], out: Path, labels: list[str] | None = None) -> Path:
    """One figure of several runs' curves overlaid (training seeds of one recipe, say), each run a line labelled
    with its folder (or ``labels``), from the first kind of CSV they all hold; written to ``out``.

    :raises ValueError: when the runs hold no kind of learning-curve CSV in common.
    """
    common = [name for name in CURVES if all((run / name).exists() for run in runs)]
    if not common:
        raise ValueError(f"{', '.join(map(str, runs))} hold no learning-curve file in common ({', '.join(CURVES)})")
    x_key, y_keys, title = CURVES[common[0]]
    series = [(label, _read(run / common[0])) for run, label in zip(runs, labels or [_label(run) for run in runs])]
    return _draw(series, x_key, y_keys, f"{title} — {len(runs)} runs", out)


def _label(run: Path) -> str:
    # A bundle's curves folder says nothing: name it by its bundle (models/hopper/seed1/gail/curves -> seed1/gail).
    parts = run.resolve().parts
    return "/".join(parts[-3:-1]) if parts[-1] == "curves" else run.name


def copy_curves(run: Path, bundle: Path) -> list[Path]:
    """Plot the run's curves and put them (CSV and PNG) in ``<bundle>/curves``, so the bundle carries how it was
    trained wherever it goes (a Ray job sends the bundle folder back, not the run directory)."""
    plot_run(run)
    out = bundle / "curves"
    copied = []
    for name in CURVES:
        for path in (run / name, (run / name).with_suffix(".png")):
            if path.exists():
                out.mkdir(parents=True, exist_ok=True)
                copied.append(Path(shutil.copy2(path, out / path.name)))
    return copied
