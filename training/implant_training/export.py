"""From torch modules to implant_core model bundles (the nodes never need torch or SB3)."""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
import torch
from torch import nn

from implant_core.bundle import ModelBundle, code_commit
from implant_core.envs import Environment
from implant_core.networks import MLP, GaussianPolicy, ObservationNormalizer
from implant_core.observations import ObservationVariant


def mlp_from_linears(layers: list[nn.Linear], activation: str) -> MLP:
    """An implant_core MLP with the weights of consecutive torch Linear layers."""
    return MLP([lin.weight.detach().cpu().numpy().copy() for lin in layers],
               [lin.bias.detach().cpu().numpy().copy() for lin in layers], activation)


def linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def make_card(command: str | None = None, **fields: Any) -> dict[str, Any]:
    """Provenance every bundle carries: the command that made it, commit, date, and the given fields."""
    return {"command": command or " ".join(["implant-train", *sys.argv[1:]]), "commit": code_commit(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **fields}


def policy_from_sb3_actor_critic(policy, env: Environment) -> tuple[GaussianPolicy, MLP]:
    """Policy (mean net + state-independent log std) and critic of an SB3 ActorCriticPolicy (TRPO/PPO)."""
    activation = {nn.Tanh: "tanh", nn.ReLU: "relu"}[policy.activation_fn]
    mean = mlp_from_linears(linears(policy.mlp_extractor.policy_net) + [policy.action_net], activation)
    value = mlp_from_linears(linears(policy.mlp_extractor.value_net) + [policy.value_net], activation)
    log_std = policy.log_std.detach().cpu().numpy().copy()
    return GaussianPolicy(mean, log_std, env.action_low, env.action_high, "none"), value


def policy_from_sac_actor(actor, env: Environment) -> GaussianPolicy:
    """The squashed Gaussian policy of an SB3 SAC actor (state-dependent log std)."""
    latent = linears(actor.latent_pi)
    mean = mlp_from_linears(latent + [actor.mu], "relu")
    log_std = mlp_from_linears(latent + [actor.log_std], "relu")
    return GaussianPolicy(mean, None, env.action_low, env.action_high, "tanh", log_std)


def policy_from_sbx_actor(actor_params, env: Environment) -> GaussianPolicy:
    """The squashed Gaussian policy of an SBX SAC/TQC actor: its Dense layers are the hidden ones (ReLU), then the
    mean head and the log-std head; flax keeps each kernel as (in, out)."""
    layers = actor_params["params"]
    dense = [layers[f"Dense_{i}"] for i in range(len(layers))]
    weights = [np.asarray(d["kernel"], dtype=np.float32).T.copy() for d in dense]
    biases = [np.asarray(d["bias"], dtype=np.float32).copy() for d in dense]
    mean = MLP(weights[:-1], biases[:-1], "relu")
    log_std = MLP(weights[:-2] + weights[-1:], biases[:-2] + biases[-1:], "relu")
    return GaussianPolicy(mean, None, env.action_low, env.action_high, "tanh", log_std)


def bundle(env: Environment, kind: str, policy: GaussianPolicy, normalizer: ObservationNormalizer | None = None,
           reward: MLP | None = None, value: MLP | None = None, variant: str = "plain", gamma: float = 0.99,
           card: dict[str, Any] | None = None) -> ModelBundle:
    variant_ = ObservationVariant(variant)
    if normalizer is None:
        normalizer = ObservationNormalizer.identity(policy.mean_net.input_dim)
    return ModelBundle(env.reference, variant_, kind, policy, normalizer, reward, value, card or {}, gamma)


def evaluate_bundle(model: ModelBundle, episodes: int = 10, seed: int = 100, nuisance_mode: str = "train",
                    max_steps: int | None = None) -> dict[str, Any]:
    """True return of the bundle's mean action over seeded episodes (for the card), the action clipped to the
    actuators' range first, as the planner's ``policy`` method and SB3's ``predict`` clip it: Gymnasium charges the
    control cost on the action as given, and an unsquashed Gaussian's mean (TRPO's, BC's) can lie outside the
    range, so unclipped the card would score another controller than the one the stack runs."""
    from implant_core.envs import Environment
    from implant_core.numerics import platform
    from implant_training.common import evaluate_policy_fn

    env = Environment.named(model.environment)
    mean, std, returns = evaluate_policy_fn(lambda o: env.clip_action(model.mean_action(o)), model.environment,
                                            episodes, seed, model.variant.value, nuisance_mode, max_steps)
    return {"return_mean": round(mean, 1), "return_std": round(std, 1), "episodes": episodes,
            "seeds": f"{seed}..{seed + episodes - 1}", "returns": [round(r, 1) for r in returns],
            "action": "clipped", "numerics": model.numerics, "platform": platform()}


def torch_float32(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float32))
