"""The training configurations: the one place each stage's settings and their defaults are written.

Each field is declared with :func:`implant_training.arguments.option` (default, what it is for, choices), so that
``implant-train``'s options, their ``--help`` and the pipeline's cards are generated from these classes (as
CleanRL's ``Args``). Nothing here imports torch: ``implant-train --help`` stays quick.
"""

from __future__ import annotations

from dataclasses import dataclass

from implant_core.envs import ENV_NAMES
from implant_training.arguments import environment, option

ENV_HELP = f"environment: {', '.join(ENV_NAMES)} (any case), or a task file's path (docs/your-robot.md)"


@dataclass
class ExpertConfig:
    """Hyperparameters of the expert (SB3 defaults, rl-zoo's learning_starts; TQC: sb3-contrib's defaults); each
    field is an option of ``implant-train expert``."""

    env: str = option("Hopper", ENV_HELP, parse=environment)
    algorithm: str = option("sac", "sac (stable-baselines3), tqc (sb3-contrib: higher MuJoCo returns per step), or "
                            "either in SBX (JAX): sbx-sac, sbx-tqc (about 2.4x less CPU per step)",
                            choices=("sac", "tqc", "sbx-sac", "sbx-tqc"))
    total_steps: int = option(1_000_000, "environment steps in all (a resumed run may raise it)", flag="--steps")
    seed: int = option(0, "seed of the run")
    learning_rate: float = option(3e-4, "Adam learning rate")
    buffer_size: int = option(1_000_000, "replay buffer size (saved with every checkpoint)")
    batch_size: int = option(256, "minibatch size")
    learning_starts: int = option(10_000, "random steps before the first update")
    gamma: float = option(0.99, "discount")
    tau: float = option(0.005, "target network update rate")
    net_arch: tuple[int, ...] = option((256, 256), "hidden layer widths of the actor and the critics")
    checkpoint_every: int = option(20_000, "steps between checkpoints (model and replay buffer)")
    eval_every: int = option(10_000, "steps between evaluations (the best actor is kept)")
    eval_episodes: int = option(5, "episodes per evaluation")
    stop_at_return: float | None = option(None, "end the run at the first evaluation whose mean return reaches "
                                                "this (default: train for --steps); a run that has reached it is "
                                                "not trained further when started again")
    threads: int = option(1, "torch threads")


@dataclass
class BCConfig:
    """BC's settings; each field is an option of ``implant-train bc``."""

    steps: int = option(20_000, "gradient steps (full batch)")
    learning_rate: float = option(1e-4, "Adam learning rate", flag="--lr")
    dropout: float = option(0.0, "dropout after each hidden layer (BC-Dropout: 0.2)")
    seed: int = option(0, "training seed")
    demo_trajectories: int = option(4, "demonstration trajectories used (the paper's number)", flag="--trajectories")
    demo_every: int = option(20, "subsampling period of the demonstrations", flag="--every")
    threads: int = option(1, "torch threads")


# Table 5 of the paper, per environment.
PAPER_HYPERPARAMETERS = {
    "Hopper": {"n_steps": 1024, "cg_damping": 0.01, "n_critic_updates": 3, "gae_lambda": 0.98, "gamma": 0.99},
    "HalfCheetah": {"n_steps": 50_000, "cg_damping": 0.1, "n_critic_updates": 5, "gae_lambda": 0.97,
                    "gamma": 0.995},
    "Walker2d": {"n_steps": 50_000, "cg_damping": 0.1, "n_critic_updates": 5, "gae_lambda": 0.97, "gamma": 0.995},
}


@dataclass
class GailConfig:
    """GAIL's settings; each field but the two the command derives (``env`` from the demonstrations, ``variant``
    from ``--nuisance``) is an option of ``implant-train gail``."""

    env: str = "Hopper"
    variant: str = "plain"
    total_steps: int = option(1_000_000, "generator environment steps in all (a resumed run may raise it)",
                              flag="--steps")
    seed: int = option(0, "training seed")
    expert_noise: float = option(0.0, "std of Gaussian noise on the expert's actions (GAIL-Expert-Noise: 0.05)")
    n_steps: int | None = option(None, "TRPO batch (default: the paper's, Table 5)")
    target_kl: float = option(0.01, "TRPO's KL step size")
    cg_max_steps: int = option(10, "TRPO's conjugate-gradient steps")
    critic_learning_rate: float = option(3e-4, "learning rate of the value function (IMPLANT's terminal value)")
    critic_batch_size: int = option(128, "value-function minibatch")
    generator_steps: int = option(3, "generator updates per discriminator update")
    discriminator_steps: int = option(1, "discriminator updates per round")
    discriminator_learning_rate: float = option(3e-4, "discriminator (reward model) learning rate")
    discriminator_entropy: float = option(0.01, "discriminator entropy bonus")
    discriminator_batch_size: int = option(128, "discriminator minibatch")
    hidden: int = option(100, "hidden width of the discriminator")
    demo_trajectories: int = option(4, "demonstration trajectories used (the paper's number)", flag="--trajectories")
    demo_every: int = option(20, "subsampling period of the demonstrations", flag="--every")
    checkpoint_every: int = option(50_000, "steps between checkpoints")
    threads: int = option(1, "torch threads")
    n_envs: int = option(1, "environments that collect each TRPO batch side by side, in one process (the batch is "
                         "split between them; more spares per-step overhead: the policy, critic and discriminator "
                         "run once per step for all of them; the shipped bundles used 1)")

    def trpo_kwargs(self) -> dict:
        from implant_core.envs import Environment

        # Robots the paper has not (Ant, a user's): its settings for HalfCheetah and Walker2d.
        paper = dict(PAPER_HYPERPARAMETERS.get(Environment.named(self.env).name, PAPER_HYPERPARAMETERS["Walker2d"]))
        if self.n_steps is not None:
            paper["n_steps"] = self.n_steps
        return paper
