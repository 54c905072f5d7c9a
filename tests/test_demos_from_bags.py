"""Demonstrations from recordings (#30): the shipped expert drives the simulator through ROS (implant-run, recorded),
the bag becomes a demonstrations file, and BC and GAIL train from it; a bag of another robot, one without the
topics demonstrations need, or no recording at all is refused with the reason."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from implant_core.bundle import ModelBundle
from implant_core.demonstrations import Demonstrations
from implant_core.envs import Environment, Simulation
from implant_recording.demonstrations import demonstrations_from_recordings
from implant_recording.reader import read_recording
from tests.conftest import next_domain_id

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("expert_run")
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(next_domain_id())}
    run = subprocess.run([str(BIN / "implant-run"), "--env", "Hopper", "--method", "expert", "--perturbation", "none",
                          "--episodes", "4", "--steps", "80", "--seed", "4", "--output", str(out / "run"),
                          "--no-progress"], capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return out / "run" / "run.mcap"


def assert_demonstrations_replay(demos: Demonstrations) -> None:
    """Lockstep: the recorded actions, replayed from each episode's recorded first state, give its states, its
    observations (the features the simulator read after each step included) and its rewards, to the bit."""
    sim = Simulation(demos.environment)
    for sl, episode_return in zip(demos.episode_slices(), demos.episode_returns):
        sim.reset()
        sim.set_state(demos.qpos[sl.start], demos.qvel[sl.start])
        total = 0.0
        for t in range(sl.start, sl.stop):
            assert np.array_equal(sim.qpos, demos.qpos[t]) and np.array_equal(sim.qvel, demos.qvel[t]), t
            if t > sl.start:  # the features the simulator read after the step that led here
                assert np.array_equal(sim.observation(), demos.observations[t]), t
            result = sim.step(demos.actions[t])
            assert result.reward == demos.rewards[t], t
            total += result.reward
        assert total == pytest.approx(episode_return, abs=1e-9)


def test_a_recorded_run_becomes_demonstrations_that_replay_bit_for_bit(recorded_run):
    demos = demonstrations_from_recordings([recorded_run])
    assert demos.environment == "Hopper" and len(demos.episode_starts) == 4
    steps = [m for _, m in read_recording(recorded_run).decoded("/sim/episode_step") if m.step > 0]
    assert len(demos.actions) == len(steps) and np.array_equal(demos.actions, [m.action for m in steps])
    assert_demonstrations_replay(demos)
    hopper = Environment.named("Hopper")
    np.testing.assert_array_equal(demos.observations, hopper.observation(demos.qpos, demos.qvel))


def test_the_pipeline_trains_bc_and_gail_from_a_recorded_run(recorded_run, tmp_path):
    models = tmp_path / "models"
    demos = models / "hopper" / "demos.npz"  # where the pipeline finds its demonstrations (and skips the stage)
    made = subprocess.run([str(BIN / "implant-train"), "demos", "--from-bag", str(recorded_run), "--env", "hopper",
                           "--out", str(demos)], capture_output=True, text=True, timeout=120)
    assert made.returncode == 0 and "4 trajectories" in made.stdout, made.stdout[-2000:] + made.stderr[-2000:]
    assert len(Demonstrations.load(demos, environment="Hopper").episode_returns) == 4
    pipeline = subprocess.run(
        [str(BIN / "implant-train"), "pipeline", "--env", "Hopper", "--seeds", "0", "--stages", "bc", "gail",
         "--models", str(models), "--runs", str(tmp_path / "runs"), "--num-cpus", "2", "--eval-episodes", "1",
         "--bc-steps", "50", "--gail-steps", "1024", "--n-steps", "512", "--no-progress"],
        capture_output=True, text=True, timeout=500)
    assert pipeline.returncode == 0, pipeline.stdout[-3000:] + pipeline.stderr[-3000:]
    for agent in ("bc", "bc_dropout", "gail"):
        bundle = ModelBundle.load(models / "hopper" / agent, environment="Hopper")
        assert bundle.policy.action_dim == 3
        card = (models / "hopper" / agent / "card.md").read_text()
        assert str(demos) in card or "demos.npz" in card, card[:500]
    assert ModelBundle.load(models / "hopper" / "gail").value is not None


def test_a_bag_that_cannot_give_demonstrations_is_refused_with_the_reason(recorded_run, tmp_path):
    with pytest.raises(ValueError, match="is a recording of Hopper, not Walker2d"):
        demonstrations_from_recordings([recorded_run], environment="Walker2d")
    not_a_bag = tmp_path / "notes.mcap"
    not_a_bag.write_text("not a recording")
    refused = subprocess.run([str(BIN / "implant-train"), "demos", "--from-bag", str(not_a_bag), "--out",
                              str(tmp_path / "d.npz")], capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "notes.mcap" in refused.stderr and "Traceback" not in refused.stderr
    # Bags cut short (a killed recorder) at ever earlier bytes: what each holds whole is kept, whole (80 steps an
    # episode), the episode it cut is left out; one that holds no whole episode is refused, naming the file.
    data = recorded_run.read_bytes()
    kept = []
    for percent in range(95, 0, -5):
        cut = tmp_path / f"cut{percent}.mcap"
        cut.write_bytes(data[: len(data) * percent // 100])
        try:
            demos = demonstrations_from_recordings([cut])
        except ValueError as error:
            assert str(cut) in str(error), error
            kept.append(0)
            continue
        assert all(sl.stop - sl.start == 80 for sl in demos.episode_slices())
        kept.append(len(demos.episode_starts))
    # (Where the cuts fall between episodes depends on the file's chunks: from 4 whole episodes down to 0,
    # some cut keeps some of them.)
    assert kept == sorted(kept, reverse=True) and kept[0] >= 3 and any(0 < k < 4 for k in kept) \
        and kept[-1] == 0, kept
