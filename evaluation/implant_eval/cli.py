"""``implant-eval``: run evaluation sweeps on Ray and turn their results into tables and plots.

    implant-eval sweep --envs Hopper --seeds 0 1 2 3 4 --results results/hopper      # the paper's grid
    implant-eval ablation --env Hopper --horizons 0 10 50 100 --budget 10 --results results/hopper
    implant-eval tables --results results/hopper
    implant-eval tables --results results/hopper results/walker2d results/halfcheetah --out results  # all envs
    implant-eval experts --models models --fresh results/fresh --out results/experts  # experts vs the paper's

An interrupted sweep resumes: cells that already have a result are not run again.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from implant_core.envs import ENV_NAMES, canonical_env_name
from implant_eval.sweep import METHODS, SETTINGS, available, grid, run_sweep, setting_key


def _load(results: Path) -> list[dict]:
    """The cell records of a results folder.

    :raises ValueError: for a folder that does not exist or holds no cells."""
    if not results.is_dir():
        raise ValueError(f"no results folder {results}")
    cells = sorted((results / "cells").glob("*.json"))
    if not cells:
        raise ValueError(f"{results} holds no cells (cells/*.json): run implant-eval sweep --results {results} first")
    return [json.loads(p.read_text()) for p in cells]


# Below this fraction of the expert's clean return, a best baseline's mean is too near zero for the relative
# improvement to mean much (printed with the difference in return instead).
NEAR_ZERO_BASELINE = 0.05
# implant-run's and the bench's names for methods, accepted here as aliases (names are matched case-insensitively).
METHOD_ALIASES = {"policy": "GAIL", "reward_only": "GAIL-Reward-Only", "bc_dropout": "BC-Dropout",
                  "gail_expert_noise": "GAIL-Expert-Noise"}


def canonical(names: list[str], known, what: str, aliases: dict[str, str] | None = None) -> list[str]:
    """Each name as the sweep spells it (``implant`` -> ``IMPLANT``, ``hopper`` -> ``Hopper``).

    :raises ValueError: naming the unknown ones and every accepted name."""
    by_key = {name.lower(): name for name in known} | {k.lower(): v for k, v in (aliases or {}).items()}
    unknown = [name for name in names if name.lower() not in by_key]
    if unknown:
        raise ValueError(f"unknown {what} {', '.join(map(repr, unknown))}; {what}: {', '.join(known)}")
    return [by_key[name.lower()] for name in names]


def _tables(args: argparse.Namespace) -> None:
    from implant_eval.tables import (
        compact_table,
        horizon_plot,
        horizon_table,
        improvement,
        improvement_over_training_seeds,
        robustness_plot,
        training_seed_table,
        write_tables,
    )

    folders = [Path(f) for f in args.results]
    results = [r for folder in folders for r in _load(folder)]
    if args.out is None and len(folders) > 1:
        raise ValueError("several --results folders need --out")
    out = Path(args.out) if args.out else folders[0]
    out.mkdir(parents=True, exist_ok=True)
    path = write_tables(results, out, args.title)
    envs = sorted({r["environment"] for r in results})
    summary = {}
    # Over training runs first (the paper's ±), where there are several; then the shipped bundles over
    # evaluation seeds.
    over_runs = {env: training_seed_table(results, env) for env in envs}
    over_runs = {env: text for env, text in over_runs.items() if text}
    if over_runs:
        text = "".join(f"## {env}: mean over training runs ± 95 % interval [each run's mean; runs × evaluation "
                       f"seeds]\n\n{table}\n" for env, table in over_runs.items())
        (out / "training_seeds.md").write_text(text)
    horizons = {env: horizon_table(results, env) for env in envs}
    horizons = {env: text for env, text in horizons.items() if text}
    if horizons:
        (out / "horizon.md").write_text("".join(
            f"## {env}: IMPLANT's return against the planning horizon H (B = 10)\n\n{table}\n"
            for env, table in horizons.items()))
    (out / "summary.md").write_text("".join(f"## {env}: over training runs (mean ± 95 % t interval over runs)\n\n"
                                            f"{over_runs[env]}\n" if env in over_runs
                                            else "" for env in envs)
                                    + "".join(f"## {env}\n\n" + compact_table(results, env) + "\n"
                                              + (f"### {env}: the horizon study\n\n{horizons[env]}\n"
                                                 if env in horizons else "") for env in envs))
    perturbed_settings = [s for s in SETTINGS if s != "clean"]
    # The dynamics perturbations without the causal-confusion ones, whose low baselines make large ratios.
    parts = {"clean": ["clean"], "perturbed": perturbed_settings,
             "motor_and_transition": [s for s, p in SETTINGS.items() if p.kind in ("motor", "transition")]}

    def headline(environments) -> dict:
        """The headline figures, over evaluation seeds and (where there are several) over training runs."""
        figures = {part: improvement(results, environments, settings) for part, settings in parts.items()}
        runs = {part: improvement_over_training_seeds(results, environments, settings)
                for part, settings in parts.items()}
        if any(runs.values()):
            figures["over_training_seeds"] = runs
        return figures

    for env in envs:
        summary[env] = headline(env)
        for name in (robustness_plot(results, env, out), robustness_plot(results, env, out, over_training_runs=True),
                     horizon_plot(results, env, out)):
            if name:
                print(f"wrote {name}")
    if len(envs) > 1:
        summary["all"] = headline(envs)
    (out / "improvement.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {path}")
    for env, s in summary.items():
        for key, value in s.items():
            if key == "over_training_seeds":
                for part, v in value.items():
                    if v:
                        low, high = v["ci95"]
                        print(f"{env}: IMPLANT vs the best baseline, {part}, over {len(v['per_training_seed'])} "
                              f"training runs: {100 * v['improvement']:+.1f}% (95% interval {100 * low:+.1f}% .. "
                              f"{100 * high:+.1f}%)")
            elif value:
                low, high = value["ci95"]
                fraction = value.get("smallest_baseline_fraction")
                caveat = (f"; the best baseline's mean is {100 * fraction:.1f} % of the expert's clean return in a "
                          f"setting, too near zero for a ratio to mean much" if fraction is not None
                          and fraction < NEAR_ZERO_BASELINE else "")
                print(f"{env}: IMPLANT vs the best baseline, {key}: {100 * value['improvement']:+.1f}% "
                      f"(95% CI {100 * low:+.1f}% .. {100 * high:+.1f}%, {value['settings']} settings); "
                      f"IMPLANT − best {value['difference']:+.0f} per episode{caveat}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="implant-eval", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    defaults = argparse.ArgumentDefaultsHelpFormatter
    names = (f"environments: {', '.join(ENV_NAMES)}; methods: {', '.join(METHODS)} (also implant-run's: implant, "
             f"policy = GAIL, reward_only, expert); settings: {', '.join(map(repr, SETTINGS))}; any case")
    sweep = sub.add_parser("sweep", help="method x environment x setting x seed", epilog=names,
                           formatter_class=defaults)
    sweep.add_argument("--envs", nargs="+", default=["Hopper"])
    sweep.add_argument("--methods", nargs="+", default=list(METHODS))
    sweep.add_argument("--settings", nargs="+", default=list(SETTINGS))
    sweep.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4], help="evaluation seeds")
    ablation = sub.add_parser("ablation", help="IMPLANT's horizon ablation (Figure 3)", epilog=names,
                              formatter_class=defaults)
    ablation.add_argument("--env", default="Hopper")
    ablation.add_argument("--horizons", nargs="+", type=int, default=[0, 10, 50, 100])
    ablation.add_argument("--budget", type=int, default=10)
    ablation.add_argument("--settings", nargs="+", default=["clean", "motor 0.1", "transition 0.005"])
    ablation.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    for p in (sweep, ablation):
        p.add_argument("--training-seeds", nargs="+", type=int, default=[0],
                       help="training runs whose bundles to evaluate (0: models/<env>/..., k: models/<env>/seed<k>/)")
        p.add_argument("--results", required=True, help="results folder (cells/ inside; resumable)")
        p.add_argument("--models", default=None, help="models folder (default: $IMPLANT_MODELS, else ./models "
                       "where there is one, else the checkout's shipped models)")
        p.add_argument("--max-steps", type=int, default=1000)
        p.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray)")
        p.add_argument("--num-cpus", type=int, default=None, help="local Ray workers (default: all cores)")
    tables = sub.add_parser("tables", help="Markdown/CSV tables, improvement figures and plots",
                            formatter_class=defaults)
    tables.add_argument("--results", nargs="+", required=True, help="one or more results folders")
    tables.add_argument("--out", default=None, help="where tables and plots go (default: the one results folder)")
    tables.add_argument("--title", default="IMPLANT on this stack")
    experts = sub.add_parser("experts", help="the shipped experts' learning curves and fresh-seed returns against "
                                             "the paper's (table and plot)")
    experts.add_argument("--models", default=None,
                         help="models folder, <env>/expert inside (default: $IMPLANT_MODELS, else ./models where "
                         "there is one, else the checkout's)")
    experts.add_argument("--fresh", required=True, help="results folder of a sweep over fresh seeds with Expert")
    experts.add_argument("--out", required=True, help="where experts.md, experts.json and experts.png go")
    args = parser.parse_args(argv)
    try:
        return _run(args)
    except ValueError as error:
        print(f"implant-eval {args.command}: error: {error}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from implant_core.bundle import shipped_models_directory

    if args.command == "tables":
        _tables(args)
        return 0
    models = Path(args.models) if args.models else shipped_models_directory()
    if args.command == "experts":
        from implant_eval.experts import write_experts

        path = write_experts(models, _load(Path(args.fresh)), Path(args.out))
        print(path.read_text(), end="")
        return 0
    settings = [setting_key(s) for s in args.settings]
    if args.command == "sweep":
        cells = grid([canonical_env_name(e) for e in args.envs],
                     canonical(args.methods, list(METHODS), "methods", METHOD_ALIASES), settings, args.seeds,
                     max_steps=args.max_steps, training_seeds=args.training_seeds)
    else:
        cells = grid([canonical_env_name(args.env)], ["IMPLANT"], settings, args.seeds,
                     budget=args.budget, horizons=args.horizons, max_steps=args.max_steps,
                     training_seeds=args.training_seeds)
    missing = [cell for cell in cells if not available(cell, models)]
    if len(missing) == len(cells):
        raise ValueError(f"no bundle for any of the {len(cells)} cells in {models} (the first: "
                         f"{missing[0].bundle_path(models)}); --models names the folder")
    start = time.monotonic()
    results = run_sweep(cells, Path(args.results), models, args.address, args.num_cpus)
    print(f"{len(results)} of {len(cells)} cells have results ({time.monotonic() - start:.0f} s)")
    if len(results) < len(cells):
        print(f"implant-eval {args.command}: {len(cells) - len(results)} cells have no bundle in {models} "
              f"(listed above)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
