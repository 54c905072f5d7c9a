"""``demos``: roll out the expert, store whole trajectories, build the paper's training set.

Stored per trajectory: full state (qpos, qvel) before each action, observation, action, true reward. The training
set follows Ho & Ermon / the paper: the first ``trajectories`` trajectories, each subsampled every ``every``
steps from a random offset (4 x 1000 / 20 = 200 pairs). Observations of any variant are rebuilt from the stored
states and actions with implant_core's ObservationModel, so confounded training sees exactly the features the
perturbation node and the planner compute.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from implant_core.bundle import ModelBundle
from implant_core.envs import Environment, Simulation
from implant_core.observations import ObservationModel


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

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, environment=np.array(self.environment), qpos=self.qpos, qvel=self.qvel,
                            observations=self.observations, actions=self.actions, rewards=self.rewards,
                            episode_starts=self.episode_starts, episode_returns=self.episode_returns)

    @classmethod
    def load(cls, path: Path, environment: str | None = None) -> Demonstrations:
        arrays = ("qpos", "qvel", "observations", "actions", "rewards", "episode_starts", "episode_returns")
        try:
            with np.load(path, allow_pickle=False) as f:
                missing = [key for key in ("environment", *arrays) if key not in f.files]
                if not missing:
                    demos = cls(str(f["environment"]), *(f[k] for k in arrays))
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
        """Subsampled (observation, action) pairs of the first ``trajectories`` trajectories."""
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


def record_demonstrations(expert: ModelBundle, episodes: int, seed: int) -> Demonstrations:
    """Roll out the expert's deterministic policy for ``episodes`` seeded episodes."""
    env = Environment.named(expert.environment)
    sim = Simulation(env)
    fields: dict[str, list] = {k: [] for k in ("qpos", "qvel", "observations", "actions", "rewards")}
    starts, returns = [], []
    for episode in tqdm(range(episodes), desc=f"demos {env.name}", unit="episode"):
        obs = sim.reset(seed=seed + episode)
        starts.append(len(fields["actions"]))
        done = False
        while not done:
            action = expert.mean_action(obs).astype(np.float64)
            fields["qpos"].append(sim.qpos)
            fields["qvel"].append(sim.qvel)
            fields["observations"].append(obs)
            fields["actions"].append(action)
            result = sim.step(action)
            fields["rewards"].append(result.reward)
            obs, done = result.observation, result.terminated or result.truncated
        returns.append(sim.episode_return)
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    return Demonstrations(env.reference, **arrays, episode_starts=np.asarray(starts),
                          episode_returns=np.asarray(returns))
