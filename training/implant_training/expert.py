"""``expert``: train a SAC (stable-baselines3) or TQC (sb3-contrib) expert on the true reward, with checkpoints that
resume after an interruption. TQC (SAC with a distributional critic that drops the top quantiles of its estimates)
reaches higher MuJoCo returns per environment step than SAC in sb3-contrib's and rl-zoo's benchmarks, which is
what a 2-core machine needs to reach the paper's experts.

``sbx-sac`` and ``sbx-tqc`` are the same algorithms in SBX (stable-baselines3 in JAX, by SB3's authors), with the
same hyperparameters: on this project's CPU machine about 2.4 times less CPU per step than sb3-contrib's TQC (29
against 70 ms per HalfCheetah step, both pinned to one core); the export is the same bundle.

SB3's own ``save``/``load`` cloudpickles parts of the model; our checkpoints hold only tensors and arrays
(``torch.save`` of state dicts read back with ``weights_only=True``, and an ``.npz`` replay buffer read with
``allow_pickle=False``), so resuming never unpickles arbitrary objects.

A checkpoint without its replay buffer (the buffer is hundreds of MB and stays on the machine that trained; the
few-MB ``checkpoint.pt`` can be kept elsewhere, in git for instance) still resumes: the restored policy first
refills the buffer with ``learning_starts`` steps of its own, counted as training steps, then training goes on.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from sb3_contrib import TQC
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from tqdm import tqdm

from implant_core.gym_env import ImplantEnv
from implant_training.common import (
    CsvLog,
    ProgressCallback,
    Stopwatch,
    atomic_save,
    claim_run_directory,
    evaluate_policy_fn,
    one_cpu,
    set_torch_threads,
)
from implant_training.configs import ExpertConfig

# Settings a resumed run may change; every other one must match the run being resumed.
_RESUMABLE = {"total_steps", "threads", "checkpoint_every", "eval_every", "eval_episodes", "stop_at_return"}
CHECKPOINT = "checkpoint.pt"
BUFFER = "replay_buffer.npz"
_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


ALGORITHMS = {"sac": ("SAC", "SAC (stable-baselines3)"), "tqc": ("TQC", "TQC (sb3-contrib)"),
              "sbx-sac": ("SAC", "SAC (SBX, JAX)"), "sbx-tqc": ("TQC", "TQC (SBX, JAX)")}

# The JAX training states of an SBX model, by where they live (those the algorithm has).
_JAX_STATES = ("policy.actor_state", "policy.qf_state", "policy.qf1_state", "policy.qf2_state", "ent_coef_state",
               "key", "policy.key", "policy.noise_key")


def is_jax(config_or_model) -> bool:
    """Whether an expert configuration (``sbx-*``) or a model is SBX's, whose weights are JAX arrays."""
    algorithm = getattr(config_or_model, "algorithm", None)
    return algorithm.startswith("sbx-") if isinstance(algorithm, str) else \
        type(config_or_model).__module__.startswith("sbx.")


def make_model(config: ExpertConfig):
    if config.algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {list(ALGORITHMS)}, got {config.algorithm!r}")
    if is_jax(config):
        try:
            import sbx
        except ImportError as error:
            raise SystemExit(f"--algorithm {config.algorithm} needs SBX and JAX (requirements/full.txt: sbx-rl, "
                             f"jax): {error}") from error
        algorithm = getattr(sbx, ALGORITHMS[config.algorithm][0])
        device = {}
    else:
        algorithm = {"sac": SAC, "tqc": TQC}[config.algorithm]
        device = {"device": "cpu"}
    env = ImplantEnv(config.env)
    return algorithm(
        "MlpPolicy", env, learning_rate=config.learning_rate, buffer_size=config.buffer_size,
        batch_size=config.batch_size, learning_starts=config.learning_starts, gamma=config.gamma, tau=config.tau,
        policy_kwargs={"net_arch": list(config.net_arch)}, seed=config.seed, verbose=0, **device,
    )


def _where(model, name: str):
    """The object and attribute a name of ``_JAX_STATES`` points at (``policy.x``: the policy's)."""
    owner, _, attribute = name.rpartition(".")
    return (model.policy if owner == "policy" else model), attribute


def _jax_leaves(model, names) -> dict[str, torch.Tensor]:
    """The arrays of an SBX model's training states, flattened in JAX's order, as tensors named ``path/i``."""
    import jax

    found = {}
    for name in names:
        holder, attribute = _where(model, name)
        if hasattr(holder, attribute):
            for i, leaf in enumerate(jax.tree_util.tree_leaves(getattr(holder, attribute))):
                found[f"{name}/{i}"] = torch.from_numpy(np.array(leaf))
    return found


def _set_jax_leaves(model, names, saved: dict[str, torch.Tensor]) -> None:
    """Put saved arrays back into a freshly built SBX model of the same configuration."""
    import jax
    import jax.numpy as jnp

    for name in names:
        holder, attribute = _where(model, name)
        if not hasattr(holder, attribute):
            continue
        leaves, structure = jax.tree_util.tree_flatten(getattr(holder, attribute))
        restored = [saved.get(f"{name}/{i}") for i in range(len(leaves))]
        if any(r is None or tuple(r.shape) != tuple(np.shape(leaf)) for r, leaf in zip(restored, leaves)):
            raise ValueError(f"the checkpoint's {name} does not fit this model (another architecture?)")
        setattr(holder, attribute, jax.tree_util.tree_unflatten(
            structure, [jnp.asarray(r.numpy(), dtype=jnp.asarray(leaf).dtype) for r, leaf in zip(restored, leaves)]))


def _weights(model) -> dict:
    """Weights, optimisers and entropy coefficient (what a checkpoint holds besides counters and the buffer)."""
    if is_jax(model):
        return _jax_leaves(model, _JAX_STATES)
    return {"policy": model.policy.state_dict(),
            "actor_optimizer": model.actor.optimizer.state_dict(),
            "critic_optimizer": model.critic.optimizer.state_dict(),
            "log_ent_coef": model.log_ent_coef.detach().clone(),
            "ent_coef_optimizer": model.ent_coef_optimizer.state_dict()}


def load_weights(model, state: dict) -> None:
    if is_jax(model):
        _set_jax_leaves(model, _JAX_STATES, state)
        return
    model.policy.load_state_dict(state["policy"])
    model.actor.optimizer.load_state_dict(state["actor_optimizer"])
    model.critic.optimizer.load_state_dict(state["critic_optimizer"])
    with torch.no_grad():
        model.log_ent_coef.copy_(state["log_ent_coef"])
    model.ent_coef_optimizer.load_state_dict(state["ent_coef_optimizer"])


def actor_weights(model) -> dict:
    """The actor alone (what ``best_actor.pt`` keeps)."""
    return _jax_leaves(model, ["policy.actor_state"]) if is_jax(model) else {"actor": model.actor.state_dict()}


def load_actor_weights(model, state: dict) -> None:
    if is_jax(model):
        _set_jax_leaves(model, ["policy.actor_state"], state)
    else:
        model.actor.load_state_dict(state["actor"])


def save_checkpoint(model, out: Path, wall_time: float) -> None:
    """Save everything needed to continue training: weights, optimisers, entropy coefficient, buffer."""
    state = {
        **_weights(model),
        "num_timesteps": torch.tensor(model.num_timesteps),
        "n_updates": torch.tensor(model._n_updates),
        "wall_time": torch.tensor(wall_time),
    }
    buffer = model.replay_buffer
    filled = buffer.buffer_size if buffer.full else buffer.pos
    # The buffer goes first: a checkpoint file only ever points at a buffer at least as new as itself.
    atomic_save(out / BUFFER, lambda p: np.savez(p.open("wb"), pos=buffer.pos, full=buffer.full,
                                                 **{k: getattr(buffer, k)[:filled] for k in _BUFFER_FIELDS}))
    atomic_save(out / CHECKPOINT, lambda p: torch.save(state, p))


def load_checkpoint(model, out: Path, buffer: bool = True) -> tuple[float, bool]:
    """Restore a checkpoint written by :func:`save_checkpoint` into a freshly built model (``buffer=False``: not
    its replay buffer); returns its wall time and whether its replay buffer was restored."""
    state = torch.load(out / CHECKPOINT, weights_only=True)
    load_weights(model, state)
    model.num_timesteps = int(state["num_timesteps"])
    model._n_updates = int(state["n_updates"])
    if not buffer or not (out / BUFFER).exists():
        return float(state["wall_time"]), False
    with np.load(out / BUFFER, allow_pickle=False) as saved:
        buffer = model.replay_buffer
        for k in _BUFFER_FIELDS:
            getattr(buffer, k)[: len(saved[k])] = saved[k]
        buffer.pos, buffer.full = int(saved["pos"]), bool(saved["full"])
    return float(state["wall_time"]), True


def refill_replay_buffer(model, steps: int) -> None:
    """Fill an empty replay buffer with ``steps`` transitions of the model's own (stochastic) policy, stored as
    SB3's ``learn`` stores them, so that a run restored without its buffer does not update on a handful of
    transitions (or on random actions, as SB3's warm-up would give it)."""
    env = model.get_env()
    assert env is not None
    obs = env.reset()
    for _ in tqdm(range(steps), desc="refilling the replay buffer", unit="step", mininterval=5.0):
        action, _ = model.predict(obs, deterministic=False)
        next_obs, rewards, dones, infos = env.step(action)
        stored_next = next_obs.copy()
        for i, done in enumerate(dones):  # the VecEnv has reset a finished episode: store where it ended
            if done and infos[i].get("terminal_observation") is not None:
                stored_next[i] = infos[i]["terminal_observation"]
        model.replay_buffer.add(obs, stored_next, model.policy.scale_action(action), rewards, dones, infos)
        obs = next_obs
    model.num_timesteps += steps * env.num_envs
    model._last_obs = obs


class CheckpointAndEvaluate(BaseCallback):
    """Periodic evaluation (logged to ``eval.csv``, best actor kept) and checkpointing."""

    def __init__(self, config: ExpertConfig, out: Path, stopwatch: Stopwatch) -> None:
        super().__init__()
        self.config, self.out, self.stopwatch = config, out, stopwatch
        self.log = CsvLog(out / "eval.csv", ["step", "return_mean", "return_std", "wall_time_s"])
        rows = self.log.read()
        self.best = max((float(r["return_mean"]) for r in rows), default=-np.inf)

    def _act(self, obs: np.ndarray) -> np.ndarray:
        return self.model.predict(obs, deterministic=True)[0]

    def _on_step(self) -> bool:
        step, config = self.model.num_timesteps, self.config
        if step % config.eval_every == 0:
            mean, std, _ = evaluate_policy_fn(self._act, config.env, config.eval_episodes, seed=10_000)
            self.log.write(step=step, return_mean=round(mean, 2), return_std=round(std, 2),
                           wall_time_s=round(self.stopwatch.elapsed, 1))
            if mean > self.best:
                self.best = mean
                atomic_save(self.out / "best_actor.pt",
                            lambda p: torch.save({**actor_weights(self.model), "step": torch.tensor(step),
                                                  "return_mean": torch.tensor(mean)}, p))
            if reached(config, mean):
                print(f"evaluation at step {step}: {mean:.2f} reaches --stop-at-return {config.stop_at_return:g}; "
                      f"the run ends here")
                return False  # SB3 ends learn(), and train_expert checkpoints
        if step % config.checkpoint_every == 0:
            save_checkpoint(self.model, self.out, self.stopwatch.elapsed)
        return True


def reached(config: ExpertConfig, mean_return: float) -> bool:
    """Whether an evaluation's mean return ends a run with ``stop_at_return`` (as eval.csv holds it, to 0.01: a
    run and its restart decide alike)."""
    return config.stop_at_return is not None and round(mean_return, 2) >= config.stop_at_return


def train_expert(config: ExpertConfig, out: Path):
    """Train (or resume training) an expert into ``out``."""
    if is_jax(config) and config.threads == 1:
        with one_cpu(f"expert {config.env} {out}") as cpu:
            if cpu is not None:
                print(f"{config.algorithm} runs on CPU {cpu} (one thread per run: JAX keeps to the CPU it is given)")
            return _train_expert(config, out)
    return _train_expert(config, out)


def _train_expert(config: ExpertConfig, out: Path):
    set_torch_threads(config.threads)
    claim_run_directory(out, asdict(config), _RESUMABLE)
    evaluated = [float(row["return_mean"]) for row in CsvLog(out / "eval.csv", []).read()] \
        if (out / "eval.csv").exists() else []
    model = make_model(config)
    if any(reached(config, mean) for mean in evaluated) and (out / CHECKPOINT).exists():
        load_checkpoint(model, out, buffer=False)  # restored as it is: no buffer, no refill
        print(f"{out} has reached --stop-at-return {config.stop_at_return:g} (best evaluation {max(evaluated):.2f}): "
              f"not trained further")
        return model
    wall = 0.0
    if (out / CHECKPOINT).exists():
        wall, with_buffer = load_checkpoint(model, out)
        print(f"resuming {out} from step {model.num_timesteps}")
        if not with_buffer:
            print(f"{out / BUFFER} is missing: the restored policy refills the replay buffer with "
                  f"{config.learning_starts} steps (counted as training steps) before training goes on")
            refill_replay_buffer(model, config.learning_starts)
    stopwatch = Stopwatch(wall)
    remaining = config.total_steps - model.num_timesteps
    if remaining > 0:
        callbacks = CallbackList([ProgressCallback(config.total_steps, f"{config.algorithm.upper()} {config.env}"),
                                  CheckpointAndEvaluate(config, out, stopwatch)])
        model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=False)
        save_checkpoint(model, out, stopwatch.elapsed)
    return model
