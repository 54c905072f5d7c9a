"""Tables (Markdown, CSV) and plots of sweep results, with the paper's numbers beside ours."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

# The paper's results (mean, std over 5 runs): Tables 1, 2 (action nuisance), 2b (state nuisance) and the
# motor / transition noise Tables 6 (Hopper), 7 (HalfCheetah), 8 (Walker2d).
_P = {
    "clean": {
        "Hopper": {"Expert": (3570, 0), "BC": (127, 85), "BC-Dropout": (169, 105), "GAIL": (3506, 337),
                   "GAIL-Reward-Only": (319, 123), "GAIL-Expert-Noise": (3602, 46), "IMPLANT": (3633, 50)},
        "HalfCheetah": {"Expert": (9892, 0), "BC": (-359, 247), "BC-Dropout": (-99, 229), "GAIL": (4059, 728),
                        "GAIL-Reward-Only": (-284, 77), "IMPLANT": (5240, 924)},
        "Walker2d": {"Expert": (4585, 0), "BC": (153, 162), "BC-Dropout": (344, 72), "GAIL": (3847, 635),
                     "GAIL-Reward-Only": (2, 5), "IMPLANT": (4403, 242)},
    },
    "action_nuisance": {
        "Hopper": {"BC": (209, 121), "BC-Dropout": (162, 108), "GAIL": (579, 484), "GAIL-Reward-Only": (515, 302),
                   "IMPLANT": (1717, 1262)},
        "HalfCheetah": {"BC": (-297, 308), "BC-Dropout": (-159, 300), "GAIL": (1367, 660),
                        "GAIL-Reward-Only": (-90, 90), "IMPLANT": (3890, 1080)},
        "Walker2d": {"BC": (160, 135), "BC-Dropout": (230, 120), "GAIL": (2052, 745), "GAIL-Reward-Only": (114, 191),
                     "IMPLANT": (3891, 585)},
    },
    "state_nuisance": {
        "Hopper": {"BC": (203, 115), "BC-Dropout": (213, 135), "GAIL": (1733, 1402), "GAIL-Reward-Only": (362, 41),
                   "IMPLANT": (3642, 85)},
        "HalfCheetah": {"BC": (-409, 233), "BC-Dropout": (-207, 229), "GAIL": (2492, 748),
                        "GAIL-Reward-Only": (-38, 131), "IMPLANT": (5465, 889)},
        "Walker2d": {"BC": (91, 175), "BC-Dropout": (422, 85), "GAIL": (2628, 1237), "GAIL-Reward-Only": (125, 197),
                     "IMPLANT": (4527, 308)},
    },
}
_NOISE = {  # Tables 6, 7, 8: columns sigma 0.1 0.2 0.5 1.0 (motor) / 0.001 0.002 0.005 0.01 (transition)
    "Hopper": {
        "motor": {"BC": [(114, 64), (117, 61), (179, 105), (123, 82)],
                  "BC-Dropout": [(156, 85), (163, 95), (158, 89), (142, 94)],
                  "GAIL": [(2572, 1008), (1360, 687), (598, 243), (252, 128)],
                  "GAIL-Reward-Only": [(293, 87), (268, 92), (160, 113), (49, 54)],
                  "GAIL-Expert-Noise": [(2716, 921), (1449, 667), (618, 264), (218, 136)],
                  "IMPLANT": [(3209, 714), (1764, 856), (596, 234), (269, 130)]},
        "transition": {"BC": [(123, 81), (116, 65), (137, 98), (114, 84)],
                       "BC-Dropout": [(175, 113), (165, 99), (161, 98), (151, 101)],
                       "GAIL": [(3209, 756), (2672, 1012), (1377, 901), (616, 563)],
                       "GAIL-Reward-Only": [(884, 230), (804, 269), (665, 296), (349, 215)],
                       "GAIL-Expert-Noise": [(2966, 1089), (2160, 1311), (875, 865), (323, 357)],
                       "IMPLANT": [(3557, 313), (2844, 915), (1301, 810), (598, 467)]},
    },
    "HalfCheetah": {
        "motor": {"BC": [(-375, 238), (-355, 241), (-409, 175), (-873, 102)],
                  "BC-Dropout": [(-114, 232), (-145, 252), (-272, 196), (-811, 193)],
                  "GAIL": [(3722, 650), (2960, 420), (1134, 270), (-413, 226)],
                  "GAIL-Reward-Only": [(-269, 111), (-293, 106), (-399, 97), (-833, 77)],
                  "GAIL-Expert-Noise": [(3314, 500), (2806, 405), (1190, 262), (-411, 193)],
                  "IMPLANT": [(4317, 486), (3259, 382), (1182, 237), (-416, 217)]},
        "transition": {"BC": [(-368, 244), (-360, 271), (-402, 214), (-426, 208)],
                       "BC-Dropout": [(-138, 209), (-115, 220), (-128, 219), (-139, 192)],
                       "GAIL": [(4113, 600), (4066, 748), (3865, 687), (3506, 640)],
                       "GAIL-Reward-Only": [(-271, 107), (-266, 109), (-287, 107), (-293, 117)],
                       "GAIL-Expert-Noise": [(3527, 527), (3429, 616), (3330, 633), (3064, 683)],
                       "IMPLANT": [(5212, 544), (5080, 486), (4716, 498), (4087, 444)]},
    },
    "Walker2d": {
        "motor": {"BC": [(152, 163), (144, 161), (55, 76), (10, 13)],
                  "BC-Dropout": [(350, 80), (345, 133), (211, 139), (25, 37)],
                  "GAIL": [(3603, 830), (2626, 1214), (608, 300), (185, 155)],
                  "GAIL-Reward-Only": [(32, 94), (25, 78), (12, 33), (3, 9)],
                  "GAIL-Expert-Noise": [(3456, 822), (2570, 1285), (572, 328), (171, 166)],
                  "IMPLANT": [(3666, 991), (2816, 1019), (596, 336), (214, 148)]},
        "transition": {"BC": [(162, 171), (156, 167), (145, 166), (119, 153)],
                       "BC-Dropout": [(338, 102), (327, 124), (302, 175), (261, 168)],
                       "GAIL": [(3835, 671), (3689, 921), (2096, 1412), (856, 938)],
                       "GAIL-Reward-Only": [(18, 67), (22, 79), (41, 95), (18, 67)],
                       "GAIL-Expert-Noise": [(3422, 779), (3317, 879), (2387, 1272), (1147, 876)],
                       "IMPLANT": [(4373, 307), (4202, 671), (2653, 1337), (1293, 1098)]},
    },
}
# GAIL-Expert-Noise without perturbation appears only in Tables 7 and 8 (sigma 0 column).
_P["clean"]["HalfCheetah"]["GAIL-Expert-Noise"] = (3481, 635)
_P["clean"]["Walker2d"]["GAIL-Expert-Noise"] = (3437, 787)
for environment, kinds in _NOISE.items():
    for kind, sigmas in (("motor", (0.1, 0.2, 0.5, 1.0)), ("transition", (0.001, 0.002, 0.005, 0.01))):
        for i, sigma in enumerate(sigmas):
            _P.setdefault(f"{kind} {sigma:g}", {})[environment] = {m: v[i] for m, v in kinds[kind].items()}
PAPER = _P


def paper_value(setting: str, environment: str, method: str) -> tuple[float, float] | None:
    return PAPER.get(setting, {}).get(environment, {}).get(method)


def aggregate(results: list[dict]) -> dict[tuple[str, str, str, int | None], list[float]]:
    """(environment, setting, method, horizon) -> episode returns over evaluation seeds, of the shipped bundles
    (training seed 0; :func:`by_training_seed` holds the others)."""
    table: dict[tuple, list[float]] = defaultdict(list)
    for r in results:
        if r.get("training_seed", 0) == 0:
            table[(r["environment"], r["setting"], r["method"], r.get("horizon"))].append(r["episode_return"])
    return table


# Student's t, 0.975 quantile, by degrees of freedom: the 95 % interval of a mean over a few training runs.
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228}


def mean_interval(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % t interval (0 for a single value)."""
    values = np.asarray(values, dtype=float)
    if len(values) < 2:
        return float(values.mean()), 0.0
    df = len(values) - 1
    z = 1.959964  # beyond the table, the Cornish-Fisher expansion of t in 1/df (within 0.001 from df 11 on)
    t = _T975.get(df, z + (z ** 3 + z) / (4 * df) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * df ** 2))
    return float(values.mean()), float(t * values.std(ddof=1) / np.sqrt(len(values)))


def by_training_seed(results: list[dict]) -> dict[tuple[str, str, str], dict[int, list[float]]]:
    """(environment, setting, method) -> {training seed: episode returns over evaluation seeds} (horizon cells
    of the ablation left out)."""
    table: dict[tuple, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in results:
        if r.get("horizon") is None:
            table[(r["environment"], r["setting"], r["method"])][r.get("training_seed", 0)].append(r["episode_return"])
    return table


def training_seed_table(results: list[dict], environment: str) -> str:
    """Settings as rows, methods as columns: the mean over training runs of each run's mean return over the
    evaluation seeds, ± the 95 % t interval over training runs, and each run's mean in brackets (the paper's
    ± is over training runs too). Only cells evaluated for more than one training run."""
    table = {k: v for k, v in by_training_seed(results).items() if k[0] == environment and len(v) > 1}
    methods = [m for m in _METHOD_ORDER if any(k[2] == m for k in table)]
    settings = [s for s in _SETTING_ORDER if any(k[1] == s for k in table)]
    if not table:
        return ""
    lines = ["| setting | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for setting in settings:
        means = {m: mean_interval([np.mean(v) for v in runs.values()])[0]
                 for (e, s, m), runs in table.items() if s == setting}
        best = max(means, key=means.get) if means else None
        cells = []
        for method in methods:
            runs = table.get((environment, setting, method))
            if not runs:
                cells.append("–")
                continue
            per_run = [np.mean(runs[k]) for k in sorted(runs)]
            mean, half = mean_interval(per_run)
            text = f"{mean:.0f} ± {half:.0f}"
            if method == best:
                text = f"**{text}**"
            evaluations = sorted({len(v) for v in runs.values()})
            text += f" [{', '.join(f'{x:.0f}' for x in per_run)}; {len(runs)} runs × {'/'.join(map(str, evaluations))}]"
            cells.append(text)
        lines.append(f"| {setting} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def improvement_over_training_seeds(results: list[dict], environment: str | list[str],
                                    settings: list[str]) -> dict | None:
    """The headline figure per training run: for each training seed, IMPLANT's mean relative improvement over the
    best other imitation method of the same training seed (averaged over the environments' settings); the mean
    over training seeds with its 95 % t interval. Methods not evaluated for every training seed are left out, and
    so are settings whose IMPLANT lacks a training run that another setting has (a sweep still under way): they
    would otherwise narrow every setting's figure to the runs they share."""
    environments = [environment] if isinstance(environment, str) else list(environment)
    table = by_training_seed(results)
    runs_seen = {k for env in environments for setting in settings for k in table.get((env, setting, "IMPLANT"), {})}
    per_setting: list[dict[int, float]] = []  # one {training seed: gain} per (environment, setting)
    for env in environments:
        for setting in settings:
            ours = table.get((env, setting, "IMPLANT"))
            if not ours or set(ours) != runs_seen:
                continue
            others = {m: runs for (e, s, m), runs in table.items()
                      if e == env and s == setting and m not in ("IMPLANT", "Expert") and set(runs) >= set(ours)}
            if not others:
                continue
            gains = {}
            for k in ours:
                best = max(np.mean(runs[k]) for runs in others.values())
                gains[k] = (np.mean(ours[k]) - best) / abs(best)
            per_setting.append(gains)
    if len(runs_seen) < 2 or not per_setting:
        return None
    per_seed = {k: float(np.mean([g[k] for g in per_setting])) for k in sorted(runs_seen)}
    mean, half = mean_interval(list(per_seed.values()))
    return {"improvement": mean, "ci95": (mean - half, mean + half), "per_training_seed": per_seed,
            "settings": len(per_setting)}


def _fmt(values: list[float] | None) -> str:
    if not values:
        return ""
    return f"{np.mean(values):.0f} ± {np.std(values):.0f} (n={len(values)})"


def write_tables(results: list[dict], out: Path, title: str, note: str = "") -> Path:
    """A Markdown table per environment (rows: methods; columns: settings, ours and the paper's) and a CSV."""
    out.mkdir(parents=True, exist_ok=True)
    table = aggregate([r for r in results if r.get("horizon") is None])
    envs = sorted({k[0] for k in table})
    rows_csv = []
    lines = [f"# {title}", "", note, ""] if note else [f"# {title}", ""]
    for env in envs:
        settings = [s for s in _SETTING_ORDER if any(k[0] == env and k[1] == s for k in table)]
        methods = [m for m in _METHOD_ORDER if any(k[0] == env and k[2] == m for k in table)]
        lines += [f"## {env}", "", "| method | " + " | ".join(settings) + " |",
                  "|---|" + "---|" * len(settings)]
        for method in methods:
            cells = []
            for setting in settings:
                ours = table.get((env, setting, method, None))
                paper = paper_value(setting, env, method)
                text = _fmt(ours) or "–"
                if paper is not None:
                    text += f"<br>paper {paper[0]:.0f} ± {paper[1]:.0f}"
                cells.append(text)
                if ours:
                    rows_csv.append({"environment": env, "setting": setting, "method": method,
                                     "mean": round(float(np.mean(ours)), 1), "std": round(float(np.std(ours)), 1),
                                     "n": len(ours), "paper_mean": paper[0] if paper else "",
                                     "paper_std": paper[1] if paper else ""})
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        lines.append("")
    path = out / "results.md"
    path.write_text("\n".join(lines) + "\n")
    with (out / "results.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["environment", "setting", "method", "mean", "std", "n", "paper_mean",
                                               "paper_std"])
        writer.writeheader()
        writer.writerows(rows_csv)
    return path


def compact_table(results: list[dict], environment: str) -> str:
    """Settings as rows, methods as columns: ``mean ± std [paper mean]``, the best imitation method in bold; a cell
    with fewer or more seeds than most says ``(n=...)``."""
    table = aggregate([r for r in results if r.get("horizon") is None and r["environment"] == environment])
    methods = [m for m in _METHOD_ORDER if any(k[2] == m for k in table)]
    settings = [s for s in _SETTING_ORDER if any(k[1] == s for k in table)]
    counts = [len(v) for v in table.values()]
    usual = max(set(counts), key=counts.count) if counts else 0
    lines = ["| setting | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for setting in settings:
        means = {m: np.mean(v) for (e, s, m, h), v in table.items() if s == setting and m != "Expert"}
        best = max(means, key=means.get) if means else None
        cells = []
        for method in methods:
            values = table.get((environment, setting, method, None))
            if not values:
                cells.append("–")
                continue
            text = f"{np.mean(values):.0f} ± {np.std(values):.0f}"
            if method == best:
                text = f"**{text}**"
            if len(values) != usual:
                text += f" (n={len(values)})"
            paper = paper_value(setting, environment, method)
            if paper is not None:
                text += f" [{paper[0]:.0f}]"
            cells.append(text)
        lines.append(f"| {setting} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_METHOD_ORDER = ["Expert", "BC", "BC-Dropout", "GAIL", "GAIL-Reward-Only", "GAIL-Expert-Noise", "IMPLANT"]
_SETTING_ORDER = ["clean", "motor 0.1", "motor 0.2", "motor 0.5", "motor 1", "transition 0.001",
                  "transition 0.002", "transition 0.005", "transition 0.01", "action_nuisance", "state_nuisance"]


def improvement(results: list[dict], environment: str | list[str], settings: list[str], rng_seed: int = 0,
                resamples: int = 2000) -> dict | None:
    """Mean relative improvement of IMPLANT over the best other imitation method per setting (the paper's
    headline figure), with a bootstrap 95% interval over seeds. Several environments average over every
    (environment, setting) pair, as the paper's headline does."""
    environments = [environment] if isinstance(environment, str) else list(environment)
    rng = np.random.default_rng(rng_seed)
    per_setting = []
    baseline_fractions = []  # |best baseline's mean| / the expert's clean mean, per setting where there is one
    for env in environments:
        table = aggregate([r for r in results if r.get("horizon") is None and r["environment"] == env])
        expert = table.get((env, "clean", "Expert", None))
        for setting in settings:
            ours = table.get((env, setting, "IMPLANT", None))
            others = {m: v for (e, s, m, h), v in table.items() if s == setting and m not in ("IMPLANT", "Expert")}
            if not ours or not others:
                continue
            per_setting.append((np.asarray(ours), [np.asarray(v) for v in others.values()]))
            if expert and np.mean(expert) > 0:
                best = max(np.mean(v) for v in others.values())
                baseline_fractions.append(abs(best) / float(np.mean(expert)))
    if not per_setting:
        return None

    def statistic(samples):
        gains = []
        for ours, others in samples:
            best = max(o.mean() for o in others)
            gains.append((ours.mean() - best) / abs(best))
        return float(np.mean(gains))

    point = statistic(per_setting)
    boot = []
    for _ in range(resamples):
        boot.append(statistic([(rng.choice(o, len(o)), [rng.choice(x, len(x)) for x in xs]) for o, xs in per_setting]))
    low, high = np.percentile(boot, [2.5, 97.5])
    # The difference in return beside the ratio: over a baseline near zero (Ant's GAIL) the ratio means little.
    difference = float(np.mean([ours.mean() - max(o.mean() for o in others) for ours, others in per_setting]))
    return {"improvement": point, "ci95": (float(low), float(high)), "settings": len(per_setting),
            "difference": difference,
            "smallest_baseline_fraction": min(baseline_fractions) if baseline_fractions else None}


def figure_legend(fig, axes) -> bool:
    """One legend below the figure for every label of its panels (each once); False when there is none."""
    labels: dict[str, object] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            labels.setdefault(label, handle)
    if labels:
        fig.legend(list(labels.values()), list(labels), loc="lower center", ncol=len(labels), fontsize=8)
    return bool(labels)


_NOISE_LEVELS = {"motor": (0.0, 0.1, 0.2, 0.5, 1.0), "transition": (0.0, 0.001, 0.002, 0.005, 0.01)}


def robustness_points(results: list[dict], environment: str, over_training_runs: bool = False
                      ) -> dict[tuple[str, str], list[tuple[float, float, float]]]:
    """(noise kind, method) -> [(sigma, return / the expert's clean return, error bar)], sigma 0 being clean: what
    Figure 1 draws. Training run 0 with standard errors over evaluation seeds, or with ``over_training_runs`` the
    mean over training runs of each run's mean with its 95 % t interval, from the cells evaluated for more than one
    run. Empty without the expert's clean cells."""
    plain = [r for r in results if r.get("horizon") is None and r["environment"] == environment]
    expert = aggregate(plain).get((environment, "clean", "Expert", None))
    if not expert:
        return {}
    scale = float(np.mean(expert))
    table = by_training_seed(plain)

    def point(setting: str, method: str) -> tuple[float, float] | None:
        runs = table.get((environment, setting, method), {})
        if over_training_runs:
            chosen = runs if len(runs) > 1 else {}
        else:
            chosen = {0: runs[0]} if 0 in runs else {}
        return _point_and_bar(chosen)[:2] if chosen else None

    points = {}
    for kind, sigmas in _NOISE_LEVELS.items():
        for method in _METHOD_ORDER[1:]:
            found = [(sigma, point("clean" if sigma == 0 else f"{kind} {sigma:g}", method)) for sigma in sigmas]
            line = [(sigma, p[0] / scale, p[1] / scale) for sigma, p in found if p]
            if len(line) > 1:
                points[(kind, method)] = line
    return points


def robustness_plot(results: list[dict], environment: str, out: Path, over_training_runs: bool = False) -> Path | None:
    """Figure 1 (:func:`robustness_points`) as ``robustness_<env>.png``, or over training runs as
    ``robustness_<env>_over_runs.png``; None where there is nothing to draw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = robustness_points(results, environment, over_training_runs)
    if not points:
        return None
    # A panel per noise kind the cells have (a grid of motor noise only, as Ant's, draws no empty panel).
    kinds = [kind for kind in _NOISE_LEVELS if any(k == kind for k, _ in points)]
    fig, axes = plt.subplots(1, len(kinds), figsize=(5 * len(kinds), 3.8), squeeze=False)
    axes = list(axes[0])
    what = "over training runs (bars: 95 % interval)" if over_training_runs else "training run 0"
    for ax, kind in zip(axes, kinds):
        linthresh = 0.1 if kind == "motor" else 0.001
        methods = [m for m in _METHOD_ORDER[1:] if (kind, m) in points]
        for k, method in enumerate(methods):
            xs, ys, es = zip(*points[(kind, method)])
            # Each method a little to the side, so that wide error bars (three runs) do not hide one another.
            dodge = k - (len(methods) - 1) / 2
            xs = [x * 10 ** (0.012 * dodge) if x else 0.02 * linthresh * dodge for x in xs]
            ax.errorbar(xs, ys, yerr=es, marker="o", markersize=4, capsize=2, elinewidth=0.8, label=method)
        ax.set_xscale("symlog", linthresh=linthresh)
        ax.set_xlabel(f"{kind} noise sigma")
        ax.set_ylabel("return / expert return")
        ax.set_title(f"{environment}: {kind} noise, {what}", fontsize=10)
        ax.grid(alpha=0.3)
    figure_legend(fig, axes)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    path = out / f"robustness_{environment}{'_over_runs' if over_training_runs else ''}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def by_horizon(results: list[dict], environment: str) -> dict[tuple[str, int], dict[int, list[float]]]:
    """(setting, horizon) -> {training seed: IMPLANT's episode returns over evaluation seeds}: the cells of the
    horizon ablation (``implant-eval ablation``) of one environment."""
    table: dict[tuple, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in results:
        if r.get("horizon") is not None and r["environment"] == environment and r["method"] == "IMPLANT":
            table[(r["setting"], r["horizon"])][r.get("training_seed", 0)].append(r["episode_return"])
    return table


def _point_and_bar(runs: dict[int, list[float]]) -> tuple[float, float, str]:
    """Mean, error bar and what the bar is: over training runs where there are several (the mean of each run's
    mean, its 95 % t interval), else over evaluation seeds (standard error)."""
    if len(runs) > 1:
        mean, half = mean_interval([np.mean(v) for _, v in sorted(runs.items())])
        return mean, half, "95 % interval over training runs"
    (values,) = runs.values()
    return float(np.mean(values)), float(np.std(values) / np.sqrt(len(values))), "standard error over evaluation seeds"


def horizon_table(results: list[dict], environment: str) -> str:
    """The horizon study as a table: settings as rows, H as columns; over training runs where the ablation has
    several (mean ± 95 % interval [each run's mean; runs × evaluation seeds]), else over evaluation seeds."""
    table = by_horizon(results, environment)
    if not table:
        return ""
    horizons = sorted({h for _, h in table})
    settings = [s for s in _SETTING_ORDER if any(k[0] == s for k in table)]
    lines = ["| setting | " + " | ".join(f"H = {h}" for h in horizons) + " |", "|---|" + "---|" * len(horizons)]
    for setting in settings:
        cells = []
        for h in horizons:
            runs = table.get((setting, h))
            if not runs:
                cells.append("–")
                continue
            mean, half, _ = _point_and_bar(runs)
            evaluations = "/".join(map(str, sorted({len(v) for v in runs.values()})))
            if len(runs) > 1:
                per_run = ", ".join(f"{np.mean(v):.0f}" for _, v in sorted(runs.items()))
                cells.append(f"{mean:.0f} ± {half:.0f} [{per_run}; {len(runs)} runs × {evaluations}]")
            else:
                cells.append(f"{mean:.0f} ± {half:.0f} (n={evaluations})")
        lines.append(f"| {setting} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def horizon_plot(results: list[dict], environment: str, out: Path) -> Path | None:
    """Figure 3: IMPLANT's normalised return against the planning horizon H, per setting; over training runs where
    the ablation has several."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = by_horizon(results, environment)
    if not table:
        return None
    expert = aggregate(results).get((environment, "clean", "Expert", None))
    scale = float(np.mean(expert)) if expert else 1.0
    fig, ax = plt.subplots(figsize=(6, 3.8))
    bars = set()
    for setting in sorted({s for s, _ in table}, key=_SETTING_ORDER.index):
        hs = sorted(h for s, h in table if s == setting)
        points = [_point_and_bar(table[(setting, h)]) for h in hs]
        bars |= {what for _, _, what in points}
        ax.errorbar(hs, [m / scale for m, _, _ in points], yerr=[e / scale for _, e, _ in points], marker="o",
                    capsize=2, label=setting)
    ax.set_xlabel("planning horizon H (B = 10)")
    ax.set_ylabel("return / expert return" if expert else "return")
    ax.set_title(f"{environment}: effect of the horizon (bars: {'; '.join(sorted(bars))})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / f"horizon_{environment}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
