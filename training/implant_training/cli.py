"""Command line of the training pipeline: ``implant-train <subcommand>``.

    implant-train expert --env Hopper --out training_runs/hopper_expert          # SAC, resumable
    implant-train export-expert --run training_runs/hopper_expert --out models/hopper/expert
    implant-train demos --expert models/hopper/expert --out models/hopper/demos.npz
    implant-train bc --demos models/hopper/demos.npz --out models/hopper/bc [--dropout 0.2]
    implant-train gail --demos models/hopper/demos.npz --run training_runs/hopper_gail --out models/hopper/gail
        [--expert-noise 0.05] [--nuisance action|state]
    implant-train pipeline --env Hopper --seeds 0 1 2 [--address ray://head:10001]   # all of it, as Ray tasks
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from implant_core.envs import ENV_NAMES, canonical_env_name

NUISANCE_VARIANTS = {"none": "plain", "action": "action_nuisance", "state": "state_nuisance"}


def _expert(args: argparse.Namespace) -> None:
    from implant_training.expert import ExpertConfig, train_expert
    from implant_training.plots import plot_run

    config = ExpertConfig(env=args.env, algorithm=args.algorithm, total_steps=args.steps, seed=args.seed,
                          threads=args.threads,
                          checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                          learning_starts=args.learning_starts, buffer_size=args.buffer_size)
    train_expert(config, Path(args.out))
    plot_run(Path(args.out))


def _export_expert(args: argparse.Namespace) -> None:
    import torch

    from implant_training.expert import ALGORITHMS, CHECKPOINT, ExpertConfig, make_model
    from implant_training.export import bundle, evaluate_bundle, make_card, policy_from_sac_actor
    from implant_training.plots import copy_curves

    run = Path(args.run)
    wanted = run / ("best_actor.pt" if args.checkpoint == "best" else CHECKPOINT)
    if not (run / "config.json").exists() or not wanted.exists():
        raise SystemExit(f"implant-train export-expert: {run} has no {wanted.name}"
                         + (" yet (it is written at the first evaluation; --checkpoint last exports the latest "
                            "checkpoint)" if args.checkpoint == "best" and (run / CHECKPOINT).exists() else ""))
    saved = json.loads((run / "config.json").read_text())
    config = ExpertConfig(**{k: v for k, v in saved.items() if k in ExpertConfig.__dataclass_fields__})
    config.net_arch = tuple(config.net_arch)
    config.buffer_size = 1  # only the actor is needed
    model = make_model(config)
    if args.checkpoint == "best":
        state = torch.load(wanted, weights_only=True)
        model.actor.load_state_dict(state["actor"])
        steps = int(state["step"])
    else:
        state = torch.load(wanted, weights_only=True)
        model.policy.load_state_dict(state["policy"])
        steps = int(state["num_timesteps"])
    wall = float(torch.load(run / CHECKPOINT, weights_only=True)["wall_time"])
    from implant_core.envs import Environment

    env = Environment(config.env)
    result = bundle(env, "expert", policy_from_sac_actor(model.actor, env), gamma=config.gamma)
    result.card = make_card(command=args.invocation,
                            training_command=f"implant-train expert --env {config.env} --seed {config.seed} "
                            f"--algorithm {config.algorithm} --steps {config.total_steps} --out {run.name}",
                            algorithm=ALGORITHMS[config.algorithm][1],
                            seed=config.seed, steps=steps, training_wall_time_s=round(wall),
                            training_commit=saved.get("commit", "unknown"), checkpoint=args.checkpoint,
                            evaluation=evaluate_bundle(result, args.eval_episodes))
    result.save(args.out)
    copy_curves(run, Path(args.out))
    print(f"{args.out}: {result.card['evaluation']['return_mean']} ± {result.card['evaluation']['return_std']}")


def _demos(args: argparse.Namespace) -> None:
    from implant_core.bundle import ModelBundle
    from implant_training.demos import record_demonstrations

    expert = ModelBundle.load(args.expert)
    demos = record_demonstrations(expert, args.episodes, args.seed)
    demos.save(Path(args.out))
    print(f"{args.out}: {len(demos.episode_returns)} trajectories, returns {demos.episode_returns.round(1)}")


def _load_training_set(args: argparse.Namespace, variant: str):
    from implant_training.demos import Demonstrations

    try:
        demos = Demonstrations.load(Path(args.demos))
        obs, actions = demos.training_set(variant, args.trajectories, args.every, seed=args.seed)
    except (ValueError, OSError) as error:
        raise UsageError(str(error)) from None
    return demos.environment, obs, actions


def _bc(args: argparse.Namespace) -> None:
    from implant_training.bc import train_bc
    from implant_training.common import CsvLog, set_torch_threads
    from implant_training.export import evaluate_bundle, make_card
    from implant_training.plots import plot_run

    set_torch_threads(args.threads)
    variant = NUISANCE_VARIANTS[args.nuisance]
    env_name, obs, actions = _load_training_set(args, variant)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "bc_loss.csv"
    log_path.unlink(missing_ok=True)
    start = time.monotonic()
    result, losses = train_bc(env_name, obs, actions, args.steps, args.lr, args.dropout, args.seed, variant,
                              CsvLog(log_path, ["step", "loss"]))
    result.card = make_card(command=args.invocation, algorithm="behavioural cloning", seed=args.seed, steps=args.steps,
                            pairs=len(actions), dropout=args.dropout, learning_rate=args.lr,
                            final_loss=round(losses[-1], 6), training_wall_time_s=round(time.monotonic() - start),
                            evaluation=evaluate_bundle(result, args.eval_episodes))
    result.save(out)
    plot_run(out)
    print(f"{out}: {result.card['evaluation']['return_mean']} ± {result.card['evaluation']['return_std']}")


def _gail(args: argparse.Namespace) -> None:
    from implant_training.export import evaluate_bundle, make_card
    from implant_training.gail import GailConfig, train_gail
    from implant_training.plots import copy_curves

    variant = NUISANCE_VARIANTS[args.nuisance]
    env_name, obs, actions = _load_training_set(args, variant)
    config = GailConfig(env=env_name, variant=variant, total_steps=args.steps, seed=args.seed,
                        expert_noise=args.expert_noise, n_steps=args.n_steps, threads=args.threads,
                        checkpoint_every=args.checkpoint_every)
    run = Path(args.run)
    trainer = train_gail(config, obs, actions, run)
    kind = "gail_expert_noise" if args.expert_noise else "gail"
    if variant != "plain":
        kind += f"_{variant}"
    result = trainer.export(kind, {})
    result.card = make_card(command=args.invocation, algorithm="GAIL (TRPO generator, sb3-contrib)", seed=args.seed,
                            steps=trainer.model.num_timesteps, pairs=len(actions), expert_noise=args.expert_noise,
                            hyperparameters=config.trpo_kwargs(),
                            training_wall_time_s=round(trainer.stopwatch.elapsed),
                            evaluation=evaluate_bundle(result, args.eval_episodes))
    result.save(args.out)
    copy_curves(run, Path(args.out))
    print(f"{args.out}: {result.card['evaluation']['return_mean']} ± {result.card['evaluation']['return_std']}")


def _pipeline(args: argparse.Namespace) -> None:
    from implant_training.jobs import Budgets, JobsFailed, pipeline, run_jobs

    budgets = Budgets(expert_steps=args.expert_steps, expert_algorithm=args.expert_algorithm,
                      expert_extra=["--learning-starts", str(args.expert_learning_starts), "--eval-every",
                                    str(args.expert_eval_every), "--checkpoint-every", str(args.expert_eval_every)],
                      export_checkpoint=args.export_checkpoint, eval_episodes=args.eval_episodes,
                      demo_episodes=args.demo_episodes, bc_steps=args.bc_steps, gail_steps=args.gail_steps,
                      variant_steps=args.variant_steps, n_steps=args.n_steps, threads=args.threads)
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


def _environment(text: str) -> str:
    """An argparse type: an environment's name in any case (``hopper`` -> ``Hopper``)."""
    try:
        return canonical_env_name(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="implant-train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    # Every subcommand's --help shows its defaults.
    add_parser = sub.add_parser
    sub.add_parser = lambda *a, **k: add_parser(*a, formatter_class=argparse.ArgumentDefaultsHelpFormatter, **k)

    expert = sub.add_parser("expert", help="train a SAC or TQC expert on the true reward (resumable)")
    expert.add_argument("--env", type=_environment, choices=ENV_NAMES, default="Hopper")
    expert.add_argument("--algorithm", choices=["sac", "tqc"], default="sac",
                        help="sac (stable-baselines3) or tqc (sb3-contrib: higher MuJoCo returns per step)")
    expert.add_argument("--steps", type=int, default=1_000_000)
    expert.add_argument("--seed", type=int, default=0)
    expert.add_argument("--threads", type=int, default=1)
    expert.add_argument("--checkpoint-every", type=int, default=20_000)
    expert.add_argument("--eval-every", type=int, default=10_000)
    expert.add_argument("--learning-starts", type=int, default=10_000)
    expert.add_argument("--buffer-size", type=int, default=1_000_000)
    expert.add_argument("--out", required=True, help="run directory (resumed if it holds a checkpoint)")
    expert.set_defaults(func=_expert)

    export = sub.add_parser("export-expert", help="export a SAC run's actor as a model bundle")
    export.add_argument("--run", required=True)
    export.add_argument("--out", required=True)
    export.add_argument("--checkpoint", choices=["best", "last"], default="best")
    export.add_argument("--eval-episodes", type=int, default=10)
    export.set_defaults(func=_export_expert)

    demos = sub.add_parser("demos", help="roll out an expert bundle and store whole trajectories")
    demos.add_argument("--expert", required=True, help="expert model bundle")
    demos.add_argument("--episodes", type=int, default=10)
    demos.add_argument("--seed", type=int, default=1000)
    demos.add_argument("--out", required=True, help=".npz file")
    demos.set_defaults(func=_demos)

    for name, helptext in (("bc", "behavioural cloning (--dropout 0.2 for BC-Dropout)"),
                           ("gail", "GAIL with a TRPO generator; its critic is IMPLANT's value function")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--demos", required=True, help=".npz written by `demos`")
        p.add_argument("--trajectories", type=int, default=4)
        p.add_argument("--every", type=int, default=20, help="subsampling period")
        p.add_argument("--nuisance", choices=list(NUISANCE_VARIANTS), default="none",
                       help="confounded observation for the causal-confusion experiments")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--eval-episodes", type=int, default=10)
        p.add_argument("--out", required=True, help="model bundle folder")
    bc = sub.choices["bc"]
    bc.add_argument("--steps", type=int, default=20_000)
    bc.add_argument("--lr", type=float, default=1e-4)
    bc.add_argument("--dropout", type=float, default=0.0)
    bc.add_argument("--threads", type=int, default=1)
    bc.set_defaults(func=_bc)
    gail = sub.choices["gail"]
    gail.add_argument("--steps", type=int, default=1_000_000)
    gail.add_argument("--expert-noise", type=float, default=0.0)
    gail.add_argument("--n-steps", type=int, default=None, help="TRPO batch (default: the paper's, Table 5)")
    gail.add_argument("--threads", type=int, default=1)
    gail.add_argument("--checkpoint-every", type=int, default=50_000)
    gail.add_argument("--run", required=True, help="run directory for checkpoints and curves (resumable)")
    gail.set_defaults(func=_gail)

    from implant_training.jobs import STAGES

    jobs = sub.add_parser("pipeline", help="every stage (expert, demonstrations, BC, GAIL and its variants) for "
                          "environments and training seeds, as Ray tasks (local, or a cluster's --address)")
    jobs.add_argument("--env", nargs="+", type=_environment, choices=ENV_NAMES, default=["Hopper"])
    jobs.add_argument("--seeds", nargs="+", type=int, default=[0], help="training seeds of BC and GAIL")
    jobs.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    jobs.add_argument("--models", default="models", help="where the bundles go (and are found: those are skipped)")
    jobs.add_argument("--runs", default="training_runs", help="checkpoints, on the node that runs each job")
    jobs.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray)")
    jobs.add_argument("--num-cpus", type=int, default=None, help="local Ray: CPUs (default: every core)")
    jobs.add_argument("--expert-steps", type=int, default=1_000_000)
    jobs.add_argument("--expert-algorithm", choices=["sac", "tqc"], default="sac")
    jobs.add_argument("--expert-learning-starts", type=int, default=10_000)
    jobs.add_argument("--expert-eval-every", type=int, default=10_000)
    jobs.add_argument("--export-checkpoint", choices=["best", "last"], default="best")
    jobs.add_argument("--eval-episodes", type=int, default=10)
    jobs.add_argument("--demo-episodes", type=int, default=10)
    jobs.add_argument("--bc-steps", type=int, default=20_000)
    jobs.add_argument("--gail-steps", type=int, default=None,
                      help="GAIL steps (default: the shipped bundles': Hopper 2M, Walker2d 1.5M, HalfCheetah 1M)")
    jobs.add_argument("--variant-steps", type=int, default=None,
                      help="steps of GAIL's variants (default: the shipped ones': Hopper 1M, the others 0.5M)")
    jobs.add_argument("--n-steps", type=int, default=None,
                      help="TRPO batch (default: the shipped bundles': 1024 for Hopper, 5000 otherwise)")
    jobs.add_argument("--threads", type=int, default=1, help="torch threads per job")
    jobs.add_argument("--no-progress", action="store_true")
    jobs.set_defaults(func=_pipeline)

    plot = sub.add_parser("plot", help="write PNG learning curves for a run directory")
    plot.add_argument("run")
    plot.set_defaults(func=_plot)
    for subparser in sub.choices.values():  # options without a help text still show their default
        for action in subparser._actions:
            if action.help is None and action.option_strings and action.default is not None:
                action.help = "(default: %(default)s)"
    return parser


class UsageError(ValueError):
    """A user's mistake (a wrong file, a name, a number): one line and exit 2 on the command line, no
    traceback."""


def _plot(args: argparse.Namespace) -> None:
    from implant_training.plots import CURVES, plot_run

    run = Path(args.run)
    if not run.is_dir():
        raise UsageError(f"no run directory {run}")
    written = plot_run(run)
    if not written:
        raise UsageError(f"{run} holds none of the learning-curve files ({', '.join(CURVES)})")
    print("\n".join(map(str, written)))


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
