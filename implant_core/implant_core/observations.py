"""Observation variants: the plain observation, and the two confounded ones of the causal-confusion experiments.

One definition shared by training (which trains on the confounded observation), the perturbation node (which
publishes the nuisance features at test time) and the planner (which computes them for its rollout states).

- ``plain``: :meth:`Environment.observation`.
- ``action_nuisance``: the observation followed by the previous action (zeros at the first step). In ``test``
  mode the previous action is replaced by noise drawn uniformly from the action bounds.
- ``state_nuisance``: the observation followed by one flag that is 1 when the forward velocity exceeds the
  environment's threshold. In ``test`` mode the flag is always 0.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np

from implant_core.envs import Environment


class ObservationVariant(StrEnum):
    """Which observation a policy was trained on."""

    PLAIN = "plain"
    ACTION_NUISANCE = "action_nuisance"
    STATE_NUISANCE = "state_nuisance"


NUISANCE_MODES = ("train", "test")


class ObservationModel:
    """Builds a (possibly confounded) observation from a full state and the nuisance inputs.

    :param env: the environment definition.
    :param variant: the observation variant (or its string value).
    :param velocity_threshold: forward velocity for the state-nuisance flag; defaults to the environment's.
    """

    def __init__(
        self, env: Environment, variant: ObservationVariant | str = ObservationVariant.PLAIN,
        velocity_threshold: float | None = None,
    ) -> None:
        self.env = env
        try:
            self.variant = ObservationVariant(variant)
        except ValueError:
            names = ", ".join(v.value for v in ObservationVariant)
            raise ValueError(f"unknown observation variant {variant!r}; expected one of {names}") from None
        self.velocity_threshold = env.spec.velocity_threshold if velocity_threshold is None else velocity_threshold

    @property
    def nuisance_dim(self) -> int:
        """How many features the variant appends to the plain observation."""
        return {ObservationVariant.PLAIN: 0, ObservationVariant.ACTION_NUISANCE: self.env.nu,
                ObservationVariant.STATE_NUISANCE: 1}[self.variant]

    @property
    def dim(self) -> int:
        return self.env.obs_dim + self.nuisance_dim

    def nuisance(
        self, qvel: np.ndarray, previous_action: np.ndarray | None, mode: str = "train",
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """The nuisance features of a state (batched over leading dims of ``qvel``).

        :param qvel: joint velocities of the state the observation is for.
        :param previous_action: the action that led to it (None or zeros at the episode's first step).
        :param mode: ``train`` gives the confounded feature, ``test`` removes the confounding.
        :param rng: generator for the ``test``-mode action noise.
        """
        if mode not in NUISANCE_MODES:
            raise ValueError(f"nuisance mode must be one of {NUISANCE_MODES}, got {mode!r}")
        batch = qvel.shape[:-1]
        if self.variant is ObservationVariant.PLAIN:
            return np.zeros(batch + (0,))
        if self.variant is ObservationVariant.STATE_NUISANCE:
            if mode == "test":
                return np.zeros(batch + (1,))
            flag = self.env.forward_velocity(qvel) > self.velocity_threshold
            return flag.astype(np.float64)[..., None]
        if mode == "test":
            if rng is None:
                raise ValueError("test-mode action nuisance needs a random generator")
            return rng.uniform(self.env.action_low, self.env.action_high, size=batch + (self.env.nu,))
        if previous_action is None:
            return np.zeros(batch + (self.env.nu,))
        return np.broadcast_to(np.asarray(previous_action, dtype=np.float64), batch + (self.env.nu,)).copy()

    def observe(self, qpos: np.ndarray, qvel: np.ndarray, nuisance: np.ndarray | None = None,
                features: np.ndarray | None = None) -> np.ndarray:
        """The observation of a full state with the given nuisance features appended; ``features``: the state's
        MjData features, for a task that observes them (:meth:`Environment.data_features`)."""
        obs = self.env.observation(qpos, qvel, features)
        if self.nuisance_dim == 0:
            return obs
        if nuisance is None or nuisance.shape[-1] != self.nuisance_dim:
            raise ValueError(f"{self.variant.value} needs {self.nuisance_dim} nuisance features")
        return np.concatenate((obs, np.broadcast_to(nuisance, obs.shape[:-1] + (self.nuisance_dim,))), axis=-1)
