"""Where IMPLANT's candidates cost it: the paper's planner (B samples of the policy) against the same planner with
the policy's mean as candidate 0 (as mujoco_mpc's sampling planner keeps its nominal), the policy's mean alone and
its samples alone, and (HalfCheetah) the planner scoring with the true reward instead of the learned one, on the
same seeds and perturbations, for each training run's GAIL bundle.

A GAIL policy with a wide Gaussian (HalfCheetah's: standard deviations 0.3-0.7 on actions in [-1, 1]) scores far
less on its samples than on its mean; when the learned reward and value rank the candidates no better than chance,
planning over samples loses what the mean action had. This study says how much of IMPLANT's gap to GAIL's policy
that is. Episodes run through implant_core as `implant-eval sweep` runs them (the ``paper`` column equals the
grid's IMPLANT cells for the same seed), with the environment's planning defaults (task file's B and H).

    .venv/bin/python bench/mean_candidate.py                                  # HalfCheetah, clean and motor 0.2
    .venv/bin/python bench/mean_candidate.py --env Hopper --runs 0 --seeds 0 1 --settings clean
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import names
import numpy as np

from implant_core.bundle import ModelBundle, default_models_directory, shipped_bundle_path
from implant_core.envs import Environment, Simulation
from implant_core.perturbations import PerturbationConfig, Perturber
from implant_core.planner import Planner, PlannerConfig

ROOT = Path(__file__).resolve().parents[1]
ARMS = ("policy mean", "policy sample", "IMPLANT (paper)", "IMPLANT, mean as candidate 0",
        "IMPLANT, true reward", "IMPLANT, true reward, mean as candidate 0")
WITH_MEAN = (ARMS[3], ARMS[5])
TRUE_REWARD = ARMS[4:]


class TrueRewardPlanner(Planner):
    """The paper's planner with the learned reward replaced by the environment's true one (the learned value
    kept): an oracle that says whether the reward or the value ranks the candidates badly. Tasks whose reward is
    forward velocity and control cost only (HalfCheetah), since the rollouts keep only the root's path."""

    @staticmethod
    def takes(env: Environment) -> bool:
        spec = env.spec
        return not (spec.terminates or spec.healthy_reward or spec.contact_cost_weight or env.forward_index is None
                    or spec.ctrl_cost_of != "action")

    def _score(self, step_obs, step_actions, step_alive, final_obs, final_alive, horizon):
        self._step_actions, self._final_obs = step_actions, final_obs
        return super()._score(step_obs, step_actions, step_alive, final_obs, final_alive, horizon)

    def decide(self, qpos, qvel, nuisance=None, deadline_s=None, **kwargs):
        decision = super().decide(qpos, qvel, nuisance, deadline_s, **kwargs)
        x = decision.root_paths[:, :, 0]  # the slide joint's qpos: the forward position
        actions = np.stack(self._step_actions)  # (steps, B, nu)
        healthy = np.zeros(actions.shape[:2], dtype=bool)  # no healthy reward: the state after is not needed
        rewards, _ = self.env.reward(x[:, :-1].T, None, None, actions, x_after=x[:, 1:].T, healthy=healthy)
        discounts = self.gamma ** np.arange(len(actions) + 1)
        values = self.bundle.state_value(self._final_obs).astype(np.float64)
        returns = (discounts[:-1, None] * rewards).sum(axis=0) + discounts[-1] * values
        best = int(np.argmax(returns))
        decision.action, decision.returns, decision.chosen_index = decision.candidates[best], returns, best
        return decision


def episode(bundle: ModelBundle, arm: str, perturbation: PerturbationConfig, seed: int,
            max_steps: int = 1000) -> tuple[float, int, float]:
    """(return, length, share of decisions won by candidate 0) of one episode; seeded as implant-eval's cells."""
    spec = Environment.named(bundle.environment).spec
    if arm == "policy sample":  # one candidate, nothing to rank: the policy's sample, from the planner's stream
        config = PlannerConfig(method="implant", budget=1, horizon=0, seed=seed, threads=1)
    else:
        config = PlannerConfig(method="policy" if arm == "policy mean" else "implant", budget=spec.default_budget,
                               horizon=spec.default_horizon, seed=seed, threads=1)
    planner = (TrueRewardPlanner if arm in TRUE_REWARD else Planner)(bundle, config)
    # The noise is seeded with the episode's seed, as implant-eval's cells are.
    perturber = Perturber(planner.env, dataclasses.replace(perturbation, seed=seed))
    sim = Simulation(planner.env, max_episode_steps=max_steps)
    sim.reset(seed)
    won = decisions = 0
    while True:
        features = sim.data_features()
        nominal = planner.policy_action(sim.qpos, sim.qvel, features=features)[None] if arm in WITH_MEAN else None
        decision = planner.decide(sim.qpos, sim.qvel, features=features, nominal=nominal)
        won += decision.chosen_index == 0
        decisions += 1
        applied, _, dqpos, dqvel = perturber.perturb_step(decision.action, sim.qpos, sim.qvel)
        result = sim.perturbed_step(applied, (dqpos, dqvel))
        if result.terminated or result.truncated:
            return float(sim.episode_return), sim.step_index, won / decisions


def plot(rows: list[dict], env: str, path: Path) -> None:
    """Bars of each arm's mean (sd over seeds) per setting and run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted({(row["setting"], row["run"]) for row in rows}, key=lambda g: (g[0] != "clean", g))
    fig, ax = plt.subplots(figsize=(3.8 + 1.3 * len(groups), 3.6))
    arms = list(dict.fromkeys(row["arm"] for row in rows))
    width = 0.8 / len(arms)
    for k, arm in enumerate(arms):
        means = [next(r["mean"] for r in rows if (r["setting"], r["run"]) == g and r["arm"] == arm) for g in groups]
        stds = [next(r["std"] for r in rows if (r["setting"], r["run"]) == g and r["arm"] == arm) for g in groups]
        offset = (k - (len(arms) - 1) / 2) * width
        ax.bar(np.arange(len(groups)) + offset, means, width, yerr=stds, label=arm, capsize=2)
    ax.set_xticks(np.arange(len(groups)), [f"{s}\nrun {r}" for s, r in groups], fontsize=8)
    ax.set_ylabel("return")
    ax.set_title(f"{env}: IMPLANT's candidates, GAIL bundles")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", type=names.environment, default="HalfCheetah")
    parser.add_argument("--settings", nargs="+", type=names.setting,
                        default=[names.setting("clean"), names.setting("motor:0.2")])
    parser.add_argument("--runs", nargs="+", type=int, default=[0, 1, 2], help="training runs (the GAIL's seed)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--models", default=str(default_models_directory()))
    parser.add_argument("--out", default=None, help="default: results/planner/mean_candidate_<env>.json (and .png)")
    args = parser.parse_args()
    out = Path(args.out or ROOT / "results" / "planner" / f"mean_candidate_{args.env.lower()}.json")
    # The oracle needs the true reward from the root's path alone (HalfCheetah's); elsewhere it is left out.
    arms = ARMS if TrueRewardPlanner.takes(Environment.named(args.env)) else ARMS[:4]
    rows = []
    started = time.monotonic()
    for setting in args.settings:
        for run in args.runs:
            path = shipped_bundle_path(args.models, args.env, "gail" if run == 0 else f"seed{run}/gail")
            bundle = ModelBundle.load(path, args.env)
            for arm in arms:
                outcomes = [episode(bundle, arm, setting, seed) for seed in args.seeds]
                returns = [o[0] for o in outcomes]
                rows.append({"setting": setting.label, "run": run, "arm": arm, "returns": returns,
                             "lengths": [o[1] for o in outcomes], "candidate0_won": [o[2] for o in outcomes],
                             "mean": float(np.mean(returns)), "std": float(np.std(returns))})
                print(f"{args.env} {setting.label} run {run} {arm}: {', '.join(f'{r:.0f}' for r in returns)}",
                      flush=True)
    header = f"| setting | run | {' | '.join(arms)} | candidate 0 chosen (paper / mean) |"
    print(f"\n{header}\n" + "|---" * (len(arms) + 3) + "|")
    for setting in dict.fromkeys(r["setting"] for r in rows):
        for run in args.runs:
            cells = {r["arm"]: r for r in rows if r["setting"] == setting and r["run"] == run}
            shares = " / ".join(f"{100 * np.mean(cells[a]['candidate0_won']):.0f} %" for a in ARMS[2:4])
            print(f"| {setting} | {run} | " + " | ".join(f"{cells[a]['mean']:.0f} ± {cells[a]['std']:.0f}"
                                                        for a in arms) + f" | {shares} |")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"env": args.env, "seeds": args.seeds, "models": str(args.models), "rows": rows,
                               "wall_s": time.monotonic() - started}, indent=2) + "\n")
    plot(rows, args.env, out.with_suffix(".png"))
    print(f"\nwrote {out} and {out.with_suffix('.png')} ({time.monotonic() - started:.0f} s)")


if __name__ == "__main__":
    main()
