"""A plain, slow reference of the planner's return estimate: one rollout at a time, one state at a time.

It follows Algorithm 1 and Eq. (approx_return) of the paper literally, through an ordinary
:class:`implant_core.envs.Simulation`, with batch-1 network calls. Tests check the batched planner against it, and
``bench/planner_bench.py`` times it as the naive implementation. Only deterministic rollout policies (the policy
mean) can be reproduced exactly, since sampling order differs.
"""

from __future__ import annotations

import numpy as np

from implant_core.bundle import ModelBundle
from implant_core.envs import Simulation
from implant_core.observations import ObservationModel


def reference_returns(bundle: ModelBundle, qpos: np.ndarray, qvel: np.ndarray, candidates: np.ndarray,
                      horizon: int, gamma: float, random_rollouts: np.random.Generator | None = None,
                      nominal: np.ndarray | None = None, features: np.ndarray | None = None) -> np.ndarray:
    """Estimated return of each candidate first action from the state (qpos, qvel).

    :param random_rollouts: when given, later actions are uniform random (GAIL-Reward-Only), else the policy mean.
    :param nominal: when given, later actions follow this (L, nu) sequence while it lasts (a warm start's plan).
    :param features: the state's MjData features, for a task that observes them (Ant's contact forces).
    """
    sim = Simulation(bundle.environment)
    env = sim.env
    obs_model = ObservationModel(env, bundle.variant)
    returns = np.zeros(len(candidates))
    for i, first_action in enumerate(candidates):
        sim.set_state(qpos, qvel)
        obs = obs_model.observe(qpos, qvel, obs_model.nuisance(qvel, None), features)
        total, discount = 0.0, 1.0
        alive = True
        for t in range(max(horizon, 1)):
            if t == 0:
                action = env.clip_action(first_action)
            elif nominal is not None and t < len(nominal):
                action = env.clip_action(nominal[t])
            elif random_rollouts is not None:
                action = random_rollouts.uniform(env.action_low, env.action_high)
            else:
                action = env.clip_action(bundle.mean_action(obs[None])[0].astype(np.float64))
            if horizon > 0:
                total += discount * float(bundle.learned_reward(obs[None], action[None])[0])
            sim.step(action)
            obs = obs_model.observe(sim.data.qpos, sim.data.qvel, obs_model.nuisance(sim.data.qvel, action),
                                    sim.data_features())
            discount *= gamma
            if env.terminated(sim.data.qpos, sim.data.qvel):
                alive = False
                break
        if alive:
            value = float(bundle.state_value(obs[None])[0])
            total += value if horizon == 0 else discount * value
        returns[i] = total
    return returns
