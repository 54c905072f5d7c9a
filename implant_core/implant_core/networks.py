"""Inference-time networks in numpy float32: the policy, the learned reward and the value function.

Training builds these in torch (``implant_training``); a model bundle stores their weights, and the planner and
the nodes evaluate them here without torch. Small MLPs are several times faster in numpy float32 than in torch
at planning batch sizes (16 us vs 99 us at batch 1, 56 us vs 141 us at batch 20, measured on this project's
2-core machine), and every call here is batched over the planner's B rollouts.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

ACTIVATIONS = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0, out=x),
}


@dataclass
class MLP:
    """A multilayer perceptron: hidden layers with one activation, a linear output layer.

    :param weights: per layer, a (out, in) matrix as torch's ``nn.Linear`` stores it.
    :param biases: per layer, an (out,) vector.
    :param activation: ``tanh`` or ``relu`` between layers.
    """

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    activation: str = "tanh"

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}")
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError("an MLP needs as many bias vectors as weight matrices, and at least one layer")
        # Stored transposed, contiguous float32: x @ W.T as one GEMM per layer.
        self._weights_t = [np.ascontiguousarray(w.T, dtype=np.float32) for w in self.weights]
        self._biases = [np.asarray(b, dtype=np.float32) for b in self.biases]
        for i, (w, b) in enumerate(zip(self._weights_t, self._biases)):
            if w.shape[1] != b.shape[0]:
                raise ValueError(f"layer {i}: weight {w.shape[::-1]} does not match bias {b.shape}")
            if i and self._weights_t[i - 1].shape[1] != w.shape[0]:
                raise ValueError(f"layer {i} takes {w.shape[0]} inputs, layer {i - 1} gives "
                                 f"{self._weights_t[i - 1].shape[1]}")

    @property
    def input_dim(self) -> int:
        return self._weights_t[0].shape[0]

    @property
    def output_dim(self) -> int:
        return self._weights_t[-1].shape[1]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, dtype=np.float32)
        act = ACTIVATIONS[self.activation]
        last = len(self._weights_t) - 1
        for i, (w, b) in enumerate(zip(self._weights_t, self._biases)):
            h = h @ w
            h += b
            if i < last:
                h = act(h)
        return h

    def tensors(self, prefix: str) -> dict[str, np.ndarray]:
        """The weights under ``prefix`` (``prefix.0.weight``, ``prefix.0.bias``, ...), for a bundle."""
        out = {}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            out[f"{prefix}.{i}.weight"] = np.asarray(w, dtype=np.float32)
            out[f"{prefix}.{i}.bias"] = np.asarray(b, dtype=np.float32)
        return out

    @classmethod
    def from_tensors(cls, tensors: Mapping[str, np.ndarray], prefix: str, activation: str) -> MLP:
        """Rebuild an MLP written by :meth:`tensors`.

        :raises KeyError: when ``prefix`` has no layers in ``tensors``.
        """
        weights, biases = [], []
        while f"{prefix}.{len(weights)}.weight" in tensors:
            i = len(weights)
            weights.append(tensors[f"{prefix}.{i}.weight"])
            biases.append(tensors[f"{prefix}.{i}.bias"])
        if not weights:
            raise KeyError(f"no layers named {prefix}.* in the weights")
        return cls(weights, biases, activation)


@dataclass
class ObservationNormalizer:
    """``clip((obs - mean) / sqrt(var + eps), -clip, clip)``, with fixed statistics (GAIL: the experts')."""

    mean: np.ndarray
    var: np.ndarray
    clip: float = 10.0
    eps: float = 1e-8

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float32)
        self.var = np.asarray(self.var, dtype=np.float32)
        self._scale = (1.0 / np.sqrt(self.var + self.eps)).astype(np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(obs, dtype=np.float32) - self.mean) * self._scale, -self.clip, self.clip)

    @classmethod
    def identity(cls, dim: int) -> ObservationNormalizer:
        return cls(np.zeros(dim), np.ones(dim) - 1e-8, clip=np.inf)


@dataclass
class GaussianPolicy:
    """A Gaussian policy over (normalised) observations.

    :param mean_net: observation -> action mean (pre-squash for ``squash='tanh'``).
    :param log_std: state-independent log standard deviation (TRPO/BC), or None with ``log_std_net``.
    :param log_std_net: observation -> log std from the mean net's last hidden layer input (SAC), or None.
    :param squash: ``none`` (actions clipped to the bounds by whoever applies them) or ``tanh`` (SAC).
    :param action_low: lower action bound (used to rescale a tanh-squashed action).
    :param action_high: upper action bound.
    """

    mean_net: MLP
    log_std: np.ndarray | None
    action_low: np.ndarray
    action_high: np.ndarray
    squash: str = "none"
    log_std_net: MLP | None = None

    def __post_init__(self) -> None:
        if self.squash not in ("none", "tanh"):
            raise ValueError(f"unknown squash {self.squash!r}")
        if (self.log_std is None) == (self.log_std_net is None):
            raise ValueError("a policy has either a log_std vector or a log_std network")
        self.action_low = np.asarray(self.action_low, dtype=np.float32)
        self.action_high = np.asarray(self.action_high, dtype=np.float32)
        if self.log_std is not None:
            self.log_std = np.asarray(self.log_std, dtype=np.float32)

    @property
    def action_dim(self) -> int:
        return self.mean_net.output_dim

    def _finish(self, pre: np.ndarray) -> np.ndarray:
        if self.squash == "tanh":
            return self.action_low + (np.tanh(pre) + 1.0) * 0.5 * (self.action_high - self.action_low)
        return pre

    def _std(self, obs: np.ndarray) -> np.ndarray:
        if self.log_std is not None:
            return np.exp(self.log_std)
        assert self.log_std_net is not None
        return np.exp(np.clip(self.log_std_net(obs), -20.0, 2.0))

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action (the Gaussian's mean, squashed for SAC)."""
        return self._finish(self.mean_net(obs))

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sample an action for each observation (batched over leading dims)."""
        mean = self.mean_net(obs)
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        return self._finish(mean + self._std(obs) * noise)
