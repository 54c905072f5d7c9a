"""One evaluation episode through implant_core, exactly as the nodes run it in lockstep.

Same seeds, same order of random draws, same clipping as simulator + perturbation + planner nodes, so the
returns equal a lockstep run through ROS (``tests/test_evaluation.py`` checks it against the in-process stack).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from implant_core.bundle import ModelBundle
from implant_core.envs import Environment, Simulation
from implant_core.perturbations import PerturbationConfig, Perturber
from implant_core.planner import Planner, PlannerConfig


@dataclass
class EpisodeOutcome:
    episode_return: float
    length: int
    reason: str
    mean_planning_ms: float
    wall_time_s: float

    def to_dict(self) -> dict:
        return asdict(self)


def run_episode(bundle: ModelBundle, method: str, perturbation: PerturbationConfig, seed: int,
                budget: int | None = None, horizon: int | None = None, max_steps: int = 1000,
                threads: int = 1, numerics: str = "portable") -> EpisodeOutcome:
    """Run one episode of ``method`` with ``bundle`` under ``perturbation``; ``seed`` seeds the initial state and
    the planner, ``perturbation.seed`` the injected noise; ``numerics`` is the planner's
    (:data:`implant_core.networks.NUMERICS`)."""
    start = time.perf_counter()
    env = Environment.named(bundle.environment)
    spec = env.spec
    planner = Planner(bundle, PlannerConfig(
        method=method, budget=budget or spec.default_budget,
        horizon=spec.default_horizon if horizon is None else horizon, seed=seed, threads=threads,
        numerics=numerics))
    perturber = Perturber(env, perturbation)
    sim = Simulation(env, max_episode_steps=max_steps)
    sim.reset(seed)
    previous: np.ndarray | None = None
    planning = []
    while True:
        nuisance = perturber.nuisance(sim.qpos, sim.qvel, previous) if bundle.variant.value != "plain" else None
        if nuisance is not None and nuisance.size == 0:
            raise ValueError(f"a {bundle.variant.value} bundle needs a nuisance setting, not {perturbation.label}")
        decision = planner.decide(sim.qpos, sim.qvel, nuisance, features=sim.data_features())
        planning.append(decision.planning_time_s)
        applied, _, dqpos, dqvel = perturber.perturb_step(decision.action, sim.qpos, sim.qvel)
        result = sim.perturbed_step(applied, (dqpos, dqvel))
        previous = applied
        if result.terminated or result.truncated:
            return EpisodeOutcome(sim.episode_return, sim.step_index, result.info.get("reason", ""),
                                  1e3 * float(np.mean(planning)), time.perf_counter() - start)
