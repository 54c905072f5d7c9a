"""The paper's test-time perturbations (section 4), without ROS: what the perturbation node injects.

- ``motor``: i.i.d. N(0, sigma^2) added to every action dimension on the way to the simulator; the noisy action is
  clipped to the actuators' control range (MuJoCo clamps controls to it anyway, so clipping here makes the
  recorded applied action the one that is simulated).
- ``transition``: i.i.d. N(0, sigma^2) added to every entry of the next state (qpos and qvel, root x included),
  once per simulator step, through the simulator's state-perturbation input.
- ``action_nuisance`` / ``state_nuisance``: the causal-confusion features of
  :class:`implant_core.observations.ObservationModel` (``train`` mode: confounded as in training; ``test``: removed).
- ``none``: everything passes through unchanged.

Every draw comes from :func:`implant_core.seeding.state_rng`: the noise of a step is a function of the seed and
the state it is drawn for, so seeded runs repeat exactly, through the nodes or directly.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from implant_core.envs import Environment
from implant_core.observations import NUISANCE_MODES, ObservationModel
from implant_core.seeding import NUISANCE_STREAM, PERTURBATION_STREAM, state_rng

KINDS = ("none", "motor", "transition", "action_nuisance", "state_nuisance")


@dataclass(frozen=True)
class PerturbationConfig:
    """A test-time condition: what to inject, one concept for the perturbation node, a run's configuration and
    the evaluation sweeps.

    :param kind: one of :data:`KINDS`.
    :param sigma: noise standard deviation (motor, transition).
    :param threshold: forward velocity of the state-nuisance flag (None: the environment's default).
    :param mode: ``train`` or ``test`` for the nuisance kinds.
    :param seed: seed of the noise generator.
    :param enabled: False passes everything through, whatever the kind.
    """

    kind: str = "none"
    sigma: float = 0.0
    threshold: float | None = None
    mode: str = "test"
    seed: int = 0
    enabled: bool = True

    def validate(self) -> None:
        """:raises ValueError: one line naming the first bad field and what it accepts."""
        if not isinstance(self.kind, str) or self.kind not in KINDS:
            raise ValueError(f"kind must be one of {list(KINDS)}, got {self.kind!r}")
        if not _is_number(self.sigma) or not (np.isfinite(self.sigma) and self.sigma >= 0):
            raise ValueError(f"sigma must be a finite number >= 0, got {self.sigma!r}")
        if self.threshold is not None and not (_is_number(self.threshold) and np.isfinite(self.threshold)):
            raise ValueError(f"threshold must be a finite number or null, got {self.threshold!r}")
        if not isinstance(self.mode, str) or self.mode not in NUISANCE_MODES:
            raise ValueError(f"mode must be one of {list(NUISANCE_MODES)}, got {self.mode!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.enabled, bool):
            raise ValueError(f"enabled must be true or false, got {self.enabled!r}")

    @classmethod
    def parse(cls, text: str) -> PerturbationConfig:
        """A setting as tables, implant-eval and the benchmarks write it: ``clean``, ``motor 0.1`` (or ``motor:0.1``,
        ``motor_0.1``), ``transition 0.005``, ``state_nuisance`` (test mode) or ``state_nuisance (train)``.

        :raises ValueError: saying what a setting looks like."""
        match = re.fullmatch(r"\s*([a-z_]+?)(?:[ :_=]([0-9.eE+-]+)|\s*\((train|test)\))?\s*", str(text).lower())
        usage = ("a setting is clean, motor <sigma>, transition <sigma>, action_nuisance or state_nuisance "
                 f"[(train)], e.g. 'motor 0.1' or 'motor:0.1'; got {text!r}")
        if match is None:
            raise ValueError(usage)
        kind, sigma, mode = match.groups()
        kind = "none" if kind == "clean" else kind
        if kind in ("motor", "transition") and sigma is None:
            raise ValueError(usage)
        if kind not in ("motor", "transition") and sigma is not None:
            raise ValueError(usage)
        try:
            config = cls(kind=kind, sigma=float(sigma or 0.0), mode=mode or "test")
        except ValueError:
            raise ValueError(usage) from None
        try:
            config.validate()
        except ValueError as error:
            raise ValueError(f"{usage}: {error}") from None
        return config

    @property
    def label(self) -> str:
        """How tables name the condition: ``clean``, ``motor 0.1``, ``state_nuisance (test)``."""
        if self.active_kind == "none":
            return "clean"
        if self.kind in ("motor", "transition"):
            return f"{self.kind} {self.sigma:g}"
        return f"{self.kind} ({self.mode})"

    @property
    def active_kind(self) -> str:
        return self.kind if self.enabled else "none"


class Perturber:
    """Draws and applies the configured perturbation.

    :param env: the environment definition.
    :param config: the perturbation; :meth:`reconfigure` changes it at run time (the generator continues).
    """

    def __init__(self, env: Environment, config: PerturbationConfig) -> None:
        config.validate()
        self.env, self.config = env, config
        self._models = {v: ObservationModel(env, v, config.threshold) for v in ("action_nuisance", "state_nuisance")}

    def reconfigure(self, config: PerturbationConfig) -> None:
        config.validate()
        self.config = config
        self._models = {v: ObservationModel(self.env, v, config.threshold) for v in self._models}

    @property
    def kind(self) -> str:
        return self.config.active_kind

    def perturb_step(self, action: np.ndarray, qpos: np.ndarray, qvel: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For the action chosen in state (qpos, qvel): the action to apply, the motor noise drawn (empty
        unless motor noise is active), and the (dqpos, dqvel) to add after the step (zeros unless transition
        noise is active)."""
        action = np.asarray(action, dtype=np.float64)
        kind = self.kind
        applied, noise = action, np.zeros(0)
        dqpos, dqvel = np.zeros(self.env.nq), np.zeros(self.env.nv)
        if kind in ("motor", "transition"):
            rng = state_rng(self.config.seed, PERTURBATION_STREAM, qpos, qvel)
            if kind == "motor":
                noise = rng.normal(0.0, self.config.sigma, action.shape)
                applied = self.env.clip_action(action + noise)
            else:
                dqpos = rng.normal(0.0, self.config.sigma, self.env.nq)
                dqvel = rng.normal(0.0, self.config.sigma, self.env.nv)
        return applied, noise, dqpos, dqvel

    def perturb_plan(self, actions: np.ndarray, qpos: np.ndarray, qvel: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`perturb_step` for a time-indexed plan (rows: the actions of consecutive steps, the first for the
        state (qpos, qvel)): motor noise on every row, each its own draw; the first row gets exactly what
        :meth:`perturb_step` gives it."""
        actions = np.atleast_2d(np.asarray(actions, dtype=np.float64))
        first, noise, dqpos, dqvel = self.perturb_step(actions[0], qpos, qvel)
        if self.kind != "motor" or len(actions) == 1:
            return np.vstack([first, actions[1:]]), noise[None] if noise.size else noise, dqpos, dqvel
        rng = state_rng(self.config.seed, PERTURBATION_STREAM, qpos, qvel)
        noise = rng.normal(0.0, self.config.sigma, actions.shape)  # row 0: the same draws as perturb_step's
        return self.env.clip_action(actions + noise), noise, dqpos, dqvel

    def nuisance(self, qpos: np.ndarray, qvel: np.ndarray, previous_action: np.ndarray | None) -> np.ndarray:
        """The nuisance features of a state (empty unless a nuisance kind is active)."""
        if self.kind not in self._models:
            return np.zeros(0)
        return self._models[self.kind].nuisance(qvel, previous_action, self.config.mode,
                                                state_rng(self.config.seed, NUISANCE_STREAM, qpos, qvel))


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
