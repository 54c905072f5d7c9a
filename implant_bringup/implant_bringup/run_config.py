"""The run configuration shared by the launcher, the in-process stack and the container: one YAML file.

Defaults are the README's main job: Hopper, the shipped IMPLANT (GAIL) bundle, lockstep, motor noise sigma 0.1,
one full episode. A YAML file overrides any of them, and ``--set section.key=value`` overrides the file. Every node
parameter is reached the same way, under its node's role (``planner.mixture_prob``, ``sim.resend_after``; the
schema is implant_bringup.schema): the run-level settings here are the ones that mean something for the run as a
whole, and they set the node values they imply in one place (:func:`implant_bringup.stack.node_parameters`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from implant_bringup.paths import models_directory
from implant_bringup.schema import RUN_SETTINGS, check_node_overrides, spec_of, split_sections
from implant_core.bundle import BundleError, ModelBundle, code_commit, shipped_bundle_path
from implant_core.envs import canonical_env_name, environment_spec
from implant_core.networks import resolve_numerics
from implant_core.numerics import platform
from implant_core.perturbations import PerturbationConfig
from implant_core.planner import METHODS
from implant_ros.conversions import ros_environment_problem


def default_bundle(environment: str, method: str, models: str = "") -> str:
    """The shipped bundle a method uses by default: the expert for ``expert``, GAIL otherwise."""
    agent = "expert" if method == "expert" else "gail"
    return str(shipped_bundle_path(models or models_directory(), environment, agent))


# Method names as implant-eval and the result tables write them, lower-cased, to implant-run's.
METHOD_ALIASES = {**{m: m for m in METHODS}, "gail": "policy", "gail-reward-only": "reward_only"}

# The README's main job injects motor noise 0.1 (the defaults of implant-run).
DEFAULT_PERTURBATION = PerturbationConfig(kind="motor", sigma=0.1)


@dataclass
class RunConfig:
    """Everything one run of the stack needs.

    :param environment: a shipped environment (Hopper, HalfCheetah, Walker2d, Ant, Humanoid) or a task file's path
        (a robot of the user's: docs/your-robot.md).
    :param method: implant, policy, reward_only or expert.
    :param bundle: model bundle folder ('' = the shipped default for environment and method, from ``models``).
    :param models: folder of the shipped bundles ('' = $IMPLANT_MODELS, else implant_bringup's share/models).
    :param budget: B (0 = the paper's default for the environment).
    :param horizon: H (-1 = the paper's default).
    :param episodes: episodes to run before shutting down.
    :param max_episode_steps: episode length limit.
    :param mode: lockstep or realtime.
    :param real_time_factor: realtime: sim seconds per wall second.
    :param deadline_ms: planning deadline per state (0: none in lockstep, 0.9 of the period in real time).
    :param warm_start: realtime: candidate 0 is the previous best plan, shifted.
    :param latency_compensation: realtime: plan from the state predicted for when the action acts.
    :param adaptive_horizon: realtime: fit the horizon to the deadline (at most ``horizon``).
    :param threads: the planner's MuJoCo threads (-1: 2 in lockstep; in real time all cores but one, which the
        simulator and the other nodes need to answer in time: measured in bench/realtime_bench.py).
    :param preempt: realtime: a newer state stops the plan in progress.
    :param recorder_yields: real time: the recorder process runs at a lower CPU priority (nice 10) than the loop
        (off by default: on Hopper, motor 0.2, seeds 0-6 it changed nothing measurable; docs/results.md).
    :param realtime_priority: real time: 1-99 runs the loop's processes (simulator, perturbation, planner) under
        SCHED_FIFO at this priority, so that other work on the machine never makes them wait for a core (the
        recorder and the launcher batch, and stay at normal priority); needs CAP_SYS_NICE or ``ulimit -r``; 0: off;
        -1 (default): 50 where this user may, else normal priority, saying so (as ros2_control's node does).
    :param composition: which nodes share a process in ``implant-run`` (as navigation2's ``use_composition``):
        ``loop`` runs the simulator, perturbation and planner nodes in one process, so that a step's messages
        cross no process boundary (the recorder keeps its own process, on the other core); ``none``, a process per
        node; ``auto`` (default): ``loop`` in lockstep, ``none`` in real time, where a node of its own keeps the
        simulator's timer clear of the planner's interpreter lock (bench/run_overhead.py measures both).
    :param numerics: how the planner evaluates its networks: ``portable`` (the same bits on every machine),
        ``native`` (faster, last bits machine-dependent) or ``auto`` (default): portable in lockstep, native in real
        time (implant_core.networks).
    :param markers: the robot (sim/robot_markers) and the planner's candidates (planner/candidates) as markers.
    :param foxglove: serve the run's topics live to Foxglove (the bridge node, implant_recording.bridge): on
        ws://127.0.0.1:8765 unless ``bridge.host``/``bridge.port`` say otherwise (``implant-run --foxglove [PORT]``).
    :param wait_for_viewer: with ``foxglove``, the episodes start only once a Foxglove client watches the joint
        states and (with ``markers``) the robot markers, at most ``startup_timeout_s``, so that the viewer sees the
        run from its first state.
    :param output: run folder ('' = runs/<timestamp> in the working directory); the recording is <output>/run.mcap.
    :param domain_id: ROS_DOMAIN_ID of the run's nodes (-1 = the environment's ROS_DOMAIN_ID, else a free one).
    :param heartbeat_timeout_s: a node whose /diagnostics (once a second) fall silent this long during the episodes
        is taken as hung or dead, and the run stops, naming it (0: off).
    :param nodes: the nodes' own parameters, by role (``{"planner": {"mixture_prob": 0.3}}``; in YAML a ``planner:``
        section, on the command line ``--set planner.mixture_prob=0.3``); the rest keep their specs' defaults.
    """

    environment: str = "Hopper"
    method: str = "implant"
    bundle: str = ""
    models: str = ""
    budget: int = 0
    horizon: int = -1
    gamma: float = -1.0
    rollout_policy: str = "mean"
    seed: int = 0
    episodes: int = 1
    max_episode_steps: int = 1000
    mode: str = "lockstep"
    real_time_factor: float = 1.0
    deadline_ms: float = 0.0
    warm_start: bool = True
    latency_compensation: bool = True
    adaptive_horizon: bool = True
    preempt: bool = True
    threads: int = -1
    perturbation: PerturbationConfig = DEFAULT_PERTURBATION
    record: bool = True
    recorder_yields: bool = False
    realtime_priority: int = -1
    composition: str = "auto"
    numerics: str = "auto"
    markers: bool = True
    foxglove: bool = False
    wait_for_viewer: bool = False
    compression: str = "zstd"
    output: str = ""
    domain_id: int = -1
    startup_timeout_s: float = 60.0
    heartbeat_timeout_s: float = 10.0
    report: bool = True
    nodes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def validate(self) -> None:
        """Check every setting's type and range before anything starts.

        :raises ValueError: one line naming the first bad setting and what it accepts.
        """
        if isinstance(self.environment, str):
            reason = ros_environment_problem(self.environment)
            if reason:
                raise ValueError(f"environment {self.environment}: {reason}")
        # A setting that is a node parameter is checked by that parameter's spec (its range written once).
        notes = {"budget": "0 = the environment's default", "horizon": "-1 = the environment's default",
                 "gamma": "-1 = the bundle's", "deadline_ms": "0 = none in lockstep, 0.9 of the period in real time"}
        for name, targets in RUN_SETTINGS.items():
            if name in _RUN_RANGES:
                continue
            spec = spec_of(*targets[0])
            _check(self, name, type(spec.default), choices=spec.choices or None, low=spec.low, high=spec.high,
                   note=notes.get(name, ""))
        if -1.0 < self.gamma < 0.0:
            raise ValueError(f"gamma must be in [0, 1] or -1 (the bundle's), got {self.gamma}")
        for name, (kind, low, high, note) in _RUN_RANGES.items():
            _check(self, name, kind, low=low, high=high, note=note)
        for name in ("record", "report", "recorder_yields", "foxglove", "wait_for_viewer"):
            _check(self, name, bool)
        _check(self, "composition", str, choices=("auto", "loop", "none"))
        _check(self, "models", str)
        _check(self, "output", str)
        _check(self, "startup_timeout_s", float, low=0.0, strict=True)
        _check(self, "heartbeat_timeout_s", float, low=0.0, note="0 = off")
        if self.wait_for_viewer and not self.foxglove:
            raise ValueError("wait_for_viewer needs foxglove (implant-run --foxglove --wait-for-viewer)")
        check_node_overrides(self.nodes)
        if not isinstance(self.perturbation, PerturbationConfig):
            raise ValueError(f"perturbation must be a mapping of {_PERTURBATION_FIELDS}")
        try:
            self.perturbation.validate()
        except ValueError as error:
            raise ValueError(f"perturbation.{error}") from None

    def resolved(self) -> RunConfig:
        """A checked copy with the defaults filled in (bundle, B, H, gamma, threads, output folder, threshold).

        :raises ValueError: naming the first bad setting.
        """
        self.validate()
        config = dataclasses.replace(self)
        spec = environment_spec(config.environment)
        config.bundle = config.bundle or default_bundle(config.environment, config.method, config.models)
        check_bundle(config.bundle)
        if config.gamma < 0:  # what the planner will use, so that the run's metadata says it
            manifest = Path(config.bundle) / "bundle.json"
            config.gamma = float(json.loads(manifest.read_text()).get("gamma", 0.99)) if manifest.is_file() else -1.0
        config.budget = config.budget if config.budget > 0 else spec.default_budget
        config.horizon = config.horizon if config.horizon >= 0 else spec.default_horizon
        if config.threads < 0:  # real time leaves a core to the simulator and the other nodes
            cores = os.cpu_count() or 1
            config.threads = 2 if config.mode == "lockstep" else max(1, cores - 1)
        if config.composition == "auto":
            config.composition = "loop" if config.mode == "lockstep" else "none"
        config.numerics = resolve_numerics(config.numerics, config.mode == "realtime")
        p = config.perturbation
        config.perturbation = dataclasses.replace(
            p, sigma=float(p.sigma), threshold=spec.velocity_threshold if p.threshold is None else float(p.threshold))
        if not config.output:
            config.output = str(Path.cwd() / "runs" / time.strftime("%Y%m%d-%H%M%S"))
        return config

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        data = split_sections(dict(data))
        # implant-eval's and the tables' spellings are accepted too: any case, IMPLANT, GAIL (its policy), ...
        if isinstance(data.get("environment"), str):
            with contextlib.suppress(ValueError):  # an unknown one is refused by validate(), with the others
                data["environment"] = canonical_env_name(data["environment"])
        if isinstance(data.get("method"), str):
            data["method"] = METHOD_ALIASES.get(data["method"].lower(), data["method"])
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown run settings {sorted(unknown)}")
        perturbation = data.pop("perturbation", {}) or {}
        if not isinstance(perturbation, dict):
            raise ValueError(f"perturbation must be a mapping of {_PERTURBATION_FIELDS}, got {perturbation!r}")
        unknown = set(perturbation) - set(_PERTURBATION_FIELDS)
        if unknown:
            raise ValueError(f"unknown perturbation settings {sorted(unknown)}")
        return cls(**data, perturbation=PerturbationConfig(**perturbation))

    @classmethod
    def load(cls, path: str | Path | None = None, overrides: list[str] | None = None) -> RunConfig:
        """Defaults, then the YAML file, then ``key=value`` overrides (``perturbation.sigma=0.2``)."""
        data: dict[str, Any] = cls().to_dict()
        if path is not None:
            try:
                loaded = yaml.safe_load(Path(path).read_text()) or {}
            except yaml.YAMLError as error:
                mark = getattr(error, "problem_mark", None)
                where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
                problem = getattr(error, "problem", None) or "not valid YAML"
                raise ValueError(f"{path}: not valid YAML{where}: {problem}") from None
            except UnicodeDecodeError:
                raise ValueError(f"{path}: not a text file") from None
            if not isinstance(loaded, dict):
                raise ValueError(f"{path}: a run configuration is a mapping")
            _merge(data, split_sections(loaded, str(path)))
        for item in overrides or []:
            key, sep, raw = item.partition("=")
            if not sep:
                raise ValueError(f"override {item!r} is not key=value")
            override: dict[str, Any] = {}
            target = override
            *parents, leaf = key.split(".")
            for parent in parents:
                target = target.setdefault(parent, {})
            target[leaf] = yaml.safe_load(raw)
            _merge(data, split_sections(override))
        config = cls.from_dict(data)
        config.validate()
        return config


def check_bundle(bundle: str) -> None:
    """That the bundle a run names is there and loads, before anything starts (whether it suits the environment
    and method is the planner node's to say, at its configure).

    :raises ValueError: one line saying what is wrong."""
    try:
        ModelBundle.load(bundle)
    except BundleError as error:
        raise ValueError(f"bundle: {error}") from None


def run_domain_id(config: RunConfig) -> int:
    """The ROS_DOMAIN_ID a run uses: the configured one, else the environment's (as every ROS 2 tool does), else
    one that no other process on this machine holds (implant_ros.domain).

    :raises ValueError: for an environment's ROS_DOMAIN_ID outside 0-101 (the ids whose DDS ports do not collide
        with Linux's ephemeral ports), instead of silently running elsewhere."""
    if config.domain_id >= 0:
        return config.domain_id
    value = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if value:
        if not (value.isdigit() and 0 <= int(value) <= 101):
            raise ValueError(f"ROS_DOMAIN_ID={value} (from the environment) must be an integer in 0-101; unset it "
                             f"to let the run pick a free one, or set domain_id")
        return int(value)
    from implant_ros.domain import reserve_domain_id

    return reserve_domain_id()


def _check(owner, name: str, kind: type, choices=None, low=None, high=None, strict: bool = False, note: str = "",
           prefix: str = "") -> None:
    """One setting: its type (an int is a float too; a bool is neither), its choices, its range."""
    value = getattr(owner, name)
    label = f"{prefix}{name}"
    accepted = kind is float and isinstance(value, int) and not isinstance(value, bool)
    if not (isinstance(value, kind) and (kind is bool or not isinstance(value, bool))) and not accepted:
        raise ValueError(f"{label} must be {_KIND_NAMES[kind]}, got {value!r}")
    if kind is float:
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(f"{label} must be a finite number, got {value!r}")
        setattr(owner, name, float(value))
    if choices is not None and value not in choices:
        raise ValueError(f"{label} must be one of {list(choices)}, got {value!r}")
    extra = f" ({note})" if note else ""
    if low is not None and high is not None and not strict and not low <= value <= high:
        raise ValueError(f"{label} must be in [{low:g}, {high:g}]{extra}, got {value!r}")
    if low is not None and (value <= low if strict else value < low):
        raise ValueError(f"{label} must be {'>' if strict else '>='} {low}{extra}, got {value!r}")
    if high is not None and value > high:
        raise ValueError(f"{label} must be <= {high}{extra}, got {value!r}")


_PERTURBATION_FIELDS = [f.name for f in dataclasses.fields(PerturbationConfig)]
# Run-level settings with a range of their own: the run's sentinels (threads -1: automatic) or what a run needs
# (at least one episode; the simulator's 0 means no limit) differ from the node parameter they set.
_RUN_RANGES = {
    "threads": (int, -1, None, "-1 = automatic, 0 = all cores"),
    "episodes": (int, 1, None, ""),
    "realtime_priority": (int, -1, 99, "-1 = 50 where permitted, 0 = off, 1-99 = SCHED_FIFO priority"),
    "domain_id": (int, -1, 101, "-1 = the environment's, else from the process id"),
}
_KIND_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


def _merge(base: dict, update: dict) -> None:
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge(base[key], value)
        else:
            base[key] = value


def run_metadata(config: RunConfig) -> dict[str, Any]:
    """What the recording's ``implant_run`` metadata record says about the run: the settings, the seeds,
    the bundle and its card, and the commit of the code."""
    manifest_path = Path(config.bundle) / "bundle.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    p = config.perturbation
    return {"environment": config.environment, "method": config.method, "B": config.budget, "H": config.horizon,
            "gamma": config.gamma, "rollout_policy": config.rollout_policy, "mode": config.mode,
            "real_time_factor": config.real_time_factor,
            "perturbation_kind": p.kind, "perturbation_sigma": p.sigma, "perturbation_mode": p.mode,
            "seeds": {"episode": config.seed, "planner": config.seed, "perturbation": p.seed},
            "bundle": config.bundle, "bundle_kind": manifest.get("kind", ""), "bundle_card": manifest.get("card", {}),
            "numerics": config.numerics, "platform": platform(), "commit": code_commit(), "config": config.to_dict()}


def describe(config: RunConfig) -> str:
    """The run's header line; B and H only for the methods that plan (the others act from the policy alone)."""
    perturbation = config.perturbation.label
    planning = f" (B={config.budget}, H={config.horizon})" if config.method in ("implant", "reward_only") else ""
    spec = environment_spec(config.environment)
    robot = spec.name if spec.name == config.environment else f"{spec.name} ({config.environment})"
    return (f"{robot} / {config.method}{planning} / {perturbation} / {config.mode}, "
            f"{config.episodes} episode(s) of at most {config.max_episode_steps} steps")
