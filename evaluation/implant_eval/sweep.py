"""The evaluation sweep: method x environment x setting x seed, one Ray task per cell, resumable.

Each cell runs one episode through implant_core (:func:`implant_eval.episode.run_episode`, shown equal to a
lockstep run through the nodes by ``tests/test_evaluation.py``) and writes ``<results>/cells/<cell id>.json``.
A sweep that is interrupted resumes where it stopped: cells with a result file are not run again. Ray runs
locally by default (``num_cpus`` workers) or on a cluster given its address.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from implant_core.bundle import default_models_directory, shipped_bundle_path
from implant_core.perturbations import PerturbationConfig
from implant_eval.episode import run_episode

# The paper's methods, as (planner method, bundle agent); nuisance settings use the confounded agents.
METHODS: dict[str, tuple[str, str]] = {
    "Expert": ("expert", "expert"),
    "BC": ("policy", "bc"),
    "BC-Dropout": ("policy", "bc_dropout"),
    "GAIL": ("policy", "gail"),
    "GAIL-Reward-Only": ("reward_only", "gail"),
    "GAIL-Expert-Noise": ("policy", "gail_expert_noise"),
    "IMPLANT": ("implant", "gail"),
}
CONFOUNDED_AGENTS = {"gail", "bc", "bc_dropout"}

SETTINGS = {
    "clean": PerturbationConfig(),
    **{f"motor {s:g}": PerturbationConfig("motor", s) for s in (0.1, 0.2, 0.5, 1.0)},
    **{f"transition {s:g}": PerturbationConfig("transition", s) for s in (0.001, 0.002, 0.005, 0.01)},
    "action_nuisance": PerturbationConfig("action_nuisance", mode="test"),
    "state_nuisance": PerturbationConfig("state_nuisance", mode="test"),
}


def setting_key(text: str) -> str:
    """The sweep's name of a setting from any spelling :meth:`PerturbationConfig.parse` reads (``motor:0.1``,
    ``Motor_0.1``, ``state_nuisance (test)``) or the name itself.

    :raises ValueError: naming every setting of the sweep."""
    by_label = {config.label: key for key, config in SETTINGS.items()}
    known = f"settings: {', '.join(map(repr, SETTINGS))} (any case; motor:0.1 and motor_0.1 too)"
    try:
        label = PerturbationConfig.parse(text).label
    except ValueError:
        raise ValueError(f"unknown setting {text!r}; {known}") from None
    if label not in by_label:
        raise ValueError(f"setting {text!r} is not one of the sweep's; {known}")
    return by_label[label]


@dataclass(frozen=True)
class Cell:
    """One episode of the sweep."""

    environment: str
    method: str
    setting: str
    seed: int
    budget: int | None = None
    horizon: int | None = None
    max_steps: int = 1000
    training_seed: int = 0  # which training run's bundles (0: the shipped ones; k: models/<env>/seed<k>/)

    @property
    def environment_name(self) -> str:
        """The environment's name (``environment`` may be a user's task file)."""
        from implant_core.envs import environment_spec

        return environment_spec(self.environment).name

    @property
    def cell_id(self) -> str:
        parts = [self.environment_name, self.method, self.setting.replace(" ", "_"), f"seed{self.seed}"]
        if self.budget is not None:
            parts.append(f"B{self.budget}")
        if self.horizon is not None:
            parts.append(f"H{self.horizon}")
        if self.max_steps != 1000:
            parts.append(f"T{self.max_steps}")
        if self.training_seed:
            parts.append(f"train{self.training_seed}")
        return "__".join(parts)

    def bundle_path(self, models: Path) -> Path:
        planner_method, agent = METHODS[self.method]
        kind = SETTINGS[self.setting].kind
        if kind in ("action_nuisance", "state_nuisance") and agent in CONFOUNDED_AGENTS:
            agent = f"{agent}_{kind}"
        if self.training_seed:
            return models / self.environment_name.lower() / f"seed{self.training_seed}" / agent
        return shipped_bundle_path(models, self.environment, agent)


def run_cell(cell: Cell, models: Path, threads: int = 1) -> dict:
    """Run one cell and return its result record."""
    from implant_core.bundle import ModelBundle
    from implant_core.numerics import platform

    planner_method, _ = METHODS[cell.method]
    path = cell.bundle_path(models)
    bundle = ModelBundle.load(path, environment=cell.environment)
    # The noise is seeded with the episode's seed: each evaluation seed is one draw of the whole condition.
    perturbation = dataclasses.replace(SETTINGS[cell.setting], seed=cell.seed)
    outcome = run_episode(bundle, planner_method, perturbation, cell.seed, cell.budget, cell.horizon,
                          cell.max_steps, threads)
    # Records name the environment as tables do; a user's robot keeps its task file beside the name.
    robot = {} if cell.environment_name == cell.environment else {"task_file": cell.environment}
    shown = str(path.relative_to(models.parent)) if path.is_relative_to(models.parent) else str(path)
    return {**asdict(cell), "environment": cell.environment_name, **robot, "cell_id": cell.cell_id,
            "bundle": shown, **outcome.to_dict(), "numerics": bundle.numerics, "platform": platform()}


def grid(environments: list[str], methods: list[str], settings: list[str], seeds: list[int],
         budget: int | None = None, horizons: list[int | None] | None = None, max_steps: int = 1000,
         training_seeds: list[int] | None = None) -> list[Cell]:
    """Every cell of environments x methods x settings x horizons x training seeds x evaluation seeds. The expert
    has one training run (every seed's demonstrations come from it): its cells are training seed 0's alone."""
    unknown = [m for m in methods if m not in METHODS] + [s for s in settings if s not in SETTINGS]
    if unknown:
        raise ValueError(f"unknown methods or settings {unknown}; methods {list(METHODS)}, settings {list(SETTINGS)}")
    cells = []
    for env in environments:
        for method in methods:
            for setting in settings:
                if SETTINGS[setting].kind.endswith("nuisance") and METHODS[method][1] not in CONFOUNDED_AGENTS:
                    continue  # the expert and GAIL-Expert-Noise have no confounded version to test
                for horizon in horizons or [None]:
                    for training_seed in training_seeds or [0]:
                        if training_seed and METHODS[method][1] == "expert":
                            continue
                        for seed in seeds:
                            cells.append(Cell(env, method, setting, seed, budget, horizon, max_steps, training_seed))
    return cells


def available(cell: Cell, models: Path) -> bool:
    return (cell.bundle_path(models) / "bundle.json").exists()


def run_sweep(cells: list[Cell], results: Path, models: Path | None = None, address: str | None = None,
              num_cpus: int | None = None, progress: bool = True) -> list[dict]:
    """Run every cell without a result yet on Ray; returns all results (old and new) of ``cells``."""
    import ray
    from tqdm import tqdm

    models = models or default_models_directory()
    out = results / "cells"
    out.mkdir(parents=True, exist_ok=True)
    todo = [c for c in cells if not (out / f"{c.cell_id}.json").exists()]
    skipped = [c for c in todo if not available(c, models)]
    todo = [c for c in todo if available(c, models)]
    for c in skipped:
        print(f"skipping {c.cell_id}: no bundle {c.bundle_path(models)}")
    if todo:
        if not ray.is_initialized():
            # "local": a new Ray of this process's own; with no address Ray would join any cluster already
            # running on the machine (another sweep's, a training run's) and queue behind its tasks.
            address = address or os.environ.get("RAY_ADDRESS") or "local"
            ray.init(address=address, num_cpus=(num_cpus or os.cpu_count()) if address == "local" else None,
                     include_dashboard=False, log_to_driver=False)
        # Planning threads per task: one, so that Ray's workers are the parallelism.
        remote = ray.remote(num_cpus=1)(run_cell)
        pending = {remote.remote(c, models): c for c in todo}
        bar = tqdm(total=len(todo), desc="sweep", unit="cell", disable=not progress)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                cell = pending.pop(ref)
                record = ray.get(ref)
                record["finished"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
                tmp = out / f"{cell.cell_id}.json.tmp"
                tmp.write_text(json.dumps(record, indent=1))
                tmp.replace(out / f"{cell.cell_id}.json")
                bar.set_postfix_str(f"{cell.method} {cell.setting}: {record['episode_return']:.0f}")
                bar.update()
        bar.close()
    return [json.loads((out / f"{c.cell_id}.json").read_text()) for c in cells if (out / f"{c.cell_id}.json").exists()]
