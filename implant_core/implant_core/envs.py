"""The one definition of each environment: model, action bounds, observation, reward, termination.

Hopper, HalfCheetah, Walker2d and Ant exactly as Gymnasium's ``Hopper-v5``, ``HalfCheetah-v5``, ``Walker2d-v5``
and ``Ant-v5`` define them (the XML files in ``assets/`` are Gymnasium 1.4.0's, unchanged), each described by a
task file next to its XML (``assets/*.yaml``, :func:`load_task`; ``docs/your-robot.md``). The simulator node,
the planner's internal dynamics copy, training and offline evaluation all use this module, so they agree by
construction; ``tests/test_envs.py`` checks it step for step against ``gymnasium.make``.

Following MuJoCo's own split, an :class:`Environment` owns the immutable ``MjModel`` and the pure functions of a
state (observation, reward, health; a task that observes MjData rows, as Ant its contact forces, gets them from
whoever stepped: :meth:`Environment.data_features`); whoever steps the physics owns an ``MjData``
(:class:`Simulation` here, the planner's batch elsewhere). The state functions accept arrays with any leading batch
shape so the planner can score B rollouts in one call.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import os
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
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
_INSTABILITY_INDEX = np.array([int(w) for w in _INSTABILITY_WARNINGS.values()])


class TaskFileError(ValueError):
    """A task file that cannot describe an environment: the message names the file, the key and the reason."""

    def __init__(self, path: str | os.PathLike, key: str, reason: str) -> None:
        self.path, self.key, self.reason = str(path), key, reason
        super().__init__(f"{path}: {key}: {reason}")


@dataclass(frozen=True)
class FreeJoint:
    """A free joint: its body moves as a rigid body of its own (a floating base, when its parent is the world);
    its qpos entries from ``qpos_address`` are the body's position and orientation (w, x, y, z) in its parent's
    frame, its qvel entries from ``dof_address`` the linear velocity in that frame and the angular velocity in the
    body's own frame (MuJoCo's convention)."""

    joint: str
    body: str
    on_world: bool
    qpos_address: int
    dof_address: int


@dataclass(frozen=True)
class HealthyRange:
    """One interval a healthy state keeps (open unless ``closed``): a qpos entry (by name: the joint's for a
    1-dof joint, ``<joint>:z`` and so on for a free or ball joint), or every entry of ``concat(qpos, qvel)`` from
    index ``state_from`` on (Gymnasium's ``healthy_state_range``). ``finite`` alone: every entry of the state is
    finite (Ant's rule)."""

    low: float = -np.inf
    high: float = np.inf
    qpos: str | None = None
    state_from: int | None = None
    closed: bool = False
    finite: bool = False


@dataclass(frozen=True)
class DataFeature:
    """MjData rows the observation appends after qpos and qvel, flattened: ``field[from_row:]`` (Gymnasium's
    ``cfrc_ext[1:]``, ``cinert[1:]``, ``qfrc_actuator[6:]``), clipped to ``clip`` if given. Read after the
    step as Gymnasium reads them: ``cfrc_ext`` after ``mj_rnePostConstraint``."""

    field: str
    from_row: int = 0
    clip: tuple[float, float] | None = None


@dataclass(frozen=True)
class ReferenceReturns:
    """What published agents score on a task (its task file's ``reference_returns``): the yardstick of an
    environment the paper has no numbers for (Ant, Humanoid), which cards and ``implant-eval experts`` hold a
    bundle's return against."""

    source: str
    returns: tuple[tuple[str, float], ...]

    def describe(self) -> str:
        """``SAC 4616, TQC 3339 (source)``."""
        return ", ".join(f"{name} {value:.0f}" for name, value in self.returns) + f" ({self.source})"

    def compare(self, value: float) -> str:
        """A return as a fraction of each reference: ``16 % of SAC's, 22 % of TQC's``."""
        return ", ".join(f"{100 * value / reference:.0f} % of {name}'s" for name, reference in self.returns)

    def closest(self, algorithm: str | None) -> tuple[str, float]:
        """The reference of the algorithm a card names (``TQC (SBX, JAX)``: TQC's), else the first listed."""
        words = set(re.findall(r"\w+", (algorithm or "").upper()))
        return next(((name, value) for name, value in self.returns if name.upper() in words), self.returns[0])


# MjData fields an observation may append (what Gymnasium's MuJoCo tasks observe); the first three are filled
# only by mj_rnePostConstraint.
DATA_FEATURE_FIELDS = ("cfrc_ext", "cfrc_int", "cacc", "cinert", "cvel", "qfrc_actuator")
_POST_CONSTRAINT_FIELDS = {"cfrc_ext", "cfrc_int", "cacc"}
_AXES = {"x": 0, "y": 1, "z": 2}
# Names of a free or ball joint's qpos and qvel entries (<joint>:<component>).
_MULTI_DOF_NAMES = {
    int(mujoco.mjtJoint.mjJNT_FREE): (("x", "y", "z", "qw", "qx", "qy", "qz"), ("vx", "vy", "vz", "wx", "wy", "wz")),
    int(mujoco.mjtJoint.mjJNT_BALL): (("qw", "qx", "qy", "qz"), ("wx", "wy", "wz")),
}


@dataclass(frozen=True)
class EnvSpec:
    """One environment, as its task file (a YAML file next to the MJCF it names) describes it.

    :param name: short name used throughout the stack (``Hopper``, ``HalfCheetah``, ``Walker2d``).
    :param gym_id: the Gymnasium id this definition reproduces, if any.
    :param task_file: the task file's path.
    :param xml_file: the MJCF's file name; ``model_path`` is where it is.
    :param actuators: how many actuators the model has (checked when it is compiled).
    :param frame_skip: MuJoCo steps per environment step.
    :param exclude_qpos: qpos entries the observation leaves out, by name (the root's x; Ant's x and y).
    :param qvel_clip: the observation clips joint velocities to +-this, or None for no clipping.
    :param observed_data: MjData rows the observation appends after qpos and qvel (Ant's contact forces).
    :param forward_joint: the slide joint whose rate is the forward velocity, or None when ``forward_body`` is.
    :param forward_body: the body whose frame origin's rate along ``forward_axis`` is the forward velocity.
    :param forward_center_of_mass: the forward velocity is the rate of the robot's center of mass (Humanoid's).
    :param forward_axis: 0, 1, 2 for the world's x, y, z.
    :param forward_reward_weight: weight of the forward velocity term of the reward.
    :param ctrl_cost_weight: weight of the squared-action cost.
    :param ctrl_cost_of: ``action`` (the action as given, in its own precision) or ``ctrl`` (MjData's float64
        copy of it: Humanoid's).
    :param contact_cost_weight: weight of the squared external contact forces (``cfrc_ext``), each clipped to
        ``contact_force_range`` first (Ant), or their cost capped at ``contact_cost_max`` (Humanoid).
    :param healthy_reward: reward per step while healthy (0 for environments that never terminate).
    :param healthy: the ranges a healthy state keeps; an unhealthy state ends the episode (none: it never does).
    :param reset_noise_scale: scale of the initial-state noise.
    :param qvel_reset_noise: ``uniform`` (U(-s, s)) or ``normal`` (s * N(0, 1)) initial velocity noise.
    :param velocity_threshold: forward velocity above which the state-nuisance flag is 1 (not in Gymnasium;
        chosen so that an expert crosses it on most steps and a falling agent does not).
    :param default_budget: the paper's planning budget B for this environment.
    :param default_horizon: the paper's planning horizon H for this environment.
    :param total_mass: scale the bodies' masses and inertias to this total after compiling, or None. Gymnasium's
        HalfCheetah XML asks the compiler for it (``settotalmass``, deprecated in MuJoCo, which warns on every
        load); our copy calls ``mj_setTotalmass`` instead, which compiles to the same model, array for array.
    :param reference_returns: what published agents score on the task, or None (the paper's three: its Table 1 is
        their yardstick, in implant_eval).
    """

    name: str
    gym_id: str | None
    task_file: str
    xml_file: str
    model_path: str
    actuators: int
    frame_skip: int
    exclude_qpos: tuple[str, ...]
    qvel_clip: float | None
    forward_joint: str | None
    forward_reward_weight: float
    ctrl_cost_weight: float
    healthy_reward: float
    healthy: tuple[HealthyRange, ...]
    reset_noise_scale: float
    qvel_reset_noise: str
    velocity_threshold: float
    default_budget: int
    default_horizon: int
    max_episode_steps: int = 1000
    total_mass: float | None = None
    observed_data: tuple[DataFeature, ...] = ()
    forward_body: str | None = None
    forward_axis: int = 0
    forward_center_of_mass: bool = False
    ctrl_cost_of: str = "action"
    contact_cost_weight: float = 0.0
    contact_force_range: tuple[float, float] | None = None
    contact_cost_max: float | None = None
    reference_returns: ReferenceReturns | None = None

    @property
    def terminates(self) -> bool:
        """Whether an unhealthy state ends the episode."""
        return bool(self.healthy)


_REQUIRED = object()
_TASK_KEYS = {
    "": {"name", "gym_id", "model", "actuators", "frame_skip", "max_episode_steps", "total_mass", "observation",
         "reward", "termination", "reset", "planning", "nuisance", "reference_returns"},
    "observation": {"exclude_qpos", "qvel_clip", "data"},
    "reward": {"forward", "forward_weight", "ctrl_cost_weight", "ctrl_cost_of", "contact_cost", "healthy_reward"},
    "reward.contact_cost": {"weight", "force_range", "cost_max"},
    "termination": {"healthy"},
    "reset": {"noise_scale", "qvel_noise"},
    "planning": {"budget", "horizon"},
    "nuisance": {"velocity_threshold"},
    "reference_returns": {"source", "returns"},
}


class _TaskReader:
    """Reads a task file's values, each checked, every refusal naming the file and the key."""

    def __init__(self, path: Path) -> None:
        import yaml

        self.path = path
        try:
            self.data = yaml.safe_load(path.read_text())
        except OSError as error:
            raise TaskFileError(path, "(file)", f"cannot be read: {error.strerror or error}") from None
        except yaml.YAMLError as error:
            raise TaskFileError(path, "(file)", f"is not YAML: {str(error).splitlines()[0]}") from None
        if not isinstance(self.data, dict):
            raise TaskFileError(path, "(file)", "must be a mapping of keys (name, model, frame_skip, ...)")
        for section, keys in _TASK_KEYS.items():
            values: Any = self.data
            for part in section.split(".") if section else ():
                values = values.get(part) if isinstance(values, dict) else None
            if isinstance(values, dict):
                unknown = sorted(set(map(str, values)) - keys)
                if unknown:
                    raise TaskFileError(path, f"{section + '.' if section else ''}{unknown[0]}",
                                        f"unknown key; the keys here: {', '.join(sorted(keys))}")

    def error(self, key: str, reason: str) -> TaskFileError:
        return TaskFileError(self.path, key, reason)

    def get(self, key: str, default: Any = _REQUIRED) -> Any:
        node: Any = self.data
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                if default is _REQUIRED:
                    raise self.error(key, "missing")
                return default
            node = node[part]
        return node

    def number(self, key: str, default: Any = _REQUIRED, low: float | None = None, integer: bool = False,
               optional: bool = False) -> Any:
        value = self.get(key, default)
        if value is None and optional:
            return None
        kind = int if integer else (int, float)
        if isinstance(value, bool) or not isinstance(value, kind) or (not integer and not np.isfinite(value)):
            raise self.error(key, f"must be {'a whole number' if integer else 'a finite number'}"
                                  f"{' or null' if optional else ''}, got {value!r}")
        if low is not None and value < low:
            raise self.error(key, f"must be >= {low:g}, got {value!r}")
        return int(value) if integer else float(value)

    def text(self, key: str, default: Any = _REQUIRED, choices: tuple[str, ...] | None = None) -> Any:
        value = self.get(key, default)
        if value is None and default is None:
            return None
        if not isinstance(value, str) or not value:
            raise self.error(key, f"must be a non-empty string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def interval(self, key: str, value: Any = _REQUIRED) -> tuple[float, float]:
        if value is _REQUIRED:
            value = self.get(key)
        if not (isinstance(value, list) and len(value) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            raise self.error(key, f"must be [low, high], two numbers (.inf for none), got {value!r}")
        low, high = float(value[0]), float(value[1])
        if not low < high:
            raise self.error(key, f"cannot hold: low {low:g} is not below high {high:g}")
        return low, high


def load_task(path: str | os.PathLike) -> EnvSpec:
    """The environment a task file describes, its values checked (what the model must have is checked when
    :class:`Environment` compiles it).

    :raises TaskFileError: naming the file, the key and the reason.
    """
    path = Path(path)
    task = _TaskReader(path)
    model = task.text("model")
    model_path = (path.parent / model).resolve()
    if not model_path.is_file():
        raise task.error("model", f"no such file {model_path}")
    healthy = []
    termination = task.get("termination", None)
    if termination is not None:
        ranges = task.get("termination.healthy")
        if not isinstance(ranges, list) or not ranges:
            raise task.error("termination.healthy", "must be a list of ranges ({qpos: <joint>, range: [low, "
                                                    "high]} or {state_from: <index>, range: [...]}); "
                                                    "termination: null for an episode that never ends early")
        for i, entry in enumerate(ranges):
            key = f"termination.healthy[{i}]"
            if entry == {"finite": "state"}:
                healthy.append(HealthyRange(finite=True))
                continue
            shapes = ({"qpos", "range"}, {"state_from", "range"}, {"qpos", "range", "closed"},
                      {"state_from", "range", "closed"})
            if not isinstance(entry, dict) or set(entry) not in shapes:
                raise task.error(key, f"must be {{qpos: <entry>, range: [low, high]}}, {{state_from: <index>, "
                                      f"range: [low, high]}} (either with closed: true for a closed interval) or "
                                      f"{{finite: state}}, got {entry!r}")
            low, high = task.interval(f"{key}.range", entry["range"])
            closed = entry.get("closed", False)
            if not isinstance(closed, bool):
                raise task.error(f"{key}.closed", f"must be true or false, got {closed!r}")
            if "qpos" in entry:
                if not isinstance(entry["qpos"], str):
                    raise task.error(f"{key}.qpos", f"must be a joint name, got {entry['qpos']!r}")
                healthy.append(HealthyRange(low, high, qpos=entry["qpos"], closed=closed))
            else:
                start = entry["state_from"]
                if isinstance(start, bool) or not isinstance(start, int) or start < 0:
                    raise task.error(f"{key}.state_from", f"must be an index >= 0, got {start!r}")
                healthy.append(HealthyRange(low, high, state_from=start, closed=closed))
    excluded = task.get("observation.exclude_qpos", [])
    if not isinstance(excluded, list) or not all(isinstance(j, str) for j in excluded):
        raise task.error("observation.exclude_qpos", f"must be a list of qpos entry names, got {excluded!r}")
    observed = []
    for i, entry in enumerate(task.get("observation.data", None) or []):
        key = f"observation.data[{i}]"
        if not isinstance(entry, dict) or "field" not in entry or set(entry) - {"field", "from_row", "clip"}:
            raise task.error(key, f"must be {{field: <MjData field>, from_row: <row>, clip: [low, high]}} "
                                  f"(from_row and clip optional), got {entry!r}")
        if entry["field"] not in DATA_FEATURE_FIELDS:
            raise task.error(f"{key}.field", f"must be one of {', '.join(DATA_FEATURE_FIELDS)}, "
                                             f"got {entry['field']!r}")
        row = entry.get("from_row", 0)
        if isinstance(row, bool) or not isinstance(row, int) or row < 0:
            raise task.error(f"{key}.from_row", f"must be a row index >= 0, got {row!r}")
        clip = task.interval(f"{key}.clip", entry["clip"]) if entry.get("clip") is not None else None
        observed.append(DataFeature(entry["field"], row, clip))
    forward = task.get("reward.forward")
    forward_joint, forward_body, forward_axis, center_of_mass = None, None, 0, False
    if isinstance(forward, dict):
        if set(forward) not in ({"body"}, {"body", "axis"}, {"center_of_mass"}, {"center_of_mass", "axis"}) \
                or forward.get("center_of_mass", True) is not True:
            raise task.error("reward.forward", f"must be a slide joint's name, {{body: <body>, axis: x|y|z}} or "
                                               f"{{center_of_mass: true, axis: x|y|z}}, got {forward!r}")
        forward_body = task.text("reward.forward.body") if "body" in forward else None
        center_of_mass = "center_of_mass" in forward
        forward_axis = _AXES[task.text("reward.forward.axis", "x", choices=tuple(_AXES))]
    else:
        forward_joint = task.text("reward.forward")
    contact = task.get("reward.contact_cost", None)
    if contact is not None and not isinstance(contact, dict):
        raise task.error("reward.contact_cost", f"must be {{weight: <w>, force_range: [low, high]}} or "
                                                f"{{weight: <w>, cost_max: <c>}}, got {contact!r}")
    return EnvSpec(
        name=task.text("name"),
        gym_id=task.text("gym_id", None),
        task_file=str(path.resolve()),
        xml_file=model_path.name,
        model_path=str(model_path),
        actuators=task.number("actuators", low=1, integer=True),
        frame_skip=task.number("frame_skip", low=1, integer=True),
        max_episode_steps=task.number("max_episode_steps", 1000, low=1, integer=True),
        total_mass=task.number("total_mass", None, low=1e-9, optional=True),
        exclude_qpos=tuple(excluded),
        qvel_clip=task.number("observation.qvel_clip", None, low=0.0, optional=True),
        observed_data=tuple(observed),
        forward_joint=forward_joint,
        forward_body=forward_body,
        forward_axis=forward_axis,
        forward_center_of_mass=center_of_mass,
        ctrl_cost_of=task.text("reward.ctrl_cost_of", "action", choices=("action", "ctrl")),
        contact_cost_weight=task.number("reward.contact_cost.weight", low=0.0) if contact else 0.0,
        contact_force_range=task.interval("reward.contact_cost.force_range")
        if contact and contact.get("force_range") is not None else None,
        contact_cost_max=task.number("reward.contact_cost.cost_max", None, optional=True) if contact else None,
        forward_reward_weight=task.number("reward.forward_weight", 1.0),
        ctrl_cost_weight=task.number("reward.ctrl_cost_weight", low=0.0),
        healthy_reward=task.number("reward.healthy_reward", 0.0),
        healthy=tuple(healthy),
        reset_noise_scale=task.number("reset.noise_scale", low=0.0),
        qvel_reset_noise=task.text("reset.qvel_noise", "uniform", choices=("uniform", "normal")),
        velocity_threshold=task.number("nuisance.velocity_threshold"),
        default_budget=task.number("planning.budget", low=1, integer=True),
        default_horizon=task.number("planning.horizon", low=0, integer=True),
        reference_returns=_reference_returns(task),
    )


def _reference_returns(task: _TaskReader) -> ReferenceReturns | None:
    if task.get("reference_returns", None) is None:
        return None
    returns = task.get("reference_returns.returns")
    if not isinstance(returns, dict) or not returns:
        raise task.error("reference_returns.returns", f"must map algorithms to their returns ({{SAC: 4616}}), "
                                                      f"got {returns!r}")
    checked = []
    for name in returns:
        if not isinstance(name, str) or not name:
            raise task.error("reference_returns.returns", f"names an algorithm by {name!r}, not a string")
        value = task.number(f"reference_returns.returns.{name}")
        if value <= 0:
            raise task.error(f"reference_returns.returns.{name}", f"must be above 0 (a return to compare with), "
                                                                  f"got {value!r}")
        checked.append((name, value))
    return ReferenceReturns(task.text("reference_returns.source"), tuple(checked))


# The shipped environments: implant_core/assets/<task>.yaml, each next to its MJCF.
SHIPPED_TASKS = ("hopper.yaml", "half_cheetah.yaml", "walker2d.yaml", "ant.yaml", "humanoid.yaml")
ENV_SPECS: dict[str, EnvSpec] = {}
for _task in SHIPPED_TASKS:
    with resources.as_file(ASSETS / _task) as _path:
        _spec = load_task(_path)
    ENV_SPECS[_spec.name] = _spec

ENV_NAMES: tuple[str, ...] = tuple(ENV_SPECS)
# The paper's three: what the experiments, the shipped models and the benchmarks cover.
PAPER_ENV_NAMES: tuple[str, ...] = ("Hopper", "HalfCheetah", "Walker2d")


# Task files of the user's robots loaded in this process, by the name each gives its robot.
_USER_SPECS: dict[str, EnvSpec] = {}
_TASK_SUFFIXES = (".yaml", ".yml")


def canonical_env_name(name: str) -> str:
    """An environment as the stack spells it, the one vocabulary of implant-run, implant-eval, implant-train, the
    nodes' parameters and the benchmarks: a shipped environment's name from any case (``hopper`` -> ``Hopper``),
    or a task file's path (``my_robot.yaml``), which is loaded, registered under its robot's name for this process
    and returned as its absolute path (what other processes are handed: they load it the same way).

    :raises TaskFileError: for a task file that is wrong.
    :raises ValueError: naming every environment there is."""
    by_key = {known.lower(): known for known in ENV_NAMES}
    if not isinstance(name, str) or not name:
        raise ValueError(f"unknown environment {name!r}; environments: {', '.join(ENV_NAMES)} (any case), or a "
                         f"task file's path (.yaml)")
    if name.lower() in by_key:
        return by_key[name.lower()]
    if name in _USER_SPECS:
        return _USER_SPECS[name].task_file
    if name.endswith(_TASK_SUFFIXES) or os.sep in name:
        return register_task(name).task_file
    raise ValueError(f"unknown environment {name!r}; environments: {', '.join(ENV_NAMES)} (any case), or a task "
                     f"file's path (.yaml)")


def register_task(path: str | os.PathLike) -> EnvSpec:
    """Load a user's task file, compile its model and register it under its robot's name for this process.

    :raises TaskFileError: for a wrong file or model, a name that is a shipped environment's, or a name another
        task file of this process already has."""
    spec = load_task(path)
    if spec.name.lower() in {known.lower() for known in ENV_NAMES}:
        raise TaskFileError(path, "name", f"{spec.name!r} is a shipped environment's name: give the robot its own")
    known = _USER_SPECS.get(spec.name)
    if known is not None and known.task_file != spec.task_file:
        raise TaskFileError(path, "name", f"{spec.name!r} is already the name of {known.task_file}")
    Environment.named(spec)  # what the model must have is checked when it compiles: before anyone uses it
    _USER_SPECS[spec.name] = spec
    return spec


def environment_spec(name: str | EnvSpec) -> EnvSpec:
    """The description of an environment given as :func:`canonical_env_name` accepts it (or already a spec)."""
    if isinstance(name, EnvSpec):
        return name
    if name in ENV_SPECS:
        return ENV_SPECS[name]
    if name in _USER_SPECS:
        return _USER_SPECS[name]
    for spec in _USER_SPECS.values():  # a reference handed on (an absolute path) of a task file loaded already
        if spec.task_file == name:
            return spec
    reference = canonical_env_name(name)
    if reference in ENV_SPECS:
        return ENV_SPECS[reference]
    return next(spec for spec in _USER_SPECS.values() if spec.task_file == reference)


def task_fingerprint(spec: EnvSpec) -> str:
    """A digest of a task file and the MJCF it names: whether a bundle was trained on this very robot."""
    digest = hashlib.sha256()
    for path in (spec.task_file, spec.model_path):
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:16]


def environment_reference(spec: EnvSpec) -> str:
    """What names the environment across processes: a shipped one's name, a user's task file's path."""
    return spec.name if ENV_SPECS.get(spec.name) == spec else spec.task_file


def _clip(x: np.ndarray, low, high) -> np.ndarray:
    """np.clip's result, without its wrapper's overhead (the planner clips every rollout step)."""
    return np.minimum(np.maximum(x, low), high)


def _within(x: np.ndarray, bounds: tuple[float, float], closed: bool) -> np.ndarray:
    low, high = bounds
    if closed:
        return np.logical_and(low <= x, x <= high)
    return np.logical_and(low < x, x < high)


class Environment:
    """An environment's MuJoCo model and the pure functions of its state.

    :param name: one of :data:`ENV_NAMES`, a task file's path (or its registered robot's name), or an
        :class:`EnvSpec` (:func:`load_task`).
    :raises TaskFileError: when the model does not compile or lacks what the task file names.
    """

    def __init__(self, name: str | EnvSpec) -> None:
        self.spec: EnvSpec = environment_spec(name)
        spec = self.spec
        try:
            self.model: mujoco.MjModel = mujoco.MjModel.from_xml_path(spec.model_path)
        except ValueError as error:  # MuJoCo's compiler: the message says where
            raise TaskFileError(spec.task_file, "model", f"{spec.xml_file} does not compile: "
                                                         f"{str(error).strip()}") from None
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
        # Each qpos and qvel entry by name: a 1-dof joint's is the joint's, a free or ball joint's <joint>:<part>.
        qpos_names, qvel_names = [], []
        for j in range(self.model.njnt):
            name, kind = self.joint_names[j], int(self.model.jnt_type[j])
            if kind in _MULTI_DOF_NAMES:
                qpos_names += [f"{name}:{part}" for part in _MULTI_DOF_NAMES[kind][0]]
                qvel_names += [f"{name}:{part}" for part in _MULTI_DOF_NAMES[kind][1]]
            else:
                qpos_names.append(name)
                qvel_names.append(name)
        self.qpos_names: tuple[str, ...] = tuple(qpos_names)
        self.qvel_names: tuple[str, ...] = tuple(qvel_names)
        # The state split by kind of joint: the 1-dof slides and hinges (a JointState's joints) with their qpos
        # and qvel entries, the free joints (a floating base: a pose and a twist) and the ball joints.
        scalar = [j for j in range(self.model.njnt) if int(self.model.jnt_type[j]) not in _MULTI_DOF_NAMES]
        self.scalar_joints: tuple[str, ...] = tuple(self.joint_names[j] for j in scalar)
        self.scalar_qpos: np.ndarray = np.array([self.model.jnt_qposadr[j] for j in scalar], dtype=int)
        self.scalar_qvel: np.ndarray = np.array([self.model.jnt_dofadr[j] for j in scalar], dtype=int)
        self.free_joints: tuple[FreeJoint, ...] = tuple(
            FreeJoint(self.joint_names[j], self.model.body(int(self.model.jnt_bodyid[j])).name,
                      int(self.model.body_parentid[self.model.jnt_bodyid[j]]) == 0,
                      int(self.model.jnt_qposadr[j]), int(self.model.jnt_dofadr[j]))
            for j in range(self.model.njnt) if int(self.model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE))
        self.ball_joints: tuple[str, ...] = tuple(
            self.joint_names[j] for j in range(self.model.njnt)
            if int(self.model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_BALL))
        if self.nu != spec.actuators:
            raise TaskFileError(spec.task_file, "actuators", f"the task file says {spec.actuators}, "
                                                             f"{spec.xml_file} has {self.nu}")
        excluded = [self._qpos_index(j, "observation.exclude_qpos") for j in spec.exclude_qpos]
        kept = [i for i in range(self.nq) if i not in excluded]
        # A contiguous run is sliced (a view, as Gymnasium's qpos[1:]); otherwise indexed.
        contiguous = kept == list(range(kept[0], kept[-1] + 1)) if kept else True
        self._observed_qpos = slice(kept[0], kept[-1] + 1) if kept and contiguous else np.array(kept, dtype=int)
        self._observed_data = []
        for i, feature in enumerate(spec.observed_data):
            rows = getattr(data, feature.field).shape[0]
            if feature.from_row >= rows:
                raise TaskFileError(spec.task_file, f"observation.data[{i}].from_row",
                                    f"{feature.from_row} is past {feature.field}'s {rows} rows in {spec.xml_file}")
            self._observed_data.append(feature)
        self._data_widths = [getattr(data, f.field)[f.from_row:].size for f in spec.observed_data]
        self.data_dim: int = sum(self._data_widths)
        # The fields a stepper must fill after each step (mj_rnePostConstraint's) for the observation and reward.
        self.needs_post_constraint: bool = spec.contact_cost_weight > 0 or any(
            f.field in _POST_CONSTRAINT_FIELDS for f in spec.observed_data)
        # What the forward velocity is the rate of: a qpos entry (a slide joint), or a body's origin in the world.
        self.forward_index: int | None = None
        self.forward_body: int | None = None
        self._forward_qvel: int | None = None  # the qvel entry that is that velocity (the nuisance flag reads it)
        if spec.forward_joint is not None:
            if spec.forward_joint not in self.joint_names:
                raise TaskFileError(spec.task_file, "reward.forward", f"no joint {spec.forward_joint!r} in "
                                                                      f"{spec.xml_file}; joints: "
                                                                      f"{', '.join(self.joint_names)}")
            joint = self.joint_names.index(spec.forward_joint)
            self.forward_index = int(self.model.jnt_qposadr[joint])
            if self.model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_SLIDE:
                raise TaskFileError(spec.task_file, "reward.forward", f"{spec.forward_joint!r} is not a slide "
                                                                      "joint: its rate is not a velocity")
            self._forward_qvel = int(self.model.jnt_dofadr[joint])
        elif spec.forward_center_of_mass:
            free = [j for j in range(self.model.njnt) if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
            if free:  # the nuisance flag reads the root's velocity (the center of mass has no qvel entry)
                self._forward_qvel = int(self.model.jnt_dofadr[free[0]]) + spec.forward_axis
        else:
            body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, spec.forward_body)
            if body < 0:
                names = [self.model.body(b).name for b in range(self.model.nbody)]
                raise TaskFileError(spec.task_file, "reward.forward.body", f"no body {spec.forward_body!r} in "
                                                                           f"{spec.xml_file}; bodies: "
                                                                           f"{', '.join(names)}")
            self.forward_body = body
            # A free joint on the body moves its origin: the joint's linear velocity along the axis is its rate.
            for j in range(self.model.njnt):
                if self.model.jnt_bodyid[j] == body and self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                    self._forward_qvel = int(self.model.jnt_dofadr[j]) + spec.forward_axis
        self._healthy_qpos = [(self._qpos_index(r.qpos, f"termination.healthy[{i}].qpos"), (r.low, r.high),
                               r.closed) for i, r in enumerate(spec.healthy) if r.qpos is not None]
        self._healthy_finite = any(r.finite for r in spec.healthy)
        self._healthy_state = []
        for i, r in enumerate(spec.healthy):
            if r.state_from is not None:
                if r.state_from >= self.nq + self.nv:
                    raise TaskFileError(spec.task_file, f"termination.healthy[{i}].state_from",
                                        f"{r.state_from} is past the state's {self.nq + self.nv} entries")
                self._healthy_state.append((r.state_from, (r.low, r.high), r.closed))
        # The root's (x, z) in qpos: what the side views draw; (x, y, z), y absent for a planar robot: what the
        # planner's candidate paths draw in 3D.
        first = self.free_joints[0].qpos_address if self.free_joints else 0
        self.root_xz_indices: tuple[int, int] = (first, first + 2) if self.free_joints else (0, 1)
        self._root_xyz = np.array([first, first + 1, first + 2] if self.free_joints else [0, 0, 1], dtype=int)
        self._root_has_y = bool(self.free_joints)

    def root_position(self, qpos: np.ndarray) -> np.ndarray:
        """The root's position (x, y, z) for a state's qpos (rows of states: rows of positions); a planar robot
        moves in the x-z plane (y = 0)."""
        position = np.asarray(qpos, dtype=np.float64)[..., self._root_xyz]
        if not self._root_has_y:
            position[..., 1] = 0.0
        return position

    def _qpos_index(self, entry: str, key: str) -> int:
        """The index of a named qpos entry (a 1-dof joint's name, or ``<joint>:<part>``)."""
        if entry not in self.qpos_names:
            raise TaskFileError(self.spec.task_file, key, f"no qpos entry {entry!r} in {self.spec.xml_file}; "
                                                          f"entries: {', '.join(self.qpos_names)}")
        return self.qpos_names.index(entry)

    @classmethod
    def named(cls, name: str | EnvSpec) -> Environment:
        """The shared definition of ``name`` (a shipped name, a task file's path or a registered robot's name;
        compiled once per process: an MjModel is read-only configuration)."""
        return cls._compiled(environment_spec(name))

    @classmethod
    @functools.cache
    def _compiled(cls, spec: EnvSpec) -> Environment:
        return cls(spec)

    @property
    def reference(self) -> str:
        """What names this environment to other processes (:func:`environment_reference`)."""
        return environment_reference(self.spec)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def obs_dim(self) -> int:
        return self.nq - len(self.spec.exclude_qpos) + self.nv + self.data_dim

    def __repr__(self) -> str:
        return f"Environment({self.name!r})"

    def data_features(self, data: Any) -> np.ndarray:
        """The MjData rows the observation appends (empty for the planar three), from an ``MjData`` stepped as
        :meth:`Simulation.step` steps it (post-constraint fields filled)."""
        features = np.empty(self.data_dim)
        for rows, columns in self.data_feature_sources(data):
            features[columns] = rows
        return self.clip_data_features(features)

    def data_feature_sources(self, data: Any) -> list[tuple[np.ndarray, slice]]:
        """Flat views of ``data``'s rows that :meth:`data_features` reads, each with its columns there: a stepper
        that copies them after every step looks nothing up (then :meth:`clip_data_features` on the result)."""
        sources, start = [], 0
        for feature in self._observed_data:
            rows = np.asarray(getattr(data, feature.field))[feature.from_row:].reshape(-1)
            sources.append((rows, slice(start, start + rows.size)))
            start += rows.size
        return sources

    def clip_data_features(self, features: np.ndarray) -> np.ndarray:
        """Each feature's clip on its columns of ``features`` (..., data_dim), in place; clipping twice changes
        nothing."""
        start = 0
        for feature, width in zip(self._observed_data, self._data_widths):
            if feature.clip is not None:
                block = features[..., start:start + width]
                np.minimum(np.maximum(block, feature.clip[0], out=block), feature.clip[1], out=block)
            start += width
        return features

    def observation(self, qpos: np.ndarray, qvel: np.ndarray, features: np.ndarray | None = None) -> np.ndarray:
        """The policy's observation of a state: qpos without the excluded entries (the root's x), then (clipped)
        qvel, then the MjData features of the step that reached it (:meth:`data_features`; needed when the task
        observes any, as Ant its contact forces)."""
        clip = self.spec.qvel_clip
        velocity = qvel if clip is None else _clip(qvel, -clip, clip)
        if not self.data_dim:
            return np.concatenate((qpos[..., self._observed_qpos], velocity), axis=-1)
        if features is None or np.shape(features)[-1] != self.data_dim:
            raise ValueError(f"{self.name}'s observation needs the {self.data_dim} MjData features of the state "
                             f"({', '.join(f.field for f in self.spec.observed_data)}): pass features=")
        return np.concatenate((qpos[..., self._observed_qpos], velocity, features), axis=-1)

    def is_healthy(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Gymnasium's health rule (the task file's ranges); always True for environments that never terminate."""
        qpos, qvel = np.asarray(qpos), np.asarray(qvel)
        if qpos.ndim == 1 and qpos.dtype == qvel.dtype == np.float64:  # what MjData holds
            return np.bool_(self._is_healthy_one(qpos.tolist(), qvel.tolist()))
        healthy = np.ones(qpos.shape[:-1], dtype=bool)
        if self._healthy_finite:
            healthy &= np.isfinite(qpos).all(axis=-1) & np.isfinite(qvel).all(axis=-1)
        state = np.concatenate((qpos, qvel), axis=-1) if self._healthy_state else None
        for start, bounds, closed in self._healthy_state:
            healthy &= np.all(_within(state[..., start:], bounds, closed), axis=-1)
        for index, bounds, closed in self._healthy_qpos:
            healthy &= _within(qpos[..., index], bounds, closed)
        return healthy

    def _is_healthy_one(self, qpos: list[float], qvel: list[float]) -> bool:
        """:meth:`is_healthy` of one float64 state, in Python floats: a simulator step pays each numpy call's
        overhead, for a dozen numbers (the rule is the same; tests/test_envs.py compares the two on random
        states)."""
        state = qpos + qvel
        if self._healthy_finite and not all(map(math.isfinite, state)):
            return False
        for start, (low, high), closed in self._healthy_state:
            part = state[start:]
            if any(map(math.isnan, part)):  # NaN is in no range (min and max would skip it)
                return False
            smallest, largest = min(part), max(part)
            if not ((low <= smallest and largest <= high) if closed else (low < smallest and largest < high)):
                return False
        for index, (low, high), closed in self._healthy_qpos:
            x = qpos[index]
            if not ((low <= x <= high) if closed else (low < x < high)):
                return False
        return True

    def terminated(self, qpos: np.ndarray, qvel: np.ndarray, healthy: np.ndarray | None = None) -> np.ndarray:
        """Whether the state ends the episode (unhealthy in an environment that terminates); ``healthy``: its
        :meth:`is_healthy`, where the caller has it already."""
        if not self.spec.terminates:
            return np.zeros(qpos.shape[:-1], dtype=bool)
        return np.logical_not(self.is_healthy(qpos, qvel) if healthy is None else healthy)

    def forward_position(self, data: Any) -> float:
        """Where the forward velocity is measured, in an MjData: the slide joint's qpos, or the body's origin
        (``xpos``: as Gymnasium reads it after a step, from the last substep's kinematics)."""
        if self.forward_index is not None:
            return float(data.qpos[self.forward_index])
        if self.spec.forward_center_of_mass:  # Gymnasium's mass_center, to the last bit
            mass = self.model.body_mass
            return float((np.einsum("b,bj->j", mass, data.xipos) / mass.sum())[self.spec.forward_axis])
        return float(data.xpos[self.forward_body, self.spec.forward_axis])

    def reward(
        self, x_before: np.ndarray, qpos_after: np.ndarray, qvel_after: np.ndarray, action: np.ndarray,
        *, x_after: np.ndarray | None = None, contact_forces: np.ndarray | None = None,
        healthy: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The true reward of one step, from the forward position before and after it (after: the slide
        joint's qpos in ``qpos_after`` unless given) and the state after it; ``contact_forces`` (cfrc_ext) when
        the task has a contact cost; ``healthy``: the state's :meth:`is_healthy`, where the caller has it already.

        :return: the reward and its terms (``reward_forward``, ``reward_ctrl``, ``reward_survive``, ``x_velocity``;
            ``reward_contact`` with a contact cost).
        """
        spec = self.spec
        if x_after is None:
            x_after = qpos_after[..., self.forward_index]
        x_velocity = (x_after - x_before) / self.dt
        forward = spec.forward_reward_weight * x_velocity
        ctrl_cost = spec.ctrl_cost_weight * np.sum(np.square(action), axis=-1)
        survive = (self.is_healthy(qpos_after, qvel_after) if healthy is None else healthy) * spec.healthy_reward
        terms = {"x_velocity": x_velocity, "reward_forward": forward, "reward_ctrl": -ctrl_cost,
                 "reward_survive": survive}
        if not spec.contact_cost_weight:
            return forward + survive - ctrl_cost, terms
        if contact_forces is None:
            raise ValueError(f"{self.name}'s reward has a contact cost: pass contact_forces= (cfrc_ext)")
        forces = np.asarray(contact_forces)
        if spec.contact_force_range is not None:
            forces = _clip(forces, *spec.contact_force_range)
        contact_cost = spec.contact_cost_weight * np.sum(np.square(forces), axis=(-2, -1))
        if spec.contact_cost_max is not None:
            contact_cost = np.minimum(contact_cost, spec.contact_cost_max)
        terms["reward_contact"] = -contact_cost
        # Gymnasium's order of operations: (forward + healthy) - (ctrl + contact).
        return (forward + survive) - (ctrl_cost + contact_cost), terms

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
        return _clip(action, self.action_low, self.action_high)

    def forward_velocity(self, qvel: np.ndarray) -> np.ndarray:
        """Root forward velocity of a state (what the state-nuisance flag thresholds).

        :raises ValueError: when no qvel entry is that velocity (a forward body without a free joint)."""
        if self._forward_qvel is None:
            raise ValueError(f"{self.name}: no free joint's velocity is the forward velocity (the state-nuisance "
                             "flag needs one)")
        return qvel[..., self._forward_qvel]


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

    def data_features(self) -> np.ndarray:
        """The MjData features of the current state the observation appends (:meth:`Environment.data_features`)."""
        return self.env.data_features(self.data)

    def observation(self) -> np.ndarray:
        return self.env.observation(self.data.qpos, self.data.qvel, self.data_features())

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
        leaves the state non-finite ends the episode as truncated (``unstable simulation: non_finite_state``). A
        delta of zeros (no transition noise) leaves the step as it was: setting the state recomputes the MjData
        that a body-frame reward reads after the step (Ant's torso ``xpos``), which :meth:`step` leaves from the
        last substep, as Gymnasium does."""
        result = self.step(action)
        if delta is not None and (np.any(delta[0]) or np.any(delta[1])) and not (result.terminated or result.truncated):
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
        warnings_before = data.warning.number[_INSTABILITY_INDEX]
        x_before = self.env.forward_position(data)
        data.ctrl[:] = action
        mujoco.mj_step(model, data, nstep=self.env.spec.frame_skip)
        mujoco.mj_rnePostConstraint(model, data)
        costed = data.ctrl if self.env.spec.ctrl_cost_of == "ctrl" else action
        qpos, qvel = data.qpos, data.qvel
        healthy = self.env.is_healthy(qpos, qvel)  # once, for the survival reward and termination
        reward, terms = self.env.reward(x_before, qpos, qvel, costed, x_after=self.env.forward_position(data),
                                        contact_forces=data.cfrc_ext if self.env.spec.contact_cost_weight else None,
                                        healthy=healthy)
        reward = float(reward)
        terminated = bool(self.env.terminated(qpos, qvel, healthy))
        self.step_index += 1
        self.episode_return += reward
        info: dict[str, Any] = {k: float(v) for k, v in terms.items()}
        info["x_position"] = float(data.qpos[0])
        risen = data.warning.number[_INSTABILITY_INDEX] > warnings_before
        unstable = [k for k, up in zip(_INSTABILITY_WARNINGS, risen) if up]
        if not all(map(math.isfinite, qpos.tolist() + qvel.tolist())):  # a tenth of np.isfinite's cost here
            unstable.append("non_finite_state")
        truncated = False
        if unstable:
            truncated, info["reason"] = True, "unstable simulation: " + ", ".join(unstable)
        elif terminated:
            info["reason"] = "unhealthy"
        elif self.max_episode_steps and self.step_index >= self.max_episode_steps:
            truncated, info["reason"] = True, "time_limit"
        return StepResult(self.observation(), reward, terminated, truncated, info)
