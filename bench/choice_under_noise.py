"""What IMPLANT's choice among its candidates does under a heavy perturbation: GAIL's mean action, one policy
sample executed as it is (B = 1, H = 0), the best of B samples by the learned value alone (H = 0), and the paper's
planner (the task file's B and H), on the grid's seeds and noise, for each training run's GAIL bundle.

On Hopper's TQC-expert models IMPLANT fell sooner than GAIL's policy at motor 0.5 (median 21 steps against 124);
this says whether the samples, the learned value's ranking of them or the rollouts cost it. Episodes run as
`implant-eval sweep` runs them (the planner's episode equals the grid's IMPLANT cell for the same seed).

    .venv/bin/python bench/choice_under_noise.py --models training_runs/next/models --runs 1 2
    .venv/bin/python bench/choice_under_noise.py --env Hopper --setting "motor 0.2" --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
from pathlib import Path

from implant_eval.episode import run_episode
from implant_eval.sweep import SETTINGS

from implant_core.bundle import ModelBundle, default_models_directory, shipped_bundle_path

# (label, planner method, budget, horizon); None: the task file's.
ARMS = (("GAIL's mean action", "policy", None, None), ("one sample (B = 1, H = 0)", "implant", 1, 0),
        ("best of B by the value (H = 0)", "implant", None, 0),
        ("IMPLANT (the task file's B, H)", "implant", None, None))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Hopper")
    parser.add_argument("--models", default=None, help="models folder (default: the shipped models/)")
    parser.add_argument("--runs", type=int, nargs="+", default=[0, 1, 2], help="training runs (seed<k>/gail)")
    parser.add_argument("--setting", default="motor 0.5", choices=list(SETTINGS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = parser.parse_args()
    models = Path(args.models) if args.models else default_models_directory()
    print(f"{args.env}, {args.setting}, seeds {args.seeds}: mean return (episode lengths)")
    for run in args.runs:
        agent = f"seed{run}/gail" if run else "gail"
        bundle = ModelBundle.load(shipped_bundle_path(models, args.env, agent), environment=args.env)
        for label, method, budget, horizon in ARMS:
            outcomes = [run_episode(bundle, method, dataclasses.replace(SETTINGS[args.setting], seed=seed), seed,
                                    budget, horizon) for seed in args.seeds]
            lengths = ", ".join(str(o.length) for o in outcomes)
            print(f"run {run}  {label:32s} {statistics.mean(o.episode_return for o in outcomes):7.0f}  ({lengths})",
                  flush=True)


if __name__ == "__main__":
    main()
