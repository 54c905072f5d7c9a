"""``bc``: behavioural cloning, a 2x100 tanh MLP regressed on the demonstration pairs (MSE, Adam, lr 1e-4).

``--dropout 0.2`` gives the paper's BC-Dropout. Observations are normalised with the demonstrations' statistics
(stored in the bundle). BC has no notion of noise; the bundle's log std is the per-dimension residual of the fit,
so sampling from it is meaningful if a user asks for it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from tqdm import trange

from implant_core.bundle import ModelBundle
from implant_core.envs import Environment
from implant_core.networks import GaussianPolicy, ObservationNormalizer
from implant_training.common import CsvLog
from implant_training.configs import BCConfig  # noqa: F401 (re-exported beside train_bc)
from implant_training.export import bundle, linears, mlp_from_linears, torch_float32


def normalizer_for(observations: np.ndarray) -> ObservationNormalizer:
    """Expert-statistics normalisation (a variance floor keeps constant features, e.g. a nuisance flag, finite)."""
    return ObservationNormalizer(observations.mean(axis=0), np.maximum(observations.var(axis=0), 1e-6))


def bc_network(obs_dim: int, action_dim: int, hidden: int = 100, dropout: float = 0.0) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = obs_dim
    for _ in range(2):
        layers += [nn.Linear(width, hidden), nn.Tanh()]
        if dropout:
            layers.append(nn.Dropout(dropout))
        width = hidden
    layers.append(nn.Linear(width, action_dim))
    return nn.Sequential(*layers)


def train_bc(env_name: str, observations: np.ndarray, actions: np.ndarray, steps: int = 20_000,
             learning_rate: float = 1e-4, dropout: float = 0.0, seed: int = 0, variant: str = "plain",
             log: CsvLog | None = None) -> tuple[ModelBundle, list[float]]:
    """Fit BC on (observation, action) pairs; returns the bundle and the loss curve (one value per 100 steps)."""
    torch.manual_seed(seed)
    env = Environment(env_name)
    normalizer = normalizer_for(observations)
    x, y = torch_float32(normalizer(observations)), torch_float32(actions)
    net = bc_network(x.shape[1], y.shape[1], dropout=dropout)
    optimizer = torch.optim.Adam(net.parameters(), lr=learning_rate)
    losses = []
    for step in trange(steps, desc="BC-Dropout" if dropout else "BC", unit="step", mininterval=2.0):
        loss = nn.functional.mse_loss(net(x), y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 100 == 0 or step == steps - 1:
            losses.append(loss.item())
            if log is not None:
                log.write(step=step, loss=round(losses[-1], 6))
    net.eval()
    with torch.no_grad():
        residual = (net(x) - y).std(dim=0).clamp_min(1e-3).numpy()
    policy = GaussianPolicy(mlp_from_linears(linears(net), "tanh"), np.log(residual), env.action_low,
                            env.action_high, "none")
    kind = "bc_dropout" if dropout else "bc"
    return bundle(env, kind, policy, normalizer, variant=variant), losses
