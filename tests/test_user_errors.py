"""A user's mistakes get one clear line and a non-zero exit, never a traceback, and never cost an earlier run.

Each case is what a newcomer hit following the README and docs (a typo in a bundle path, a broken YAML file, a
demonstrations file that is not one, a method name in another tool's spelling, ...)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from implant_eval.cli import METHOD_ALIASES, canonical
from implant_eval.sweep import METHODS

from implant_bringup.run_config import RunConfig, describe
from implant_core.bundle import BundleError, ModelBundle
from implant_core.planner import Planner, PlannerConfig
from tests.conftest import next_domain_id

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run(*command: str, cwd: Path | None = None, env: dict | None = None, timeout: int = 120):
    result = subprocess.run([str(BIN / command[0]), *command[1:]], capture_output=True, text=True, cwd=cwd,
                            env={**os.environ, **(env or {})}, timeout=timeout)
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    return result


def one_error_line(result, prefix: str) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines and lines[-1].startswith(prefix), result.stderr
    return lines[-1]


@pytest.mark.parametrize("bundle", ["/tmp/no_such_bundle_here", "models/hopper/gal"])
def test_a_bundle_that_is_not_there_is_one_line(tmp_path, bundle):
    result = run("implant-run", "--bundle", bundle, "--output", str(tmp_path / "run"), cwd=REPO)
    assert result.returncode == 2
    assert "does not exist" in one_error_line(result, "implant-run: error: bundle: model bundle")
    assert not (tmp_path / "run").exists(), "refused before anything was written"


def test_a_bundle_without_its_weights_is_one_line(tmp_path):
    folder = ModelBundle.random("Hopper").save(tmp_path / "bundle")
    (folder / "weights.safetensors").unlink()
    result = run("implant-run", "--bundle", str(folder), "--output", str(tmp_path / "run"))
    assert result.returncode == 2 and "weights.safetensors is missing" in one_error_line(result, "implant-run: error:")


def test_a_broken_or_missing_run_configuration_is_one_line(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("environment: Hopper\n  method: [implant\n")
    result = run("implant-run", "--config", str(broken))
    assert result.returncode == 2
    assert "not valid YAML (line 2" in one_error_line(result, f"implant-run: error: {broken}")
    result = run("implant-run", "--config", "no_such_config")
    line = one_error_line(result, "implant-run: error: no run configuration 'no_such_config'")
    assert result.returncode == 2 and "hopper_implant_motor" in line and "config" in line


def test_a_run_never_writes_over_an_earlier_recording(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    earlier = os.urandom(4096)
    (out / "run.mcap").write_bytes(earlier)
    (out / "report").mkdir()
    result = run("implant-run", "--output", str(out), "--steps", "5", "--set", f"domain_id={next_domain_id()}")
    assert result.returncode == 2
    assert "--overwrite" in one_error_line(result, f"implant-run: error: {out} holds a recording")
    assert (out / "run.mcap").read_bytes() == earlier and (out / "report").is_dir()
    assert sorted(p.name for p in out.iterdir()) == ["report", "run.mcap"]


def test_an_invalid_ros_domain_id_from_the_environment_is_refused_not_replaced(tmp_path):
    result = run("implant-run", "--output", str(tmp_path / "run"), env={"ROS_DOMAIN_ID": "171"})
    assert result.returncode == 2
    assert "0-101" in one_error_line(result, "implant-run: error: ROS_DOMAIN_ID=171")


def test_a_node_given_a_missing_params_file_says_so():
    result = run("implant_sim_node", "--ros-args", "--params-file", "/tmp/no_such_params.yaml",
                 env={"ROS_DOMAIN_ID": str(next_domain_id())})
    assert result.returncode == 2
    assert one_error_line(result, "error: --params-file /tmp/no_such_params.yaml: no such file")


def test_training_on_what_is_not_demonstrations_is_one_line(tmp_path):
    result = run("implant-train", "bc", "--demos", str(REPO / "README.md"), "--out", str(tmp_path / "bc"))
    assert result.returncode == 2
    assert "is not a demonstrations file" in one_error_line(result, "implant-train bc: error:")
    result = run("implant-train", "bc", "--demos", str(REPO / "models" / "hopper" / "demos.npz"),
                 "--trajectories", "100000", "--out", str(tmp_path / "bc"))
    assert result.returncode == 2
    assert "100000 trajectories requested" in one_error_line(result, "implant-train bc: error:")
    assert not (tmp_path / "bc").exists()


def test_plotting_a_run_that_is_not_there_fails(tmp_path):
    result = run("implant-train", "plot", str(tmp_path / "nothing"))
    assert result.returncode == 2 and one_error_line(result, "implant-train plot: error: no run directory")
    (tmp_path / "empty").mkdir()
    result = run("implant-train", "plot", str(tmp_path / "empty"))
    assert result.returncode == 2 and "none of the learning-curve files" in result.stderr
    gail_runs = [str(REPO / "models" / "hopper" / run / "gail" / "curves") for run in (".", "seed1", "seed2")]
    result = run("implant-train", "plot", *gail_runs)
    assert result.returncode == 2 and "say where with --out" in one_error_line(result, "implant-train plot: error:")
    result = run("implant-train", "plot", gail_runs[0], str(tmp_path / "empty"), "--out", str(tmp_path / "x.png"))
    assert result.returncode == 2 and "no learning-curve file in common" in result.stderr
    assert not (tmp_path / "x.png").exists()


def test_several_runs_curves_overlaid_in_one_figure(tmp_path, monkeypatch):
    """Hopper's three shipped GAIL runs, one line each in every panel of one PNG."""
    import matplotlib.figure

    from implant_training.plots import CURVES, plot_runs

    runs = [REPO / "models" / "hopper" / run / "gail" / "curves" for run in ("", "seed1", "seed2")]
    result = run("implant-train", "plot", *map(str, runs), "--out", str(tmp_path / "gail.png"))
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp_path / "gail.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = []
    savefig = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig",
                        lambda figure, *args, **kwargs: (saved.append(figure), savefig(figure, *args, **kwargs)))
    plot_runs(runs, tmp_path / "again.png")
    (figure,) = saved
    y_keys = CURVES["learning_curve.csv"][1]
    assert [len(ax.lines) for ax in figure.axes] == [3] * len(y_keys)
    assert [t.get_text() for t in figure.axes[0].get_legend().get_texts()] == ["hopper/gail", "seed1/gail",
                                                                               "seed2/gail"]


def test_evaluation_names_are_checked_before_anything_starts_and_accept_the_other_tools_spelling(tmp_path):
    result = run("implant-eval", "sweep", "--methods", "IMPLANT", "implnt", "--results", str(tmp_path / "r"))
    line = one_error_line(result, "implant-eval sweep: error: unknown methods 'implnt'")
    assert result.returncode == 2 and all(name in line for name in METHODS)
    assert not (tmp_path / "r").exists()
    result = run("implant-eval", "sweep", "--envs", "hoper", "--results", str(tmp_path / "r"))
    assert result.returncode == 2 and "Hopper, HalfCheetah, Walker2d" in result.stderr
    assert canonical(["implant", "gail", "policy", "reward_only", "expert"], list(METHODS), "methods",
                     METHOD_ALIASES) == ["IMPLANT", "GAIL", "GAIL", "GAIL-Reward-Only", "Expert"]
    assert canonical(["hopper", "WALKER2D"], ["Hopper", "Walker2d"], "environments") == ["Hopper", "Walker2d"]


def test_evaluation_without_results_or_bundles_fails_instead_of_writing_nothing(tmp_path):
    result = run("implant-eval", "tables", "--results", str(tmp_path / "nothing"))
    assert result.returncode == 2 and one_error_line(result, "implant-eval tables: error: no results folder")
    assert not (tmp_path / "nothing").exists()
    (tmp_path / "empty").mkdir()
    result = run("implant-eval", "tables", "--results", str(tmp_path / "empty"))
    assert result.returncode == 2 and "holds no cells" in result.stderr
    result = run("implant-eval", "sweep", "--settings", "clean", "--seeds", "0", "--models", str(tmp_path / "empty"),
                 "--results", str(tmp_path / "r"))
    assert result.returncode == 2 and "no bundle for any of the" in one_error_line(result, "implant-eval sweep:")


def test_evaluation_finds_the_shipped_models_from_any_directory(tmp_path):
    from implant_core.bundle import shipped_models_directory

    here = Path.cwd()
    try:
        os.chdir(tmp_path)
        assert shipped_models_directory() == (REPO / "models").resolve()
    finally:
        os.chdir(here)


def test_the_expert_method_refuses_a_bundle_that_is_not_an_experts():
    gail = ModelBundle.load(REPO / "models" / "hopper" / "gail")
    with pytest.raises(BundleError, match="method expert runs an expert bundle, not a gail one"):
        Planner(gail, PlannerConfig(method="expert"))


def test_the_run_header_gives_b_and_h_only_for_planning_methods():
    assert "(B=20, H=50)" in describe(RunConfig(method="implant").resolved())
    assert "B=" not in describe(RunConfig(method="policy").resolved())


def test_bundles_are_readable_by_everyone(tmp_path):
    folder = ModelBundle.random("Hopper").save(tmp_path / "bundle")
    assert {p.name: oct(p.stat().st_mode & 0o777) for p in folder.iterdir()} == {
        "bundle.json": "0o644", "weights.safetensors": "0o644", "card.md": "0o644"}


def test_the_defaults_params_file_can_be_written_anywhere(tmp_path):
    out = tmp_path / "mine.yaml"
    subprocess.run([sys.executable, "-m", "implant_bringup.params", "--out", str(out)], check=True,
                   capture_output=True)
    assert (REPO / "implant_bringup" / "params" / "defaults.yaml").read_text() == out.read_text()


def test_the_report_says_continued_for_an_episode_without_its_own_seed_and_counts_short_videos(tmp_path):
    from implant_recording.report import VIDEO_STEPS, _markdown

    result = {"file": "run.mcap", "run": {}, "episodes": [
        {"episode": 1, "seed": 3, "return": 10.0, "length": 50, "end": "unhealthy"},
        {"episode": 2, "seed": -1, "return": 20.0, "length": 1000, "end": "time_limit"}],
        "videos": {"worst": "worst.gif", "best": "best.gif"}, "video_lengths": {"worst": 50, "best": 1000}}
    text = _markdown(result, tmp_path)
    assert "| 1 | 3 |" in text and "| 2 | continued |" in text and "| -1 |" not in text
    assert "## worst (all 50 steps)" in text and f"## best ({VIDEO_STEPS} last steps)" in text


def test_a_lifecycle_request_by_an_impossible_transition_id_is_refused_and_the_node_stays(ros_context):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    from implant_sim_node.sim_node import SimNode

    node = SimNode(context=ros_context)
    try:
        service = next(s for s in node.services if s.srv_name.endswith("/change_state"))
        for transition in (Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_DEACTIVATE, 99):
            request = ChangeState.Request()
            request.transition.id = transition
            assert service.callback(request, ChangeState.Response()).success is False
        assert node._state_machine.current_state[1] == "unconfigured"
        request = ChangeState.Request()
        request.transition.id = Transition.TRANSITION_CONFIGURE
        assert service.callback(request, ChangeState.Response()).success is True
    finally:
        node.destroy_node()


def test_a_node_refuses_an_integer_beyond_its_range_with_the_range_it_has(ros_context):
    from rclpy.parameter import Parameter

    from implant_sim_node.sim_node import SimNode

    node = SimNode(context=ros_context)
    try:
        result = node.set_parameters([Parameter("seed", value=-5)])[0]
        assert not result.successful and "4611686018427387904" not in result.reason
        assert node.set_parameters([Parameter("seed", value=2**62 + 1)])[0].successful
    finally:
        node.destroy_node()


def test_demonstrations_load_errors_name_the_file(tmp_path):
    from implant_training.demos import Demonstrations

    path = tmp_path / "partial.npz"
    np.savez(path, environment="Hopper", qpos=np.zeros((2, 6)))
    with pytest.raises(ValueError, match=f"{path} is not a demonstrations file.*no 'qvel', 'observations'"):
        Demonstrations.load(path)


def test_a_real_time_summary_says_the_horizon_reached_and_the_misses():
    from implant_recording.report import format_report

    result = {"episodes": [], "injected_noise": {}, "run": {"mode": "realtime", "H": 50},
              "planning": {"methods": ["implant"], "decisions": 100, "deadline_misses": 52,
                           "latency_ms": {"p50": 5.0, "p95": 8.0, "max": 9.0}},
              "timing": {"horizon_reached": {"p50": 1.0, "mean": 1.4, "p95": 3.0, "max": 4.0}}}
    assert "horizon reached: p50 1, mean 1.4 of H=50; 52 of 100 decisions missed their deadline" in \
        format_report(result)
    result["run"]["mode"] = "lockstep"
    assert "horizon reached" not in format_report(result)


def test_implant_run_takes_implant_evals_spellings_of_methods_and_environments():
    config = RunConfig.load(None, ["method=IMPLANT", "environment=hopper"])
    assert (config.method, config.environment) == ("implant", "Hopper")
    assert RunConfig.load(None, ["method=GAIL"]).method == "policy"
    assert RunConfig.load(None, ["method=GAIL-Reward-Only", "environment=WALKER2D"]).method == "reward_only"
    with pytest.raises(ValueError, match=r"method must be one of \['implant', 'policy', 'reward_only', 'expert'\]"):
        RunConfig.load(None, ["method=BC-Dropout"])


def test_one_vocabulary_of_names_across_implant_train_implant_eval_and_the_benchmarks(tmp_path):
    from implant_eval.sweep import setting_key

    from implant_core.envs import canonical_env_name
    from implant_core.perturbations import PerturbationConfig

    assert [canonical_env_name(n) for n in ("hopper", "HALFCHEETAH", "Walker2d")] == ["Hopper", "HalfCheetah",
                                                                                       "Walker2d"]
    # The tables' labels, implant-eval's names and the benchmarks' kind:sigma are one setting each.
    for spelling in ("motor 0.2", "motor:0.2", "Motor_0.2"):
        assert PerturbationConfig.parse(spelling) == PerturbationConfig("motor", 0.2)
        assert setting_key(spelling) == "motor 0.2"
    assert setting_key("state_nuisance (test)") == "state_nuisance" and setting_key("CLEAN") == "clean"
    with pytest.raises(ValueError, match="not one of the sweep's"):
        setting_key("motor 0.3")
    result = run("implant-eval", "sweep", "--settings", "wind 3", "--results", str(tmp_path / "r"))
    assert result.returncode == 2 and "unknown setting 'wind 3'" in one_error_line(result, "implant-eval sweep: error")
    result = run("implant-train", "expert", "--env", "hoper", "--out", str(tmp_path / "e"))
    assert result.returncode == 2 and "Hopper, HalfCheetah, Walker2d" in one_error_line(result, "implant-train")
    assert not (tmp_path / "e").exists()
    for script, argument in (("planner_bench.py", ["--envs", "hoper"]), ("delay_horizon.py", ["--setting", "wind"]),
                             ("run_overhead.py", ["--method", "implnt"]), ("mean_candidate.py", ["--env", "hoper"])):
        result = subprocess.run([sys.executable, str(REPO / "bench" / script), *argument], capture_output=True,
                                text=True, timeout=120)
        assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
        assert one_error_line(result, f"{script}: error: argument {argument[0]}")
    sys.path.insert(0, str(REPO / "bench"))
    try:
        import names
    finally:
        sys.path.remove(str(REPO / "bench"))
    assert [names.method(m) for m in ("IMPLANT", "gail", "GAIL-Reward-Only", "expert")] == [
        "implant", "policy", "reward_only", "expert"]
    assert names.setting("transition:0.005").label == "transition 0.005"
