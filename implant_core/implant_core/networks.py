"""Inference-time networks in numpy: the policy, the learned reward and the value function.

Training builds these in torch (``implant_training``); a model bundle stores their float32 weights, and the
planner and the nodes evaluate them here without torch, batched over the planner's B rollouts, in one of two
:data:`NUMERICS`:

- ``portable`` (the default): the same bits on every machine (:mod:`implant_core.numerics`: exact integer GEMMs
  in float64 and a fixed tanh), so an episode repeats to the last bit wherever it is rerun;
- ``native``: one float32 GEMM per layer and numpy's tanh, whose last bits depend on the CPU's BLAS kernel and
  SIMD paths; 1.03-1.25x faster decisions (docs/results.md), for real time, where results depend on timing anyway.

Outputs are float64 either way.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from implant_core import numerics

ACTIVATIONS = ("tanh", "relu")
NUMERICS = ("portable", "native")


def resolve_numerics(choice: str, realtime: bool) -> str:
    """``auto`` (what runs and the planner node default to): ``portable`` in lockstep, where a run is a function of
    its seeds and so repeats everywhere, ``native`` in real time, where it depends on timing and speed counts."""
    if choice == "auto":
        return "native" if realtime else "portable"
    if choice not in NUMERICS:
        raise ValueError(f"numerics must be one of {['auto', *NUMERICS]}, got {choice!r}")
    return choice


@dataclass
class MLP:
    """A multilayer perceptron: hidden layers with one activation, a linear output layer.

    :param weights: per layer, a (out, in) matrix as torch's ``nn.Linear`` stores it.
    :param biases: per layer, an (out,) vector.
    :param activation: ``tanh`` or ``relu`` between layers.
    :param numerics: one of :data:`NUMERICS` (see the module docstring).
    """

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    activation: str = "tanh"
    numerics: str = "portable"

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}")
        if self.numerics not in NUMERICS:
            raise ValueError(f"numerics must be one of {list(NUMERICS)}, got {self.numerics!r}")
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError("an MLP needs as many bias vectors as weight matrices, and at least one layer")
        # What the network computes is the float32 weights as training stored them.
        weights_t = [np.asarray(w, dtype=np.float32).astype(np.float64).T for w in self.weights]
        biases = [np.asarray(b, dtype=np.float32).astype(np.float64) for b in self.biases]
        for i, (w, b) in enumerate(zip(weights_t, biases)):
            if w.shape[1] != b.shape[0]:
                raise ValueError(f"layer {i}: weight {w.shape[::-1]} does not match bias {b.shape}")
            if i and weights_t[i - 1].shape[1] != w.shape[0]:
                raise ValueError(f"layer {i} takes {w.shape[0]} inputs, layer {i - 1} gives "
                                 f"{weights_t[i - 1].shape[1]}")
        self._native = [(np.ascontiguousarray(w, dtype=np.float32), b.astype(np.float32))
                        for w, b in zip(weights_t, biases)]
        if self.activation == "tanh":
            # Hidden layers give z = -2 y log2 e, whose logistic grid the next layer takes (numerics.logistic_grid).
            scales = [-2.0 * numerics.LOG2E] * (len(weights_t) - 1) + [1.0]
            self._layers = [numerics.ExactLinear(w, b, scale, logistic_inputs=i > 0)
                            for i, (w, b, scale) in enumerate(zip(weights_t, biases, scales))]
        else:
            self._layers = [numerics.ExactLinear(w, b) for w, b in zip(weights_t, biases)]

    @property
    def input_dim(self) -> int:
        return self._layers[0].shape[0]

    @property
    def output_dim(self) -> int:
        return self._layers[-1].shape[1]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The network's output for ``x`` (..., input_dim), float64; each row independent of the others."""
        if self.numerics == "native":
            return self._native_forward(x)
        layers = self._layers
        if self.activation == "tanh":
            h = layers[0](x)
            for layer in layers[1:]:
                h = layer.from_grid(numerics.logistic_grid(h, layer.bits))
            return h
        h = x
        for layer in layers[:-1]:
            h = np.maximum(layer(h), 0.0)
        return layers[-1](h)

    def _native_forward(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, dtype=np.float32)
        activation = np.tanh if self.activation == "tanh" else lambda v: np.maximum(v, 0.0, out=v)
        for i, (w, b) in enumerate(self._native):
            h = h @ w
            h += b
            if i < len(self._native) - 1:
                h = activation(h)
        return h.astype(np.float64)

    def tensors(self, prefix: str) -> dict[str, np.ndarray]:
        """The weights under ``prefix`` (``prefix.0.weight``, ``prefix.0.bias``, ...), for a bundle."""
        out = {}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            out[f"{prefix}.{i}.weight"] = np.asarray(w, dtype=np.float32)
            out[f"{prefix}.{i}.bias"] = np.asarray(b, dtype=np.float32)
        return out

    def use_numerics(self, numerics: str) -> None:
        """Switch between the :data:`NUMERICS` (both are built at construction)."""
        if numerics not in NUMERICS:
            raise ValueError(f"numerics must be one of {list(NUMERICS)}, got {numerics!r}")
        self.numerics = numerics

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
        scaled = (np.asarray(obs, dtype=np.float32) - self.mean) * self._scale
        return np.minimum(np.maximum(scaled, -self.clip, out=scaled), self.clip, out=scaled)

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
            return self.action_low + (numerics.tanh(pre) + 1.0) * 0.5 * (self.action_high - self.action_low)
        return pre

    def _std(self, obs: np.ndarray) -> np.ndarray:
        if self.log_std is not None:
            return numerics.exp(self.log_std)
        assert self.log_std_net is not None
        return numerics.exp(np.clip(self.log_std_net(obs), -20.0, 2.0))

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action (the Gaussian's mean, squashed for SAC)."""
        return self._finish(self.mean_net(obs))

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sample an action for each observation (batched over leading dims)."""
        mean = self.mean_net(obs)
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        return self._finish(mean + self._std(obs) * noise)
