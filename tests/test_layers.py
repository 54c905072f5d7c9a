"""The packages form layers, one way down, and every ROS package's manifest declares what it imports.

implant_core <- implant_ros <- the node packages and implant_recording <- implant_bringup; training and evaluation
sit on implant_core alone. The test reads every module's imports (function-level ones too) with ``ast``.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODES = ("implant_sim_node", "implant_planner_node", "implant_perturbation_node")
# package -> the project packages it may import
ALLOWED = {
    "implant_core": set(),
    "implant_training": {"implant_core"},
    "implant_eval": {"implant_core"},
    "implant_ros": {"implant_core", "implant_msgs"},
    **{node: {"implant_core", "implant_msgs", "implant_ros"} for node in NODES},
    "implant_recording": {"implant_core", "implant_msgs", "implant_ros"},
    "implant_bringup": {"implant_core", "implant_msgs", "implant_ros", "implant_recording", *NODES},
}
FOLDERS = {"implant_training": ROOT / "training" / "implant_training",
           "implant_eval": ROOT / "evaluation" / "implant_eval"}
ROS_PACKAGES = ["implant_ros", *NODES, "implant_recording", "implant_bringup"]


def _folder(package: str) -> Path:
    return FOLDERS.get(package, ROOT / package / package)


def _imports(package: str) -> dict[str, set[str]]:
    """Top-level module -> the files of ``package`` that import it."""
    found: dict[str, set[str]] = {}
    for path in sorted(_folder(package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], set()).add(path.relative_to(ROOT).as_posix())
    return found


def _is_ros_package(module: str) -> bool:
    return module in ("rclpy", "rosidl_runtime_py", "ament_index_python", "rosgraph_msgs", "builtin_interfaces") \
        or module.endswith(("_msgs", "_srvs", "_interfaces")) or module.startswith("implant_")


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_never_run_up_a_layer(package):
    project = set(ALLOWED) | {"implant_msgs"}
    upward = {module: sorted(files) for module, files in _imports(package).items()
              if module in project and module != package and module not in ALLOWED[package]}
    assert not upward, f"{package} imports packages above or beside it: {upward}"


@pytest.mark.parametrize("package", ROS_PACKAGES)
def test_every_imported_ros_package_is_an_exec_depend_of_the_manifest(package):
    manifest = (ROOT / package / "package.xml").read_text()
    declared = set(re.findall(r"<exec_depend>([^<]+)</exec_depend>", manifest))
    used = {m for m in _imports(package) if _is_ros_package(m) and m not in ("implant_core", package)}
    assert used - declared == set(), f"{package}/package.xml does not declare {sorted(used - declared)}"
    project = {p for p in declared if p.startswith("implant_")}
    assert project <= used | {"implant_msgs"}, f"{package} declares project packages it never imports: " \
                                               f"{sorted(project - used)}"


def test_the_walk_sees_a_function_level_import(tmp_path, monkeypatch):
    module = tmp_path / "implant_ros" / "implant_ros"
    module.mkdir(parents=True)
    (module / "late.py").write_text("def f():\n    from implant_bringup.stack import InProcessStack\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert "implant_bringup" in _imports("implant_ros")
