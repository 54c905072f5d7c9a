"""One parameter schema (#27): every node parameter is reachable from a run, checked by its node's spec alone, and
shown by ``implant-run --dry-run``; a parameter added to a spec needs no other change."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from implant_bringup import launcher
from implant_bringup.run_config import RunConfig
from implant_bringup.schema import NODE_NAMES, SET_BY_RUN, node_specs, run_setting_of
from implant_core.bundle import shipped_bundle_path, shipped_models_directory
from implant_ros.managed import ParameterSpec

RUN = str(Path(sys.prefix) / "bin" / "implant-run")


def dry_run(capsys, *arguments: str) -> tuple[int, dict, str]:
    code = launcher.main(["--dry-run", "--output", "/tmp/implant-dry-run-unused", *arguments])
    captured = capsys.readouterr()
    return code, (yaml.safe_load(captured.out) if code == 0 else {}), captured.err


def a_valid_value(role: str, spec: ParameterSpec):
    """A value the spec accepts, other than its default where there is one."""
    if spec.name == "bundle":
        return str(shipped_bundle_path(shipped_models_directory(), "Hopper", "gail"))
    if spec.choices:
        return spec.choices[-1] if spec.choices[-1] != spec.default else spec.choices[0]
    if isinstance(spec.default, bool):
        return not spec.default
    if isinstance(spec.default, (int, float)):
        low = spec.low if spec.low is not None else spec.default
        value = type(spec.default)(low + 1 if spec.high is None else (low + spec.high) / 2)
        return value if value != spec.default else type(spec.default)(low)
    return spec.default


def test_every_parameter_of_every_node_is_settable_from_a_run_and_shown_by_dry_run(capsys):
    refused = []
    for role, specs in node_specs().items():
        for spec in specs:
            value = a_valid_value(role, spec)
            if spec.name == "environment" and role == "planner":
                value = "Walker2d"  # '' (the bundle's) is the planner's alone; the run names its environment
            with_bridge = ["--foxglove"] if role == "bridge" else []  # a run serves a live view when asked
            code, params, err = dry_run(capsys, *with_bridge, "--set",
                                        f"{role}.{spec.name}={yaml.safe_dump(value).strip()}".replace("\n...", ""))
            if (role, spec.name) in SET_BY_RUN or ("*", spec.name) in SET_BY_RUN:
                assert code == 2 and f"{role}.{spec.name} is set by the run" in err, (role, spec.name, err)
                refused.append(f"{role}.{spec.name}")
                continue
            assert code == 0, (role, spec.name, value, err)
            shown = params[NODE_NAMES[role]]["ros__parameters"][spec.name]
            assert shown == value, (role, spec.name, value, shown)
    # What the run keeps for itself is a short list, each with its reason.
    assert sorted(refused) == sorted(["sim.autostart", "perturbation.autostart", "planner.autostart",
                                      "recorder.autostart", "bridge.autostart", "sim.auto_reset", "sim.start_on_reset",
                                          "recorder.output",
                                      "recorder.run_metadata"])


def test_a_run_level_setting_and_the_node_parameter_it_sets_are_one_value(capsys):
    code, params, _ = dry_run(capsys, "--set", "planner.budget=7", "--set", "sim.seed=3")
    assert code == 0 and params["implant_planner"]["ros__parameters"]["budget"] == 7
    assert params["implant_sim"]["ros__parameters"]["seed"] == 3 == params["implant_planner"]["ros__parameters"]["seed"]
    config = RunConfig.load(None, ["planner.budget=7"])
    assert config.budget == 7 and config.nodes == {} and run_setting_of("planner", "budget") == "budget"


def test_out_of_range_and_unknown_node_parameters_are_refused_with_the_name_and_range(capsys):
    for item, message in [
        ("planner.mixture_prob=3", "planner.mixture_prob must be in [0, 1], got 3"),
        ("planner.deadline_fraction=0", "planner.deadline_fraction must be in [0.01, 1], got 0"),
        ("planner.deadline_fallback=guess", "planner.deadline_fallback: 'guess' is not one of ['policy_mean', "
                                            "'best_so_far']"),
        ("sim.resend_after=soon", "sim.resend_after must be a number, got 'soon'"),
        ("recorder.flush_period=0", "recorder.flush_period must be >= 0.01, got 0"),
        ("planner.mixture=0.3", "unknown parameter planner.mixture; the planner's parameters: bundle,"),
        ("controller.gain=1", "unknown run settings ['controller']"),
        ("sim=3", "sim must be a mapping of the simulator's parameters, got 3"),
        ("real_time_factor=0", "real_time_factor must be in [0.001, 1000], got 0"),
    ]:
        code, _, err = dry_run(capsys, "--set", item)
        assert code == 2 and err.startswith(f"implant-run: error: {message}"), (item, err)


def test_role_sections_of_a_run_configuration_file(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("environment: Walker2d\nplanner:\n  mixture_prob: 0.3\n  budget: 5\nsim:\n  resend_after: 2\n"
                    "perturbation:\n  kind: motor\n  sigma: 0.2\n  per_state_transition_noise: true\n")
    config = RunConfig.load(path)
    assert (config.environment, config.budget, config.perturbation.sigma) == ("Walker2d", 5, 0.2)
    assert config.nodes == {"planner": {"mixture_prob": 0.3}, "sim": {"resend_after": 2},
                            "perturbation": {"per_state_transition_noise": True}}
    # A setting given twice in one file, differently, is one too many.
    path.write_text("budget: 4\nplanner:\n  budget: 5\n")
    with pytest.raises(ValueError, match=r"budget: 4 and planner.budget: 5 say different things"):
        RunConfig.load(path)
    # The command line overrides the file, node parameters as any other setting.
    path.write_text("planner:\n  mixture_prob: 0.3\n")
    assert RunConfig.load(path, ["planner.mixture_prob=0.6"]).nodes["planner"]["mixture_prob"] == 0.6
    # A configuration as to_dict writes it (a run's config.yaml) reads back the same.
    assert RunConfig.from_dict(config.to_dict()) == config


def test_a_parameter_added_to_a_spec_reaches_set_config_files_and_dry_run_with_no_other_change(capsys, tmp_path,
                                                                                             monkeypatch):
    from implant_planner_node import planner_node

    added = ParameterSpec("test_gain", 1.5, "a parameter this test adds", low=0.0, high=2.0)
    monkeypatch.setattr(planner_node, "PARAMETERS", [*planner_node.PARAMETERS, added])
    code, params, _ = dry_run(capsys)
    assert code == 0 and params["implant_planner"]["ros__parameters"]["test_gain"] == 1.5
    code, params, _ = dry_run(capsys, "--set", "planner.test_gain=1.75")
    assert code == 0 and params["implant_planner"]["ros__parameters"]["test_gain"] == 1.75
    code, _, err = dry_run(capsys, "--set", "planner.test_gain=3")
    assert code == 2 and "planner.test_gain must be in [0, 2], got 3" in err
    (tmp_path / "c.yaml").write_text("planner:\n  test_gain: 0.5\n")
    code, params, _ = dry_run(capsys, "--config", str(tmp_path / "c.yaml"))
    assert code == 0 and params["implant_planner"]["ros__parameters"]["test_gain"] == 0.5
    from implant_bringup.params import defaults_yaml

    assert "    test_gain: 1.5  # a parameter this test adds (>= 0, <= 2)" in defaults_yaml()


def test_dry_run_starts_nothing_and_its_output_is_a_params_file_the_nodes_read(tmp_path):
    out = tmp_path / "run"
    result = subprocess.run([RUN, "--dry-run", "--output", str(out), "--set", "planner.mixture_prob=0.3",
                             "--foxglove", "9000"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert not out.exists()
    params = yaml.safe_load(result.stdout)
    assert set(params) == {"implant_sim", "implant_perturbation", "implant_planner", "implant_recorder",
                           "implant_foxglove_bridge"}
    assert params["implant_foxglove_bridge"]["ros__parameters"]["port"] == 9000
    assert params["implant_recorder"]["ros__parameters"]["output"] == str(out / "run.mcap")
    # Every parameter of every node, each of the type its spec declares (what ROS checks when a node reads it).
    for role, specs in node_specs().items():
        section = params[NODE_NAMES[role]]["ros__parameters"]
        assert list(section) == [spec.name for spec in specs]
        for spec in specs:
            assert type(section[spec.name]) is type(spec.default), (role, spec.name)
    params_file = tmp_path / "params.yaml"
    params_file.write_text(result.stdout)
    from rclpy.parameter import parameter_dict_from_yaml_file

    loaded = parameter_dict_from_yaml_file(str(params_file), target_nodes=["implant_planner"])
    assert loaded["mixture_prob"].value.double_value == 0.3
