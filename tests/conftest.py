"""Shared fixtures: a per-test rclpy context on loopback with a test-unique ROS_DOMAIN_ID, and spin helpers."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

# Before anything creates a ROS context (this file is imported first): no DDS traffic leaves loopback.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

def next_domain_id() -> int:
    """A ROS_DOMAIN_ID that no other test, test session, benchmark or run on this machine uses now."""
    from implant_ros.domain import reserve_domain_id

    return reserve_domain_id()


@pytest.fixture
def ros_context(monkeypatch: pytest.MonkeyPatch) -> Iterator[object]:
    """An initialised rclpy context of its own; shut down after the test even when the test fails."""
    import rclpy
    from rclpy.context import Context

    domain_id = next_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        yield context
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


@pytest.fixture
def executor(ros_context) -> Iterator[object]:
    """A single-threaded executor on the test's context; nodes added to it are destroyed afterwards."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        close_executor(ex)


def close_executor(executor) -> None:
    """Remove and destroy every node of ``executor``, then shut it down."""
    for node in list(executor.get_nodes()):
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown()


def spin_until(executor, condition: Callable[[], bool], timeout: float = 10.0) -> bool:
    """Spin ``executor`` until ``condition()`` holds; False when ``timeout`` seconds pass first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.01)
    return condition()


def call_service(executor, client, request, timeout: float = 10.0):
    """Call a service from a node on ``executor`` and spin until the response arrives."""
    assert client.wait_for_service(timeout_sec=timeout), f"service {client.srv_name} not available"
    future = client.call_async(request)
    assert spin_until(executor, future.done, timeout), f"service {client.srv_name} did not answer"
    return future.result()


@pytest.fixture
def hopper_bundle(tmp_path):
    """A small random Hopper GAIL bundle (policy, reward, value)."""
    from implant_core.bundle import ModelBundle

    return ModelBundle.random("Hopper", seed=7, kind="gail").save(tmp_path / "hopper")


FOXGLOVE = Path(__file__).resolve().parent / "foxglove"


def foxglove_scripts() -> Path:
    """tests/foxglove (Foxglove's readers and WebSocket client: decode.mjs, live.mjs) with its pinned npm packages
    installed (npm ci, once per lock file); the test is skipped where Node.js or npm is absent."""
    import shutil
    import subprocess

    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("Node.js and npm are not installed: Foxglove's readers (npm packages) cannot run")
    stamp = FOXGLOVE / "node_modules" / ".lock-installed"
    lock = (FOXGLOVE / "package-lock.json").read_text()
    if not stamp.is_file() or stamp.read_text() != lock:
        result = subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--ignore-scripts"], cwd=FOXGLOVE,
                                capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, result.stdout + result.stderr
        stamp.write_text(lock)
    return FOXGLOVE
