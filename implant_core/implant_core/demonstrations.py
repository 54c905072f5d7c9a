"""Demonstrations: whole trajectories of a robot (full state before each action, observation, action, true
reward, episode boundaries) and the file they are stored in.

The file format lives here, below everything that writes or reads it: training rolls experts out into it
(``implant-train demos --expert``), the recording package turns recorded runs into it (``implant-train demos
--from-bag``), and BC and GAIL read their training set from it.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from implant_core.envs import Environment
from implant_core.files import atomic_save
from implant_core.observations import ObservationModel

# Arrays a file may hold besides the trajectories (older files and recorded runs lack them).
OPTIONAL = ("episode_seeds", "left_out_seeds", "left_out_reasons")


@dataclass
class Demonstrations:
    """Whole expert trajectories, concatenated; ``episode_starts`` indexes the first step of each."""

    environment: str
    qpos: np.ndarray
    qvel: np.ndarray
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    episode_starts: np.ndarray
    episode_returns: np.ndarray
    # The reset seed of each episode where an expert was rolled out (None for recorded runs).
    episode_seeds: np.ndarray | None = None
    # The seeds rolled out and left out as failures, and why (a fall, a return far below the others).
    left_out_seeds: np.ndarray | None = None
    left_out_reasons: np.ndarray | None = None

    def save(self, path: Path) -> None:
        path = Path(path)
        if path.suffix != ".npz":  # as numpy.savez names it
            path = path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        def save(tmp: Path) -> None:  # (to an open file: numpy would append .npz to the temporary name)
            seeds = {key: np.asarray(getattr(self, key)) for key in OPTIONAL if getattr(self, key) is not None}
            with tmp.open("wb") as f:
                np.savez_compressed(f, environment=np.array(self.environment), qpos=self.qpos, qvel=self.qvel,
                                    observations=self.observations, actions=self.actions, rewards=self.rewards,
                                    episode_starts=self.episode_starts, episode_returns=self.episode_returns,
                                    **seeds)

        atomic_save(path, save)

    @classmethod
    def load(cls, path: Path, environment: str | None = None) -> Demonstrations:
        arrays = ("qpos", "qvel", "observations", "actions", "rewards", "episode_starts", "episode_returns")
        try:
            with np.load(path, allow_pickle=False) as f:
                missing = [key for key in ("environment", *arrays) if key not in f.files]
                if not missing:
                    demos = cls(str(f["environment"]), *(f[k] for k in arrays),
                                **{key: f[key] for key in OPTIONAL if key in f.files})
        except (ValueError, OSError, EOFError, zipfile.BadZipFile):
            missing = None
        if missing is None or missing:
            reason = "not a NumPy .npz archive" if missing is None else f"no {', '.join(map(repr, missing))} arrays"
            raise ValueError(f"{path} is not a demonstrations file (implant-train demos writes them): "
                             f"{reason}")
        if environment is not None and Environment.named(demos.environment).name != Environment.named(environment).name:
            raise ValueError(f"{path} holds {Environment.named(demos.environment).name} demonstrations, not "
                             f"{Environment.named(environment).name}")
        return demos

    def episode_slices(self) -> list[slice]:
        ends = list(self.episode_starts[1:]) + [len(self.actions)]
        return [slice(int(s), int(e)) for s, e in zip(self.episode_starts, ends)]

    def previous_actions(self) -> np.ndarray:
        """The action before each step (zeros at an episode's first step), for the action nuisance."""
        prev = np.zeros_like(self.actions)
        for sl in self.episode_slices():
            prev[sl.start + 1:sl.stop] = self.actions[sl.start:sl.stop - 1]
        return prev

    def training_set(self, variant: str = "plain", trajectories: int = 4, every: int = 20,
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Subsampled (observation, action) pairs of the first ``trajectories`` trajectories.

        The paper's training set, after Ho & Ermon: each trajectory subsampled every ``every`` steps from a random
        offset (4 x 1000 / 20 = 200 pairs). Observations of any variant are rebuilt from the stored states and
        actions with :class:`ObservationModel`, so confounded training sees exactly the features the perturbation
        node and the planner compute.
        """
        slices = self.episode_slices()
        if len(slices) < trajectories:
            raise ValueError(f"{trajectories} trajectories requested (--trajectories), and the demonstrations hold "
                             f"{len(slices)}")
        env = Environment.named(self.environment)
        model = ObservationModel(env, variant)
        nuisance = model.nuisance(self.qvel, self.previous_actions(), "train")
        # The MjData features (Ant's contact forces) are no function of the state alone: the recorded ones.
        features = self.observations[:, env.obs_dim - env.data_dim:env.obs_dim] if env.data_dim else None
        observations = model.observe(self.qpos, self.qvel, nuisance, features)
        rng = np.random.default_rng(seed)
        index = np.concatenate([np.arange(sl.start + rng.integers(every), sl.stop, every)
                                for sl in slices[:trajectories]])
        return observations[index], self.actions[index]
