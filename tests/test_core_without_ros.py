"""implant_core is ROS-free: it imports and works in a process where rclpy cannot be imported."""

import subprocess
import sys

BLOCK_ROS = """
import sys

class NoRos:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rclpy', 'implant_msgs', 'rosidl_runtime_py', 'std_msgs', 'sensor_msgs'):
            raise ImportError(f'{name} is blocked in this test')

sys.meta_path.insert(0, NoRos())
import pkgutil, importlib, implant_core
modules = [m.name for m in pkgutil.walk_packages(implant_core.__path__, 'implant_core.')]
for name in modules:
    importlib.import_module(name)
from implant_core.envs import Simulation
sim = Simulation('Hopper', seed=0)
sim.reset()
sim.step([0.0, 0.0, 0.0])
try:
    import rclpy
except ImportError:
    print('ok', len(modules))
"""


def modules_imported(script: str) -> int:
    """Run ``script`` in a fresh interpreter; it prints ``ok <modules imported>`` when every import worked."""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("ok"), result.stdout
    return int(result.stdout.split()[1])


def test_implant_core_imports_and_runs_without_rclpy():
    assert modules_imported(BLOCK_ROS) >= 3
