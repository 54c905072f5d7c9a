"""The repository builds the way users build it: colcon over ros2_ws, and an idempotent `make setup`."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
ROS_PACKAGES = ["implant_msgs", "implant_ros", "implant_sim_node", "implant_planner_node", "implant_perturbation_node",
                "implant_recording", "implant_bringup"]


def test_ros2_ws_links_every_ros_package():
    src = ROOT / "ros2_ws" / "src"
    assert sorted(p.name for p in src.iterdir()) == sorted(ROS_PACKAGES)
    for name in ROS_PACKAGES:
        assert (src / name / "package.xml").resolve() == (ROOT / name / "package.xml").resolve()


@pytest.mark.timeout(900)
def test_colcon_builds_every_package(tmp_path):
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV),
               PATH=f"{VENV / 'bin'}:{os.environ['PATH']}")
    result = subprocess.run(
        [str(VENV / "bin" / "colcon"), "--log-base", str(tmp_path / "log"), "build",
         "--base-paths", str(ROOT / "ros2_ws" / "src"), "--build-base", str(tmp_path / "build"),
         "--install-base", str(tmp_path / "install"), "--cmake-args", "-DBUILD_TESTING=OFF"],
        env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert f"Summary: {len(ROS_PACKAGES)} packages finished" in result.stdout
    install = tmp_path / "install"
    for name in ROS_PACKAGES:
        assert (install / name / "share" / name / "package.xml").exists(), name
    for node in ["implant_sim_node", "implant_planner_node", "implant_perturbation_node"]:
        assert (install / node / "lib" / node / node).exists(), f"console entry point of {node}"
    # The bringup's installed data: what implant-run finds through the ament index after a colcon install.
    share = install / "implant_bringup" / "share" / "implant_bringup"
    assert (share / "models" / "hopper" / "gail" / "bundle.json").is_file()
    assert (share / "config" / "hopper_implant_motor.yaml").is_file()
    assert (share / "params" / "defaults.yaml").is_file()
    assert (install / "implant_bringup" / "lib" / "implant_bringup" / "implant-run").exists()
    # The generated interfaces import from the install tree (as after `source install/setup.bash`).
    msgs = install / "implant_msgs"
    site = msgs / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    run_env = dict(env, PYTHONPATH=str(site),
                   LD_LIBRARY_PATH=str(msgs / "lib"))
    # Let the child run the ROS wheels' bootstrap itself: it adds their library folders to LD_LIBRARY_PATH.
    run_env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    check = subprocess.run(
        [sys.executable, "-c", "import implant_msgs.msg as m, rclpy.serialization as s; "
         "print(m.__file__); s.serialize_message(m.PlannerDiagnostics(budget=3))"],
        env=run_env, capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr
    assert str(msgs) in check.stdout


def test_setup_is_idempotent_and_fast_when_nothing_changed():
    start = time.monotonic()
    result = subprocess.run(["bash", str(ROOT / "scripts" / "setup.sh")], capture_output=True, text=True,
                            timeout=600, env=dict(os.environ, VENV=str(VENV)))
    elapsed = time.monotonic() - start
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines() == [f"setup: {VENV} is up to date (source .venv/bin/activate)"]
    assert elapsed < 30, f"a no-op setup took {elapsed:.1f} s"
