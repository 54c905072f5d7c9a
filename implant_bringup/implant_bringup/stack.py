"""The whole stack from one run configuration: node parameters, the run monitor, and an in-process form.

``node_parameters`` turns a :class:`RunConfig` into each node's parameters (the launcher writes them to a ROS
parameter file, the in-process stack passes them as overrides). ``RunMonitor`` is the small node that waits
until every node is connected, starts the episodes, follows their progress and tells when they are done; the
launcher runs it in its own process, :class:`InProcessStack` next to the nodes in one executor.

In-process use, e.g. as a pytest fixture in a user's integration tests::

    from implant_bringup.run_config import RunConfig
    from implant_bringup.stack import InProcessStack

    config = RunConfig(method="policy", max_episode_steps=200, record=False)
    with InProcessStack(config) as stack:
        results = stack.run_episodes(1)
    assert results[0].length > 0
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from rclpy.node import Node
from std_srvs.srv import SetBool

from implant_bringup.run_config import RunConfig, run_domain_id, run_metadata
from implant_core.bundle import ModelBundle
from implant_msgs.msg import EpisodeStep, PlannerDiagnostics
from implant_msgs.srv import ResetEpisode
from implant_ros import topics
from implant_ros.qos import LOOP_QOS

NODE_NAMES = {"sim": "implant_sim", "perturbation": "implant_perturbation", "planner": "implant_planner",
              "recorder": "implant_recorder"}


def node_parameters(config: RunConfig) -> dict[str, dict]:
    """Each node's parameters for a resolved run configuration."""
    p = config.perturbation
    parameters = {
        "sim": {"environment": config.environment, "seed": config.seed, "mode": config.mode,
                "real_time_factor": config.real_time_factor, "max_episode_steps": config.max_episode_steps,
                "auto_reset": True, "expect_state_perturbation": config.mode == "lockstep", "start_paused": True},
        "perturbation": {"environment": config.environment, "kind": p.kind, "sigma": float(p.sigma),
                         "threshold": float(p.threshold), "mode": p.mode, "seed": p.seed, "enabled": True,
                         "per_state_transition_noise": config.mode == "realtime"},
        "planner": {"bundle": config.bundle, "environment": config.environment, "method": config.method,
                    "budget": config.budget, "horizon": config.horizon, "gamma": float(config.gamma),
                    "rollout_policy": config.rollout_policy, "seed": config.seed, "threads": config.threads,
                    "deadline_ms": float(config.deadline_ms), "mode": config.mode,
                    "real_time_factor": float(config.real_time_factor), "warm_start": config.warm_start,
                    "latency_compensation": config.latency_compensation,
                    "adaptive_horizon": config.adaptive_horizon, "preempt": config.preempt},
    }
    if config.record:
        parameters["recorder"] = {"output": str(Path(config.output) / "run.mcap"), "compression": config.compression,
                                  "run_metadata": json.dumps(run_metadata(config), default=str)}
    return parameters


def expected_connections(config: RunConfig) -> dict[str, set[str]]:
    """Topic -> the nodes that must subscribe to it before the run starts."""
    expected = {
        "/joint_states": {"implant_planner", "implant_perturbation"},
        "/planner/action": {"implant_perturbation"},
        "/sim/action": {"implant_sim"},
        "/sim/state_perturbation": {"implant_sim"},
    }
    variant = ModelBundle.load(config.bundle).variant.value
    if variant != "plain":
        expected["/perturbation/nuisance"] = {"implant_planner"}
    if config.record:
        for topic in ("/joint_states", "/planner/action", "/sim/action", "/sim/state_perturbation",
                      "/sim/episode_step", "/planner/diagnostics", "/perturbation/applied", "/clock"):
            expected.setdefault(topic, set()).add("implant_recorder")
    return expected


@dataclass
class EpisodeResult:
    episode: int
    seed: int
    episode_return: float
    length: int
    reason: str


class RunMonitor(Node):
    """Starts the run once everything is connected, follows it, and collects the finished episodes."""

    def __init__(self, config: RunConfig, **kwargs) -> None:
        super().__init__("implant_run_monitor", **kwargs)
        self.config = config
        self.expected = expected_connections(config)
        self.first_episode: int | None = None
        self.results: list[EpisodeResult] = []
        self.step = 0
        self.episode_return = 0.0
        self.latencies: list[float] = []
        self.lock = threading.Lock()
        self.create_subscription(EpisodeStep, topics.EPISODE_STEP, self.on_step, LOOP_QOS)
        self.create_subscription(PlannerDiagnostics, topics.PLANNER_DIAGNOSTICS,
                                 lambda m: self.latencies.append(m.planning_time_ms), LOOP_QOS)
        self.reset_client = self.create_client(ResetEpisode, topics.RESET_SERVICE)
        self.pause_client = self.create_client(SetBool, topics.PAUSE_SERVICE)

    # The graph shows a subscription as soon as its node announces it; the publishing node's DDS participant
    # matches it a little later, and messages sent before that are not delivered to it. A connection counts once
    # it has been in the graph this long.
    SETTLE_S = 1.0

    def connected(self) -> bool:
        """True once every expected subscription has been in the graph for SETTLE_S seconds."""
        if self.missing_connections():
            self._connected_since = None
            return False
        if getattr(self, "_connected_since", None) is None:
            self._connected_since = time.monotonic()
        return time.monotonic() - self._connected_since >= self.SETTLE_S

    def missing_connections(self) -> list[str]:
        missing = []
        for topic, nodes in self.expected.items():
            present = {info.node_name for info in self.get_subscriptions_info_by_topic(topic)}
            missing += [f"{node} on {topic}" for node in sorted(nodes - present)]
        if not self.reset_client.service_is_ready():
            missing.append("service sim/reset")
        return missing

    def on_step(self, msg: EpisodeStep) -> None:
        with self.lock:
            if self.first_episode is None or msg.episode < self.first_episode:
                return
            self.step, self.episode_return = msg.step, msg.episode_return
            if msg.terminated or msg.truncated:
                self.results.append(EpisodeResult(msg.episode, msg.seed, msg.episode_return, msg.step, msg.reason))

    @property
    def done(self) -> bool:
        return len(self.results) >= self.config.episodes


class InProcessStack:
    """Simulator, perturbation, planner (and recorder) nodes in one process, spun on background threads.

    Lockstep: one executor for every node (the loop is sequential anyway). Real time: an executor and a thread per
    node, so that a slow callback of one node (a recorder flush, a planner's bookkeeping) never delays the
    simulator's timer; the planner plans on its agent's own thread in either case.

    :param config: the run configuration (resolved on entry).
    :param domain_id: ROS_DOMAIN_ID for the stack's context (default: the config's, else the environment's, else
        derived from the pid).
    """

    def __init__(self, config: RunConfig, domain_id: int | None = None) -> None:
        self.config = config.resolved()
        self.domain_id = domain_id if domain_id is not None else run_domain_id(self.config)
        self.nodes: dict[str, Node] = {}

    def __enter__(self) -> InProcessStack:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        from implant_perturbation_node.perturbation_node import PerturbationNode
        from implant_planner_node.planner_node import PlannerNode
        from implant_recording.recorder import RecorderNode
        from implant_sim_node.sim_node import SimNode

        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        classes = {"sim": SimNode, "perturbation": PerturbationNode, "planner": PlannerNode,
                   "recorder": RecorderNode}
        try:
            for name, values in node_parameters(self.config).items():
                overrides = [Parameter(k, value=v) for k, v in values.items()]
                self.nodes[name] = classes[name](context=self.context, parameter_overrides=overrides)
            self.monitor = RunMonitor(self.config, context=self.context)
        except Exception:
            self._shutdown()
            raise
        groups = [[*self.nodes.values(), self.monitor]] if self.config.mode == "lockstep" else \
            [[node] for node in [*self.nodes.values(), self.monitor]]
        self.executors = []
        for group in groups:
            executor = SingleThreadedExecutor(context=self.context)
            for node in group:
                executor.add_node(node)
            self.executors.append(executor)
        self._stop = threading.Event()
        self.threads = [threading.Thread(target=self._spin, args=(e,), daemon=True, name=f"implant-spin-{i}")
                        for i, e in enumerate(self.executors)]
        for thread in self.threads:
            thread.start()
        return self

    def _spin(self, executor) -> None:
        while not self._stop.is_set() and self.context.ok():
            executor.spin_once(timeout_sec=0.05)

    def wait_connected(self, timeout: float | None = None) -> None:
        deadline = time.monotonic() + (timeout or self.config.startup_timeout_s)
        while not self.monitor.connected():
            if time.monotonic() > deadline:
                raise TimeoutError(f"the stack did not connect: missing {self.monitor.missing_connections()}")
            time.sleep(0.05)

    def run_episodes(self, episodes: int | None = None, timeout: float = 3600.0) -> list[EpisodeResult]:
        """Start from a fresh seeded episode and run ``episodes`` (default: the config's) in lockstep."""
        self.wait_connected()
        self.config.episodes = episodes or self.config.episodes
        self.monitor.config = self.config
        response = _call(self.monitor.reset_client, ResetEpisode.Request(use_seed=True, seed=self.config.seed))
        with self.monitor.lock:
            self.monitor.results.clear()
            self.monitor.first_episode = response.episode
        _call(self.monitor.pause_client, SetBool.Request(data=False))
        deadline = time.monotonic() + timeout
        while not self.monitor.done:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.config.episodes} episodes did not finish in {timeout} s")
            time.sleep(0.02)
        _call(self.monitor.pause_client, SetBool.Request(data=True))
        return list(self.monitor.results[: self.config.episodes])

    def __exit__(self, *exc) -> None:
        self._stop.set()
        for thread in getattr(self, "threads", []):
            thread.join(timeout=10)
        self._shutdown()

    def _shutdown(self) -> None:
        import rclpy

        for node in self.nodes.values():
            node.destroy_node()
        if getattr(self, "monitor", None) is not None:
            self.monitor.destroy_node()
        for executor in getattr(self, "executors", []):
            executor.shutdown()
        if self.context.ok():
            rclpy.shutdown(context=self.context)


def _call(client, request, timeout: float = 30.0):
    """A service call from a thread other than the spinning one."""
    if not client.wait_for_service(timeout_sec=timeout):
        raise TimeoutError(f"service {client.srv_name} is not available")
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    while not future.done():
        if time.monotonic() > deadline:
            raise TimeoutError(f"service {client.srv_name} did not answer")
        time.sleep(0.01)
    return future.result()
