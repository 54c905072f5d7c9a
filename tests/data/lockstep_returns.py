"""Writes lockstep_returns.json: returns of short lockstep episodes with the shipped bundles, to the last bit.

The file pins the paper's algorithm: a refactoring of the nodes, the run configuration or the perturbed step must
leave every one of these returns identical (tests/test_lockstep_returns.py), on any x86-64 machine with AVX2 and
FMA (portable numerics; the file records the platform that made it, and tests/test_numerics.py reruns the cases
under other BLAS kernels). Regenerate only on a deliberate change of behaviour, and say why in the commit:

    .venv/bin/python tests/data/lockstep_returns.py
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

# (environment, bundle, method, kind, sigma, mode, seed, steps)
CASES = [
    ("Hopper", "hopper/gail", "implant", "motor", 0.2, "test", 3, 80),
    ("Hopper", "hopper/gail", "policy", "transition", 0.005, "test", 1, 80),
    ("Hopper", "hopper/gail_state_nuisance", "implant", "state_nuisance", 0.0, "test", 2, 60),
    ("HalfCheetah", "halfcheetah/gail", "reward_only", "none", 0.0, "test", 0, 40),
    ("Walker2d", "walker2d/gail_action_nuisance", "implant", "action_nuisance", 0.0, "train", 4, 60),
    ("Walker2d", "walker2d/expert", "expert", "motor", 0.5, "test", 5, 80),
]


def main() -> None:
    from implant_eval.episode import run_episode

    from implant_core.bundle import ModelBundle
    from implant_core.numerics import platform
    from implant_core.perturbations import PerturbationConfig

    records = []
    for env, bundle, method, kind, sigma, mode, seed, steps in CASES:
        outcome = run_episode(ModelBundle.load(REPO / "models" / bundle), method,
                              PerturbationConfig(kind=kind, sigma=sigma, mode=mode, seed=seed), seed=seed,
                              budget=5, horizon=5,
                              max_steps=steps)
        records.append({"environment": env, "bundle": bundle, "method": method, "kind": kind, "sigma": sigma,
                        "mode": mode, "seed": seed, "max_steps": steps, "length": outcome.length,
                        "episode_return": outcome.episode_return.hex()})
        print(records[-1])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                            text=True).stdout.strip()
    (HERE / "lockstep_returns.json").write_text(json.dumps({"commit": commit, "budget": 5, "horizon": 5,
                                                            "numerics": "portable", "platform": platform(),
                                                            "cases": records}, indent=1) + "\n")


if __name__ == "__main__":
    main()
