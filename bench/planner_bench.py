"""Planner speed: one decision versus the physical floor and a naive implementation, per environment and B.

    .venv/bin/python bench/planner_bench.py [--horizon 50] [--budgets 2 20 100] [--repeats 5]

floor = B * H * frame_skip * t(mj_step) / cores, with t(mj_step) measured in this run on one core along a
trajectory of the environment; naive = implant_core.planner_reference (one rollout and one state at a time,
batch-1 network calls); ours = implant_core.planner.Planner (mujoco.batch on all cores, batched numpy MLPs).
The cost of a decision does not depend on the weights, so random bundles are used. Ratios are what to compare:
absolute times drift on shared machines.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import mujoco
import numpy as np

from implant_core.bundle import ModelBundle
from implant_core.envs import ENV_NAMES, Environment, Simulation
from implant_core.planner import Planner, PlannerConfig
from implant_core.planner_reference import reference_returns


def mj_step_seconds(env: Environment, steps: int = 4000) -> float:
    """Median single-thread cost of one mj_step along a random-action trajectory."""
    sim = Simulation(env, seed=0)
    sim.reset()
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(5):
        data = sim.data
        start = time.perf_counter()
        for i in range(steps):
            if i % env.spec.frame_skip == 0:
                data.ctrl[:] = rng.uniform(-1, 1, env.nu)
            mujoco.mj_step(env.model, data)
            if env.terminated(data.qpos, data.qvel):
                sim.reset()
                data = sim.data
        samples.append((time.perf_counter() - start) / steps)
    return statistics.median(samples)


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENV_NAMES))
    parser.add_argument("--budgets", nargs="+", type=int, default=[2, 20, 100])
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    cores = args.threads
    print(f"cores={cores} horizon={args.horizon}  (times in ms; ratio = time / floor)")
    print(f"{'env':<12}{'B':>5}{'floor':>10}{'naive':>10}{'ours':>10}{'naive/floor':>13}{'ours/floor':>12}"
          f"{'speedup':>9}")
    for name in args.envs:
        env = Environment(name)
        t_step = mj_step_seconds(env)
        sim = Simulation(env, seed=1)
        sim.reset()
        for action in np.random.default_rng(1).uniform(-0.3, 0.3, (5, env.nu)):
            sim.step(action)
        qpos, qvel = sim.qpos, sim.qvel
        bundle = ModelBundle.random(name)
        for budget in args.budgets:
            floor = budget * args.horizon * env.spec.frame_skip * t_step / cores
            planner = Planner(bundle, PlannerConfig(budget=budget, horizon=args.horizon, threads=cores,
                                                    gamma=0.99))
            ours = median_time(lambda: planner.decide(qpos, qvel), args.repeats)
            candidates = planner.decide(qpos, qvel).candidates
            naive = median_time(lambda: reference_returns(bundle, qpos, qvel, candidates, args.horizon, 0.99),
                                max(1, args.repeats // 2))
            print(f"{name:<12}{budget:>5}{floor * 1e3:>10.1f}{naive * 1e3:>10.1f}{ours * 1e3:>10.1f}"
                  f"{naive / floor:>13.2f}{ours / floor:>12.2f}{naive / ours:>9.1f}", flush=True)


if __name__ == "__main__":
    main()
