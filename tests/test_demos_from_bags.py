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
from implant_core.envs import Simulation
from implant_recording.reader import read_recording
from implant_training.demos import Demonstrations, demonstrations_from_recordings
from tests.conftest import next_domain_id

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("expert_run")
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(next_domain_id())}
    run = subprocess.run([str(BIN / "implant-run"), "--env", "Hopper", "--method", "expert", "--perturbation", "none",
                          "--episodes", "2", "--steps", "80", "--seed", "4", "--output", str(out / "run"),
                          "--no-progress"], capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return out / "run" / "run.mcap"


def test_a_recorded_run_becomes_demonstrations_that_replay_bit_for_bit(recorded_run):
    demos = demonstrations_from_recordings([recorded_run])
    assert demos.environment == "Hopper" and len(demos.episode_starts) == 2
    steps = [m for _, m in read_recording(recorded_run).decoded("/sim/episode_step") if m.step > 0]
    assert len(demos.actions) == len(steps) and np.array_equal(demos.actions, [m.action for m in steps])
    # Lockstep: the recorded actions, replayed from each episode's recorded first state, give its states.
    sim = Simulation("Hopper")
    for sl, episode_return in zip(demos.episode_slices(), demos.episode_returns):
        sim.reset()
        sim.set_state(demos.qpos[sl.start], demos.qvel[sl.start])
        total = 0.0
        for t in range(sl.start, sl.stop):
            assert np.array_equal(sim.qpos, demos.qpos[t]) and np.array_equal(sim.qvel, demos.qvel[t]), t
            result = sim.step(demos.actions[t])
            assert result.reward == demos.rewards[t]
            total += result.reward
        assert total == pytest.approx(episode_return, abs=1e-9)
    np.testing.assert_array_equal(demos.observations, sim.env.observation(demos.qpos, demos.qvel))


def test_bc_and_gail_train_from_a_recorded_run(recorded_run, tmp_path):
    demos = tmp_path / "demos.npz"
    made = subprocess.run([str(BIN / "implant-train"), "demos", "--from-bag", str(recorded_run), "--env", "hopper",
                           "--out", str(demos)], capture_output=True, text=True, timeout=120)
    assert made.returncode == 0 and "2 trajectories" in made.stdout, made.stderr[-2000:]
    assert len(Demonstrations.load(demos, environment="Hopper").episode_returns) == 2
    bc = subprocess.run([str(BIN / "implant-train"), "bc", "--demos", str(demos), "--steps", "50", "--trajectories",
                         "2", "--every", "5", "--eval-episodes", "1", "--out", str(tmp_path / "bc")],
                        capture_output=True, text=True, timeout=300)
    assert bc.returncode == 0, bc.stderr[-2000:]
    gail = subprocess.run([str(BIN / "implant-train"), "gail", "--demos", str(demos), "--steps", "1024",
                           "--n-steps", "512", "--trajectories", "2", "--every", "5", "--eval-episodes", "1",
                           "--run", str(tmp_path / "gail_run"), "--out", str(tmp_path / "gail")],
                          capture_output=True, text=True, timeout=300)
    assert gail.returncode == 0, gail.stderr[-2000:]
    for agent in ("bc", "gail"):
        bundle = ModelBundle.load(tmp_path / agent, environment="Hopper")
        assert bundle.policy.action_dim == 3
    assert ModelBundle.load(tmp_path / "gail").value is not None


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
    assert kept == sorted(kept, reverse=True) and kept[0] == 2 and 1 in kept and kept[-1] == 0, kept
