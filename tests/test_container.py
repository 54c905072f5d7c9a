"""The images are built and run for real: scripts/container-check.sh (both targets, the main job in the runtime
image, a compose stack to the end, a node killed mid-run, the recordings read on the host).

It needs a container engine and takes minutes, so it runs where IMPLANT_CONTAINER_CHECK=1 (.ci/run sets it when
podman or docker is installed); IMPLANT_CONTAINER_CHECK_ARGS passes options (``--local-base`` where no image
registry is reachable)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(3000)
@pytest.mark.skipif(os.environ.get("IMPLANT_CONTAINER_CHECK") != "1",
                    reason="set IMPLANT_CONTAINER_CHECK=1 to build and run the images (minutes; podman or docker)")
def test_the_images_build_and_the_stack_runs_in_them(tmp_path):
    if not (shutil.which("podman") or shutil.which("docker")):
        pytest.skip("no container engine (podman or docker) on this machine")
    args = os.environ.get("IMPLANT_CONTAINER_CHECK_ARGS", "").split()
    env = dict(os.environ, WORK=str(tmp_path), STEPS=os.environ.get("IMPLANT_CONTAINER_CHECK_STEPS", "200"))
    result = subprocess.run(["bash", str(ROOT / "scripts" / "container-check.sh"), *args], cwd=ROOT, env=env,
                            capture_output=True, text=True, timeout=2900)
    print(result.stdout[-6000:])
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    assert "container-check: ok" in result.stdout
    sizes = dict(re.findall(r"image localhost/implant:(\w+)\s+(\d+) MB", result.stdout))
    assert set(sizes) == {"runtime", "full"} and int(sizes["runtime"]) < int(sizes["full"])
    assert result.stdout.count("host: episode 1: return") == 2, "the host read both recordings"
