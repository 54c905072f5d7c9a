"""The training pipeline as Ray tasks: (environment, stage, seed) jobs on this machine or on a Ray cluster.

    implant-train pipeline --env Hopper --seeds 0 1 2                        # a local Ray, every core
    implant-train pipeline --env Hopper Walker2d --address ray://head:10001 # a cluster

One job is one or two calls of a training stage (implant_training.stages: expert, export-expert, demos, bc, gail),
the functions the ``implant-train`` subcommands run, with the configurations checked when the jobs are made, so each
resumes from its checkpoints exactly as it does on the command line; its card names the equivalent command. Jobs wait
for the ones whose products they read (export for the expert, demonstrations for the export, BC and GAIL for the
demonstrations); the products (model bundles and the demonstrations: a few hundred kB each) travel as bytes, so a
job may run on any node, and the driver writes each product into ``models/`` as soon as it is done, card included.
A product already in ``models/`` is not made again. Checkpoints stay in ``runs/`` on the node that ran the job
(a job that is started again resumes where that node's directory holds its checkpoint).

Seed 0's bundles keep the shipped names (``models/<env>/gail``); other training seeds go under
``models/<env>/seed<k>/``. The expert and its demonstrations are shared by every seed, as in the paper.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from implant_training.arguments import option
from implant_training.configs import BCConfig, ExpertConfig, GailConfig

STAGES = ("expert", "demos", "bc", "gail", "variants")
# What the shipped GAIL bundles were trained for (their cards): Hopper's reward model needs the longest.
SHIPPED_GAIL_STEPS = {"Hopper": 2_000_000, "Walker2d": 1_500_000, "HalfCheetah": 1_000_000}
SHIPPED_VARIANT_STEPS = {"Hopper": 1_000_000, "Walker2d": 500_000, "HalfCheetah": 500_000}
GAIL_VARIANTS = [("gail_expert_noise", {"expert_noise": 0.05}, "none"), ("gail_state_nuisance", {}, "state"),
                 ("gail_action_nuisance", {}, "action")]


@dataclass
class Budgets:
    """Training budgets of ``implant-train pipeline`` (the defaults are what the shipped models used; tests pass
    tiny ones); each field is one of its options."""

    expert_steps: int = option(1_000_000, "the expert's environment steps")
    expert_algorithm: str = option("sac", "the expert's algorithm", choices=("sac", "tqc", "sbx-sac", "sbx-tqc"))
    expert_learning_starts: int = option(10_000, "the expert's random steps before its first update")
    expert_eval_every: int = option(10_000, "steps between the expert's evaluations (and checkpoints)")
    expert_buffer_size: int = option(1_000_000, "the expert's replay buffer")
    export_checkpoint: str = option("best", "which of the expert's actors is exported", choices=("best", "last"))
    eval_episodes: int = option(10, "episodes of each bundle's evaluation (its card)")
    demo_episodes: int = option(10, "expert trajectories recorded")
    bc_steps: int = option(20_000, "BC's gradient steps")
    gail_steps: int | None = option(None, "GAIL steps (default: the shipped bundles': Hopper 2M, Walker2d 1.5M, "
                                    "HalfCheetah 1M)")
    variant_steps: int | None = option(None, "steps of GAIL's variants (default: the shipped ones': Hopper 1M, "
                                       "the others 0.5M)")
    n_steps: int | None = option(None, "TRPO batch (default: the shipped bundles': 1024 for Hopper, 5000 otherwise)")
    threads: int = option(1, "torch threads per job")
    gail_envs: int = option(1, "environments side by side in each GAIL job (implant-train gail --n-envs: about 2x "
                            "faster at 8; the shipped bundles used 1)")


@dataclass
class Job:
    """Stage calls (implant_training.stages: name, keyword arguments) run one after the other on one node;
    ``{models}`` and ``{runs}`` in their paths are filled in there. ``product`` (relative to the models root) is
    what the job makes; ``inputs`` the products of other jobs it reads."""

    name: str
    calls: list[tuple[str, dict]]
    product: str
    inputs: list[str] = field(default_factory=list)


def pipeline(env: str, seeds: list[int], budgets: Budgets, stages: tuple[str, ...] = STAGES) -> list[Job]:
    """The jobs that make an environment's bundles, in an order where every job comes after its inputs.

    ``{models}`` and ``{runs}`` in the commands are filled in by the worker that runs the job. ``env``: a shipped
    environment's name or a user's task file (the jobs hand its path on; products go under its robot's name).
    """
    unknown = set(stages) - set(STAGES)
    if unknown:
        raise ValueError(f"unknown stages {sorted(unknown)}: choose from {STAGES}")
    from implant_core.envs import Environment

    name = Environment.named(env).name
    e = name.lower()
    expert, demos = f"{e}/expert", f"{e}/demos.npz"
    jobs: list[Job] = []
    if "expert" in stages:
        # Training and export in one job: the export reads the run's checkpoints, on the node that wrote them.
        run = f"{{runs}}/{e}_expert_s0"
        config = ExpertConfig(env=env, algorithm=budgets.expert_algorithm, total_steps=budgets.expert_steps,
                              seed=0, threads=budgets.threads, learning_starts=budgets.expert_learning_starts,
                              eval_every=budgets.expert_eval_every, checkpoint_every=budgets.expert_eval_every,
                              buffer_size=budgets.expert_buffer_size)
        jobs.append(Job(f"{name} expert", [
            ("expert", {"config": config, "out": run}),
            ("export-expert", {"run": run, "out": f"{{models}}/{expert}", "checkpoint": budgets.export_checkpoint,
                               "eval_episodes": budgets.eval_episodes})], product=expert))
    if "demos" in stages:
        jobs.append(Job(f"{name} demos", [("demos", {"expert": f"{{models}}/{expert}",
                                                     "episodes": budgets.demo_episodes, "seed": 1000,
                                                     "out": f"{{models}}/{demos}"})],
                        product=demos, inputs=[expert]))
    # The shipped bundles' TRPO batch (scripts/train_env.sh's reasons): Table 5's 50000 leaves 20 updates in 1M steps.
    n_steps = budgets.n_steps or (1024 if name == "Hopper" else 5000)
    for seed in seeds:
        where = e if seed == 0 else f"{e}/seed{seed}"
        common = {"demos": f"{{models}}/{demos}", "eval_episodes": budgets.eval_episodes}
        # BC on the plain observation is a baseline of every setting; the nuisance BCs (like GAIL's variants)
        # serve only the causal-confusion settings.
        bc_nuisances = ([("none", "")] if "bc" in stages else []) + \
            ([("action", "_action_nuisance"), ("state", "_state_nuisance")] if "variants" in stages else [])
        for nuisance, suffix in bc_nuisances:
            for dropout in (0.0, 0.2):
                agent = "bc" + ("_dropout" if dropout else "") + suffix
                config = BCConfig(steps=budgets.bc_steps, dropout=dropout, seed=seed)
                jobs.append(Job(f"{name} {agent} seed {seed}", [("bc", {
                    **common, "config": config, "nuisance": nuisance, "out": f"{{models}}/{where}/{agent}"})],
                    product=f"{where}/{agent}", inputs=[demos]))
        # Robots the shipped models do not cover get HalfCheetah's budgets (their 1M / 0.5M steps).
        gail_steps = budgets.gail_steps or SHIPPED_GAIL_STEPS.get(name, SHIPPED_GAIL_STEPS["HalfCheetah"])
        variant_steps = budgets.variant_steps or SHIPPED_VARIANT_STEPS.get(name, SHIPPED_VARIANT_STEPS["HalfCheetah"])
        gails = ([("gail", {}, "none", gail_steps)] if "gail" in stages else []) + \
            ([(agent, extra, nuisance, variant_steps)
              for agent, extra, nuisance in GAIL_VARIANTS] if "variants" in stages else [])
        for agent, extra, nuisance, steps in gails:
            config = GailConfig(total_steps=steps, seed=seed, n_steps=n_steps, threads=budgets.threads,
                                n_envs=budgets.gail_envs, **extra)
            jobs.append(Job(f"{name} {agent} seed {seed}", [("gail", {
                **common, "config": config, "nuisance": nuisance, "run": f"{{runs}}/{e}_{agent}_s{seed}",
                "out": f"{{models}}/{where}/{agent}"})], product=f"{where}/{agent}", inputs=[demos]))
    return jobs


# ---------------------------------------------------------------------------------------------- files as bytes
def pack(root: Path, relative: str) -> dict[str, bytes]:
    """A product (a folder or a file under ``root``) as {path relative to root: bytes}."""
    path = root / relative
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return {str(p.relative_to(root)): p.read_bytes() for p in files}


def unpack(root: Path, files: dict[str, bytes]) -> None:
    """Write packed files under ``root``, each through a temporary name of this process's own (jobs on one node
    unpack the same inputs side by side; a reader never sees half a file); a file already as packed is kept."""
    for relative, data in files.items():
        path = root / relative
        if path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.part")
        tmp.write_bytes(data)
        tmp.replace(path)


def built(models: Path, product: str) -> bool:
    path = models / product
    return (path / "bundle.json").exists() if not product.endswith(".npz") else path.exists()


def run_job(job: Job, models: str, runs: str, shown_roots: tuple[str, str], *inputs: dict) -> dict:
    """Run one job in this process (a Ray worker): the products it reads (``inputs``: the records of the jobs that
    made them) written under ``models`` first; returns its own product as bytes, with where and how long it ran.
    The cards show the commands with ``shown_roots`` (the models and runs folders as the user named them), not the
    worker's paths."""
    from implant_training.stages import STAGE_FUNCTIONS, command_words

    models_root = Path(models)
    for made in inputs:
        unpack(models_root, made["files"])
    start = time.monotonic()
    for stage, kwargs in job.calls:
        shown = command_words(stage, _filled(kwargs, *shown_roots))
        STAGE_FUNCTIONS[stage](**_filled(kwargs, models, runs), command=" ".join(["implant-train", *shown]))
    import ray

    node = ray.get_runtime_context().get_node_id() if ray.is_initialized() else "local"
    return {"job": job.name, "node": node, "wall_s": time.monotonic() - start, "files": pack(models_root, job.product)}


def _filled(kwargs: dict, models: str, runs: str) -> dict:
    """A call's keyword arguments with ``{models}`` and ``{runs}`` in its paths filled in."""
    return {k: v.replace("{models}", models).replace("{runs}", runs) if isinstance(v, str) else v
            for k, v in kwargs.items()}


def run_jobs(jobs: list[Job], models: Path, runs: Path, address: str | None = None, num_cpus: int | None = None,
             work: Path | None = None, progress: bool = True, shown_roots: tuple[str, str] | None = None) -> list[dict]:
    """Run ``jobs`` as Ray tasks, each after the jobs whose products it reads; products land in ``models``.

    :param models: where the products go (and where those already made are found and skipped).
    :param runs: checkpoint directory on the node that runs a job (the same path on every node).
    :param address: a Ray cluster's address (None: a local Ray with ``num_cpus``, default every core).
    :param work: the models folder the workers write into before the product is sent back (default:
        ``models`` itself, fine on one machine; give a node-local path on a cluster without shared storage).
    :param shown_roots: the models and runs folders as the cards name them (default: as given here).
    :returns: one record per job that ran: job, node id, wall seconds, and the product's file names.
    """
    import ray
    from tqdm import tqdm

    shown_roots = shown_roots or (str(models), str(runs))
    models, runs = Path(models).resolve(), Path(runs).resolve()
    work = Path(work).resolve() if work is not None else models
    models.mkdir(parents=True, exist_ok=True)
    # product -> the record that carries its files: the ObjectRef of the job making it (Ray passes its value to
    # the jobs that read it, once it is done), or the files already in models/
    made: dict[str, object] = {}
    todo = []
    for job in jobs:
        if built(models, job.product):
            made[job.product] = {"files": pack(models, job.product)}
        else:
            todo.append(job)
    if not todo:
        return []
    if not ray.is_initialized():
        # "local": a new Ray of this process's own; with no address Ray would join any cluster already
        # running on the machine (another sweep's, a training run's) and queue behind its tasks.
        address = address or os.environ.get("RAY_ADDRESS") or "local"
        ray.init(address=address, num_cpus=(num_cpus or os.cpu_count()) if address == "local" else None,
                 include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1, max_retries=0)(run_job)
    pending: dict[object, Job] = {}
    for job in todo:
        for product in job.inputs:  # already in models/, made by none of these jobs
            if product not in made and built(models, product):
                made[product] = {"files": pack(models, product)}
        missing = [p for p in job.inputs if p not in made]
        if missing:
            raise ValueError(f"{job.name} reads {missing}: not made by an earlier job nor found in {models}")
        ref = remote.remote(job, str(work), str(runs), shown_roots, *[made[p] for p in job.inputs])
        pending[ref] = job
        made[job.product] = ref
    records, failed = [], []
    bar = tqdm(total=len(todo), desc="training jobs", unit="job", disable=not progress)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            job = pending.pop(ref)
            try:
                result = ray.get(ref)
            except Exception as error:  # the others go on; the jobs that read its product fail with it
                failed.append((job.name, str(error).strip().splitlines()[-1]))
                bar.update()
                continue
            unpack(models, result["files"])
            records.append({"job": job.name, "node": result["node"], "wall_s": round(result["wall_s"], 1),
                            "product": job.product, "files": sorted(result["files"])})
            bar.set_postfix_str(f"{job.name}: {result['wall_s']:.0f} s")
            bar.update()
    bar.close()
    if failed:
        raise JobsFailed(records, failed)
    return records


class JobsFailed(RuntimeError):
    """Some jobs failed (the products of the others are in models/): ``records`` of those that ran, ``failed``
    (job, last line of its error) of the others."""

    def __init__(self, records: list[dict], failed: list[tuple[str, str]]) -> None:
        super().__init__(f"{len(failed)} job(s) failed ({len(records)} done): "
                         + "; ".join(f"{name}: {why}" for name, why in failed))
        self.records, self.failed = records, failed
