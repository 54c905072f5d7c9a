"""``implant-run``: the whole stack as separate processes from one run configuration.

Starts the simulator, perturbation, planner and recorder nodes as processes (unconfigured; with ``composition:
loop``, the lockstep default, the first three share one), brings them up in order through the run's lifecycle
manager node (configure all, activate all; the simulator last, holding until the run's seeded reset), runs the
requested episodes, then brings them down (the recording finished) and prints the report. A node that refuses its
configure stops the run, named with its reason. A node that crashes or exits stops the others, and the launcher
exits non-zero showing that node's error.
Ctrl-C stops everything cleanly and keeps the recording.

    implant-run                                   # the README's main job (Hopper, IMPLANT, motor noise 0.1)
    implant-run --env Walker2d --method policy --perturbation none --episodes 3
    implant-run --config my_run.yaml --set perturbation.sigma=0.2
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from implant_bringup.container import ROLE_CLASSES
from implant_bringup.lifecycle_manager import LifecycleError
from implant_bringup.run_config import RunConfig, describe, run_domain_id
from implant_bringup.schema import node_specs, params_yaml
from implant_bringup.stack import NODE_NAMES, NodeSilent, node_parameters
from implant_recording.bridge import DEFAULT_PORT

MODULES = {role: module for role, (module, _) in ROLE_CLASSES.items()}  # each node's own ``python -m``


class NodeFailed(RuntimeError):
    """A node of the stack exited before the run was over."""

    def __init__(self, name: str, code: int | None, log_tail: str, roles: list[str] | None = None) -> None:
        self.name, self.code, self.log_tail = name, code, log_tail
        what = f"node {name}" if not roles or roles == [name] else f"process {name} (nodes {', '.join(roles)})"
        super().__init__(f"{what} exited with code {code} before the run finished:\n{log_tail}")


class Launcher:
    """Runs one configuration; :meth:`run` returns the report dict (or raises :class:`NodeFailed`).

    :param attach: the nodes run already (compose services, processes started elsewhere), unconfigured: their
        parameters are set from the configuration over the parameter services, and they are brought up, run and
        brought down (back to unconfigured, ready for the next run) instead of started and stopped.
    """

    def __init__(self, config: RunConfig, progress: bool = True, attach: bool = False) -> None:
        self.config = config.resolved()
        self.output = Path(self.config.output)
        self.domain_id = run_domain_id(self.config)
        self.progress = progress
        self.attach = attach
        self.processes: dict[str, subprocess.Popen] = {}
        self.groups: dict[str, list[str]] = {}  # process name -> the roles of the nodes it runs
        self.logs: dict[str, Path] = {}
        self._checked_at = 0.0
        self._attached = False  # attach: every node's services were seen (from then on, one gone is a failure)

    def claim_output(self, overwrite: bool = False) -> None:
        """Refuse an output folder that holds a recording, unless ``overwrite`` (then its run files go first), so
        that no run, not even one refused at configure, writes over another.

        :raises ValueError: naming the folder and what to do."""
        recording = self.output / "run.mcap"
        if not recording.exists() or not self.config.record:
            return
        if not overwrite:
            raise ValueError(f"{self.output} holds a recording (run.mcap): choose another --output, or pass "
                             f"--overwrite to replace it")
        for name in ("run.mcap", "metadata.yaml", "params.yaml", "config.yaml", "pids.yaml"):
            (self.output / name).unlink(missing_ok=True)
        shutil.rmtree(self.output / "report", ignore_errors=True)

    # ------------------------------------------------------------------ processes
    def environment(self) -> dict[str, str]:
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain_id), PYTHONUNBUFFERED="1")
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        return env

    def start_nodes(self) -> None:
        self.output.mkdir(parents=True, exist_ok=True)
        (self.output / "logs").mkdir(exist_ok=True)
        self.check_realtime_priority()  # resolved before anything records the configuration (the bag's metadata)
        parameters = node_parameters(self.config)
        params_file = self.output / "params.yaml"
        params_file.write_text(run_params_yaml(self.config, parameters))
        (self.output / "config.yaml").write_text(yaml.safe_dump(self.config.to_dict(), sort_keys=False))
        if self.attach:
            return
        self.groups = self.process_groups(list(parameters))
        for name, roles in self.groups.items():
            log_path = self.output / "logs" / f"{name}.log"
            for role in (name, *roles):
                self.logs[role] = log_path
            with log_path.open("w") as log:
                self.processes[name] = subprocess.Popen(
                    [*self.process_command(name, roles), "--ros-args", "--params-file", str(params_file)],
                    stdout=log, stderr=subprocess.STDOUT, env=self.environment(), preexec_fn=self._priority(name))
        (self.output / "pids.yaml").write_text(yaml.safe_dump({n: p.pid for n, p in self.processes.items()}))

    def process_command(self, name: str, roles: list[str]) -> list[str]:
        """The command line (before its ROS arguments) of the process ``name`` that runs the nodes ``roles``."""
        if roles == [name]:
            return [sys.executable, "-m", MODULES[name]]
        command = [sys.executable, "-m", "implant_bringup.container", "--roles", *roles]
        if self.config.mode == "realtime":
            command.append("--thread-per-node")  # the simulator's timer never waits on another node's callback
        return command

    def process_groups(self, roles: list[str]) -> dict[str, list[str]]:
        """The processes to start (name -> the roles of the nodes it runs): with ``composition: loop`` one named
        ``loop`` for the simulator, perturbation and planner nodes, otherwise one per node."""
        loop = [role for role in roles if role in self.LOOP_ROLES]
        if self.config.composition != "loop" or len(loop) < 2:
            return {role: [role] for role in roles}
        return {"loop": loop, **{role: [role] for role in roles if role not in loop}}

    RECORDER_NICENESS = 10

    LOOP_ROLES = ("sim", "perturbation", "planner")

    def _priority(self, name: str):
        """Real time: the recorder yields the CPU to the loop's nodes (its subscriptions buffer what it has not
        written yet, and it catches up when the planner waits), so does the Foxglove bridge, always (a viewer's
        node; what it has not sent waits in its queues), and with ``realtime_priority`` the loop's nodes
        run under SCHED_FIFO (set before exec, so that every thread of the node inherits it: DDS's receive
        threads, the planner's agent); lockstep runs everything alike."""
        if self.config.mode != "realtime":
            return None
        if name == "recorder" and self.config.recorder_yields:
            return lambda: os.nice(self.RECORDER_NICENESS)
        if name == "bridge":
            return lambda: os.nice(self.RECORDER_NICENESS)
        if (name in self.LOOP_ROLES or name == "loop") and self.config.realtime_priority:
            return _fifo(self.config.realtime_priority)
        return None

    AUTOMATIC_PRIORITY = 50  # ros2_control's controller manager asks for the same

    def check_realtime_priority(self) -> None:
        """Resolve ``realtime_priority`` -1 (automatic) to 50 or, where this user may not, to 0 (saying so); 0 in
        lockstep and for attached nodes, which this launcher does not start.

        :raises PermissionError: with what to do, when a priority asked for explicitly is not permitted.
        """
        priority = self.config.realtime_priority
        if self.attach and priority > 0:
            print(f"implant-run: realtime_priority {priority} is not applied: attached nodes were started elsewhere "
                  "and keep their own scheduling (start them under chrt -f)", file=sys.stderr)
        if self.config.mode != "realtime" or not priority or self.attach:
            self.config.realtime_priority = 0
            return
        automatic = priority < 0
        priority = self.AUTOMATIC_PRIORITY if automatic else priority
        try:
            subprocess.run([sys.executable, "-c", ""], preexec_fn=_fifo(priority), check=True)
            self.config.realtime_priority = priority
        except (subprocess.SubprocessError, OSError):
            if automatic:
                self.config.realtime_priority = 0
                print("implant-run: the loop's nodes run at normal priority (SCHED_FIFO is not permitted to this "
                      "user: CAP_SYS_NICE or ulimit -r; set realtime_priority=0 to say so and silence this)",
                      file=sys.stderr)
                return
            raise PermissionError(
                f"realtime_priority {priority}: this user may not run processes under SCHED_FIFO at priority "
                f"{priority} (needs CAP_SYS_NICE, or an rtprio limit of at least {priority}: ulimit -r; in a "
                "container, --cap-add=SYS_NICE); set realtime_priority=0 to run at normal priority") from None

    def check_nodes(self) -> None:
        if self.attach and self._attached and time.monotonic() - self._checked_at > 1.0:
            self._checked_at = time.monotonic()
            for name, client in self.sequence.state_clients.items():
                if not client.service_is_ready():
                    raise NodeFailed(name, None, "its lifecycle services are gone: the node stopped")
        for name, process in self.processes.items():
            code = process.poll()
            if code is not None:
                raise NodeFailed(name, code, self.log_tail(name), self.groups.get(name))

    def log_tail(self, name: str, lines: int = 25) -> str:
        try:
            return "\n".join(self.logs[name].read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop_nodes(self, timeout: float = 15.0) -> None:
        """SIGINT every node (the recorder finishes its file), then kill whatever is left."""
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for process in self.processes.values():
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def configure_error(self, name: str) -> str:
        """What a node's log says about its failed configure (the reason the lifecycle manager reports)."""
        role = next((r for r, n in NODE_NAMES.items() if n == name), name)
        lines = [line for line in self.log_tail(role, 200).splitlines()
                 if "configure failed:" in line and f"[{name}]" in line]  # a process may run several nodes
        return lines[-1].split("configure failed:", 1)[1].strip() if lines else f"see {self.logs.get(role)}"

    # ------------------------------------------------------------------ the run
    def run(self) -> dict:
        """Start the nodes, bring them up, run the episodes, bring them down; returns the report."""
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from implant_bringup.stack import RunMonitor, RunSequence

        print(f"implant-run: {describe(self.config)}\n  output {self.output} (ROS_DOMAIN_ID {self.domain_id})",
              flush=True)
        if self.config.foxglove:
            defaults = {spec.name: spec.default for spec in node_specs()["bridge"]}
            bridge = defaults | node_parameters(self.config)["bridge"]
            wait = "; the episodes start once a client watches" if self.config.wait_for_viewer else ""
            port = bridge["port"] or "<a port the system picks: see logs/bridge.log>"
            print(f"  live view ws://{bridge['host']}:{port} (Foxglove: Open connection -> Foxglove WebSocket){wait}",
                  flush=True)
        os.environ.update(ROS_DOMAIN_ID=str(self.domain_id))
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        context = Context()
        rclpy.init(context=context, domain_id=self.domain_id)
        monitor = RunMonitor(self.config, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(monitor)
        sequence = self.sequence = RunSequence(self.config, monitor, self._idle, explain=self.configure_error)
        interrupted = False
        try:
            self.start_nodes()
            sequence.bring_up(before_configure=self._attach if self.attach else None)
            self._run_episodes(sequence)
            sequence.bring_down()  # the recorder finishes its file at its cleanup
        except KeyboardInterrupt:
            interrupted = True
            print("\nimplant-run: interrupted; stopping the nodes and keeping the recording", flush=True)
        finally:
            sequence.close()
            self.stop_nodes()
            self.executor.shutdown()
            monitor.destroy_node()
            if context.ok():
                rclpy.shutdown(context=context)
        return self._report(monitor, interrupted)

    def _idle(self, seconds: float) -> None:
        """While the nodes work: a node process that ended stops the run; the monitor's executor answers."""
        self.check_nodes()
        self.executor.spin_once(timeout_sec=seconds)

    def _attach(self) -> None:
        """Attach: every running node back to unconfigured (the manager's RESET) if a run left it configured, then
        its parameters from the configuration."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        from implant_msgs.srv import ManageLifecycleNodes

        self._attached = True
        self.sequence.manage(ManageLifecycleNodes.Request.RESET)
        for role, values in node_parameters(self.config).items():
            name = NODE_NAMES[role]
            client = AsyncParameterClient(self.sequence.monitor, name)
            self.sequence.until(client.services_are_ready, 30, f"the parameter services of {name}")
            parameters = [Parameter(k, value=v) for k, v in values.items() if k != "autostart"]
            results = self.sequence.wait(client.set_parameters(parameters), 30, f"the parameters of {name}").results
            refused = [f"{p.name}: {r.reason}" for p, r in zip(parameters, results) if not r.successful]
            if refused:
                raise LifecycleError(name, "take its parameters", "; ".join(refused))

    def _run_episodes(self, sequence) -> None:
        """The run's episodes (RunSequence.run_episodes) with a progress bar: step, return so far, planning time."""
        from tqdm import tqdm

        total = self.config.episodes * self.config.max_episode_steps
        bar = tqdm(total=total, desc="run", unit="step", disable=not self.progress, mininterval=1.0)
        shown = 0

        def progress(monitor) -> None:
            nonlocal shown
            current = sum(r.length for r in monitor.results) + (monitor.step if not monitor.done else 0)
            bar.update(max(0, current - shown))
            shown = max(shown, current)
            bar.set_postfix(episode=min(len(monitor.results) + 1, self.config.episodes),
                            ret=f"{monitor.episode_return:.1f}", plan_ms=f"{monitor.planning_ms:.1f}", refresh=False)

        try:
            sequence.run_episodes(progress=progress)
        finally:
            bar.close()

    def _report(self, monitor, interrupted: bool) -> dict:
        results = [r.__dict__ for r in monitor.results]
        report = {"episodes": results, "output": str(self.output), "interrupted": interrupted}
        with_report = self.config.record and self.config.report and (self.output / "run.mcap").exists()
        if not with_report:
            for r in results:
                print(f"episode {r['episode']}: return {r['episode_return']:.1f} over {r['length']} steps "
                      f"({r['reason']})")
            return report
        from implant_recording.reader import read_recording
        from implant_recording.report import format_report, write_report

        full = write_report(read_recording(self.output / "run.mcap"), self.output / "report")
        print(format_report(full))
        print(f"recording {self.output / 'run.mcap'}; report and plots in {self.output / 'report'}")
        report["report"] = full
        return report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="implant-run", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", help="run configuration YAML: a path, or a name from implant_bringup/config "
                        "(hopper_implant_motor)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a setting, e.g. perturbation.sigma=0.2 (repeatable)")
    parser.add_argument("--env", dest="environment")
    parser.add_argument("--method")
    parser.add_argument("--bundle")
    parser.add_argument("--perturbation", help="none | motor | transition | action_nuisance | state_nuisance")
    parser.add_argument("--sigma", type=float)
    parser.add_argument("--episodes", type=int)
    parser.add_argument("--steps", dest="max_episode_steps", type=int, help="max episode steps")
    parser.add_argument("--mode", help="lockstep | realtime")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--output", help="run folder (default runs/<timestamp>)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the recording an --output folder holds (refused otherwise)")
    parser.add_argument("--foxglove", nargs="?", type=int, const=True, metavar="PORT",
                        help=f"watch the run live in Foxglove: a WebSocket server on 127.0.0.1:PORT (default "
                             f"{DEFAULT_PORT}; another address with --set bridge.host=...); Foxglove: Open connection "
                             "-> Foxglove WebSocket")
    parser.add_argument("--wait-for-viewer", action="store_true",
                        help="with --foxglove: start the episodes once a Foxglove client watches the joint states "
                             "and the robot markers")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--dry-run", action="store_true",
                        help="print every node's parameters for this run as a params file (the one the run would "
                             "write to <output>/params.yaml) and start nothing")
    parser.add_argument("--attach", action="store_true",
                        help="the nodes run already, unconfigured (e.g. compose services started with "
                             "autostart:=false): set their parameters, bring them up, run, bring them down")
    return parser


def run_params_yaml(config: RunConfig, parameters: dict[str, dict] | None = None) -> str:
    """The params file of a resolved run: every parameter of every node it starts, commented with its spec."""
    return params_yaml(parameters if parameters is not None else node_parameters(config), [
        f"implant-run: {describe(config)}",
        "Every node's parameters for this run (their specs' defaults where the run sets nothing); use with",
        "--ros-args --params-file, each node reads its own section."])


def config_from_args(args: argparse.Namespace) -> RunConfig:
    overrides = list(args.set)
    for key in ("environment", "method", "bundle", "episodes", "max_episode_steps", "mode", "seed", "output"):
        if getattr(args, key) is not None:
            overrides.append(f"{key}={getattr(args, key)}")
    if args.perturbation is not None:
        overrides.append(f"perturbation.kind={args.perturbation}")
    if args.sigma is not None:
        overrides.append(f"perturbation.sigma={args.sigma}")
    if args.foxglove is not None:  # bare: the port bridge.port says (8765 unless set)
        overrides += ["foxglove=true"] + ([] if args.foxglove is True else [f"bridge.port={args.foxglove}"])
    if args.wait_for_viewer:
        overrides.append("wait_for_viewer=true")
    return RunConfig.load(resolve_config_path(args.config), overrides)


def resolve_config_path(name: str | None) -> str | None:
    """A run configuration file: a path, or the name of one of implant_bringup's (``hopper_implant_motor``)."""
    if name is None or Path(name).exists():
        return name
    from implant_bringup.paths import config_directory

    base = Path(name).name  # configs/<file>.yaml, the folder of earlier versions, names the same file
    for candidate in (config_directory() / base, config_directory() / f"{base}.yaml"):
        if candidate.is_file():
            return str(candidate)
    names = ", ".join(sorted(p.stem for p in config_directory().glob("*.yaml")))
    raise ValueError(f"no run configuration {name!r}: not a file, and not one of {config_directory()} ({names})")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.dry_run:
        try:
            print(run_params_yaml(config_from_args(args).resolved()), end="")
        except (ValueError, OSError) as error:
            print(f"implant-run: error: {error}", file=sys.stderr)
            return 2
        return 0
    try:
        launcher = Launcher(config_from_args(args), progress=not args.no_progress, attach=args.attach)
        launcher.claim_output(overwrite=args.overwrite)
    except (ValueError, OSError) as error:
        print(f"implant-run: error: {error}", file=sys.stderr)
        return 2
    try:
        report = launcher.run()
    except (NodeFailed, NodeSilent, LifecycleError, PermissionError) as error:
        print(f"implant-run: {error}", file=sys.stderr)
        return 1
    except TimeoutError as error:
        print(f"implant-run: {error}", file=sys.stderr)
        for name in launcher.processes:
            print(f"--- {name} log ---\n{launcher.log_tail(name, 10)}", file=sys.stderr)
        return 1
    return 130 if report["interrupted"] else 0


def _fifo(priority: int):
    """A preexec_fn that puts the child under SCHED_FIFO at ``priority``."""
    return lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


if __name__ == "__main__":
    raise SystemExit(main())
