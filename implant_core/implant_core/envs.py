"""The one definition of each environment: model, action bounds, observation, reward, termination.

Hopper, HalfCheetah and Walker2d exactly as Gymnasium's ``Hopper-v5``, ``HalfCheetah-v5`` and ``Walker2d-v5``
define them (the XML files in ``assets/`` are Gymnasium 1.4.0's, unchanged). The simulator node, the planner's
internal dynamics copy, training and offline evaluation all use this module, so they agree by construction;
``tests/test_envs.py`` checks it step for step against ``gymnasium.make``.

Following MuJoCo's own split, an :class:`Environment` owns the immutable ``MjModel`` and the pure functions of a
state (observation, reward, health); whoever steps the physics owns an ``MjData`` (:class:`Simulation` here, the
planner's batch elsewhere). The state functions accept arrays with any leading batch shape so the planner can
score B rollouts in one call.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from importlib import resources
from typing import Any

import mujoco
import numpy as np

ASSETS = resources.files("implant_core") / "assets"

# MuJoCo warnings that mean the integration blew up: the episode cannot continue meaningfully.
_INSTABILITY_WARNINGS = {
    "bad_qacc": mujoco.mjtWarning.mjWARN_BADQACC,
    "bad_qvel": mujoco.mjtWarning.mjWARN_BADQVEL,
    "bad_qpos": mujoco.mjtWarning.mjWARN_BADQPOS,
}


@dataclass(frozen=True)
class EnvSpec:
    """Constants of one environment, as Gymnasium's v5 constructor defaults.

    :param name: short name used throughout the stack (``Hopper``, ``HalfCheetah``, ``Walker2d``).
    :param gym_id: the Gymnasium id this definition reproduces.
    :param xml_file: MuJoCo model file in ``implant_core/assets``.
    :param frame_skip: MuJoCo steps per environment step.
    :param forward_reward_weight: weight of the forward velocity term of the reward.
    :param ctrl_cost_weight: weight of the squared-action cost.
    :param healthy_reward: reward per step while healthy (0 for environments that never terminate).
    :param healthy_z_range: open interval of root height for a healthy state, or None.
    :param healthy_angle_range: open interval of root pitch for a healthy state, or None.
    :param healthy_state_range: open interval every entry of ``concat(qpos, qvel)[2:]`` must lie in, or None.
    :param qvel_clip: the observation clips joint velocities to +-this, or None for no clipping.
    :param reset_noise_scale: scale of the initial-state noise.
    :param qvel_reset_noise: ``uniform`` (U(-s, s)) or ``normal`` (s * N(0, 1)) initial velocity noise.
    :param velocity_threshold: forward velocity above which the state-nuisance flag is 1 (not in Gymnasium;
        chosen so that an expert crosses it on most steps and a falling agent does not).
    :param default_budget: the paper's planning budget B for this environment.
    :param default_horizon: the paper's planning horizon H for this environment.
    :param total_mass: scale the bodies' masses and inertias to this total after compiling, or None. Gymnasium's
        XML asks the compiler for it (``settotalmass``, deprecated in MuJoCo, which warns on every load); our copy
        calls ``mj_setTotalmass`` instead, which compiles to the same model, array for array.
    """

    name: str
    gym_id: str
    xml_file: str
    frame_skip: int
    forward_reward_weight: float
    ctrl_cost_weight: float
    healthy_reward: float
    healthy_z_range: tuple[float, float] | None
    healthy_angle_range: tuple[float, float] | None
    healthy_state_range: tuple[float, float] | None
    qvel_clip: float | None
    reset_noise_scale: float
    qvel_reset_noise: str
    velocity_threshold: float
    default_budget: int
    default_horizon: int
    max_episode_steps: int = 1000
    total_mass: float | None = None

    @property
    def terminates(self) -> bool:
        """Whether an unhealthy state ends the episode."""
        return self.healthy_z_range is not None


ENV_SPECS: dict[str, EnvSpec] = {
    "Hopper": EnvSpec(
        name="Hopper",
        gym_id="Hopper-v5",
        xml_file="hopper.xml",
        frame_skip=4,
        forward_reward_weight=1.0,
        ctrl_cost_weight=1e-3,
        healthy_reward=1.0,
        healthy_z_range=(0.7, float("inf")),
        healthy_angle_range=(-0.2, 0.2),
        healthy_state_range=(-100.0, 100.0),
        qvel_clip=10.0,
        reset_noise_scale=5e-3,
        qvel_reset_noise="uniform",
        velocity_threshold=2.0,
        default_budget=20,
        default_horizon=50,
    ),
    "HalfCheetah": EnvSpec(
        name="HalfCheetah",
        gym_id="HalfCheetah-v5",
        xml_file="half_cheetah.xml",
        frame_skip=5,
        forward_reward_weight=1.0,
        ctrl_cost_weight=0.1,
        healthy_reward=0.0,
        healthy_z_range=None,
        healthy_angle_range=None,
        healthy_state_range=None,
        qvel_clip=None,
        reset_noise_scale=0.1,
        qvel_reset_noise="normal",
        velocity_threshold=6.0,
        default_budget=2,
        default_horizon=10,
        total_mass=14.0,
    ),
    "Walker2d": EnvSpec(
        name="Walker2d",
        gym_id="Walker2d-v5",
        xml_file="walker2d_v5.xml",
        frame_skip=4,
        forward_reward_weight=1.0,
        ctrl_cost_weight=1e-3,
        healthy_reward=1.0,
        healthy_z_range=(0.8, 2.0),
        healthy_angle_range=(-1.0, 1.0),
        healthy_state_range=None,
        qvel_clip=10.0,
        reset_noise_scale=5e-3,
        qvel_reset_noise="uniform",
        velocity_threshold=2.5,
        default_budget=20,
        default_horizon=50,
    ),
}

ENV_NAMES: tuple[str, ...] = tuple(ENV_SPECS)


def canonical_env_name(name: str) -> str:
    """An environment's name as the stack spells it, from any case (``hopper`` -> ``Hopper``): the one vocabulary
    of implant-run, implant-eval, implant-train and the benchmarks.

    :raises ValueError: naming every environment there is."""
    by_key = {known.lower(): known for known in ENV_NAMES}
    if not isinstance(name, str) or name.lower() not in by_key:
        raise ValueError(f"unknown environment {name!r}; environments: {', '.join(ENV_NAMES)} (any case)")
    return by_key[name.lower()]


def _open_interval(x: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    low, high = bounds
    return np.logical_and(low < x, x < high)


class Environment:
    """An environment's MuJoCo model and the pure functions of its state.

    :param name: one of :data:`ENV_NAMES`.
    """

    def __init__(self, name: str) -> None:
        if name not in ENV_SPECS:
            raise ValueError(f"unknown environment {name!r}; expected one of {', '.join(ENV_NAMES)}")
        self.spec: EnvSpec = ENV_SPECS[name]
        with resources.as_file(ASSETS / self.spec.xml_file) as path:
            self.model: mujoco.MjModel = mujoco.MjModel.from_xml_path(str(path))
        if self.spec.total_mass is not None:
            mujoco.mj_setTotalmass(self.model, self.spec.total_mass)
            mujoco.mj_setConst(self.model, mujoco.MjData(self.model))
        self.nq, self.nv, self.nu = self.model.nq, self.model.nv, self.model.nu
        self.dt: float = self.model.opt.timestep * self.spec.frame_skip
        bounds = self.model.actuator_ctrlrange.copy()
        self.action_low: np.ndarray = bounds[:, 0]
        self.action_high: np.ndarray = bounds[:, 1]
        self.joint_names: tuple[str, ...] = tuple(self.model.joint(i).name for i in range(self.model.njnt))
        # Hopper's and Walker2d's actuators are unnamed in the XML: name each after the joint it drives.
        self.actuator_names: tuple[str, ...] = tuple(
            self.model.actuator(i).name or self.model.joint(int(self.model.actuator_trnid[i, 0])).name
            for i in range(self.nu)
        )
        data = mujoco.MjData(self.model)
        self.init_qpos: np.ndarray = data.qpos.copy()
        self.init_qvel: np.ndarray = data.qvel.copy()
        # Every joint is a 1-dof slide or hinge, so joint i owns qpos[i] and qvel[i]; the nodes rely on it.
        assert self.model.njnt == self.nq == self.nv
        assert all(int(self.model.jnt_qposadr[i]) == i for i in range(self.model.njnt))

    @classmethod
    @functools.cache
    def named(cls, name: str) -> Environment:
        """The shared definition of ``name`` (compiled once per process: an MjModel is read-only configuration)."""
        return cls(name)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def obs_dim(self) -> int:
        return self.nq - 1 + self.nv

    def __repr__(self) -> str:
        return f"Environment({self.name!r})"

    def observation(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """The policy's observation of a full state: qpos without root x, then (clipped) qvel."""
        clip = self.spec.qvel_clip
        velocity = qvel if clip is None else np.minimum(np.maximum(qvel, -clip), clip)
        return np.concatenate((qpos[..., 1:], velocity), axis=-1)

    def is_healthy(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Gymnasium's health rule; always True for environments that never terminate."""
        healthy = np.ones(qpos.shape[:-1], dtype=bool)
        spec = self.spec
        if spec.healthy_state_range is not None:
            state = np.concatenate((qpos, qvel), axis=-1)[..., 2:]
            healthy &= np.all(_open_interval(state, spec.healthy_state_range), axis=-1)
        if spec.healthy_z_range is not None:
            healthy &= _open_interval(qpos[..., 1], spec.healthy_z_range)
        if spec.healthy_angle_range is not None:
            healthy &= _open_interval(qpos[..., 2], spec.healthy_angle_range)
        return healthy

    def terminated(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Whether the state ends the episode (unhealthy in an environment that terminates)."""
        if not self.spec.terminates:
            return np.zeros(qpos.shape[:-1], dtype=bool)
        return ~self.is_healthy(qpos, qvel)

    def reward(
        self, x_before: np.ndarray, qpos_after: np.ndarray, qvel_after: np.ndarray, action: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The true reward of one step, from the root x before it and the state after it.

        :return: the reward and its terms (``reward_forward``, ``reward_ctrl``, ``reward_survive``, ``x_velocity``).
        """
        spec = self.spec
        x_velocity = (qpos_after[..., 0] - x_before) / self.dt
        forward = spec.forward_reward_weight * x_velocity
        ctrl_cost = spec.ctrl_cost_weight * np.sum(np.square(action), axis=-1)
        survive = self.is_healthy(qpos_after, qvel_after) * spec.healthy_reward
        reward = forward + survive - ctrl_cost
        return reward, {
            "x_velocity": x_velocity,
            "reward_forward": forward,
            "reward_ctrl": -ctrl_cost,
            "reward_survive": survive,
        }

    def initial_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw an initial state exactly as Gymnasium's ``reset_model`` does with the same generator."""
        s = self.spec.reset_noise_scale
        qpos = self.init_qpos + rng.uniform(low=-s, high=s, size=self.nq)
        if self.spec.qvel_reset_noise == "normal":
            qvel = self.init_qvel + s * rng.standard_normal(self.nv)
        else:
            qvel = self.init_qvel + rng.uniform(low=-s, high=s, size=self.nv)
        return qpos, qvel

    def clip_action(self, action: np.ndarray) -> np.ndarray:
        """Clip an action to the actuators' control range."""
        return np.minimum(np.maximum(action, self.action_low), self.action_high)  # np.clip, without its wrapper

    def forward_velocity(self, qvel: np.ndarray) -> np.ndarray:
        """Root forward velocity of a state (what the state-nuisance flag thresholds)."""
        return qvel[..., 0]


@dataclass
class StepResult:
    """What one :meth:`Simulation.step` produced."""

    observation: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any] = dataclasses.field(default_factory=dict)


class Simulation:
    """One MuJoCo simulation of an environment, stepped the way Gymnasium steps it.

    :param env: the environment definition (or its name).
    :param seed: seed of the initial-state generator; None draws one from the OS.
    :param max_episode_steps: steps after which an episode is truncated (Gymnasium's TimeLimit), or None.
    """

    def __init__(self, env: Environment | str, seed: int | None = None, max_episode_steps: int | None = None) -> None:
        self.env = env if isinstance(env, Environment) else Environment.named(env)
        self.data = mujoco.MjData(self.env.model)
        self.max_episode_steps = self.env.spec.max_episode_steps if max_episode_steps is None else max_episode_steps
        self.rng = np.random.default_rng(seed)
        self.step_index = 0
        self.episode_return = 0.0

    @property
    def qpos(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def qvel(self) -> np.ndarray:
        return self.data.qvel.copy()

    def observation(self) -> np.ndarray:
        return self.env.observation(self.data.qpos, self.data.qvel)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start a new episode; a seed re-seeds the initial-state generator (Gymnasium semantics)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        mujoco.mj_resetData(self.env.model, self.data)
        qpos, qvel = self.env.initial_state(self.rng)
        self.set_state(qpos, qvel)
        self.step_index = 0
        self.episode_return = 0.0
        return self.observation()

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Overwrite the full state (qpos, qvel) and recompute derived quantities."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.env.model, self.data)

    def add_state_delta(self, dqpos: np.ndarray, dqvel: np.ndarray) -> None:
        """Add a perturbation to the current state (transition noise enters the dynamics here)."""
        self.set_state(self.data.qpos + dqpos, self.data.qvel + dqvel)

    def perturbed_step(self, action: np.ndarray, delta: tuple[np.ndarray, np.ndarray] | None = None) -> StepResult:
        """:meth:`step`, then the state perturbation ``delta`` = (dqpos, dqvel) unless the episode ended: the
        test-time step of the paper, as the simulator node and the offline evaluation both take it. A delta that
        leaves the state non-finite ends the episode as truncated (``unstable simulation: non_finite_state``)."""
        result = self.step(action)
        if delta is not None and not (result.terminated or result.truncated):
            self.add_state_delta(*delta)
            if not (np.isfinite(self.data.qpos).all() and np.isfinite(self.data.qvel).all()):
                result.truncated, result.info["reason"] = True, "unstable simulation: non_finite_state"
        return result

    def step(self, action: np.ndarray) -> StepResult:
        """Apply ``action`` for one environment step (frame_skip MuJoCo steps).

        The action is applied as given, as Gymnasium does (MuJoCo clamps controls to ctrlrange itself); callers
        that take outside input clip or reject it first. A step whose integration goes unstable (MuJoCo's bad
        qacc/qvel/qpos warnings, or a non-finite state) is reported as truncated with ``info["reason"]``.
        """
        model, data = self.env.model, self.data
        # Keep the caller's dtype: Gymnasium's control cost is computed in the action's own precision.
        action = np.asarray(action)
        if action.shape != (self.env.nu,):
            raise ValueError(f"{self.env.name} expects an action of shape ({self.env.nu},), got {action.shape}")
        warnings_before = {k: int(data.warning[w].number) for k, w in _INSTABILITY_WARNINGS.items()}
        x_before = float(data.qpos[0])
        data.ctrl[:] = action
        mujoco.mj_step(model, data, nstep=self.env.spec.frame_skip)
        mujoco.mj_rnePostConstraint(model, data)
        reward, terms = self.env.reward(x_before, data.qpos, data.qvel, action)
        reward = float(reward)
        terminated = bool(self.env.terminated(data.qpos, data.qvel))
        self.step_index += 1
        self.episode_return += reward
        info: dict[str, Any] = {k: float(v) for k, v in terms.items()}
        info["x_position"] = float(data.qpos[0])
        unstable = [k for k, w in _INSTABILITY_WARNINGS.items() if int(data.warning[w].number) > warnings_before[k]]
        if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
            unstable.append("non_finite_state")
        truncated = False
        if unstable:
            truncated, info["reason"] = True, "unstable simulation: " + ", ".join(unstable)
        elif terminated:
            info["reason"] = "unhealthy"
        elif self.max_episode_steps and self.step_index >= self.max_episode_steps:
            truncated, info["reason"] = True, "time_limit"
        return StepResult(self.observation(), reward, terminated, truncated, info)
