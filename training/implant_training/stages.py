"""The training stages as functions: what each ``implant-train`` subcommand runs, and what the pipeline's jobs call.

    expert(ExpertConfig(env="Hopper"), "training_runs/hopper_expert")
    export_expert("training_runs/hopper_expert", "models/hopper/expert")
    demos("models/hopper/expert", "models/hopper/demos.npz")
    bc("models/hopper/demos.npz", "models/hopper/bc", BCConfig(dropout=0.2))
    gail("models/hopper/demos.npz", "training_runs/hopper_gail", "models/hopper/gail", GailConfig(seed=1))

Each writes its product (a run directory, a model bundle with its card, a demonstrations file); ``command`` is what
the card names as the command that made it (:func:`command_words` gives the ``implant-train`` line of a call).
A user's mistake (a file that is not demonstrations, too few trajectories) raises :class:`UsageError`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from implant_training.arguments import command_line
from implant_training.configs import BCConfig, ExpertConfig, GailConfig

NUISANCE_VARIANTS = {"none": "plain", "action": "action_nuisance", "state": "state_nuisance"}


class UsageError(ValueError):
    """A user's mistake (a wrong file, a name, a number): one line and exit 2 on the command line, no
    traceback."""


def expert(config: ExpertConfig, out: str | Path, command: str = "") -> None:
    """Train (or resume) an expert into the run directory ``out``, and plot its curves."""
    from implant_training.expert import train_expert
    from implant_training.plots import plot_run

    train_expert(config, Path(out))
    plot_run(Path(out))


def export_expert(run: str | Path, out: str | Path, checkpoint: str = "best", eval_episodes: int = 10,
                  command: str = ""):
    """A model bundle of an expert run's actor (its best evaluated one, or the last checkpoint's)."""
    import torch

    from implant_core.envs import Environment
    from implant_training.expert import ALGORITHMS, CHECKPOINT, is_jax, load_actor_weights, load_weights, make_model
    from implant_training.export import bundle, evaluate_bundle, make_card, policy_from_sac_actor, policy_from_sbx_actor
    from implant_training.plots import copy_curves

    run = Path(run)
    wanted = run / ("best_actor.pt" if checkpoint == "best" else CHECKPOINT)
    if not (run / "config.json").exists() or not wanted.exists():
        raise UsageError(f"{run} has no {wanted.name}"
                         + (" yet (it is written at the first evaluation; --checkpoint last exports the latest "
                            "checkpoint)" if checkpoint == "best" and (run / CHECKPOINT).exists() else ""))
    saved = json.loads((run / "config.json").read_text())
    config = ExpertConfig(**{k: v for k, v in saved.items() if k in ExpertConfig.__dataclass_fields__})
    config.net_arch = tuple(config.net_arch)
    config.buffer_size = 1  # only the actor is needed
    model = make_model(config)
    state = torch.load(wanted, weights_only=True)
    if checkpoint == "best":
        load_actor_weights(model, state)
        steps = int(state["step"])
    else:
        load_weights(model, state)
        steps = int(state["num_timesteps"])
    wall = float(torch.load(run / CHECKPOINT, weights_only=True)["wall_time"])
    env = Environment(config.env)
    policy = policy_from_sbx_actor(model.policy.actor_state.params, env) if is_jax(model) else \
        policy_from_sac_actor(model.actor, env)
    result = bundle(env, "expert", policy, gamma=config.gamma)
    result.card = make_card(command=command,
                            training_command=f"implant-train expert --env {config.env} --seed {config.seed} "
                            f"--algorithm {config.algorithm} --steps {config.total_steps} --out {run.name}",
                            algorithm=ALGORITHMS[config.algorithm][1],
                            seed=config.seed, steps=steps, training_wall_time_s=round(wall),
                            training_commit=saved.get("commit", "unknown"),
                            training_resumed_at_commits=saved.get("resumed_at_commits", []), checkpoint=checkpoint,
                            evaluation=evaluate_bundle(result, eval_episodes))
    result.save(out)
    copy_curves(run, Path(out))
    print(f"{out}: {result.card['evaluation']['return_mean']} ± {result.card['evaluation']['return_std']}")
    return result


def demos(expert: str | Path | None, out: str | Path, episodes: int = 10, seed: int = 1000, command: str = "",
          from_bags: list[str] | None = None, environment: str | None = None, min_return_fraction: float = 0.8):
    """Whole trajectories of an expert bundle (its failed episodes left out: :func:`record_demonstrations`), or
    of recorded runs (``from_bags``, every episode), stored as a demonstrations file."""
    from implant_core.bundle import ModelBundle
    from implant_training.demos import demonstrations_from_bags, record_demonstrations

    if from_bags:
        try:
            recorded = demonstrations_from_bags(from_bags, environment)
        except ValueError as error:
            raise UsageError(str(error)) from None
    else:
        try:
            recorded = record_demonstrations(ModelBundle.load(expert), episodes, seed, min_return_fraction)
        except ValueError as error:
            raise UsageError(str(error)) from None
    recorded.save(Path(out))
    seeds = "" if recorded.episode_seeds is None else f" (seeds {recorded.episode_seeds.tolist()})"
    print(f"{out}: {len(recorded.episode_returns)} trajectories, returns {recorded.episode_returns.round(1)}{seeds}")
    return recorded


def training_set(demos_path: str | Path, variant: str, trajectories: int, every: int, seed: int):
    """(environment, observations, actions) of the demonstrations, as BC and GAIL train on them.

    :raises UsageError: for a file that is not demonstrations, or too few trajectories in it."""
    from implant_core.demonstrations import Demonstrations

    try:
        loaded = Demonstrations.load(Path(demos_path))
        obs, actions = loaded.training_set(variant, trajectories, every, seed=seed)
    except (ValueError, OSError) as error:
        raise UsageError(str(error)) from None
    return loaded.environment, obs, actions


def bc(demos: str | Path, out: str | Path, config: BCConfig | None = None, nuisance: str = "none",
       eval_episodes: int = 10, command: str = ""):
    """Behavioural cloning on the demonstrations (BC-Dropout with ``config.dropout``), as a model bundle."""
    from implant_training.bc import train_bc
    from implant_training.common import CsvLog, set_torch_threads
    from implant_training.export import evaluate_bundle, make_card
    from implant_training.plots import plot_run

    config = config or BCConfig()
    set_torch_threads(config.threads)
    variant = NUISANCE_VARIANTS[nuisance]
    env_name, obs, actions = training_set(demos, variant, config.demo_trajectories, config.demo_every, config.seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "bc_loss.csv"
    log_path.unlink(missing_ok=True)
    start = time.monotonic()
    result, losses = train_bc(env_name, obs, actions, config.steps, config.learning_rate, config.dropout,
                              config.seed, variant, CsvLog(log_path, ["step", "loss"]))
    result.card = make_card(command=command, algorithm="behavioural cloning", seed=config.seed, steps=config.steps,
                            pairs=len(actions), dropout=config.dropout, learning_rate=config.learning_rate,
                            final_loss=round(losses[-1], 6), training_wall_time_s=round(time.monotonic() - start),
                            evaluation=evaluate_bundle(result, eval_episodes))
    result.save(out)
    plot_run(out)
    print(f"{out}: {result.card['evaluation']['return_mean']} ± {result.card['evaluation']['return_std']}")
    return result


def gail(demos: str | Path, run: str | Path, out: str | Path, config: GailConfig | None = None,
         nuisance: str = "none", eval_episodes: int = 10, command: str = ""):
    """GAIL (or resume it from ``run``'s checkpoint) on the demonstrations: policy, reward model and value
    function as one model bundle."""
    import dataclasses

    from implant_training.export import evaluate_bundle, make_card
    from implant_training.gail import train_gail
    from implant_training.plots import copy_curves

    config = config or GailConfig()
    variant = NUISANCE_VARIANTS[nuisance]
    env_name, obs, actions = training_set(demos, variant, config.demo_trajectories, config.demo_every, config.seed)
    config = dataclasses.replace(config, env=env_name, variant=variant)
    trainer = train_gail(config, obs, actions, Path(run))
    kind = "gail_expert_noise" if config.expert_noise else "gail"
    if variant != "plain":
        kind += f"_{variant}"
    result = trainer.export(kind, {})
    result.card = make_card(command=command, algorithm="GAIL (TRPO generator, sb3-contrib)", seed=config.seed,
                            steps=trainer.model.num_timesteps, pairs=len(actions), expert_noise=config.expert_noise,
                            hyperparameters=config.trpo_kwargs(),
                            training_wall_time_s=round(trainer.stopwatch.elapsed),
                            evaluation=evaluate_bundle(result, eval_episodes))
    result.save(out)
    copy_curves(Path(run), Path(out))
    print(f"{out}: {result.card['evaluation']['return_mean']} ± {result.card['evaluation']['return_std']}")
    return result


STAGE_FUNCTIONS = {"expert": expert, "export-expert": export_expert, "demos": demos, "bc": bc, "gail": gail}


def command_words(stage: str, kwargs: dict[str, Any]) -> list[str]:
    """The ``implant-train`` command line (without the program's name) that makes the same call."""
    words = [stage]
    for name in ("demos", "expert", "run"):  # the inputs first, as the commands are written in the docs
        if name in kwargs and not (stage == "gail" and name == "run"):
            words += [f"--{name}", str(kwargs[name])]
    config = kwargs.get("config")
    if config is not None:
        words += command_line(config, always=("env",) if stage == "expert" else ("seed",))
    for name in ("nuisance", "checkpoint", "episodes", "seed", "eval_episodes"):
        if name in kwargs:
            words += ["--" + name.replace("_", "-"), str(kwargs[name])]
    if stage == "gail":
        words += ["--run", str(kwargs["run"])]
    return words + ["--out", str(kwargs["out"])]
