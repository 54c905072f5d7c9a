"""Humanoid's pipeline smoke run (#30): ``implant-train pipeline --env Humanoid`` with tiny budgets makes every
bundle the planner needs, and the stack runs the GAIL bundle it made through the nodes and offline. Training
Humanoid to strength is beyond two cores (docs/your-robot.md says what it would take); this proves the path."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from implant_core.bundle import ModelBundle
from implant_recording.reader import read_recording
from tests.conftest import next_domain_id

BIN = Path(sys.executable).parent


@pytest.mark.timeout(600)
def test_humanoid_goes_through_the_pipeline_and_then_the_stack(tmp_path):
    models = tmp_path / "models"
    pipeline = subprocess.run(
        [str(BIN / "implant-train"), "pipeline", "--env", "Humanoid", "--seeds", "0", "--stages", "expert", "demos",
         "bc", "gail", "--models", str(models), "--runs", str(tmp_path / "runs"), "--num-cpus", "2",
         "--expert-steps", "400", "--expert-learning-starts", "200", "--expert-eval-every", "200",
         "--expert-buffer-size", "1000", "--export-checkpoint", "last", "--eval-episodes", "1",
         "--demo-episodes", "4", "--bc-steps", "50", "--gail-steps", "1024", "--n-steps", "512", "--no-progress"],
        capture_output=True, text=True, timeout=500)
    assert pipeline.returncode == 0, pipeline.stdout[-3000:] + pipeline.stderr[-3000:]
    for agent in ("expert", "bc", "bc_dropout", "gail"):
        bundle = ModelBundle.load(models / "humanoid" / agent, environment="Humanoid")
        assert (bundle.policy.mean_net.input_dim, bundle.policy.action_dim) == (348, 17), agent
    gail = ModelBundle.load(models / "humanoid" / "gail", environment="Humanoid")
    assert gail.reward is not None and gail.value is not None

    run = subprocess.run(
        [str(BIN / "implant-run"), "--env", "Humanoid", "--bundle", str(models / "humanoid" / "gail"),
         "--episodes", "1", "--steps", "15", "--output", str(tmp_path / "run"), "--no-progress"],
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(next_domain_id())})
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "episode 1: return" in run.stdout
    recording = read_recording(tmp_path / "run" / "run.mcap")
    states = [m for _, m in recording.decoded("/joint_states")]
    assert len(states[0].name) == 17 and "abdomen_y" in states[0].name  # the hinges by name, no free joint
    poses = [m.pose.pose.position for _, m in recording.decoded("/sim/odometry")]
    assert len(poses) >= len(states) - 1 and np.ptp([p.z for p in poses]) > 0, "the torso moved"

    sweep = subprocess.run(
        [str(BIN / "implant-eval"), "sweep", "--envs", "Humanoid", "--methods", "GAIL", "IMPLANT", "--settings",
         "clean", "--seeds", "0", "--models", str(models), "--results", str(tmp_path / "results"),
         "--max-steps", "10", "--num-cpus", "2"], capture_output=True, text=True, timeout=300)
    assert sweep.returncode == 0, sweep.stdout[-3000:] + sweep.stderr[-3000:]
    cells = sorted(p.name for p in (tmp_path / "results" / "cells").iterdir())
    assert cells == ["Humanoid__GAIL__clean__seed0__T10.json", "Humanoid__IMPLANT__clean__seed0__T10.json"]
