"""Planner speed: one decision versus the physical floor and a naive implementation, per environment and B.

    .venv/bin/python bench/planner_bench.py [--horizon H] [--budgets 2 20 100] [--repeats 5] [--numerics native]
    .venv/bin/python bench/planner_bench.py --before REV [--envs Hopper] [--budgets 20] [--repeats 30]

``--before REV`` times the planner of an earlier commit against this checkout's, with portable and with native
numerics (implant_core.networks), in the same process, decision by decision in alternation (the earlier
implant_core is read with ``git archive`` into a temporary package), from the same state and bundle files (a
random bundle saved once where the environment has no shipped GAIL bundle, as Ant today), and prints the medians
and their ratios to the earlier one instead of the table below.

Every environment plans with the horizon its task file says (the paper's 50 for the three, Ant's 10) unless
``--horizon`` sets one for all; Ant's rows are the "bring your own robot" issue's speed target.

floor = the decision's own physics on one core, divided by the cores: every step the planner simulated (the same
start state, the same actions, the rollouts that ended early not stepped on), replayed as one ``mj_step`` C call
each (plus ``mj_rnePostConstraint`` where the task reads its fields, as Gymnasium does), only those calls timed;
once before each timed decision: a shared machine's speed drifts by tens of percent within a minute, so the ratio
is the median of each decision's time over the floor measured just before it (the ``floor`` and ``ours`` columns
are the medians of each); naive = implant_core.planner_reference (one rollout and one state at a time, batch-1
network calls); ours = implant_core.planner.Planner (mujoco.batch on all cores, or one MjData per rollout on
threads for a task that observes contact forces; batched numpy MLPs).
The shipped GAIL bundle of an environment is used where there is one (models/<env>/gail), from a state 100 steps
into one of its episodes, so that the rollouts survive the horizon as they do in use; elsewhere a random bundle
(the cost of a step does not depend on the weights, but a random policy's rollouts may fall early: the
``alive`` column is the fraction of the B*H rollout steps actually simulated, which the floor counts too).
Ratios are what to compare: absolute times drift on shared machines.
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import mujoco
import names
import numpy as np

from implant_core.bundle import ModelBundle, shipped_bundle_path
from implant_core.envs import PAPER_ENV_NAMES, Environment, Simulation
from implant_core.planner import Planner, PlannerConfig
from implant_core.planner_reference import reference_returns


def rollout_steps(planner: Planner, qpos: np.ndarray, qvel: np.ndarray,
                  features: np.ndarray) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """The physics one decision asks for: each rollout step's (actions, simulations stepped), as the planner hands
    them to its dynamics (a decision is a function of the state and seed, so every repeat asks for the same)."""
    dynamics = planner.dynamics
    steps = []

    def recording(actions, ids=None):
        steps.append((np.array(actions), None if ids is None else np.array(ids)))
        return type(dynamics).step(dynamics, actions, ids)

    dynamics.step = recording
    try:
        planner.decide(qpos, qvel, features=features)
    finally:
        del dynamics.step
    return steps


def floor_seconds(env: Environment, qpos: np.ndarray, qvel: np.ndarray,
                  steps: list[tuple[np.ndarray, np.ndarray | None]], cores: int) -> float:
    """That physics on one core, divided by ``cores``: every simulated step of every rollout, the same states and
    actions, one ``mj_step`` C call of frame_skip substeps each (and ``mj_rnePostConstraint`` where the task
    reads its fields, as Gymnasium does after every step); only those calls are timed."""
    model = env.model
    datas = [mujoco.MjData(model) for _ in range(len(steps[0][0]))]
    for data in datas:
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, data)
    total = 0.0
    for actions, ids in steps:
        for i in range(len(datas)) if ids is None else ids.tolist():
            data = datas[i]
            data.ctrl[:] = actions[i]
            start = time.perf_counter()
            mujoco.mj_step(model, data, nstep=env.spec.frame_skip)
            if env.needs_post_constraint:
                mujoco.mj_rnePostConstraint(model, data)
            total += time.perf_counter() - start
    return total / cores


REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "models"


def bundle_and_state(name: str) -> tuple[ModelBundle, str, np.ndarray, np.ndarray, np.ndarray]:
    path = shipped_bundle_path(MODELS, name, "gail")
    bundle = ModelBundle.load(path) if (path / "bundle.json").exists() else ModelBundle.random(name)
    sim = Simulation(name, seed=1)
    sim.reset()
    for _ in range(100):
        result = sim.step(sim.env.clip_action(bundle.mean_action(sim.observation()).astype(np.float64)))
        if result.terminated:
            sim.reset()
            break
    return bundle, "gail" if bundle.kind == "gail" else "random", sim.qpos, sim.qvel, sim.data_features()


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def import_core_at(rev: str, into: Path):
    """implant_core as it was at ``rev``, importable beside this checkout's as ``implant_core_before``."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, "implant_core/implant_core"],
                             capture_output=True, check=True).stdout
    package = into / "implant_core_before"
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        for member in tar.getmembers():
            if member.isfile():
                target = package / Path(member.name).relative_to("implant_core/implant_core")
                target.parent.mkdir(parents=True, exist_ok=True)
                data = tar.extractfile(member).read()
                if target.suffix == ".py":
                    data = data.replace(b"implant_core.", b"implant_core_before.").replace(
                        b"from implant_core import", b"from implant_core_before import")
                target.write_bytes(data)
    sys.path.insert(0, str(into))
    return importlib.import_module("implant_core_before.bundle"), importlib.import_module("implant_core_before.planner")


def compare_with(rev: str, args: argparse.Namespace) -> None:
    """Decision time of ``rev``'s planner against this checkout's, alternated decision by decision."""
    with tempfile.TemporaryDirectory() as tmp:
        before_bundle, before_planner = import_core_at(rev, Path(tmp))
        print(f"decision time, {rev} ('before') against this checkout's numerics, alternated; "
              f"cores={args.threads} horizon={args.horizon or 'per task file'} repeats={args.repeats} (ms)")
        print(f"{'env':<12}{'B':>5}{'before':>9}{'portable':>10}{'native':>9}{'portable/before':>17}"
              f"{'native/before':>15}")
        for name in args.envs:
            bundle, kind, qpos, qvel, features = bundle_and_state(name)
            horizon = args.horizon or Environment.named(name).spec.default_horizon
            path = shipped_bundle_path(MODELS, name, "gail")
            if kind == "random":  # both planners load the same random bundle from a file
                path = bundle.save(Path(tmp) / f"{name}_random")
            # Only a task that observes MjData rows passes them: earlier planners have no features= at all.
            observed = {"features": features} if features.size else {}
            for budget in args.budgets:
                def config(module, **extra):
                    return module.PlannerConfig(budget=budget, horizon=horizon, threads=args.threads,
                                                gamma=0.99, **extra)

                planners = {
                    "before": before_planner.Planner(before_bundle.ModelBundle.load(path), config(before_planner)),
                    "portable": Planner(ModelBundle.load(path), config(sys.modules[Planner.__module__])),
                    "native": Planner(ModelBundle.load(path), config(sys.modules[Planner.__module__],
                                                                     numerics="native")),
                }
                times: dict[str, list[float]] = {key: [] for key in planners}
                for planner in planners.values():
                    planner.decide(qpos, qvel, **observed)  # warm-up
                for repeat in range(args.repeats):
                    keys = list(planners)
                    for key in keys[repeat % 3:] + keys[:repeat % 3]:  # the order rotates
                        start = time.perf_counter()
                        planners[key].decide(qpos, qvel, **observed)
                        times[key].append(time.perf_counter() - start)
                before, portable, native = (statistics.median(times[key]) for key in planners)
                print(f"{name:<12}{budget:>5}{before * 1e3:>9.2f}{portable * 1e3:>10.2f}{native * 1e3:>9.2f}"
                      f"{portable / before:>17.3f}{native / before:>15.3f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", type=names.environment, default=[*PAPER_ENV_NAMES, "Ant"])
    parser.add_argument("--budgets", nargs="+", type=int, default=[2, 20, 100])
    parser.add_argument("--horizon", type=int, default=None, help="H for every environment (default: each task "
                        "file's)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--numerics", choices=("portable", "native"), default="portable",
                        help="the planner's network arithmetic (portable: lockstep's and the sweeps'; native: what "
                        "real time runs)")
    parser.add_argument("--before", metavar="REV", help="compare decision times with this git revision's planner")
    args = parser.parse_args()
    if args.before:
        compare_with(args.before, args)
        return
    cores = args.threads
    print(f"cores={cores} horizon={args.horizon or 'per task file'} numerics={args.numerics}  "
          f"(times in ms; ratio = time / floor)")
    print(f"{'env':<12}{'bundle':<8}{'B':>5}{'H':>4}{'alive':>7}{'floor':>9}{'naive':>9}{'ours':>9}{'naive/floor':>13}"
          f"{'ours/floor':>12}{'speedup':>9}")
    for name in args.envs:
        env = Environment.named(name)
        horizon = args.horizon or env.spec.default_horizon
        bundle, kind, qpos, qvel, features = bundle_and_state(name)
        for budget in args.budgets:
            planner = Planner(bundle, PlannerConfig(budget=budget, horizon=horizon, threads=cores, gamma=0.99,
                                                    numerics=args.numerics))
            decision = planner.decide(qpos, qvel, features=features)  # warm-up
            steps = rollout_steps(planner, qpos, qvel, features)
            floors, ours = [], []
            for _ in range(args.repeats):
                floors.append(floor_seconds(env, qpos, qvel, steps, cores))
                start = time.perf_counter()
                planner.decide(qpos, qvel, features=features)
                ours.append(time.perf_counter() - start)
            alive = decision.simulated_steps / (budget * horizon)
            naive = median_time(lambda: reference_returns(bundle, qpos, qvel, decision.candidates, horizon,
                                                          0.99, features=features), max(1, args.repeats // 2))
            floor = statistics.median(floors)
            ratio = statistics.median(o / f for o, f in zip(ours, floors))
            ours_median = statistics.median(ours)
            print(f"{name:<12}{kind:<8}{budget:>5}{horizon:>4}{alive:>7.2f}{floor * 1e3:>9.1f}{naive * 1e3:>9.1f}"
                  f"{ours_median * 1e3:>9.1f}{naive / floor:>13.2f}{ratio:>12.2f}{naive / ours_median:>9.1f}",
                  flush=True)


if __name__ == "__main__":
    main()
