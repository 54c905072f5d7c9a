"""What a new user meets first: the setup on a stock system's pip, console scripts in bin/, a run-time set
without torch, stable-baselines3 or Ray."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_core_without_ros import modules_imported

ROOT = Path(__file__).resolve().parents[1]
# The console scripts the README and docs name, by the profile that installs them.
RUNTIME_SCRIPTS = ["implant-run", "implant-bag", "implant_sim_node", "implant_planner_node",
                   "implant_perturbation_node", "implant_recorder"]
FULL_SCRIPTS = ["implant-train", "implant-eval"]
HEAVY = ("torch", "stable_baselines3", "sb3_contrib", "ray", "gymnasium")
# The pip that a stock system's `python3 -m venv` brings: Debian 12 (3.11), Ubuntu 24.04 (3.12), Debian 13 (3.13).
# pip 23.0.1 does not run on 3.12 (pkgutil.ImpImporter is gone), so each Python gets its own distribution's.
STOCK_PIP = {(3, 11): "23.0.1", (3, 12): "24.0", (3, 13): "25.1.1"}


def _setup(venv: Path, profile: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHON", "_ROS_WHEELS"))}
    return subprocess.run(["bash", str(ROOT / "scripts" / "setup.sh"), profile], env=dict(env, VENV=str(venv)),
                          capture_output=True, text=True, timeout=1500)


def _runs_help(script: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))


@pytest.mark.timeout(1800)
def test_setup_with_a_stock_systems_pip_puts_every_console_script_in_bin(tmp_path):
    """Debian 12's venv brings pip 23.0.1, which installs a setup.py-only package through `setup.py develop`
    (scripts into lib/<pkg>); the setup must give the same .venv as any newer pip."""
    venv = tmp_path / "venv"
    stock = STOCK_PIP[sys.version_info[:2]]
    subprocess.run([str(Path(sys.base_prefix) / "bin" / "python3"), "-m", "venv", str(venv)], check=True, timeout=120)
    pinned = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", f"pip=={stock}"],
                            capture_output=True, text=True, timeout=300)
    assert pinned.returncode == 0, pinned.stderr
    version = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "--version"], capture_output=True, text=True)
    assert version.stdout.startswith(f"pip {stock} ")

    runtime = _setup(venv, "runtime")
    assert runtime.returncode == 0, runtime.stdout + runtime.stderr
    for name in RUNTIME_SCRIPTS:
        assert (venv / "bin" / name).is_file(), f"{name} is not in {venv / 'bin'}"
        result = _runs_help(venv / "bin" / name)
        assert result.returncode == 0 and "usage" in result.stdout.lower(), (name, result.stdout, result.stderr)
    for name in FULL_SCRIPTS:
        assert not (venv / "bin" / name).exists(), f"the run-time set installed {name}"
    slim = subprocess.run([str(venv / "bin" / "python"), "-c",
                           f"import importlib.util as u; print([m for m in {HEAVY!r} if u.find_spec(m)])"],
                          capture_output=True, text=True, timeout=120)
    assert slim.stdout.strip() == "[]", f"the run-time set installed {slim.stdout}"

    full = _setup(venv, "full")
    assert full.returncode == 0, full.stdout + full.stderr
    for name in RUNTIME_SCRIPTS + FULL_SCRIPTS:
        assert (venv / "bin" / name).is_file(), f"{name} is not in {venv / 'bin'}"
    for name in FULL_SCRIPTS:
        result = _runs_help(venv / "bin" / name)
        assert result.returncode == 0 and "usage" in result.stdout.lower(), (name, result.stdout, result.stderr)
    again = _setup(venv, "runtime")  # a full environment holds the run-time one
    assert again.stdout.strip().splitlines() == [f"setup: {venv} is up to date (source .venv/bin/activate)"]


BLOCK_HEAVY = f"""
import sys

class NoHeavy:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {HEAVY!r}:
            raise ImportError(f'{{name}} is blocked in this test')

sys.meta_path.insert(0, NoHeavy())
import importlib, pkgutil
import implant_core, implant_ros, implant_sim_node, implant_planner_node, implant_perturbation_node
import implant_recording, implant_bringup
names = []
for package in (implant_core, implant_ros, implant_sim_node, implant_planner_node, implant_perturbation_node,
                implant_recording, implant_bringup):
    names += [m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + '.')]
names.remove('implant_core.gym_env')  # the Gymnasium wrapper training uses
for name in names:
    importlib.import_module(name)
print('ok', len(names))
"""


def test_nodes_and_launcher_import_without_torch_sb3_or_ray():
    assert modules_imported(BLOCK_HEAVY) >= 30
