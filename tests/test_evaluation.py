"""Evaluation: the direct implant_core episode equals a lockstep run through the nodes; a small Ray sweep."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from implant_eval.episode import run_episode
from implant_eval.sweep import grid, run_sweep
from implant_eval.tables import improvement, robustness_plot, robustness_points, write_tables

from implant_bringup.run_config import RunConfig
from implant_bringup.stack import InProcessStack
from implant_core.bundle import ModelBundle
from implant_core.perturbations import PerturbationConfig
from tests.conftest import next_domain_id


@pytest.mark.parametrize("kind,sigma,variant,mode", [
    ("motor", 0.3, "plain", "test"),
    ("transition", 0.01, "plain", "test"),
    ("action_nuisance", 0.0, "action_nuisance", "test"),
    ("state_nuisance", 0.0, "state_nuisance", "train"),
])
def test_direct_episode_equals_the_lockstep_run_through_the_nodes(tmp_path, kind, sigma, variant, mode):
    bundle_path = ModelBundle.random("Hopper", variant=variant, seed=4, kind="gail").save(tmp_path / "b")
    config = RunConfig(environment="Hopper", method="implant", bundle=str(bundle_path), budget=3, horizon=4,
                       max_episode_steps=60, seed=11, record=False, threads=1,
                       perturbation=PerturbationConfig(kind=kind, sigma=sigma, mode=mode, seed=11))
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        through_nodes = stack.run_episodes(1)[0]
    direct = run_episode(ModelBundle.load(bundle_path), "implant", PerturbationConfig(kind, sigma, mode=mode, seed=11),
                         seed=11, budget=3,
                         horizon=4, max_steps=60)
    assert direct.length == through_nodes.length
    assert direct.episode_return == through_nodes.episode_return


@pytest.fixture(scope="module", autouse=True)
def no_ray_left_behind():
    """run_sweep starts a local Ray in this process; its workers would idle beside every later test (and take
    time from the real-time ones): shut it down with this module."""
    yield
    import ray

    if ray.is_initialized():
        ray.shutdown()


@pytest.fixture
def models(tmp_path):
    root = tmp_path / "models" / "hopper"
    for agent, kind in (("gail", "gail"), ("bc", "bc"), ("expert", "expert")):
        ModelBundle.random("Hopper", seed=len(agent), kind=kind).save(root / agent)
    return tmp_path / "models"


def test_small_sweep_on_local_ray_resumes_and_tabulates(models, tmp_path):
    results = tmp_path / "results"
    cells = grid(["Hopper"], ["Expert", "BC", "GAIL", "IMPLANT", "GAIL-Expert-Noise"], ["clean", "motor 0.1"],
                 [0, 1], max_steps=25)
    first = run_sweep(cells, results, models, num_cpus=2, progress=False)
    assert len(first) == 16, "GAIL-Expert-Noise has no bundle here and is skipped"
    files = {p.name: p.stat().st_mtime_ns for p in (results / "cells").glob("*.json")}
    assert len(files) == 16
    (results / "cells" / sorted(files)[0]).unlink()  # as if the sweep had been interrupted before this cell
    second = run_sweep(cells, results, models, num_cpus=2, progress=False)
    assert len(second) == 16
    after = {p.name: p.stat().st_mtime_ns for p in (results / "cells").glob("*.json")}
    assert [n for n in after if after[n] != files.get(n)] == [sorted(files)[0]], "only the missing cell ran again"
    record = json.loads((results / "cells" / sorted(files)[1]).read_text())
    direct = run_episode(ModelBundle.load(models.parent / record["bundle"]),
                         {"Expert": "expert", "BC": "policy", "GAIL": "policy", "IMPLANT": "implant"}[record["method"]],
                         PerturbationConfig("motor", 0.1, seed=record["seed"]) if record["setting"] == "motor 0.1"
                         else PerturbationConfig(), record["seed"],
                         max_steps=25)
    assert direct.episode_return == record["episode_return"]
    path = write_tables(second, results, "test")
    text = path.read_text()
    assert "| IMPLANT |" in text and "paper 3633 ± 50" in text
    assert (results / "results.csv").read_text().count("\n") == 1 + 8
    gain = improvement(second, "Hopper", ["clean"])
    assert gain is not None and gain["ci95"][0] <= gain["improvement"] <= gain["ci95"][1]
    assert robustness_plot(second, "Hopper", results).exists()


def _record(env: str, method: str, setting: str, seed: int, episode_return: float) -> dict:
    return {"environment": env, "method": method, "setting": setting, "seed": seed, "horizon": None,
            "episode_return": episode_return}


def test_improvement_over_several_environments_averages_every_environment_setting_pair():
    results = []
    for seed, jitter in enumerate((-1.0, 0.0, 1.0)):
        results += [_record("Hopper", "IMPLANT", "clean", seed, 1200 + jitter),
                    _record("Hopper", "GAIL", "clean", seed, 1000 + jitter),
                    _record("Hopper", "BC", "clean", seed, 100 + jitter),
                    _record("Walker2d", "IMPLANT", "clean", seed, 900 + jitter),
                    _record("Walker2d", "GAIL", "clean", seed, 1000 + jitter),
                    _record("Walker2d", "Expert", "clean", seed, 5000 + jitter)]
    hopper = improvement(results, "Hopper", ["clean"])["improvement"]
    walker = improvement(results, "Walker2d", ["clean"])["improvement"]
    both = improvement(results, ["Hopper", "Walker2d"], ["clean"])
    assert hopper == pytest.approx(0.2) and walker == pytest.approx(-0.1), "against the best non-expert baseline"
    assert both["improvement"] == pytest.approx((hopper + walker) / 2) and both["settings"] == 2
    assert improvement(results, ["Hopper"], ["motor 0.1"]) is None
    # Beside the ratio, the difference in return, and how near zero the best baseline is (by the expert's return).
    assert both["difference"] == pytest.approx((200 - 100) / 2)
    assert both["smallest_baseline_fraction"] == pytest.approx(1000 / 5000), "Walker2d's; Hopper has no expert"
    assert improvement(results, "Hopper", ["clean"])["smallest_baseline_fraction"] is None
    near_zero = [{**r, "episode_return": r["episode_return"] - 990} if r["method"] == "GAIL" else r for r in results]
    assert improvement(near_zero, "Walker2d", ["clean"])["smallest_baseline_fraction"] == pytest.approx(10 / 5000)


def test_the_robustness_figure_over_training_runs_averages_each_runs_mean(tmp_path):
    """Figure 1 for run 0 (standard errors over evaluation seeds) and over training runs (the mean of each run's
    mean, its 95 % t interval), both normalised by the expert's clean return; runs evaluated once are left out."""
    results = [_record("Hopper", "Expert", "clean", seed, 2000.0) for seed in (0, 1)]
    for run, level in ((0, 1000.0), (1, 1400.0), (2, 600.0)):
        for seed, jitter in ((0, -10.0), (1, 10.0)):
            results += [{**_record("Hopper", "GAIL", setting, seed, level * factor + jitter), "training_seed": run}
                        for setting, factor in (("clean", 1.0), ("motor 0.1", 0.5))]
    results += [_record("Hopper", "IMPLANT", setting, 0, 800.0) for setting in ("clean", "motor 0.1")]
    run0 = robustness_points(results, "Hopper")
    assert [(s, y) for s, y, _ in run0[("motor", "GAIL")]] == [(0.0, 0.5), (0.1, 0.25)]
    assert run0[("motor", "GAIL")][0][2] == pytest.approx(10.0 / np.sqrt(2) / 2000.0)
    assert ("motor", "IMPLANT") in run0 and ("transition", "GAIL") not in run0, "one level is no line"
    over = robustness_points(results, "Hopper", over_training_runs=True)
    assert list(over) == [("motor", "GAIL")], "IMPLANT has run 0 only"
    (clean, mean, half), (_, mean_motor, _) = over[("motor", "GAIL")]
    assert (clean, mean, mean_motor) == (0.0, pytest.approx(0.5), pytest.approx(0.25))
    assert half == pytest.approx(4.303 * 400.0 / np.sqrt(3) / 2000.0)  # t(0.975, 2) · s / √n
    assert robustness_plot(results, "Hopper", tmp_path, over_training_runs=True).name == \
        "robustness_Hopper_over_runs.png"
    import matplotlib.pyplot as plt
    width = plt.imread(robustness_plot(results, "Hopper", tmp_path)).shape[1]
    assert width == 550, "motor noise only (as Ant's grid): one panel of 5 in at 110 dpi, no empty transition panel"
    single = [r for r in results if r.get("training_seed", 0) == 0]
    assert robustness_plot(single, "Hopper", tmp_path, over_training_runs=True) is None
    assert robustness_points(results[2:], "Hopper") == {}, "no expert, nothing to normalise by"


def test_paper_numbers_cover_the_noise_tables_of_every_environment():
    from implant_eval.tables import paper_value

    assert paper_value("motor 0.2", "Walker2d", "IMPLANT") == (2816, 1019)  # Table 8
    assert paper_value("transition 0.01", "HalfCheetah", "GAIL") == (3506, 640)  # Table 7
    assert paper_value("transition 0.005", "Hopper", "GAIL") == (1377, 901)  # Table 6
    assert paper_value("clean", "HalfCheetah", "GAIL-Expert-Noise") == (3481, 635)
    assert paper_value("motor 0.3", "Hopper", "IMPLANT") is None


def test_a_sweep_over_training_seeds_reads_each_runs_bundles_and_the_tables_pool_over_runs(models, tmp_path):
    from implant_eval.cli import main

    # A second training run: other random weights, under models/hopper/seed1/ as the pipeline lays it out.
    for agent, kind in (("gail", "gail"), ("bc", "bc")):
        ModelBundle.random("Hopper", seed=100 + len(agent), kind=kind).save(models / "hopper" / "seed1" / agent)
    cells = grid(["Hopper"], ["Expert", "GAIL", "IMPLANT"], ["clean"], [0, 1], max_steps=20, training_seeds=[0, 1])
    assert sum(c.method == "Expert" for c in cells) == 2, "one expert: its cells are training seed 0's alone"
    assert cells[2].bundle_path(models) == models / "hopper" / "gail" and \
        cells[4].bundle_path(models) == models / "hopper" / "seed1" / "gail"
    results = tmp_path / "results"
    assert main(["sweep", "--envs", "Hopper", "--methods", "Expert", "GAIL", "IMPLANT", "--settings", "clean",
                 "--seeds", "0", "1", "--training-seeds", "0", "1", "--max-steps", "20", "--results", str(results),
                 "--models", str(models), "--num-cpus", "2"]) == 0
    records = [json.loads(p.read_text()) for p in sorted((results / "cells").glob("*.json"))]
    assert len(records) == 10
    for r in records:
        assert r["bundle"].startswith("models/hopper/seed1/") == bool(r["training_seed"]), r["bundle"]
    gail = {r["training_seed"]: r["episode_return"] for r in records if r["method"] == "GAIL" and r["seed"] == 0}
    assert gail[0] != gail[1], "the two training runs' policies differ"
    assert main(["tables", "--results", str(results)]) == 0
    assert "over training runs" in (results / "summary.md").read_text()
    assert "2 runs × 2" in (results / "training_seeds.md").read_text()
    headline = json.loads((results / "improvement.json").read_text())["Hopper"]
    assert headline["over_training_seeds"]["clean"]["settings"] == 1
    assert set(headline) == {"clean", "perturbed", "motor_and_transition", "over_training_seeds"}
    # The per-evaluation-seed view keeps to the shipped bundles (training seed 0).
    assert "(n=2)" in (results / "results.md").read_text()


def test_training_run_means_and_their_95_percent_interval():
    from implant_eval.tables import aggregate, improvement_over_training_seeds, mean_interval, training_seed_table

    results = []
    for run, implant in ((0, 1200.0), (1, 1210.0), (2, 1190.0)):
        for seed, jitter in enumerate((-5.0, 5.0)):
            results += [{**_record("Hopper", "IMPLANT", "clean", seed, implant + jitter), "training_seed": run},
                        {**_record("Hopper", "GAIL", "clean", seed, 1000 + jitter), "training_seed": run}]
    mean, half = mean_interval([1200.0, 1210.0, 1190.0])
    assert mean == pytest.approx(1200.0) and half == pytest.approx(4.303 * 10.0 / 3 ** 0.5)
    table = training_seed_table(results, "Hopper")
    assert "**1200 ± 25** [1200, 1210, 1190; 3 runs × 2]" in table and "1000 ± 0 [1000, 1000, 1000" in table
    gain = improvement_over_training_seeds(results, "Hopper", ["clean"])
    assert gain["per_training_seed"] == pytest.approx({0: 0.2, 1: 0.21, 2: 0.19})
    assert gain["improvement"] == pytest.approx(0.2) and gain["ci95"][0] < 0.2 < gain["ci95"][1]
    # A setting whose sweep has two of the three runs so far stays out, instead of narrowing every figure to two.
    partial = [{**_record("Hopper", method, "motor 0.2", 0, value), "training_seed": run}
               for run in (0, 1) for method, value in (("IMPLANT", 900.0), ("GAIL", 1000.0))]
    gain = improvement_over_training_seeds(results + partial, "Hopper", ["clean", "motor 0.2"])
    assert gain["per_training_seed"] == pytest.approx({0: 0.2, 1: 0.21, 2: 0.19}) and gain["settings"] == 1
    assert aggregate(results)[("Hopper", "clean", "IMPLANT", None)] == [1195.0, 1205.0], "training seed 0 alone"


def test_the_horizon_study_over_training_runs(tmp_path):
    from implant_eval.cli import main
    from implant_eval.tables import horizon_plot, horizon_table

    one_run, three_runs = [], []
    for horizon, base in ((0, 1000.0), (10, 1500.0)):
        for seed, jitter in enumerate((-10.0, 10.0)):
            cell = {**_record("Hopper", "IMPLANT", "clean", seed, base + jitter), "horizon": horizon}
            one_run.append({**cell, "training_seed": 0})
            three_runs += [{**cell, "episode_return": base + jitter + 30.0 * run, "training_seed": run}
                           for run in (0, 1, 2)]
    # One training run: over evaluation seeds (standard error); several: each run's mean, the t interval over them.
    assert "| clean | 1000 ± 7 (n=2) | 1500 ± 7 (n=2) |" in horizon_table(one_run, "Hopper")
    table = horizon_table(three_runs, "Hopper")
    assert "| setting | H = 0 | H = 10 |" in table
    assert f"1030 ± {4.303 * 30 / 3 ** 0.5:.0f} [1000, 1030, 1060; 3 runs × 2]" in table, table
    assert horizon_table(three_runs, "Walker2d") == ""
    assert horizon_plot(three_runs, "Hopper", tmp_path).exists()
    results = tmp_path / "results"
    (results / "cells").mkdir(parents=True)
    for i, record in enumerate(three_runs):
        (results / "cells" / f"{i}.json").write_text(json.dumps(record))
    assert main(["tables", "--results", str(results)]) == 0
    assert "[1500, 1530, 1560; 3 runs × 2]" in (results / "horizon.md").read_text()
    assert "Hopper: the horizon study" in (results / "summary.md").read_text()


def _expert(models, environment, steps, card_return, curve):
    bundle = ModelBundle.random(environment, seed=1, kind="expert")
    bundle.card = {"algorithm": "TQC (sb3-contrib)", "steps": steps, "training_wall_time_s": 9999,
                   "evaluation": {"return_mean": card_return, "seeds": "100..109"}}
    folder = bundle.save(models / environment.lower() / "expert")
    (folder / "curves").mkdir()
    (folder / "curves" / "eval.csv").write_text(
        "step,return_mean,return_std,wall_time_s\n" + "".join(f"{s},{r},0,{w}\n" for s, r, w in curve))


def _fresh(environment, returns, method="Expert"):
    """Fresh-seed cells; an episode under 3000 is one that fell (ended by the termination rule)."""
    return [{"environment": environment, "method": method, "setting": "clean", "seed": 7000 + i,
             "training_seed": 0, "episode_return": value, "reason": "unhealthy" if value < 3000 else "time_limit"}
            for i, value in enumerate(returns)]


def test_experts_report_says_which_expert_meets_the_papers_target(tmp_path, capsys):
    from implant_eval.cli import main
    from implant_eval.experts import expert_status, experts_table

    models = tmp_path / "models"
    # A resumed run logs a step twice: the later line counts.
    _expert(models, "Walker2d", 200_000, 4500, [(10_000, 30, 60), (200_000, 4400, 1200), (200_000, 4500, 1260),
                                                (250_000, 4000, 1500)])
    _expert(models, "Hopper", 300_000, 3450, [(10_000, 20, 60), (300_000, 3450, 1800)])
    _expert(models, "HalfCheetah", 100_000, 5000, [(100_000, 5000, 600)])
    # Hopper: 0.95 × 3570 = 3391.5 is reached by the mean, and no episode is under half of it.
    # Walker2d: the mean (4525) is above 0.95 × 4585 = 4355.75 and its lowest episode (2200) is above half the
    # target, but under half the mean (2262.5). HalfCheetah: below the target; a GAIL cell is not the expert's.
    fresh = (_fresh("Hopper", [3400, 3420, 3440]) + _fresh("Walker2d", [5300, 5300, 5300, 2200])
             + _fresh("HalfCheetah", [5000, 5100]) + _fresh("Hopper", [10.0], method="GAIL"))
    rows = expert_status(models, fresh)
    assert [r["environment"] for r in rows] == ["Hopper", "HalfCheetah", "Walker2d"]
    hopper, halfcheetah, walker = rows
    assert hopper["fresh_mean"] == pytest.approx(3420.0)
    assert hopper["fraction_of_paper"] == pytest.approx(3420 / 3570)
    assert hopper["meets_target"] is True
    assert walker["fresh_mean"] == pytest.approx(4525.0)
    assert walker["fresh_mean"] > walker["target"]
    assert walker["fresh_min"] > 0.5 * walker["target"]
    assert walker["meets_target"] is False and walker["fresh_falls"] == 1 and hopper["fresh_falls"] == 0
    assert walker["curve"][1] == (200_000, 4500.0, 1260.0) and walker["wall_time_to_checkpoint_s"] == 1260.0
    assert halfcheetah["meets_target"] is False and halfcheetah["fresh_mean"] == pytest.approx(5050.0)
    # Ant: no paper's number, no target; its task file's published return of the expert's algorithm instead.
    _expert(models, "Ant", 300_000, 800, [(300_000, 800, 3000)])
    ant = expert_status(models, _fresh("Ant", [700.0, 900.0]))[-1]
    assert ant["environment"] == "Ant" and "target" not in ant and "meets_target" not in ant
    assert ant["reference"]["algorithm"] == "TQC" and ant["fraction_of_reference"] == pytest.approx(800 / 3339)
    assert "| none (TQC 3339: rl-baselines3-zoo benchmark.md, Ant-v3, 1M steps, one run each) | ? | 24 % of " \
           "TQC's | ? |" in experts_table([ant])
    shutil.rmtree(models / "ant")

    results, out = tmp_path / "fresh", tmp_path / "out"
    (results / "cells").mkdir(parents=True)
    for i, cell in enumerate(fresh):
        (results / "cells" / f"{i}.json").write_text(json.dumps(cell))
    assert main(["experts", "--models", str(models), "--fresh", str(results), "--out", str(out)]) == 0
    text = (out / "experts.md").read_text()
    assert ("| Hopper | TQC (sb3-contrib) | 300k (of 300k) | 30 min | 3450 (100..109) | 3420 (3400; 7000–7002) | "
            "0 of 3 | 3570 | 3392 | 96 % | yes |") in text
    assert "| 4525 (2200; 7000–7003) | 1 of 4 |" in text
    assert "| Walker2d | TQC (sb3-contrib) | 200k (of 250k) | 21 min |" in text
    assert text.count("| no |") == 2
    assert [r["environment"] for r in json.loads((out / "experts.json").read_text())] == [
        "Hopper", "HalfCheetah", "Walker2d"]
    assert (out / "experts.png").exists()
    # A results folder without Expert cells is an error, not a table of "not evaluated"; no folder at all too.
    (tmp_path / "gail_only" / "cells").mkdir(parents=True)
    (tmp_path / "gail_only" / "cells" / "gail.json").write_text(json.dumps(_fresh("Hopper", [10.0], method="GAIL")[0]))
    for fresh_folder, message in (("gail_only", "no clean Expert cells"), ("empty", "no results folder")):
        assert main(["experts", "--models", str(models), "--fresh", str(tmp_path / fresh_folder), "--out",
                     str(out)]) == 2
        assert message in capsys.readouterr().err
