"""The launcher end to end, a node crash, the in-process stack, and the container files."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from implant_bringup.run_config import RunConfig
from implant_bringup.stack import InProcessStack
from implant_core.bundle import ModelBundle
from implant_recording.reader import BagError, read_recording
from tests.conftest import next_domain_id

ROOT = Path(__file__).resolve().parents[1]
RUN = str(Path(sys.prefix) / "bin" / "implant-run")


@pytest.fixture(scope="module")
def cheetah_bundle(tmp_path_factory):
    return ModelBundle.random("HalfCheetah", seed=2, kind="gail").save(tmp_path_factory.mktemp("b") / "cheetah")


def test_launcher_runs_records_and_reports(tmp_path, cheetah_bundle):
    out = tmp_path / "run"
    result = subprocess.run([RUN, "--env", "HalfCheetah", "--bundle", str(cheetah_bundle), "--steps", "150",
                             "--episodes", "2", "--perturbation", "transition", "--sigma", "0.01", "--set",
                             "budget=2", "--set", "horizon=3", "--set", f"domain_id={next_domain_id()}",
                             "--set", "sim.resend_after=2", "--set", "planner.candidate_markers_period=0",
                             "--output", str(out), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    # The nodes' own parameters reach them through the params file the run writes (whole numbers as floats).
    params = yaml.safe_load((out / "params.yaml").read_text())
    assert params["implant_sim"]["ros__parameters"]["resend_after"] == 2.0
    assert params["implant_planner"]["ros__parameters"]["candidate_markers_period"] == 0.0
    recording = read_recording(out / "run.mcap")
    assert recording.indexed and not recording.damage
    counts = recording.counts()
    for topic in ("/joint_states", "/sim/episode_step", "/sim/action", "/sim/state_perturbation",
                  "/planner/action", "/planner/diagnostics", "/perturbation/applied", "/clock"):
        assert counts[topic] > 0, topic
    assert counts["/planner/diagnostics"] >= 300 and counts["/sim/action"] >= 300
    # Every node reports on /diagnostics (at least once: each says its last word when it is deactivated).
    statuses = {s.name: {kv.key: kv.value for kv in s.values}
                for _, m in recording.decoded("/diagnostics") for s in m.status}
    assert set(statuses) >= {"implant_sim", "implant_planner", "implant_perturbation", "implant_recorder"}
    assert int(statuses["implant_planner"]["decisions"]) >= 300 and "decision_rate_hz" in statuses["implant_planner"]
    assert int(statuses["implant_perturbation"]["forwarded"]) >= 300
    assert int(statuses["implant_recorder"]["messages_written"]) > 0
    assert statuses["implant_recorder"]["messages_dropped"] == "0"
    returns = [float(x) for x in re.findall(r"episode \d+: return (-?[\d.]+) over 150 steps", result.stdout)]
    assert len(returns) == 2
    report = yaml.safe_load((out / "report" / "report.json").read_text())
    # The run ends on its last episode's last step: no step of a third episode in the recording.
    assert [round(e["return"], 1) for e in report["episodes"]] == returns
    assert [e["end"] for e in report["episodes"]] == ["time_limit", "time_limit"]
    assert report["run"]["environment"] == "HalfCheetah" and report["run"]["perturbation_kind"] == "transition"
    assert (out / "report" / "returns.png").exists() and (out / "metadata.yaml").exists()


def test_a_node_that_refuses_its_configure_stops_the_run_naming_it_and_its_reason(tmp_path, cheetah_bundle):
    result = subprocess.run([RUN, "--env", "Hopper", "--bundle", str(cheetah_bundle), "--steps", "20",
                             "--set", f"domain_id={next_domain_id()}", "--output", str(tmp_path / "run"),
                             "--no-progress"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 1
    assert "node implant_planner failed to configure" in result.stderr and "HalfCheetah" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("composition", ["none", "loop"])
def test_a_node_killed_mid_run_fails_the_launcher_naming_it(tmp_path, cheetah_bundle, composition):
    out = tmp_path / "run"
    process = subprocess.Popen([RUN, "--env", "HalfCheetah", "--bundle", str(cheetah_bundle), "--steps", "100000",
                                "--set", "budget=2", "--set", "horizon=20", "--set", f"domain_id={next_domain_id()}",
                                "--set", f"composition={composition}", "--output", str(out), "--no-progress"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and _steps_recorded(out / "run.mcap") < 100:  # well into the run
        time.sleep(0.2)
    pids = yaml.safe_load((out / "pids.yaml").read_text())
    assert sorted(pids) == (["perturbation", "planner", "recorder", "sim"] if composition == "none"
                            else ["loop", "recorder"])
    os.kill(pids["planner" if composition == "none" else "loop"], signal.SIGKILL)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode not in (0, None)
    assert ("node planner exited" if composition == "none" else
            "process loop (nodes sim, perturbation, planner) exited") in stderr
    for pid in pids.values():  # the others were stopped
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    recording = read_recording(out / "run.mcap")
    assert recording.indexed, "the recorder was stopped cleanly and finished its file"


def test_a_node_that_hangs_mid_run_is_noticed_by_its_heartbeat_and_named(tmp_path, cheetah_bundle):
    """A hung process keeps its exit code to itself: the run notices the silence on /diagnostics instead."""
    out = tmp_path / "run"
    process = subprocess.Popen([RUN, "--env", "HalfCheetah", "--bundle", str(cheetah_bundle), "--steps", "100000",
                                "--set", "budget=2", "--set", "horizon=20", "--set", f"domain_id={next_domain_id()}",
                                "--set", "composition=none", "--set", "heartbeat_timeout_s=3", "--output", str(out),
                                "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and _steps_recorded(out / "run.mcap") < 100:  # well into the run
        time.sleep(0.2)
    pids = yaml.safe_load((out / "pids.yaml").read_text())
    os.kill(pids["perturbation"], signal.SIGSTOP)  # hung: alive, answering nothing
    try:
        stdout, stderr = process.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pids["perturbation"], signal.SIGKILL)
    assert process.returncode == 1, stderr[-2000:]
    assert "node implant_perturbation stopped answering: no /diagnostics for 3 s" in stderr
    for pid in pids.values():  # the others were stopped, the hung one killed
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert read_recording(out / "run.mcap").indexed, "the recorder was stopped cleanly and finished its file"


def _steps_recorded(path) -> int:
    """Simulator steps in a recording being written (read up to its last flushed chunk)."""
    if not path.exists():
        return 0
    try:
        return read_recording(path).counts().get("/sim/episode_step", 0)
    except BagError:  # not even a header yet
        return 0


def test_in_process_stack_runs_an_episode(tmp_path):
    bundle = ModelBundle.random("Hopper", seed=1, kind="gail").save(tmp_path / "hopper")
    config = RunConfig(environment="Hopper", method="implant", bundle=str(bundle), budget=3, horizon=4,
                       max_episode_steps=50, output=str(tmp_path / "run"), nodes={"planner": {"mixture_prob": 0.25}})
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        assert stack.nodes["planner"].get_parameter("mixture_prob").value == 0.25
        results = stack.run_episodes(2)
        again = stack.run_episodes(1)
        simulated_steps = stack.nodes["sim"].counters["steps"]
    assert len(results) == 2 and all(0 < r.length <= 50 for r in results)
    assert results[0].seed == 0 and len(again) == 1 and again[0].seed == 0
    recording = read_recording(tmp_path / "run" / "run.mcap")
    steps = [m for _, m in recording.decoded("/sim/episode_step") if m.episode == results[0].episode]
    assert steps[-1].episode_return == results[0].episode_return
    # The simulator holds after each call's last episode: it steps no episode nobody asked for.
    stepped = {m.episode for _, m in recording.decoded("/sim/episode_step") if m.reason != "reset"}
    assert stepped == {r.episode for r in results + again}
    assert simulated_steps == sum(r.length for r in results + again)


def test_bad_run_configuration_is_a_clear_error(tmp_path):
    result = subprocess.run([RUN, "--method", "magic"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "method must be one of" in result.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller: {gain: 3}\n")
    result = subprocess.run([RUN, "--config", str(bad)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "unknown run settings" in result.stderr


def test_compose_brings_the_nodes_up_through_a_run_service_with_the_domain_id_in_one_place():
    """The structure a user relies on; tests/test_container.py builds and runs it for real."""
    text = (ROOT / "docker" / "compose.yaml").read_text()
    compose = yaml.safe_load(text)
    services = compose["services"]
    assert set(services) == {"sim", "perturbation", "planner", "recorder", "bridge", "run"}
    assert services["bridge"]["profiles"] == ["live"]  # the live view only when asked for
    assert sorted(services["run"]["depends_on"]) == ["perturbation", "planner", "recorder", "sim"]
    assert services["run"]["command"][:2] == ["stack", "--attach"]
    for name, service in services.items():
        assert service["environment"]["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        assert service["volumes"] == ["${IMPLANT_RUNS:-runs}:/home/implant/runs"], name
        if name != "run":
            assert service["command"][-2:] == ["-p", "autostart:=false"], "the run service is their manager"
    assert len(re.findall(r"^ +ROS_DOMAIN_ID:", text, re.M)) == 1, "the domain id is set in one place"
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert {".venv", ".git", "runs", "results"} <= set(ignored)
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    assert re.search(r"^ARG BASE=", dockerfile, re.M) and "FROM ${BASE} AS base" in dockerfile
    assert re.search(r"^FROM base AS runtime$", dockerfile, re.M)
    assert re.search(r"^FROM base AS full$", dockerfile, re.M)


def test_entrypoint_starts_a_node_and_the_stack_outside_the_container(tmp_path, cheetah_bundle):
    entrypoint = ROOT / "docker" / "entrypoint.sh"
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()), IMPLANT_VENV=sys.prefix)
    help_text = subprocess.run(["bash", str(entrypoint), "help"], capture_output=True, text=True, env=env)
    assert help_text.returncode == 0 and "stack" in help_text.stdout
    bad = subprocess.run(["bash", str(entrypoint), "teleport"], capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "unknown command" in bad.stderr
    node = subprocess.Popen(["bash", str(entrypoint), "sim", "--ros-args", "-p", "environment:=Walker2d"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            start_new_session=True)
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "Walker2d in lockstep mode" not in line and time.monotonic() < deadline:
            line = node.stdout.readline()
        assert "Walker2d in lockstep mode" in line
    finally:
        os.killpg(node.pid, signal.SIGINT)
        node.wait(timeout=30)
    stack = subprocess.run(["bash", str(entrypoint), "stack", "--env", "HalfCheetah", "--bundle", str(cheetah_bundle),
                            "--method", "policy", "--steps", "50", "--output", str(tmp_path / "run"),
                            "--no-progress"], capture_output=True, text=True, env=env, timeout=300)
    assert stack.returncode == 0, stack.stderr[-2000:]
    assert (tmp_path / "run" / "run.mcap").exists()


@pytest.mark.parametrize("item,named", [
    ("budget=abc", "budget"), ("horizon=[1,2]", "horizon"), ("perturbation=3", "perturbation"),
    ("perturbation.sigma=-1", "perturbation.sigma"), ("real_time_factor=0", "real_time_factor"),
    ("max_episode_steps=0", "max_episode_steps"), ("deadline_ms=-5", "deadline_ms"),
    ("compression=gzip", "compression"), ("gamma=-0.5", "gamma"), ("record=maybe", "record"),
    ("threads=1.5", "threads"), ("seed=-1", "seed"), ("perturbation.kind=3", "perturbation.kind"),
    ("domain_id=500", "domain_id"), ("real_time_factor=.nan", "real_time_factor"),
    ("realtime_priority=100", "realtime_priority"), ("realtime_priority=-2", "realtime_priority"),
    ("composition=all", "composition"), ("composition=false", "composition"),
])
def test_every_run_setting_is_checked_before_anything_starts(item, named):
    with pytest.raises(ValueError, match=rf"^{re.escape(named)} must"):
        RunConfig.load(None, [item])


def test_resolved_settings_are_what_the_run_records():
    from implant_bringup.run_config import run_metadata

    config = RunConfig(mode="realtime").resolved()
    assert config.gamma == 0.99 and config.budget == 20 and config.horizon == 50 and config.threads >= 1
    metadata = run_metadata(config)
    assert metadata["gamma"] == 0.99 and metadata["config"]["threads"] == config.threads
    with pytest.raises(ValueError, match="^episodes must be >= 1"):
        RunConfig(episodes=0).resolved()
    assert config.composition == "none" and RunConfig().resolved().composition == "loop"
    assert RunConfig(mode="realtime", composition="loop").resolved().composition == "loop"


def test_the_run_takes_the_environments_domain_id_unless_one_is_set(monkeypatch):
    from implant_bringup.run_config import run_domain_id

    monkeypatch.setenv("ROS_DOMAIN_ID", "37")
    assert run_domain_id(RunConfig()) == 37
    assert run_domain_id(RunConfig(domain_id=5)) == 5
    from implant_ros.domain import VALID_IDS

    monkeypatch.setenv("ROS_DOMAIN_ID", "150")  # beyond the ports Fast DDS's defaults give: refused, not replaced
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID=150 .* must be an integer in 0-101"):
        run_domain_id(RunConfig())
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert run_domain_id(RunConfig()) in VALID_IDS


def test_attach_runs_twice_on_nodes_started_elsewhere_with_autostart_off(tmp_path, cheetah_bundle):
    """As compose runs it: four node processes wait unconfigured; implant-run --attach sets their parameters,
    brings them up, runs, and brings them down, twice, into two run folders."""
    domain = next_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    nodes = [subprocess.Popen([str(Path(sys.prefix) / "bin" / script), "--ros-args", "-p", "autostart:=false"],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
             for script in ("implant_sim_node", "implant_perturbation_node", "implant_planner_node",
                            "implant_recorder")]
    try:
        outputs = []
        for seed in (1, 2):
            out = tmp_path / f"run{seed}"
            result = subprocess.run([RUN, "--attach", "--env", "HalfCheetah", "--bundle", str(cheetah_bundle),
                                     "--steps", "40", "--seed", str(seed), "--set", "budget=2", "--set", "horizon=3",
                                     "--output", str(out), "--no-progress"], capture_output=True, text=True,
                                    env=env, timeout=300)
            assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
            outputs.append(out)
        for out, seed in zip(outputs, (1, 2)):
            recording = read_recording(out / "run.mcap")
            assert recording.indexed and recording.run_metadata()["seeds"]["episode"] == seed
            assert any(m.step == 40 and m.truncated for _, m in recording.decoded("/sim/episode_step"))
        assert all(node.poll() is None for node in nodes), "the nodes outlive the runs"
    finally:
        for node in nodes:
            os.killpg(node.pid, signal.SIGINT)
        for node in nodes:
            node.wait(timeout=30)


def test_a_run_configuration_is_found_by_path_by_name_or_by_its_former_path(tmp_path):
    from implant_bringup.launcher import resolve_config_path
    from implant_bringup.paths import config_directory

    shipped = config_directory() / "hopper_implant_motor.yaml"
    assert shipped.is_file()
    assert resolve_config_path("hopper_implant_motor") == str(shipped)
    assert resolve_config_path("configs/hopper_implant_motor.yaml") == str(shipped)
    own = tmp_path / "mine.yaml"
    own.write_text("environment: Walker2d\n")
    assert resolve_config_path(str(own)) == str(own)
    assert RunConfig.load(resolve_config_path("hopper_implant_motor")).perturbation.sigma == 0.1


def _as_in_the_foreground() -> None:
    """Ctrl-C (SIGINT) reaches the launcher as it does in a terminal, even where the test itself runs as a
    shell's background job (which ignores SIGINT, and so would every process it starts)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _may_use_fifo(priority: int = 5) -> bool:
    try:
        subprocess.run([sys.executable, "-c", ""], check=True,
                       preexec_fn=lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority)))
        return True
    except (subprocess.SubprocessError, OSError):
        return False


def _threads_scheduling(pid: int) -> set[tuple[int, int]]:
    """(policy, priority) of every thread of ``pid`` still alive when read: a thread that ends between the listing
    and the query (an executor's, DDS's) is not the node's to account for."""
    scheduling = set()
    for tid in (int(t) for t in os.listdir(f"/proc/{pid}/task")):
        try:
            scheduling.add((os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority))
        except ProcessLookupError:
            continue
    assert scheduling, f"no thread of {pid} could be read"
    return scheduling


def test_realtime_priority_puts_every_thread_of_the_loops_nodes_under_sched_fifo(tmp_path, cheetah_bundle):
    if not _may_use_fifo():
        out = tmp_path / "refused"
        result = subprocess.run([RUN, "--mode", "realtime", "--env", "HalfCheetah", "--bundle", str(cheetah_bundle),
                                 "--steps", "20", "--set", "realtime_priority=5", "--output", str(out)],
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 1 and "realtime_priority 5" in result.stderr and "CAP_SYS_NICE" in result.stderr
        pytest.skip("this user may not use SCHED_FIFO: only the refusal is checked")
    out = tmp_path / "run"
    process = subprocess.Popen([RUN, "--mode", "realtime", "--env", "HalfCheetah", "--bundle", str(cheetah_bundle),
                                "--steps", "100000", "--set", "budget=2", "--set", "horizon=3", "--set",
                                "realtime_priority=5", "--set", f"domain_id={next_domain_id()}", "--output", str(out),
                                "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=_as_in_the_foreground)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and _steps_recorded(out / "run.mcap") < 100:  # the planner's agent runs
            time.sleep(0.2)
        pids = yaml.safe_load((out / "pids.yaml").read_text())
        policies = {}
        for role, pid in pids.items():
            scheduling = _threads_scheduling(pid)
            policies[role] = {policy for policy, _ in scheduling}
            if role != "recorder":
                assert {priority for _, priority in scheduling} == {5}, role
        assert policies == {"sim": {os.SCHED_FIFO}, "perturbation": {os.SCHED_FIFO}, "planner": {os.SCHED_FIFO},
                            "recorder": {os.SCHED_OTHER}}, "the loop's nodes, every thread; the recorder batches"
    finally:
        process.send_signal(signal.SIGINT)
        process.communicate(timeout=120)
    assert process.returncode in (0, 130)


def test_realtime_priority_by_default_is_50_where_permitted_and_normal_priority_elsewhere(tmp_path, cheetah_bundle):
    out = tmp_path / "run"
    result = subprocess.run([RUN, "--mode", "realtime", "--env", "HalfCheetah", "--bundle", str(cheetah_bundle),
                             "--steps", "20", "--set", "budget=2", "--set", "horizon=2", "--set",
                             f"domain_id={next_domain_id()}", "--output", str(out), "--no-progress"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    recorded = yaml.safe_load((out / "config.yaml").read_text())["realtime_priority"]
    assert read_recording(out / "run.mcap").run_metadata()["config"]["realtime_priority"] == recorded
    if _may_use_fifo(50):
        assert recorded == 50 and "normal priority" not in result.stderr
    else:
        assert recorded == 0 and "the loop's nodes run at normal priority" in result.stderr


def test_composition_decides_the_processes_and_their_commands(tmp_path):
    from implant_bringup.launcher import Launcher

    roles = ["sim", "perturbation", "planner", "recorder"]
    lockstep = Launcher(RunConfig(output=str(tmp_path)))
    assert lockstep.process_groups(roles) == {"loop": ["sim", "perturbation", "planner"], "recorder": ["recorder"]}
    assert lockstep.process_command("loop", roles[:3])[1:] == ["-m", "implant_bringup.container", "--roles",
                                                               "sim", "perturbation", "planner"]
    assert lockstep.process_command("recorder", ["recorder"])[1:] == ["-m", "implant_recording.recorder"]
    apart = Launcher(RunConfig(composition="none", output=str(tmp_path)))
    assert apart.process_groups(roles) == {role: [role] for role in roles}
    realtime = Launcher(RunConfig(mode="realtime", output=str(tmp_path)))
    assert realtime.process_groups(roles) == {role: [role] for role in roles}
    shared = Launcher(RunConfig(mode="realtime", composition="loop", output=str(tmp_path)))
    assert shared.process_command("loop", roles[:3])[-1] == "--thread-per-node"


def test_realtime_with_composition_loop_gives_each_node_a_thread_and_keeps_the_rate(tmp_path, cheetah_bundle):
    out = tmp_path / "run"
    result = subprocess.run([RUN, "--mode", "realtime", "--env", "HalfCheetah", "--bundle", str(cheetah_bundle),
                             "--steps", "60", "--set", "budget=2", "--set", "horizon=2", "--set", "composition=loop",
                             "--set", "realtime_priority=0", "--set", f"domain_id={next_domain_id()}",
                             "--output", str(out), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert sorted(yaml.safe_load((out / "pids.yaml").read_text())) == ["loop", "recorder"]
    report = yaml.safe_load((out / "report" / "report.json").read_text())
    assert report["episodes"][0]["length"] == 60 and report["episodes"][0]["end"] == "time_limit"
    timing = report["timing"]
    assert timing["steps_with_a_planned_action"] >= 50, timing
    assert timing["achieved_real_time_factor"] > 0.9, timing
