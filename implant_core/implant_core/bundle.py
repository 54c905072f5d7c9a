"""Model bundles: one folder per trained agent, read by the planner and the nodes without torch or SB3.

A bundle folder holds

- ``bundle.json``: format version, environment, observation variant, dimensions, which networks it has and their
  activations, the SHA-256 of the weights file, and the card (command, seed, commit, steps, wall time, evaluation);
- ``weights.safetensors``: every tensor (``policy.mean.*``, ``policy.log_std``, ``reward.*``, ``value.*``,
  ``obs_norm.mean``/``obs_norm.var``), read with safetensors (no pickle anywhere);
- ``card.md``: the same card for people.

Loading checks the format, the environment and observation variant asked for, the weights' checksum and every
tensor's shape, and fails with :class:`BundleError` naming what is wrong.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.numpy import load_file, save_file

from implant_core import numerics
from implant_core.envs import ENV_NAMES, Environment, environment_spec, task_fingerprint
from implant_core.files import atomic_save
from implant_core.networks import MLP, GaussianPolicy, ObservationNormalizer
from implant_core.observations import ObservationModel, ObservationVariant

FORMAT_VERSION = 1
MANIFEST = "bundle.json"
WEIGHTS = "weights.safetensors"
CARD = "card.md"


def code_commit(path: str | Path | None = None) -> str:
    """The git commit of the code at ``path`` (default: this package's checkout), ``-dirty`` when tracked files
    changed, ``$IMPLANT_COMMIT`` when set (a container image), or ``unknown`` outside a checkout: the provenance
    bundle cards and recordings carry."""
    import subprocess

    if path is None and os.environ.get("IMPLANT_COMMIT"):  # an image built without the .git folder
        return os.environ["IMPLANT_COMMIT"]
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        def git(*args: str) -> str:
            return subprocess.run(["git", *args], cwd=where, capture_output=True, text=True, check=True,
                                  timeout=10).stdout.strip()

        return git("rev-parse", "HEAD") + ("-dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def default_models_directory() -> Path:
    """Where training writes and evaluation reads bundles by default: ``$IMPLANT_MODELS``, else ``models/`` in
    the working directory (the repository's, run from its root)."""
    return Path(os.environ.get("IMPLANT_MODELS") or "models").resolve()


def shipped_models_directory() -> Path:
    """Where evaluation reads bundles by default, from any working directory: ``$IMPLANT_MODELS``, else
    ``models/`` in the working directory where there is one, else the checkout's ``models/`` (the shipped ones,
    as ``implant-run`` finds them)."""
    if os.environ.get("IMPLANT_MODELS"):
        return Path(os.environ["IMPLANT_MODELS"]).resolve()
    here = Path("models").resolve()
    checkout = Path(__file__).resolve().parents[2] / "models"
    return here if here.is_dir() or not checkout.is_dir() else checkout


def shipped_bundle_path(models: str | Path, environment: str, agent: str) -> Path:
    """Where ``models/`` keeps an agent of an environment: ``models/<environment's name in lower case>/<agent>``
    (a user's robot by the name its task file gives it)."""
    return Path(models) / environment_spec(environment).name.lower() / agent


class BundleError(ValueError):
    """A model bundle is missing, incomplete, corrupted, or for another environment or observation variant."""


@dataclass
class ModelBundle:
    """A trained agent: policy, and (for IRL agents) learned reward and value function.

    :param environment: environment name the agent was trained on.
    :param variant: observation variant it was trained with.
    :param kind: what trained it (``expert``, ``bc``, ``bc_dropout``, ``gail``, ``gail_expert_noise``, ...).
    :param policy: the Gaussian policy over normalised observations.
    :param normalizer: observation normalisation applied before every network.
    :param reward: (normalised obs, action) -> discriminator logit; reward = -log(1 - D) = softplus(logit).
    :param value: normalised obs -> V(s), the generator's critic on the learned reward.
    :param card: provenance and evaluation (command, seed, commit, steps, wall time, returns).
    """

    environment: str
    variant: ObservationVariant
    kind: str
    policy: GaussianPolicy
    normalizer: ObservationNormalizer
    reward: MLP | None = None
    value: MLP | None = None
    card: dict[str, Any] = field(default_factory=dict)
    gamma: float = 0.99

    def learned_reward(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """-log(1 - D(s, a)) for raw observations and actions (batched)."""
        if self.reward is None:
            raise BundleError(f"the {self.kind} bundle has no learned reward")
        logits = self.reward(np.concatenate((self.normalizer(obs), np.asarray(action, np.float32)), axis=-1))
        return numerics.softplus(logits[..., 0])

    def state_value(self, obs: np.ndarray) -> np.ndarray:
        """V(s) for raw observations (batched)."""
        if self.value is None:
            raise BundleError(f"the {self.kind} bundle has no value function")
        return self.value(self.normalizer(obs))[..., 0]

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.mean_action(self.normalizer(obs))

    def networks(self) -> list[MLP]:
        """Every network of the bundle."""
        nets = [self.policy.mean_net, self.policy.log_std_net, self.reward, self.value]
        return [net for net in nets if net is not None]

    def use_numerics(self, numerics: str) -> None:
        """Evaluate every network with ``numerics`` (:data:`implant_core.networks.NUMERICS`)."""
        for net in self.networks():
            net.use_numerics(numerics)

    @property
    def numerics(self) -> str:
        return self.policy.mean_net.numerics

    def sample_action(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.policy.sample(self.normalizer(obs), rng)

    @classmethod
    def random(cls, environment: str, variant: ObservationVariant | str = "plain", hidden: int = 100,
               seed: int = 0, kind: str = "random") -> ModelBundle:
        """An untrained bundle with random 2-layer tanh networks: for benchmarks (the cost of a decision does
        not depend on the weights) and as a starting point for hand-made networks in tests."""
        env = Environment.named(environment)
        variant = ObservationVariant(variant)
        obs_dim = ObservationModel(env, variant).dim
        rng = np.random.default_rng(seed)

        def mlp(sizes: list[int]) -> MLP:
            return MLP([rng.normal(0, 1 / np.sqrt(i), (o, i)) for i, o in zip(sizes[:-1], sizes[1:])],
                       [np.zeros(o) for o in sizes[1:]], "tanh")

        policy = GaussianPolicy(mlp([obs_dim, hidden, hidden, env.nu]), np.full(env.nu, -0.5), env.action_low,
                                env.action_high)
        return cls(env.reference, variant, kind, policy, ObservationNormalizer.identity(obs_dim),
                   mlp([obs_dim + env.nu, hidden, hidden, 1]), mlp([obs_dim, hidden, hidden, 1]))

    # ------------------------------------------------------------------ save / load
    def save(self, folder: str | Path) -> Path:
        """Write the bundle into ``folder`` (created; existing bundle files are replaced)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        tensors = self.policy.mean_net.tensors("policy.mean")
        networks: dict[str, Any] = {"policy": {"activation": self.policy.mean_net.activation,
                                               "squash": self.policy.squash}}
        if self.policy.log_std is not None:
            tensors["policy.log_std"] = self.policy.log_std
        else:
            assert self.policy.log_std_net is not None
            tensors |= self.policy.log_std_net.tensors("policy.log_std_net")
        for name, net in (("reward", self.reward), ("value", self.value)):
            if net is not None:
                tensors |= net.tensors(name)
                networks[name] = {"activation": net.activation}
        tensors["obs_norm.mean"], tensors["obs_norm.var"] = self.normalizer.mean, self.normalizer.var
        save_file({k: np.ascontiguousarray(v, dtype=np.float32) for k, v in tensors.items()}, folder / WEIGHTS)
        os.chmod(folder / WEIGHTS, 0o644)  # safetensors writes 0600: readable by others, as the JSON beside it
        env = Environment.named(self.environment)
        robot = {} if env.name in ENV_NAMES else {"task_file": env.spec.task_file,
                                                  "task_fingerprint": task_fingerprint(env.spec)}
        manifest = {
            "format_version": FORMAT_VERSION,
            "environment": env.name,
            **robot,
            "observation_variant": self.variant.value,
            "kind": self.kind,
            "obs_dim": int(self.normalizer.mean.shape[0]),
            "action_dim": self.policy.action_dim,
            "gamma": self.gamma,
            "obs_norm_clip": float(self.normalizer.clip),
            "networks": networks,
            "weights_sha256": _sha256(folder / WEIGHTS),
            "card": self.card,
        }
        write_manifest(folder, manifest)
        return folder

    @classmethod
    def load(cls, folder: str | Path, environment: str | None = None,
             variant: ObservationVariant | str | None = None) -> ModelBundle:
        """Read a bundle, checking it is complete, intact, and (when given) for ``environment`` and ``variant``.

        :raises BundleError: with a message saying what is wrong.
        """
        folder = Path(folder)
        if not folder.is_dir():
            raise BundleError(f"model bundle {folder} does not exist")
        for name in (MANIFEST, WEIGHTS):
            if not (folder / name).is_file():
                raise BundleError(f"model bundle {folder} is incomplete: {name} is missing")
        try:
            manifest = json.loads((folder / MANIFEST).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise BundleError(f"model bundle {folder}: {MANIFEST} is not valid JSON ({error})") from None
        if manifest.get("format_version") != FORMAT_VERSION:
            raise BundleError(f"model bundle {folder} has format {manifest.get('format_version')!r}, "
                              f"this code reads format {FORMAT_VERSION}")
        env_name = manifest.get("environment")
        wanted = None if environment is None else Environment.named(environment).name  # a task file: registered
        if env_name not in ENV_NAMES:
            manifest["environment"] = _users_robot(folder, manifest)
        if wanted is not None and env_name != wanted:
            raise BundleError(f"model bundle {folder} was trained on {env_name}, not {wanted}")
        bundle_variant = ObservationVariant(manifest.get("observation_variant", "plain"))
        if variant is not None and bundle_variant != ObservationVariant(variant):
            raise BundleError(f"model bundle {folder} uses the {bundle_variant.value} observation, "
                              f"not {ObservationVariant(variant).value}")
        if _sha256(folder / WEIGHTS) != manifest.get("weights_sha256"):
            raise BundleError(f"model bundle {folder}: {WEIGHTS} does not match its checksum (corrupted or "
                              f"replaced)")
        try:
            tensors = load_file(folder / WEIGHTS)
        except Exception as error:  # safetensors raises its own error types for damaged files
            raise BundleError(f"model bundle {folder}: cannot read {WEIGHTS} ({error})") from None
        return cls._from_tensors(folder, manifest, bundle_variant, tensors)

    @classmethod
    def _from_tensors(cls, folder: Path, manifest: dict, variant: ObservationVariant,
                      tensors: dict[str, np.ndarray]) -> ModelBundle:
        env = Environment.named(manifest["environment"])
        expected_obs = ObservationModel(env, variant).dim
        networks = manifest.get("networks", {})
        try:
            policy_spec = networks["policy"]
            mean_net = MLP.from_tensors(tensors, "policy.mean", policy_spec["activation"])
            log_std_net = None
            if "policy.log_std" not in tensors:
                log_std_net = MLP.from_tensors(tensors, "policy.log_std_net", policy_spec["activation"])
            policy = GaussianPolicy(mean_net, tensors.get("policy.log_std"), env.action_low, env.action_high,
                                    policy_spec.get("squash", "none"), log_std_net)
            normalizer = ObservationNormalizer(tensors["obs_norm.mean"], tensors["obs_norm.var"],
                                               clip=manifest.get("obs_norm_clip", 10.0))
            reward = MLP.from_tensors(tensors, "reward", networks["reward"]["activation"]) \
                if "reward" in networks else None
            value = MLP.from_tensors(tensors, "value", networks["value"]["activation"]) \
                if "value" in networks else None
        except (KeyError, ValueError) as error:
            raise BundleError(f"model bundle {folder} is incomplete or inconsistent: {error}") from None
        checks = [("policy input", mean_net.input_dim, expected_obs), ("action", mean_net.output_dim, env.nu),
                  ("normaliser", normalizer.mean.shape[0], expected_obs)]
        if reward is not None:
            checks += [("reward input", reward.input_dim, expected_obs + env.nu), ("reward output",
                                                                                  reward.output_dim, 1)]
        if value is not None:
            checks += [("value input", value.input_dim, expected_obs), ("value output", value.output_dim, 1)]
        for what, got, want in checks:
            if got != want:
                raise BundleError(f"model bundle {folder}: {what} dimension is {got}, {env.name} with the "
                                  f"{variant.value} observation needs {want}")
        return cls(env.reference, variant, manifest.get("kind", "unknown"), policy, normalizer, reward, value,
                   manifest.get("card", {}), float(manifest.get("gamma", 0.99)))


def _users_robot(folder: Path, manifest: dict) -> str:
    """The task file of a bundle trained on a user's robot, as a reference :meth:`Environment.named` takes: the
    one registered under the robot's name in this process (``--env my_robot.yaml``), else the one the bundle
    was trained with, where it still is; it must be the same robot (the task file and its MJCF unchanged)."""
    name, task_file = manifest.get("environment"), manifest.get("task_file")
    if not isinstance(name, str) or not isinstance(task_file, str):
        raise BundleError(f"model bundle {folder} names an unknown environment {name!r}")
    try:
        spec = environment_spec(name)
    except ValueError:
        if not Path(task_file).is_file():
            raise BundleError(f"model bundle {folder} was trained on {name}, described by {task_file}, which is "
                              f"not here: give its task file (--env path/to/task.yaml)") from None
        try:
            spec = environment_spec(task_file)
        except ValueError as error:
            raise BundleError(f"model bundle {folder} was trained on {name}: {error}") from None
    if task_fingerprint(spec) != manifest.get("task_fingerprint"):
        raise BundleError(f"model bundle {folder} was trained on another {name}: {spec.task_file} or its MJCF has "
                          f"changed since (fingerprint {task_fingerprint(spec)}, the bundle's "
                          f"{manifest.get('task_fingerprint')})")
    return spec.task_file


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    """Write a bundle's manifest and its human-readable card; after the weights, and whole, because a bundle.json
    says the bundle is complete."""
    atomic_save(folder / MANIFEST, lambda tmp: tmp.write_text(json.dumps(manifest, indent=2, default=float) + "\n"))
    (folder / CARD).write_text(render_card(manifest))


def render_card(manifest: dict[str, Any]) -> str:
    """The human-readable card of a bundle."""
    card = manifest.get("card", {})
    lines = [f"# {manifest['kind']} — {manifest['environment']} ({manifest['observation_variant']} observation)", ""]
    nets = ", ".join(manifest["networks"])
    lines += [f"- networks: {nets}", f"- observation dim {manifest['obs_dim']}, action dim {manifest['action_dim']}"]
    for key, value in card.items():
        if isinstance(value, dict | list):
            value = json.dumps(value, default=float)
        lines.append(f"- {key}: {value}")
    known = _known_returns(manifest)
    if known is not None:
        evaluation = card.get("evaluation") if isinstance(card.get("evaluation"), dict) else {}
        mean = evaluation.get("return_mean")
        strength = f"; this evaluation, {mean:.0f}: {known.compare(mean)}" if isinstance(mean, int | float) else ""
        lines.append(f"- known returns: {known.describe()}{strength}")
    return "\n".join(lines) + "\n"


def _known_returns(manifest: dict[str, Any]):
    """The reference returns of the bundle's environment (its task file's ``reference_returns``), if it has any
    and is here to be read."""
    for reference in (manifest.get("environment"), manifest.get("task_file")):
        if isinstance(reference, str):
            try:
                return environment_spec(reference).reference_returns
            except (ValueError, OSError, StopIteration):  # not a known name, or a task file not here
                continue
    return None
