"""Command line of the training pipeline: ``implant-train <subcommand>``.

    implant-train expert --env Hopper --out training_runs/hopper_expert          # SAC, resumable
    implant-train export-expert --run training_runs/hopper_expert --out models/hopper/expert
    implant-train demos --expert models/hopper/expert --out models/hopper/demos.npz
    implant-train demos --from-bag runs/teleop1/run.mcap runs/teleop2/run.mcap --out models/hopper/demos.npz
    implant-train bc --demos models/hopper/demos.npz --out models/hopper/bc [--dropout 0.2]
    implant-train gail --demos models/hopper/demos.npz --run training_runs/hopper_gail --out models/hopper/gail
        [--expert-noise 0.05] [--nuisance action|state]
    implant-train pipeline --env Hopper --seeds 0 1 2 [--address ray://head:10001]   # all of it, as Ray tasks
    implant-train cards models/hopper --out models/hopper/cards.md                    # the bundles' cards, a table
    implant-train evaluate-cards models/hopper            # cards' evaluations again, the action clipped (old cards)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from implant_core.envs import ENV_NAMES
from implant_core.files import atomic_save
from implant_training import arguments
from implant_training.configs import BCConfig, ExpertConfig, GailConfig
from implant_training.stages import NUISANCE_VARIANTS, UsageError


def _expert(args: argparse.Namespace) -> None:
    from implant_training import stages

    stages.expert(arguments.from_options(ExpertConfig, args), args.out, command=args.invocation)


def _export_expert(args: argparse.Namespace) -> None:
    from implant_training import stages

    stages.export_expert(args.run, args.out, args.checkpoint, args.eval_episodes, command=args.invocation)


def _demos(args: argparse.Namespace) -> None:
    from implant_training import stages

    stages.demos(args.expert, args.out, args.episodes, args.seed, command=args.invocation, from_bags=args.from_bag,
                 environment=args.env, min_return_fraction=args.min_return_fraction)


def _bc(args: argparse.Namespace) -> None:
    from implant_training import stages

    stages.bc(args.demos, args.out, arguments.from_options(BCConfig, args), args.nuisance, args.eval_episodes,
              command=args.invocation)


def _gail(args: argparse.Namespace) -> None:
    from implant_training import stages

    stages.gail(args.demos, args.run, args.out, arguments.from_options(GailConfig, args), args.nuisance,
                args.eval_episodes, command=args.invocation)


def _pipeline(args: argparse.Namespace) -> None:
    from implant_training.jobs import Budgets, JobsFailed, pipeline, run_jobs

    budgets = arguments.from_options(Budgets, args)
    jobs = [job for env in args.env for job in pipeline(env, args.seeds, budgets, tuple(args.stages))]
    try:
        records = run_jobs(jobs, Path(args.models), Path(args.runs), address=args.address, num_cpus=args.num_cpus,
                           progress=not args.no_progress, shown_roots=(args.models, args.runs))
        failed = []
    except JobsFailed as error:
        records, failed = error.records, error.failed
    for record in records:
        print(f"{record['job']}: {record['wall_s']:.0f} s on node {record['node'][:12]} -> {record['product']}")
    for name, why in failed:
        print(f"{name}: FAILED: {why}")
    print(f"{len(records)} job(s) ran, {len(failed)} failed, {len(jobs) - len(records) - len(failed)} product(s) "
          f"were already in {args.models}")
    if failed:
        raise SystemExit(1)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="implant-train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    # Every subcommand's --help shows its defaults.
    add_parser = sub.add_parser
    sub.add_parser = lambda *a, **k: add_parser(*a, formatter_class=argparse.ArgumentDefaultsHelpFormatter, **k)

    expert = sub.add_parser("expert", help="train a SAC or TQC expert on the true reward (resumable)")
    arguments.add_options(expert, ExpertConfig)
    expert.add_argument("--out", required=True, help="run directory (resumed if it holds a checkpoint)")
    expert.set_defaults(func=_expert)

    export = sub.add_parser("export-expert", help="export a SAC run's actor as a model bundle")
    export.add_argument("--run", required=True)
    export.add_argument("--out", required=True)
    export.add_argument("--checkpoint", choices=["best", "last"], default="best")
    export.add_argument("--eval-episodes", type=int, default=10)
    export.set_defaults(func=_export_expert)

    demos = sub.add_parser("demos", help="roll out an expert bundle, or read recorded runs, and store whole "
                                         "trajectories")
    source = demos.add_mutually_exclusive_group(required=True)
    source.add_argument("--expert", help="expert model bundle")
    source.add_argument("--from-bag", nargs="+", metavar="MCAP", help="recorded runs of the stack (implant-run's "
                        "run.mcap): their whole episodes, whatever drove the robot")
    demos.add_argument("--env", type=arguments.environment, help="with --from-bag: the robot the recordings must "
                       "be of (a task file's path for a robot of the user's)")
    demos.add_argument("--episodes", type=int, default=10)
    demos.add_argument("--seed", type=int, default=1000)
    demos.add_argument("--min-return-fraction", type=float, default=0.8,
                       help="with --expert: leave out an episode below this fraction of the median return (and 3 "
                            "robust standard deviations below it), a fall or a flip, and roll out the next seed "
                            "instead; 0 keeps every episode")
    demos.add_argument("--out", required=True, help=".npz file")
    demos.set_defaults(func=_demos)

    for name, config, helptext in (
            ("bc", BCConfig, "behavioural cloning (--dropout 0.2 for BC-Dropout)"),
            ("gail", GailConfig, "GAIL with a TRPO generator; its critic is IMPLANT's value function")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--demos", required=True, help=".npz written by `demos`")
        p.add_argument("--nuisance", choices=list(NUISANCE_VARIANTS), default="none",
                       help="confounded observation for the causal-confusion experiments")
        arguments.add_options(p, config)
        p.add_argument("--eval-episodes", type=int, default=10)
        if name == "gail":
            p.add_argument("--run", required=True, help="run directory for checkpoints and curves (resumable)")
        p.add_argument("--out", required=True, help="model bundle folder")
        p.set_defaults(func=_bc if name == "bc" else _gail)

    from implant_training.jobs import STAGES, Budgets

    jobs = sub.add_parser("pipeline", help="every stage (expert, demonstrations, BC, GAIL and its variants) for "
                          "environments and training seeds, as Ray tasks (local, or a cluster's --address)")
    jobs.add_argument("--env", nargs="+", type=arguments.environment, default=["Hopper"],
                      help=f"environments: {', '.join(ENV_NAMES)} (any case), or task files' paths "
                           "(docs/your-robot.md)")
    jobs.add_argument("--seeds", nargs="+", type=int, default=[0], help="training seeds of BC and GAIL")
    jobs.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    jobs.add_argument("--models", default="models", help="where the bundles go (and are found: those are skipped)")
    jobs.add_argument("--runs", default="training_runs", help="checkpoints, on the node that runs each job")
    jobs.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray)")
    jobs.add_argument("--num-cpus", type=int, default=None, help="local Ray: CPUs (default: every core)")
    arguments.add_options(jobs, Budgets)
    jobs.add_argument("--no-progress", action="store_true")
    jobs.set_defaults(func=_pipeline)

    plot = sub.add_parser("plot", help="write PNG learning curves for a run directory, or several runs' overlaid")
    plot.add_argument("run", nargs="+", help="run directories (or bundles' curves folders)")
    plot.add_argument("--out", help="with several runs: the PNG of their curves overlaid (required)")
    plot.set_defaults(func=_plot)

    cards = sub.add_parser("cards", help="a Markdown table of the model bundles under a folder, from their cards")
    cards.add_argument("models", help="a folder of bundles (searched through), e.g. models/hopper")
    cards.add_argument("--out", help="write the table to this file instead of printing it")
    cards.set_defaults(func=_cards)
    evaluate = sub.add_parser("evaluate-cards", help="run the cards' evaluations again with the action clipped to "
                                                      "the actuators' range (cards made before it was)")
    evaluate.add_argument("models", help="a folder of bundles (searched through), e.g. models/hopper")
    evaluate.add_argument("--no-progress", action="store_true")
    evaluate.set_defaults(func=_evaluate_cards)
    for subparser in sub.choices.values():  # options without a help text still show their default
        for action in subparser._actions:
            if action.help is None and action.option_strings and action.default is not None:
                action.help = "(default: %(default)s)"
    return parser


def _plot(args: argparse.Namespace) -> None:
    from implant_training.plots import CURVES, plot_run, plot_runs

    for run in map(Path, args.run):
        if not run.is_dir():
            raise UsageError(f"no run directory {run}")
    if len(args.run) > 1 or args.out:
        if not args.out:
            raise UsageError("several runs are overlaid in one figure: say where with --out FILE.png")
        try:
            print(plot_runs([Path(r) for r in args.run], Path(args.out)))
        except ValueError as error:
            raise UsageError(str(error)) from None
        return
    run = Path(args.run[0])
    written = plot_run(run)
    if not written:
        raise UsageError(f"{run} holds none of the learning-curve files ({', '.join(CURVES)})")
    print("\n".join(map(str, written)))


def _cards(args: argparse.Namespace) -> None:
    from implant_training.cards import cards_table

    if not Path(args.models).is_dir():
        raise UsageError(f"no folder {args.models}")
    try:
        table = cards_table(args.models)
    except ValueError as error:
        raise UsageError(str(error)) from None
    if args.out:
        atomic_save(Path(args.out), lambda path: path.write_text(table))
        count = table.count("\n") - 2
        print(f"{args.out}: {count} bundle{'' if count == 1 else 's'}")
    else:
        print(table, end="")


def _evaluate_cards(args: argparse.Namespace) -> None:
    from implant_training.cards import reevaluate_cards

    if not Path(args.models).is_dir():
        raise UsageError(f"no folder {args.models}")
    changed = reevaluate_cards(args.models, args.invocation, progress=not args.no_progress)
    for folder, before, after in changed:
        print(f"{folder}: {before} -> {after}")
    print(f"{len(changed)} card{'' if len(changed) == 1 else 's'} evaluated again under {args.models}")


def main(argv: list[str] | None = None, shown_as: list[str] | None = None) -> None:
    """Run one subcommand. The cards record the command line as ``shown_as`` (default: ``argv`` as given, so that
    paths typed relative stay relative; the pipeline shows its jobs with the paths the user gave it)."""
    args = build_parser().parse_args(argv)
    args.invocation = " ".join(["implant-train", *(shown_as or (sys.argv[1:] if argv is None else argv))])
    try:
        args.func(args)
    except UsageError as error:
        if argv is not None:  # called as a library (the pipeline's jobs): the caller reports it
            raise
        print(f"implant-train {args.command}: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
