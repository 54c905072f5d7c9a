"""Random generators keyed by a seed and a state.

The planner and the perturbations draw every random number of a step from a generator keyed by (seed, stream,
the state's qpos and qvel bytes). A step's draws are then a function of the seed and the state alone: runs repeat
exactly whatever the order in which a distributed run's messages arrive, a state answered twice draws the same
numbers, and a direct implant_core run reproduces a run through the ROS nodes draw for draw.
"""

from __future__ import annotations

import hashlib

import numpy as np

PLANNER_STREAM = 0
PERTURBATION_STREAM = 1
NUISANCE_STREAM = 2


def state_rng(seed: int, stream: int, qpos: np.ndarray, qvel: np.ndarray) -> np.random.Generator:
    """The generator for the draws that ``stream`` makes in state (qpos, qvel) under ``seed``."""
    digest = hashlib.blake2b(np.ascontiguousarray(qpos, dtype=np.float64).tobytes()
                             + np.ascontiguousarray(qvel, dtype=np.float64).tobytes(), digest_size=16).digest()
    return np.random.default_rng([seed, stream, *np.frombuffer(digest, dtype=np.uint32).tolist()])
