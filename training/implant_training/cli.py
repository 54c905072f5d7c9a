"""Command line of the training pipeline: ``implant-train <subcommand>``."""

from __future__ import annotations

import argparse
from pathlib import Path

from implant_core.envs import ENV_NAMES


def _expert(args: argparse.Namespace) -> None:
    from implant_training.expert import ExpertConfig, train_expert

    config = ExpertConfig(env=args.env, total_steps=args.steps, seed=args.seed, threads=args.threads,
                          checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                          learning_starts=args.learning_starts, buffer_size=args.buffer_size)
    train_expert(config, Path(args.out))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="implant-train", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    expert = sub.add_parser("expert", help="train a SAC expert on the true reward (resumable)")
    expert.add_argument("--env", choices=ENV_NAMES, default="Hopper")
    expert.add_argument("--steps", type=int, default=1_000_000)
    expert.add_argument("--seed", type=int, default=0)
    expert.add_argument("--threads", type=int, default=1)
    expert.add_argument("--checkpoint-every", type=int, default=20_000)
    expert.add_argument("--eval-every", type=int, default=10_000)
    expert.add_argument("--learning-starts", type=int, default=10_000)
    expert.add_argument("--buffer-size", type=int, default=1_000_000)
    expert.add_argument("--out", required=True, help="run directory (resumed if it holds a checkpoint)")
    expert.set_defaults(func=_expert)
    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
