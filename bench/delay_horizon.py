"""What a horizon is worth under a delay, without ROS: IMPLANT episodes through implant_core in which the action
decided from the state of step t acts at step t + d, the decision made from the state predicted for t + d through
the actions in flight (implant_core.realtime.LatencyCompensator, as the real-time planner does), with the horizon
fixed at H.

The real-time stack on this 2-core machine plans H = 1-2 steps deep with a loop delay of 1-3 steps
(bench/realtime_bench.py); this table says what those horizons and delays give when nothing else varies, and what
a deeper horizon would give.

    .venv/bin/python bench/delay_horizon.py                  # Hopper, motor 0.2, seeds 0-4, H 1 2 10, d 1 2
    .venv/bin/python bench/delay_horizon.py --horizons 1 5 --delays 2 --seeds 0 1
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import names
import numpy as np

from implant_core.bundle import ModelBundle, default_models_directory, shipped_bundle_path
from implant_core.envs import Simulation
from implant_core.perturbations import PerturbationConfig, Perturber
from implant_core.planner import Planner, PlannerConfig
from implant_core.realtime import LatencyCompensator

ROOT = Path(__file__).resolve().parents[1]


def delayed_episode(bundle: ModelBundle, horizon: int, delay: int, seed: int, kind: str, sigma: float,
                    max_steps: int = 1000) -> tuple[float, int]:
    """(return, length) of one episode with every action acting ``delay`` steps after the state it answers."""
    planner = Planner(bundle, PlannerConfig(method="implant", budget=20, horizon=horizon, seed=seed, threads=2))
    perturber = Perturber(planner.env, PerturbationConfig(kind=kind, sigma=sigma, seed=seed))
    compensator = LatencyCompensator(planner)
    sim = Simulation(planner.env, max_episode_steps=max_steps)
    sim.reset(seed)
    for t in range(max_steps):
        qpos, qvel, features = compensator.predict(t, sim.qpos, sim.qvel, delay) if delay \
            else (sim.qpos, sim.qvel, sim.data_features())
        compensator.record(t + delay, planner.decide(qpos, qvel, features=features).action)
        action = compensator.held_at(t)  # zeros until the first decision arrives
        applied, _, dqpos, dqvel = perturber.perturb_step(action, sim.qpos, sim.qvel)
        result = sim.perturbed_step(applied, (dqpos, dqvel))
        if result.terminated or result.truncated:
            break
    return float(sim.episode_return), sim.step_index


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", type=names.environment, default="Hopper")
    parser.add_argument("--setting", type=names.setting, default="motor:0.2")
    parser.add_argument("--horizons", nargs="+", type=int, default=[1, 2, 10])
    parser.add_argument("--delays", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", default=str(ROOT / "results" / "realtime" / "delay_horizon.json"))
    args = parser.parse_args()
    kind, sigma = args.setting.kind, args.setting.sigma
    bundle = ModelBundle.load(shipped_bundle_path(default_models_directory(), args.env, "gail"))
    rows = []
    started = time.monotonic()
    for horizon in args.horizons:
        for delay in args.delays:
            returns = []
            for seed in args.seeds:
                episode_return, length = delayed_episode(bundle, horizon, delay, seed, kind, float(sigma))
                returns.append(episode_return)
                print(f"{args.env} {args.setting.label} H={horizon} d={delay} seed {seed}: {episode_return:.0f} "
                      f"({length} steps)", flush=True)
            rows.append({"H": horizon, "delay": delay, "returns": returns, "mean": float(np.mean(returns)),
                         "std": float(np.std(returns))})
    print(f"\n| H | delay | returns (seeds {', '.join(map(str, args.seeds))}) | mean ± sd |\n|---|---|---|---|")
    for row in rows:
        print(f"| {row['H']} | {row['delay']} | {', '.join(f'{r:.0f}' for r in row['returns'])} | "
              f"{row['mean']:.0f} ± {row['std']:.0f} |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"env": args.env, "setting": args.setting.label, "seeds": args.seeds,
                                          "rows": rows, "wall_s": time.monotonic() - started}, indent=2) + "\n")


if __name__ == "__main__":
    main()
