"""Learning curves: every run directory's CSV logs as PNG plots."""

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


def plot_run(run: Path) -> list[Path]:
    """Write ``<csv stem>.png`` beside each known CSV in ``run``; returns the PNG paths."""
    written = []
    for name, (x_key, y_keys, title) in CURVES.items():
        path = run / name
        if not path.exists():
            continue
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            continue
        fig, axes = plt.subplots(len(y_keys), 1, figsize=(7, 2.4 * len(y_keys)), sharex=True, squeeze=False)
        for ax, key in zip(axes[:, 0], y_keys):
            points = [(float(r[x_key]), float(r[key])) for r in rows if r.get(key) not in ("", None)]
            if points:
                xs, ys = zip(*points)
                ax.plot(xs, ys)
            ax.set_ylabel(key)
            ax.grid(alpha=0.3)
        axes[0, 0].set_title(f"{title} — {run.name}")
        axes[-1, 0].set_xlabel(x_key)
        fig.tight_layout()
        out = path.with_suffix(".png")
        fig.savefig(out, dpi=110)
        plt.close(fig)
        written.append(out)
    return written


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
