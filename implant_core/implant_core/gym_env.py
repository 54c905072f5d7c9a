"""A Gymnasium adapter over :class:`implant_core.envs.Simulation`, for training and offline evaluation.

It is what training (SB3) steps, so the models are trained on exactly the definition the nodes run.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from implant_core.envs import Environment, Simulation
from implant_core.observations import ObservationModel, ObservationVariant


class ImplantEnv(gym.Env):
    """Gymnasium environment for one of the stack's environments and observation variants.

    :param name: environment name (one of :data:`implant_core.envs.ENV_NAMES`).
    :param variant: observation variant (confounded variants append nuisance features).
    :param nuisance_mode: ``train`` (confounded) or ``test`` (confounding removed) for nuisance variants.
    :param max_episode_steps: truncation length (1000 as Gymnasium's registrations).
    """

    metadata = {"render_modes": []}

    def __init__(
        self, name: str = "Hopper", variant: ObservationVariant | str = ObservationVariant.PLAIN,
        nuisance_mode: str = "train", max_episode_steps: int | None = None,
    ) -> None:
        self.definition = Environment.named(name)
        self.obs_model = ObservationModel(self.definition, variant)
        self.nuisance_mode = nuisance_mode
        self.sim = Simulation(self.definition, max_episode_steps=max_episode_steps)
        self.action_space = gym.spaces.Box(
            self.definition.action_low.astype(np.float32), self.definition.action_high.astype(np.float32),
            dtype=np.float32,
        )
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(self.obs_model.dim,), dtype=np.float64)
        self._previous_action: np.ndarray | None = None

    def _observe(self) -> np.ndarray:
        nuisance = self.obs_model.nuisance(self.sim.data.qvel, self._previous_action, self.nuisance_mode,
                                           self.np_random)
        return self.obs_model.observe(self.sim.data.qpos, self.sim.data.qvel, nuisance, self.sim.data_features())

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        # Share Gymnasium's seeded generator so reset(seed) gives gymnasium.make's initial state.
        self.sim.rng = self.np_random
        self.sim.reset()
        self._previous_action = None
        return self._observe(), {"x_position": float(self.sim.data.qpos[0])}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        result = self.sim.step(action)
        self._previous_action = np.asarray(action, dtype=np.float64)
        info = dict(result.info)
        info["qpos"], info["qvel"] = self.sim.qpos, self.sim.qvel
        return self._observe(), result.reward, result.terminated, result.truncated, info
