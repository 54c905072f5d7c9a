"""Prints, as JSON, the bits that must not depend on the machine: the shipped networks' outputs on a fixed batch
and the returns of short lockstep episodes (IMPLANT, the GAIL policy, the expert).

    .venv/bin/python tests/numerics_fingerprint.py [portable|native] [--networks-only]

tests/test_numerics.py runs it in subprocesses under other BLAS kernels (``OPENBLAS_CORETYPE``), without numpy's
AVX2 paths (``NPY_DISABLE_CPU_FEATURES``) and with glibc's non-FMA libm (``GLIBC_TUNABLES``), and compares.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BUNDLES = ("hopper/gail", "walker2d/gail_action_nuisance", "walker2d/expert", "halfcheetah/bc")
EPISODES = (  # (bundle, method, perturbation kind, sigma, seed, steps)
    ("hopper/gail", "implant", "motor", 0.2, 3, 40),
    ("hopper/gail", "policy", "transition", 0.005, 1, 80),
    ("walker2d/expert", "expert", "motor", 0.5, 5, 80),
)


def digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=np.float64).tobytes()).hexdigest()[:16]


def fingerprint(numerics: str, networks_only: bool = False) -> dict[str, str]:
    from implant_core.bundle import ModelBundle

    out: dict[str, str] = {}
    for name in BUNDLES:
        bundle = ModelBundle.load(REPO / "models" / name)
        bundle.use_numerics(numerics)
        rng = np.random.default_rng(0)
        obs = rng.normal(0.0, 2.0, (64, bundle.normalizer.mean.shape[0]))
        out[f"{name} mean action"] = digest(bundle.mean_action(obs))
        out[f"{name} sampled action"] = digest(bundle.sample_action(obs, np.random.default_rng(1)))
        if bundle.reward is not None:
            actions = rng.uniform(-1.0, 1.0, (64, bundle.policy.action_dim))
            out[f"{name} reward"] = digest(bundle.learned_reward(obs, actions))
            out[f"{name} value"] = digest(bundle.state_value(obs))
    if networks_only:
        return out

    from implant_eval.episode import run_episode

    from implant_core.perturbations import PerturbationConfig

    for name, method, kind, sigma, seed, steps in EPISODES:
        bundle = ModelBundle.load(REPO / "models" / name)
        outcome = run_episode(bundle, method, PerturbationConfig(kind=kind, sigma=sigma, seed=seed), seed=seed,
                              budget=5, horizon=5, max_steps=steps, numerics=numerics)
        out[f"{name} {method} {kind} episode"] = f"{outcome.episode_return.hex()} over {outcome.length} steps"
    return out


if __name__ == "__main__":
    print(json.dumps(fingerprint(next((a for a in sys.argv[1:] if not a.startswith("--")), "portable"),
                                 "--networks-only" in sys.argv), indent=1))
