"""The training pipeline as Ray tasks on a two-node local Ray cluster, with tiny budgets: every product lands in
models/ with its card, jobs run on both nodes, a second call makes nothing again, and a lost product is remade."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from implant_core.bundle import ModelBundle
from implant_training.jobs import SHIPPED_GAIL_STEPS, SHIPPED_VARIANT_STEPS, Budgets, pipeline, run_jobs

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

TINY = Budgets(expert_steps=300, expert_learning_starts=100, expert_eval_every=300, expert_buffer_size=1000,
               export_checkpoint="last", eval_episodes=1, demo_episodes=4, bc_steps=30, gail_steps=1024,
               variant_steps=1024, n_steps=512)


@pytest.fixture(scope="module")
def cluster():
    if ray.is_initialized():  # an earlier test's local Ray (run_sweep keeps the one it started)
        ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, log_to_driver=False)
        yield cluster
    finally:  # a cluster left running would be joined by every later ray.init() on this machine
        ray.shutdown()
        cluster.shutdown()


def test_the_pipeline_orders_every_job_after_its_inputs():
    jobs = pipeline("Walker2d", [0, 2], Budgets())
    made = set()
    for job in jobs:
        assert set(job.inputs) <= made, job.name
        made.add(job.product)
    names = {job.product for job in jobs}
    assert {"walker2d/expert", "walker2d/demos.npz", "walker2d/gail", "walker2d/bc_dropout_state_nuisance",
            "walker2d/seed2/gail", "walker2d/seed2/gail_action_nuisance", "walker2d/seed2/bc"} <= names
    assert len(names) == len(jobs) == 2 + 2 * (6 + 4)
    # the plain baselines alone (the grid over training seeds): BC, BC-Dropout and GAIL at the shipped budgets
    plain = pipeline("Hopper", [1], Budgets(), ("bc", "gail"))
    assert sorted(j.product for j in plain) == ["hopper/seed1/bc", "hopper/seed1/bc_dropout", "hopper/seed1/gail"]
    steps = {env: next(j for j in pipeline(env, [0], Budgets(), ("gail",))).calls[0][1]["config"].total_steps
             for env in SHIPPED_GAIL_STEPS}
    assert steps == SHIPPED_GAIL_STEPS
    # ... which are what the shipped bundles' cards say they were trained for
    root = Path(__file__).resolve().parents[1] / "models"
    for env, budgets in ((e, (SHIPPED_GAIL_STEPS[e], SHIPPED_VARIANT_STEPS[e])) for e in SHIPPED_GAIL_STEPS):
        for agent, budget in (("gail", budgets[0]), ("gail_expert_noise", budgets[1])):
            card = ModelBundle.load(root / env.lower() / agent).card
            assert abs(card["steps"] - budget) < 0.01 * budget, (env, agent, card["steps"])
    with pytest.raises(ValueError, match="unknown stages"):
        pipeline("Hopper", [0], Budgets(), ("expert", "ppo"))


@pytest.mark.timeout(900)
def test_training_jobs_run_on_a_two_node_ray_cluster_and_land_in_models(cluster, tmp_path):
    models, runs = tmp_path / "models", tmp_path / "runs"
    jobs = pipeline("Hopper", [0, 1], TINY, ("expert", "demos", "bc", "gail"))
    jobs = [j for j in jobs if "nuisance" not in j.product and "dropout" not in j.product]  # expert, demos, bc, gail
    records = run_jobs(jobs, models, runs, progress=False, shown_roots=("models", "training_runs"))
    assert sorted(r["product"] for r in records) == sorted(j.product for j in jobs)
    assert len({r["node"] for r in records}) == 2, "the two seeds' jobs ran side by side, one on each node"
    for product in ("hopper/expert", "hopper/gail", "hopper/seed1/gail"):  # with how they were trained
        assert (models / product / "curves" / ("eval.png" if "expert" in product else "learning_curve.png")).exists()
    for product in ("hopper/expert", "hopper/bc", "hopper/gail", "hopper/seed1/bc", "hopper/seed1/gail"):
        bundle = ModelBundle.load(models / product)
        assert bundle.environment == "Hopper" and bundle.card["evaluation"]["episodes"] == 1, product
    card = ModelBundle.load(models / "hopper/seed1/gail").card
    assert card["seed"] == 1
    # The card names the command as run from the repository, not the worker's folders nor Ray's own arguments.
    assert card["command"].startswith("implant-train gail --demos models/hopper/demos.npz ")
    assert " --seed 1 " in card["command"] and " --steps 1024 " in card["command"]
    assert card["command"].endswith("--run training_runs/hopper_gail_s1 --out models/hopper/seed1/gail")
    assert str(tmp_path) not in json.dumps(ModelBundle.load(models / "hopper/expert").card)
    assert json.loads((models / "hopper/gail/bundle.json").read_text())["kind"] == "gail"
    assert (models / "hopper/demos.npz").exists() and (runs / "hopper_gail_s1").is_dir()

    assert run_jobs(jobs, models, runs, progress=False) == [], "everything is made: nothing runs again"
    for path in (models / "hopper/seed1/bc").iterdir():
        path.unlink()
    (models / "hopper/seed1/bc").rmdir()
    again = run_jobs(jobs, models, runs, progress=False)
    assert [r["product"] for r in again] == ["hopper/seed1/bc"]


@pytest.mark.timeout(600)
def test_a_sweep_runs_on_the_two_node_cluster_as_on_one_machine(cluster, tmp_path):
    from implant_eval.episode import run_episode
    from implant_eval.sweep import grid, run_sweep

    from implant_core.perturbations import PerturbationConfig

    models = tmp_path / "models"
    for agent, kind in (("gail", "gail"), ("bc", "bc")):
        ModelBundle.random("Hopper", seed=len(agent), kind=kind).save(models / "hopper" / agent)
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    cells = grid(["Hopper"], ["BC", "IMPLANT"], ["motor 0.1"], [0, 1], budget=4, max_steps=20)
    records = run_sweep(cells, tmp_path / "results", models, address=cluster.address, progress=False)
    assert len(records) == 4
    for record in records:
        bundle = ModelBundle.load(models / "hopper" / ("bc" if record["method"] == "BC" else "gail"))
        direct = run_episode(bundle, "policy" if record["method"] == "BC" else "implant",
                             PerturbationConfig("motor", 0.1, seed=record["seed"]), record["seed"], 4, None, 20)
        assert direct.episode_return == record["episode_return"], record["cell_id"]


@pytest.mark.timeout(600)
def test_a_failed_job_is_named_and_the_others_land(cluster, tmp_path):
    from implant_training.configs import BCConfig
    from implant_training.demos import record_demonstrations
    from implant_training.jobs import Job, JobsFailed

    models = tmp_path / "models"
    expert = ModelBundle.random("Hopper", seed=0, kind="expert")
    expert.policy.mean_net.weights[-1] *= 0.1  # calm actions: episodes of a few dozen steps
    (models / "hopper").mkdir(parents=True)
    record_demonstrations(expert, episodes=4, seed=0).save(models / "hopper/demos.npz")
    bc = {"demos": "{models}/hopper/demos.npz", "eval_episodes": 1}
    jobs = [Job("good", [("bc", {**bc, "config": BCConfig(steps=20), "out": "{models}/hopper/bc"})], "hopper/bc",
                ["hopper/demos.npz"]),
            Job("bad", [("bc", {**bc, "config": BCConfig(steps=20, demo_trajectories=99),
                                "out": "{models}/hopper/bc_dropout"})], "hopper/bc_dropout", ["hopper/demos.npz"])]
    with pytest.raises(JobsFailed, match="bad: .*99 trajectories requested") as failure:
        run_jobs(jobs, models, tmp_path / "runs", progress=False)
    assert [r["product"] for r in failure.value.records] == ["hopper/bc"]
    assert ModelBundle.load(models / "hopper/bc").kind == "bc" and not (models / "hopper/bc_dropout").exists()


def test_the_training_options_come_from_the_configurations_and_the_cards_name_the_equivalent_command():
    import dataclasses

    from implant_training.arguments import option, options_of
    from implant_training.cli import build_parser
    from implant_training.configs import BCConfig, ExpertConfig, GailConfig
    from implant_training.stages import command_words

    parser = build_parser()
    subcommands = parser._subparsers._group_actions[0].choices
    for command, config in (("expert", ExpertConfig), ("bc", BCConfig), ("gail", GailConfig), ("pipeline", Budgets)):
        flags = {a.dest: a for a in subcommands[command]._actions}
        for field in options_of(config):  # every field an option, with the field's own default and help
            assert field.name in flags, (command, field.name)
            default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
            assert flags[field.name].default == default and flags[field.name].help.startswith(
                field.metadata["help"]), (command, field.name)
    # A command line reads back into the configuration it shows, and a job's card says that command line.
    args = parser.parse_args(["gail", "--demos", "d.npz", "--run", "r", "--out", "o", "--steps", "5000",
                              "--expert-noise", "0.05", "--target-kl", "0.02", "--trajectories", "2"])
    from implant_training.arguments import from_options

    config = from_options(GailConfig, args)
    assert (config.total_steps, config.expert_noise, config.target_kl, config.demo_trajectories) == (5000, 0.05,
                                                                                                      0.02, 2)
    words = command_words("gail", {"demos": "d.npz", "config": config, "nuisance": "none", "eval_episodes": 10,
                                   "run": "r", "out": "o"})
    assert from_options(GailConfig, parser.parse_args(words)) == config
    expert = from_options(ExpertConfig, parser.parse_args(["expert", "--env", "walker2d", "--net-arch", "64", "64",
                                                           "--out", "x"]))
    assert expert.env == "Walker2d" and expert.net_arch == (64, 64)
    # A stage call naming a setting that is not there fails where the jobs are made, not inside a worker.
    with pytest.raises(TypeError, match="unexpected keyword argument 'stepz'"):
        BCConfig(stepz=10)
    assert option(3, "x").metadata["help"] == "x"
