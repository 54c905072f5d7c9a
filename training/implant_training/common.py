"""Shared pieces of the training pipeline: run directories, CSV logs, progress, evaluation."""

from __future__ import annotations

import csv
import fcntl
import json
import os
import tempfile
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from implant_core.bundle import code_commit
from implant_core.files import atomic_save  # noqa: F401  (the training stages' name for it)
from implant_core.gym_env import ImplantEnv


def set_torch_threads(threads: int) -> None:
    """Limit torch's intra-op threads: on two cores a second spinning thread costs more than it gives."""
    torch.set_num_threads(max(1, threads))


@contextmanager
def one_cpu(label: str = "run", locks: Path | None = None):
    """Run the block on one CPU of its own where one is free: JAX's CPU runtime has no thread setting that holds
    (XLA sizes its pools from the CPU affinity, jax-ml/jax#1539), so a JAX run keeps to one core through the
    affinity of the thread that starts it, which the runtime's threads inherit. Each CPU is claimed with a lock
    file (released when the process ends), so two runs on a two-core machine take one core each; with none free
    the block runs where it would have. The calling thread's affinity is put back afterwards."""
    if not hasattr(os, "sched_setaffinity"):
        yield None
        return
    allowed = sorted(os.sched_getaffinity(0))
    locks = locks or Path(tempfile.gettempdir()) / "implant-cpus"
    locks.mkdir(parents=True, exist_ok=True)
    for cpu in allowed:
        handle = (locks / f"cpu{cpu}.lock").open("w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        handle.write(f"{os.getpid()} {label}\n")
        handle.flush()
        os.sched_setaffinity(0, {cpu})
        try:
            yield cpu
        finally:
            os.sched_setaffinity(0, allowed)
            handle.close()  # releases the lock
        return
    yield None


class CsvLog:
    """Append-only CSV log that survives restarts (the header is written once)."""

    def __init__(self, path: Path, fields: list[str]) -> None:
        self.path, self.fields = path, fields
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            with path.open("w", newline="") as f:
                csv.writer(f).writerow(fields)

    def write(self, **row: float | int | str) -> None:
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.fields])

    def read(self) -> list[dict[str, str]]:
        with self.path.open(newline="") as f:
            return list(csv.DictReader(f))


def evaluate_policy_fn(
    act: Callable[[np.ndarray], np.ndarray], env_name: str, episodes: int, seed: int,
    variant: str = "plain", nuisance_mode: str = "train", max_steps: int | None = None,
) -> tuple[float, float, list[float]]:
    """Return mean, std and the list of true returns of ``act`` over ``episodes`` seeded episodes."""
    env = ImplantEnv(env_name, variant, nuisance_mode, max_episode_steps=max_steps)
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns)), float(np.std(returns)), returns


class ProgressCallback(BaseCallback):
    """A tqdm bar over environment steps for SB3's ``learn`` (resumes at the restored step count)."""

    def __init__(self, total: int, description: str) -> None:
        super().__init__()
        self.total, self.description = total, description
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total, initial=self.model.num_timesteps, desc=self.description,
                        unit="step", dynamic_ncols=True, mininterval=5.0)

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(self.model.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


class Stopwatch:
    """Wall time accumulated across resumed runs (stored in the checkpoint)."""

    def __init__(self, already: float = 0.0) -> None:
        self.already, self.start = already, time.monotonic()

    @property
    def elapsed(self) -> float:
        return self.already + time.monotonic() - self.start


def claim_run_directory(out: Path, config: dict, resumable: set[str]) -> None:
    """Record ``config`` in ``out/config.json``; refuse a directory that holds a run with another configuration
    (only the ``resumable`` settings, such as the step budget, may change when a run is resumed).

    ``commit`` stays the commit that started the run; each resume under other code adds its commit to
    ``resumed_at_commits``, so a card can say which code trained it."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "config.json"
    commit, resumed = code_commit(), []
    if path.exists():
        saved = json.loads(path.read_text())
        # JSON has no tuples: compare through a JSON round trip of the requested configuration.
        requested = json.loads(json.dumps(config))
        changed = {k: (saved.get(k), v) for k, v in requested.items() if k not in resumable and saved.get(k) != v}
        if changed:
            raise SystemExit(f"{out} holds a run with another configuration (saved, requested): {changed}")
        resumed = list(saved.get("resumed_at_commits", []))
        if commit not in [saved.get("commit"), *resumed[-1:]]:
            resumed.append(commit)
        commit = saved.get("commit", commit)
    atomic_save(path, lambda tmp: tmp.write_text(json.dumps({**config, "commit": commit,
                                                             "resumed_at_commits": resumed}, indent=2)))
