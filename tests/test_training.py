"""Training pipeline on tiny budgets: every subcommand runs, losses move, exports match SB3, runs resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from implant_core.bundle import ModelBundle
from implant_core.envs import Environment
from implant_training.bc import train_bc
from implant_training.demos import Demonstrations, failures, outlier_threshold, record_demonstrations
from implant_training.expert import (
    ExpertConfig,
    actor_weights,
    is_jax,
    load_checkpoint,
    make_model,
    save_checkpoint,
    train_expert,
)
from implant_training.export import policy_from_sac_actor, policy_from_sb3_actor_critic, policy_from_sbx_actor
from implant_training.gail import GailConfig, train_gail


def assert_same_state(a, b, name: str) -> None:
    """Tensors, or torch state dicts (nested dicts and lists of them), equal to the bit."""
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b), name
    elif isinstance(a, dict):
        assert set(a) == set(b), name
        for key in a:
            assert_same_state(a[key], b[key], f"{name}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), name
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{name}[{i}]")
    else:
        assert a == b, name


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    expert = ModelBundle.random("Hopper", seed=0, kind="expert")
    expert.policy.mean_net.weights[-1] *= 0.1  # calm actions: episodes of a few dozen steps
    path = tmp_path_factory.mktemp("demos") / "demos.npz"
    record_demonstrations(expert, episodes=6, seed=0).save(path)
    return path


def test_training_set_subsamples_every_20_steps_from_a_random_offset():
    n, nq = 1000, 6
    demos = Demonstrations("Hopper", np.zeros((4 * n, nq)), np.zeros((4 * n, nq)), np.zeros((4 * n, 11)),
                           np.arange(4 * n, dtype=float)[:, None].repeat(3, 1), np.zeros(4 * n),
                           np.arange(0, 4 * n, n), np.zeros(4))
    obs, actions = demos.training_set(trajectories=4, every=20, seed=1)
    assert obs.shape == (200, 11) and actions.shape == (200, 3)
    steps = actions[:, 0].astype(int)
    for k in range(4):
        mine = steps[(steps >= k * n) & (steps < (k + 1) * n)] - k * n
        assert len(mine) == 50 and mine[0] < 20 and np.all(np.diff(mine) == 20)
    offsets = {int(s) % 20 for s in steps[::50]}
    assert len(offsets) > 1, "each trajectory draws its own offset"


def test_demos_store_whole_trajectories(demos):
    d = Demonstrations.load(demos, environment="Hopper")
    assert len(d.episode_returns) == 6
    for sl, ret in zip(d.episode_slices(), d.episode_returns):
        assert np.isclose(d.rewards[sl].sum(), ret)
    env = Environment.named("Hopper")
    np.testing.assert_array_equal(d.observations, env.observation(d.qpos, d.qvel))
    with pytest.raises(ValueError, match="not Walker2d"):
        Demonstrations.load(demos, environment="Walker2d")


def test_demos_leave_out_an_experts_fall_and_roll_out_the_next_seed_instead(tmp_path):
    """The shipped Walker2d expert falls on seed 32 (1332 against about 3700): demonstrations of seeds 29-32 take
    seed 33 in its place, each episode the one a lone rollout of its seed gives; with the filter off, the fall
    stays."""
    expert = ModelBundle.load(Path(__file__).resolve().parents[1] / "models" / "walker2d" / "expert")
    demos = record_demonstrations(expert, episodes=4, seed=29)
    assert demos.episode_seeds.tolist() == [29, 30, 31, 33]
    alone = {s: record_demonstrations(expert, episodes=1, seed=s, min_return_fraction=0) for s in (29, 30, 31, 32, 33)}
    assert alone[32].episode_returns[0] < 0.5 * np.median(demos.episode_returns), "seed 32 is a fall"
    for sl, seed, ret in zip(demos.episode_slices(), demos.episode_seeds, demos.episode_returns):
        assert ret == alone[seed].episode_returns[0]
        np.testing.assert_array_equal(demos.actions[sl], alone[seed].actions)
    demos.save(tmp_path / "demos.npz")
    loaded = Demonstrations.load(tmp_path / "demos.npz")
    assert loaded.episode_seeds.tolist() == [29, 30, 31, 33]
    # The file says what was left out and why (no pickle: a string array).
    assert loaded.left_out_seeds.tolist() == [32] and loaded.left_out_reasons[0].startswith("return ")
    everything = record_demonstrations(expert, episodes=4, seed=29, min_return_fraction=0)
    assert everything.episode_seeds.tolist() == [29, 30, 31, 32] and everything.left_out_seeds.size == 0


def test_a_late_fall_fails_for_an_expert_that_mostly_survives_and_not_for_one_that_mostly_falls():
    """Walker2d's TQC expert at 450k: 5 of its first 10 demonstration episodes fell after 774-862 steps with
    returns (3572-3850) the return rule keeps; they teach the fall. A smoke run's expert that always falls keeps
    its episodes."""
    returns = [3757.4, 3634.8, 4817.9, 4717.9, 4757.9, 3850.5, 4535.1, 3572.3, 4876.8, 4141.7]
    fell = [True, True, False, False, False, True, False, True, False, True]
    lengths = [798, 782, 1000, 1000, 1000, 809, 1000, 774, 1000, 862]
    reasons = failures(returns, fell, lengths, 0.8)
    assert [bool(r) for r in reasons] == fell
    assert reasons[0] == "a fall after 798 steps (return 3757.4; 5 of 10 episodes fell)"
    assert failures(returns, fell, lengths, 0) == [""] * 10
    mostly_falling = failures(returns[:6], [True] * 5 + [False], lengths[:6], 0.8)
    assert mostly_falling == [""] * 6
    # A fall far below the others is a failure either way, by its return.
    low = failures([4700.0, 4710, 4690, 900], [False, False, True, True], [1000, 1000, 990, 180], 0.8)
    assert low[3].startswith("return 900.0 below") and low[2].startswith("a fall after 990 steps")


def test_outlier_threshold_keeps_a_spread_and_cuts_a_fall():
    consistent = np.array([9922.0, 9904, 9872, 9993, 10074, 9966, 9879, 9957, 9810, 1448])  # HalfCheetah's TQC
    assert 1448 < outlier_threshold(consistent, 0.8) < 9810
    noisy = np.array([40.0, 90, 15, 60, 25, 75, 5])  # a barely trained expert: its spread is its behaviour
    assert outlier_threshold(noisy, 0.8) < noisy.min()
    negative = np.array([-300.0, -320, -310, -2000])
    assert -2000 < outlier_threshold(negative, 0.8) < -320


@pytest.mark.parametrize("dropout", [0.0, 0.2])
def test_bc_loss_decreases(demos, dropout):
    obs, actions = Demonstrations.load(demos).training_set(trajectories=4, every=5)
    bundle, losses = train_bc("Hopper", obs, actions, steps=600, learning_rate=1e-3, dropout=dropout)
    assert losses[-1] < 0.5 * losses[0]
    assert bundle.kind == ("bc_dropout" if dropout else "bc")
    fitted = np.mean((bundle.mean_action(obs) - actions) ** 2)
    assert fitted < np.mean((actions - actions.mean(0)) ** 2), "BC fits better than the mean action"


@pytest.mark.parametrize("algorithm", ["sac", "tqc", "sbx-sac", "sbx-tqc"])
def test_expert_export_matches_sb3_and_resume_continues(tmp_path, algorithm):
    config = ExpertConfig(env="Hopper", algorithm=algorithm, total_steps=400, learning_starts=100, buffer_size=1000,
                          checkpoint_every=200, eval_every=200, eval_episodes=1, batch_size=32, net_arch=(32, 32))
    model = train_expert(config, tmp_path)
    obs = np.random.default_rng(0).normal(size=(5, 11))
    hopper = Environment.named("Hopper")
    ours = (policy_from_sbx_actor(model.policy.actor_state.params, hopper) if is_jax(model)
            else policy_from_sac_actor(model.actor, hopper)).mean_action(obs)
    np.testing.assert_allclose(ours, model.predict(obs, deterministic=True)[0], atol=1e-5)
    # A checkpoint restores every weight, optimiser moment and entropy coefficient into a fresh model.
    fresh = make_model(config)
    load_checkpoint(fresh, tmp_path)
    saved = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    (tmp_path / "again").mkdir()
    save_checkpoint(fresh, tmp_path / "again", 0.0)
    again = torch.load(tmp_path / "again" / "checkpoint.pt", weights_only=True)
    assert set(again) == set(saved)
    for name in saved:
        if name != "wall_time":
            assert_same_state(again[name], saved[name], name)
    np.testing.assert_array_equal(fresh.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])

    config.total_steps = 600
    resumed = train_expert(config, tmp_path)
    assert resumed.num_timesteps == 600
    assert [r.split(",")[0] for r in (tmp_path / "eval.csv").read_text().split()[1:]] == ["200", "400", "600"]
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert int(state["num_timesteps"]) == 600
    # The exported bundle acts as the model does: the last checkpoint's actor, and the best evaluated one's.
    from implant_training.stages import export_expert

    last = export_expert(tmp_path, tmp_path / "last", checkpoint="last", eval_episodes=1)
    np.testing.assert_allclose(last.mean_action(obs), resumed.predict(obs, deterministic=True)[0], atol=1e-5)
    best = export_expert(tmp_path, tmp_path / "best", checkpoint="best", eval_episodes=1)
    rows = [r.split(",") for r in (tmp_path / "eval.csv").read_text().split()[1:]]
    assert best.card["steps"] == int(max(rows, key=lambda r: float(r[1]))[0])
    assert best.card["algorithm"].startswith({"sac": "SAC (s", "tqc": "TQC (s", "sbx-sac": "SAC (SBX",
                                              "sbx-tqc": "TQC (SBX"}[algorithm])
    with pytest.raises(SystemExit, match="another configuration"):
        train_expert(ExpertConfig(env="Hopper", algorithm=algorithm, total_steps=800, seed=1, learning_starts=100,
                                  buffer_size=1000, batch_size=32, net_arch=(32, 32)), tmp_path)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_runs_that_keep_to_one_cpu_take_one_each(tmp_path):
    from implant_training.common import one_cpu

    everything = os.sched_getaffinity(0)
    # Another run started from a shell (a child of this test would inherit its one CPU: reset first).
    other = ("import os, sys; from pathlib import Path; from implant_training.common import one_cpu\n"
             f"os.sched_setaffinity(0, {sorted(everything)})\n"
             "with one_cpu('other', Path(sys.argv[1])) as cpu: print(cpu)")
    with one_cpu("test", tmp_path) as cpu:
        assert cpu in everything and os.sched_getaffinity(0) == {cpu}
        second = subprocess.run([sys.executable, "-c", other, str(tmp_path)], capture_output=True, text=True,
                                timeout=120)
        assert second.returncode == 0, second.stderr
        assert int(second.stdout) in everything - {cpu}, "the second run took another CPU"
    assert os.sched_getaffinity(0) == everything
    # Released: the next run may take it again.
    with one_cpu("again", tmp_path) as again:
        assert again == cpu


def test_a_resumed_run_keeps_the_commit_that_started_it(tmp_path, monkeypatch):
    import implant_training.common as common

    config = {"env": "Hopper", "total_steps": 100}
    for commit, steps in (("aaa", 100), ("bbb", 200), ("bbb", 300), ("ccc", 400)):
        monkeypatch.setattr(common, "code_commit", lambda commit=commit: commit)
        common.claim_run_directory(tmp_path, {**config, "total_steps": steps}, {"total_steps"})
    saved = json.loads((tmp_path / "config.json").read_text())
    assert (saved["commit"], saved["resumed_at_commits"], saved["total_steps"]) == ("aaa", ["bbb", "ccc"], 400)


def actor_arrays(model) -> dict[str, torch.Tensor]:
    weights = actor_weights(model)
    return {k: v.clone() for k, v in weights.get("actor", weights).items()}


@pytest.mark.parametrize("algorithm", ["tqc", "sbx-tqc"])
def test_expert_resumes_from_a_checkpoint_without_its_replay_buffer(tmp_path, capsys, algorithm):
    """The few-MB checkpoint kept apart from its buffer (git, another machine) resumes: the restored policy refills
    the buffer with learning_starts steps of its own, counted, and training goes on from the restored weights."""
    config = ExpertConfig(env="Hopper", algorithm=algorithm, total_steps=300, learning_starts=100, buffer_size=2000,
                          checkpoint_every=300, eval_every=10_000, batch_size=32, net_arch=(32, 32))
    trained = train_expert(config, tmp_path)
    weights = actor_arrays(trained)
    (tmp_path / "replay_buffer.npz").unlink()
    config.total_steps = 500
    resumed = train_expert(config, tmp_path)
    assert "replay_buffer.npz is missing" in capsys.readouterr().out
    assert resumed.num_timesteps == 500  # 300 restored + 100 refilled + 100 trained
    buffer = resumed.replay_buffer
    assert buffer.pos == 200 and not buffer.full
    # Stored as learn stores transitions: each next observation is the following one's observation, except
    # where an episode ended (the VecEnv reset it).
    obs, next_obs, dones = buffer.observations[:100, 0], buffer.next_observations[:100, 0], buffer.dones[:100, 0]
    chained = np.all(next_obs[:-1] == obs[1:], axis=1)
    assert np.all(chained | (dones[:-1] == 1)) and chained.sum() > 50
    assert np.all(np.abs(buffer.actions[:100]) <= 1.0) and np.all(buffer.rewards[:100] != 0)
    after = actor_arrays(resumed)
    assert any(not torch.equal(weights[k], after[k]) for k in weights), "training went on after the refill"
    assert int(torch.load(tmp_path / "checkpoint.pt", weights_only=True)["num_timesteps"]) == 500


def test_expert_stops_at_a_return_and_stays_stopped(tmp_path, capsys):
    """--stop-at-return ends a run at the first evaluation that reaches it (checkpointed there), a run started again
    with it is not trained further, and without it the same run goes on to --steps."""
    from implant_training.cli import main

    run = tmp_path / "run"
    common = ["expert", "--env", "Hopper", "--algorithm", "sac", "--learning-starts", "100", "--buffer-size", "2000",
              "--batch-size", "32", "--net-arch", "32", "32", "--eval-every", "150", "--eval-episodes", "1",
              "--checkpoint-every", "10000", "--out", str(run)]
    steps = lambda: int(torch.load(run / "checkpoint.pt", weights_only=True)["num_timesteps"])  # noqa: E731
    main([*common, "--steps", "600", "--stop-at-return", "-1000"])
    assert "reaches --stop-at-return -1000; the run ends here" in capsys.readouterr().out
    assert steps() == 150 and len((run / "eval.csv").read_text().splitlines()) == 2  # header and one evaluation
    main([*common, "--steps", "600", "--stop-at-return", "-1000"])
    assert "not trained further" in capsys.readouterr().out and steps() == 150
    main([*common, "--steps", "600"])
    assert steps() == 600 and len((run / "eval.csv").read_text().splitlines()) == 5


def test_export_expert_of_a_run_without_its_checkpoint_says_so(tmp_path):
    from implant_training.cli import UsageError, main

    # Called with arguments (as a library, the pipeline's way) a user's mistake is raised; implant-train prints it.
    with pytest.raises(UsageError, match="has no best_actor.pt"):
        main(["export-expert", "--run", str(tmp_path / "nothing"), "--out", str(tmp_path / "bundle")])
    config = ExpertConfig(env="Hopper", total_steps=150, learning_starts=100, buffer_size=1000, checkpoint_every=150,
                          eval_every=10_000, batch_size=32, net_arch=(32, 32))
    train_expert(config, tmp_path / "run")
    with pytest.raises(UsageError, match="--checkpoint last exports the latest"):
        main(["export-expert", "--run", str(tmp_path / "run"), "--out", str(tmp_path / "bundle")])
    assert main(["export-expert", "--run", str(tmp_path / "run"), "--out", str(tmp_path / "bundle"),
                 "--checkpoint", "last", "--eval-episodes", "1"]) in (0, None)
    assert ModelBundle.load(tmp_path / "bundle", environment="Hopper").card["steps"] == 150


def test_gail_discriminator_separates_expert_from_random_and_exports(demos, tmp_path):
    obs, actions = Demonstrations.load(demos).training_set(trajectories=4, every=2)
    config = GailConfig(env="Hopper", total_steps=3 * 512, n_steps=512, checkpoint_every=512,
                        discriminator_batch_size=64)
    trainer = train_gail(config, obs, actions, tmp_path)
    rows = trainer.log.read()
    assert any(r["expert_accuracy"] for r in rows)
    bundle = trainer.export("gail", {})
    rng = np.random.default_rng(0)
    random_obs = obs + rng.normal(0, 1.0, obs.shape)
    random_actions = rng.uniform(-1, 1, actions.shape)
    expert_reward = bundle.learned_reward(obs, actions).mean()
    random_reward = bundle.learned_reward(random_obs, random_actions).mean()
    assert expert_reward > random_reward, "D rates expert pairs above random ones"
    # The exported policy and value are SB3's.
    policy, value = policy_from_sb3_actor_critic(trainer.model.policy, Environment.named("Hopper"))
    norm_obs = bundle.normalizer(obs[:5])
    with torch.no_grad():
        sb3_values = trainer.model.policy.predict_values(torch.as_tensor(norm_obs)).numpy()[:, 0]
    np.testing.assert_allclose(bundle.state_value(obs[:5]), sb3_values, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(bundle.mean_action(obs[:5]),
                               trainer.model.predict(norm_obs, deterministic=True)[0], atol=1e-5)
    saved = ModelBundle.load(bundle.save(tmp_path / "bundle"), environment="Hopper")
    assert saved.reward is not None and saved.value is not None


def test_gail_collects_its_batch_with_several_environments(demos, tmp_path):
    obs, actions = Demonstrations.load(demos).training_set(trajectories=4, every=2, seed=0)
    config = GailConfig(env="Hopper", total_steps=2048, n_steps=512, n_envs=4, checkpoint_every=512)
    trainer = train_gail(config, obs, actions, tmp_path / "run")
    buffer = trainer.model.rollout_buffer
    assert (trainer.model.n_steps, buffer.n_envs, trainer.model.num_timesteps) == (128, 4, 2048)
    assert buffer.observations.shape == (512, 11)  # the whole batch, flattened for the update
    assert len({row.tobytes() for row in trainer.reward_env.reset()}) == 4, "four different episodes"
    curve = (tmp_path / "run" / "learning_curve.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in curve[1:]] == ["512", "1024", "1536", "2048"]
    # The number of environments may change when a run resumes; it must divide the batch.
    resumed = train_gail(GailConfig(env="Hopper", total_steps=2560, n_steps=512, n_envs=2), obs, actions,
                         tmp_path / "run")
    assert (resumed.model.n_steps, resumed.model.num_timesteps) == (256, 2560)
    with pytest.raises(ValueError, match=r"n_envs \(3\) must divide the TRPO batch \(512 steps\)"):
        train_gail(GailConfig(env="Hopper", total_steps=4096, n_steps=512, n_envs=3), obs, actions, tmp_path / "x")


def test_interrupted_gail_run_resumes_from_its_checkpoint(demos, tmp_path):
    run = tmp_path / "run"
    command = [sys.executable, "-m", "implant_training.cli", "gail", "--demos", str(demos), "--every", "2",
               "--run", str(run), "--out", str(tmp_path / "bundle"), "--steps", "20480", "--n-steps", "512",
               "--checkpoint-every", "512", "--eval-episodes", "1"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    def checkpointed_steps() -> int:
        try:
            return int(torch.load(run / "checkpoint.pt", weights_only=True)["num_timesteps"])
        except (OSError, RuntimeError, EOFError):  # not written yet (checkpoints are replaced atomically)
            return 0

    # Killed once a second checkpoint is down (the run is well under way), not after a fixed sleep.
    deadline = time.monotonic() + 120
    while checkpointed_steps() < 1024 and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.1)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    interrupted_at = int(torch.load(run / "checkpoint.pt", weights_only=True)["num_timesteps"])
    assert 0 < interrupted_at < 20480
    command[command.index("--steps") + 1] = str(interrupted_at + 1024)
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert f"resuming {run} from step {interrupted_at}" in result.stdout
    card = json.loads((tmp_path / "bundle" / "bundle.json").read_text())["card"]
    assert card["steps"] >= interrupted_at + 1024


TRAIN_EXPERTS = Path(__file__).resolve().parents[1] / "scripts" / "train_experts.sh"
ADOPT_NEXT = TRAIN_EXPERTS.with_name("adopt_next.sh")
# scripts/train_experts.sh on budgets of seconds.
TINY_EXPERTS = {"STEPS": "300", "IMPLANT_TRAIN": str(Path(sys.executable).parent / "implant-train"),
                "EXPERT_ARGS": "--learning-starts 100 --eval-every 100 --eval-episodes 1 --buffer-size 1000 "
                               "--batch-size 32 --net-arch 32 32"}


def test_train_experts_script_runs_a_lane_to_its_targets_and_keeps_the_runs(tmp_path):
    """scripts/train_experts.sh: a lane trains its runs one after the other, each to its target or --steps; `keep`
    copies what each needs to resume (not its buffer), `status` reads it back, and a fresh RUNS resumes from it."""
    script = TRAIN_EXPERTS
    env = {**os.environ, **TINY_EXPERTS, "RUNS": str(tmp_path / "runs"), "KEEP": str(tmp_path / "kept"),
           "FOLLOW": "none"}
    # Called from elsewhere than the repository, as a user might.
    subprocess.run(["bash", str(script), "lane", "Hopper:-1000", "Walker2d:1e9"], env=env, check=True, timeout=600,
                   cwd=tmp_path)

    def steps(folder):
        return int(torch.load(folder / "checkpoint.pt", weights_only=True)["num_timesteps"])

    runs = tmp_path / "runs"
    assert steps(runs / "hopper_expert_sbx_tqc") == 100  # its first evaluation reached -1000
    assert steps(runs / "walker2d_expert_sbx_tqc") == 300  # 1e9 is never reached: --steps
    assert "the run ends here" in (runs / "hopper_expert_sbx_tqc.log").read_text()
    subprocess.run(["bash", str(script), "keep"], env=env, check=True, timeout=60)
    kept = tmp_path / "kept" / "walker2d_expert_sbx_tqc"
    assert sorted(p.name for p in kept.iterdir()) == ["best_actor.pt", "checkpoint.pt", "config.json", "eval.csv"]
    status = subprocess.run(["bash", str(script), "status"], env=env, check=True, timeout=60, capture_output=True,
                            text=True).stdout
    assert "walker2d_expert_sbx_tqc: last 300: " in status and "of target 1000000000.0" in status, status
    assert "halfcheetah_expert_sbx_tqc: not started" in status
    # On a fresh machine (no RUNS), the lane resumes the Hopper run from what was kept: reached, so not trained.
    env["RUNS"] = str(tmp_path / "fresh")
    subprocess.run(["bash", str(script), "lane", "Hopper:-1000"], env=env, check=True, timeout=600)
    assert steps(tmp_path / "fresh" / "hopper_expert_sbx_tqc") == 100
    log = (tmp_path / "fresh" / "hopper_expert_sbx_tqc.log").read_text()
    assert "not trained further" in log and "refills the replay buffer" not in log


@pytest.mark.timeout(900)
def test_train_experts_script_checks_an_expert_then_makes_its_models_and_grid(tmp_path):
    """What follows an expert in a lane: its best actor checked on fresh seeds (a miss trains it on, here to
    --steps, where the last actor is checked too and the better of the two goes on), then the pipeline's models
    from it and the sweep, the horizon study and the tables over them; each step skips what it has when the lane
    is started again."""
    env = {**os.environ, **TINY_EXPERTS, "RUNS": str(tmp_path / "runs"), "KEEP": str(tmp_path / "kept"),
           "CHECK_SEEDS": "7000 7001", "TRAINING_SEEDS": "0 1",
           "PIPELINE_ARGS": "--eval-episodes 1 --demo-episodes 4 --bc-steps 50 --gail-steps 1024 "
                            "--variant-steps 512 --n-steps 512 --gail-envs 1",
           "SWEEP_ARGS": "--methods BC GAIL IMPLANT --settings clean --seeds 0 --max-steps 5",
           "ABLATION_ARGS": "--horizons 0 2 --settings clean --seeds 0 --max-steps 5",
           "FRESH_SEEDS": "7000", "FRESH_ARGS": "--methods BC --max-steps 5"}
    lane = subprocess.run(["bash", str(TRAIN_EXPERTS), "lane", "Hopper:-1000"], env=env, timeout=800,
                          capture_output=True, text=True)
    next_ = tmp_path / "runs" / "next"
    log = (next_ / "hopper.log").read_text()
    assert lane.returncode == 0 and "Hopper failed" not in lane.stderr, lane.stderr[-3000:] + log[-3000:]
    run = tmp_path / "runs" / "hopper_expert_sbx_tqc"
    # The first check (the actor of step 100) misses the paper's target: the run trains on to --steps.
    checks = sorted(p.name for p in (next_ / "checks").iterdir())
    assert checks[0] == "hopper_expert_sbx_tqc_at_100", checks
    assert "check of hopper_expert_sbx_tqc_at_100: fail" in log and "training on to" in log, log[-3000:]
    assert int(torch.load(run / "checkpoint.pt", weights_only=True)["num_timesteps"]) == 300
    assert "hopper_expert_sbx_tqc_at_300" in checks, checks  # trained out without passing: the last is checked
    models = next_ / "models" / "hopper"
    expert_file = (models / "expert" / "bundle.json").read_bytes()
    shipped = [c for c in checks
               if (next_ / "checks" / c / "models" / "hopper" / "expert" / "bundle.json").read_bytes() == expert_file]
    assert len(shipped) == 1, checks  # the models are made from one checked actor
    shipped_check = json.loads((next_ / "checks" / shipped[0] / "experts.json").read_text())[0]
    assert len(shipped_check["fresh_returns"]) == 2 and shipped_check["meets_target"] is False
    if "goes on (the higher mean on the fresh seeds)" in log:  # the best actor was an earlier one than the last
        final = [json.loads((next_ / "checks" / c / "experts.json").read_text())[0]["fresh_mean"]
                 for c in checks[-2:]]
        assert shipped_check["fresh_mean"] == max(final) and "(the last actor)" in log, (final, log[-2000:])
    else:  # the best actor was the last one
        assert shipped == ["hopper_expert_sbx_tqc_at_300"], (shipped, log[-2000:])
    expert = json.loads(expert_file)["card"]
    assert expert["steps"] == int(shipped[0].rsplit("_", 1)[1])  # the checked actor is the one shipped
    for agent in ("bc", "gail", "gail_expert_noise", "gail_action_nuisance", "seed1/gail", "seed1/bc_dropout"):
        assert (models / agent / "bundle.json").exists(), agent
    cells = [json.loads(p.read_text()) for p in (next_ / "results" / "hopper" / "cells").glob("*.json")]
    grid = {(c["method"], c["training_seed"], c.get("horizon")) for c in cells}
    assert {("GAIL", 1, None), ("IMPLANT", 0, None), ("IMPLANT", 1, 2), ("IMPLANT", 0, 0)} <= grid, grid
    assert (next_ / "results" / "hopper" / "results.md").exists()
    fresh = {(c["method"], c["seed"], c["training_seed"])
             for c in (json.loads(p.read_text()) for p in (next_ / "fresh" / "hopper" / "cells").glob("*.json"))}
    assert fresh == {("BC", 7000, 0), ("BC", 7000, 1)}, fresh
    status = subprocess.run(["bash", str(TRAIN_EXPERTS), "status"], env=env, capture_output=True, text=True,
                            timeout=120, check=True).stdout
    assert "check hopper_expert_sbx_tqc_at_100: 2 fresh episodes" in status and "2 falls" in status, status
    assert "missed" in status, status
    # Started again, every step finds its products: nothing is trained or evaluated anew.
    again = subprocess.run(["bash", str(TRAIN_EXPERTS), "lane", "Hopper:-1000"], env=env, timeout=600,
                           capture_output=True, text=True)
    assert again.returncode == 0, again.stderr[-3000:]
    assert len(list((next_ / "results" / "hopper" / "cells").glob("*.json"))) == len(cells)
    assert sorted(p.name for p in (next_ / "checks").iterdir()) == checks
    subprocess.run(["bash", str(TRAIN_EXPERTS), "keep"], env=env, check=True, timeout=120)
    kept = tmp_path / "kept" / "next"
    assert (kept / "models" / "hopper" / "gail" / "bundle.json").exists() and not (kept / "runs").exists()
    # What is removed from $NEXT (made from bad inputs) goes from the kept copy at the next keep.
    stale = next_ / "models" / "hopper" / "stale.txt"
    stale.write_text("made from demonstrations since thrown away")
    subprocess.run(["bash", str(TRAIN_EXPERTS), "keep"], env=env, check=True, timeout=120)
    assert (kept / "models" / "hopper" / "stale.txt").exists()
    stale.unlink()
    subprocess.run(["bash", str(TRAIN_EXPERTS), "keep"], env=env, check=True, timeout=120)
    assert not (kept / "models" / "hopper" / "stale.txt").exists()
    assert (kept / "models" / "hopper" / "gail" / "bundle.json").exists()

    # scripts/adopt_next.sh ships them (here into copies of models/ and results/): not while the expert misses.
    adopt = {**env, "NEXT": str(next_), "MODELS": str(tmp_path / "models"), "RESULTS": str(tmp_path / "results"),
             "PINS": "0", "IMPLANT_PYTHON": sys.executable}
    (tmp_path / "models" / "hopper").mkdir(parents=True)
    (tmp_path / "models" / "hopper" / "old").write_text("the shipped models")
    old_fresh = tmp_path / "results" / "fresh" / "cells"
    old_fresh.mkdir(parents=True)
    (old_fresh / "Hopper__GAIL__clean__seed7005.json").write_text("{}")  # of the models being replaced
    refused = subprocess.run(["bash", str(ADOPT_NEXT), "Hopper"], env=adopt, capture_output=True, text=True,
                             timeout=120)
    assert refused.returncode == 1 and "misses 0.95 x the paper's return" in refused.stderr, refused.stderr
    assert (tmp_path / "models" / "hopper" / "old").exists()
    passed = next_ / "checks" / shipped[0] / "experts.json"
    passed.write_text(json.dumps([{**shipped_check, "meets_target": True}]))
    adopted = subprocess.run(["bash", str(ADOPT_NEXT), "Hopper"], env=adopt, capture_output=True, text=True,
                             timeout=300)
    assert adopted.returncode == 0, adopted.stderr[-3000:]
    assert not (tmp_path / "models" / "hopper" / "old").exists()
    assert (tmp_path / "models" / "hopper" / "seed1" / "gail" / "bundle.json").exists()
    cards = (tmp_path / "models" / "hopper" / "cards.md").read_text()
    assert "| `seed1/gail` | gail | plain | 1 |" in cards, cards
    assert len(list((tmp_path / "results" / "hopper" / "cells").glob("*.json"))) == len(cells)
    assert (tmp_path / "results" / "all" / "results.md").exists() and "grid done" in adopted.stdout
    # results/fresh: the check's Expert and the lane's other methods, nothing of the old models; the experts' table.
    assert not (old_fresh / "Hopper__GAIL__clean__seed7005.json").exists()
    shipped_fresh = sorted((c["method"], c["seed"], c["training_seed"])
                           for c in (json.loads(p.read_text()) for p in old_fresh.glob("*.json")))
    assert shipped_fresh == [("BC", 7000, 0), ("BC", 7000, 1), ("Expert", 7000, 0), ("Expert", 7001, 0)]
    assert (tmp_path / "results" / "fresh" / "results.md").exists()
    experts = json.loads((tmp_path / "results" / "experts" / "experts.json").read_text())
    assert [(row["environment"], len(row["fresh_returns"])) for row in experts] == [("Hopper", 2)], experts


def _process_states(pids: list[int]) -> dict[int, str]:
    """Each living process's state letter (T: stopped), from /proc."""
    states = {}
    for pid in pids:
        try:
            states[pid] = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            pass
    return states


@pytest.mark.timeout(900)
def test_train_experts_script_keeps_the_runs_as_its_lanes_go_and_when_they_end(tmp_path):
    """`start` keeps what the runs need every KEEP_EVERY seconds and once more when the lanes end: a session cut off
    leaves it in the working tree."""
    env = {**os.environ, **TINY_EXPERTS, "RUNS": str(tmp_path / "runs"), "KEEP": str(tmp_path / "kept"),
           "FOLLOW": "none", "KEEP_EVERY": "2"}
    try:
        started = subprocess.run(["bash", str(TRAIN_EXPERTS), "start"], env=env, capture_output=True, text=True,
                                 timeout=60, check=True).stdout
        assert "kept in" in started, started
        lanes = [int(pid) for pid in (tmp_path / "runs" / "lanes.pid").read_text().split()]
        log = tmp_path / "runs" / "keeper.log"
        deadline = time.monotonic() + 600
        while (_process_states(lanes) or "the lanes have ended" not in (log.read_text() if log.exists() else "")) \
                and time.monotonic() < deadline:
            time.sleep(1)
        assert not _process_states(lanes), "the four 300-step runs are done"
        end = time.monotonic() + 60  # the last keep, after the lanes
        while "kept ant_expert_sbx_tqc" not in log.read_text().rsplit("the lanes have ended", 1)[-1] \
                and time.monotonic() < end:
            time.sleep(0.5)
        for name in ("halfcheetah", "walker2d", "hopper", "ant"):
            kept = tmp_path / "kept" / f"{name}_expert_sbx_tqc" / "checkpoint.pt"
            assert int(torch.load(kept, weights_only=True)["num_timesteps"]) == 300, name
        while_running = log.read_text().split("the lanes have ended", 1)[0]
        assert "kept halfcheetah_expert_sbx_tqc" in while_running, "kept while the lanes ran (during Walker2d's run)"
    finally:
        subprocess.run(["bash", str(TRAIN_EXPERTS), "stop"], env=env, capture_output=True, timeout=120)


@pytest.mark.timeout(300)
def test_train_experts_script_pauses_resumes_and_stops_every_process_of_its_lanes(tmp_path):
    env = {**os.environ, **TINY_EXPERTS, "RUNS": str(tmp_path / "runs"), "KEEP": str(tmp_path / "kept"),
           "FOLLOW": "none", "STEPS": "1000000"}

    def script(*words, check=True):
        return subprocess.run(["bash", str(TRAIN_EXPERTS), *words], env=env, capture_output=True, text=True,
                              timeout=120, check=check)

    script("start")
    try:
        deadline = time.monotonic() + 180
        while script("status").stdout.count("(training, pid") < 2 and time.monotonic() < deadline:
            time.sleep(1)
        assert script("status").stdout.count("(training, pid") == 2, "both lanes' first runs are training"
        assert script("start", check=False).returncode == 1, "a second start is refused"
        pids = [int(p) for p in script("pause").stdout.split(":", 1)[1].split()]

        def settle(wanted):  # a signal takes effect when its process next runs
            end = time.monotonic() + 10
            while not wanted(set(_process_states(pids).values())) and time.monotonic() < end:
                time.sleep(0.1)
            return _process_states(pids)

        # The two lanes and their two expert runs, all stopped.
        assert len(pids) >= 4 and set(settle(lambda states: states == {"T"}).values()) == {"T"}
        assert "paused" in script("status").stdout
        script("resume")
        assert "T" not in settle(lambda states: "T" not in states).values()
        script("stop")
        assert _process_states(pids) == {} or set(_process_states(pids).values()) <= {"Z"}
        assert not (tmp_path / "runs" / "lanes.pid").exists()
        assert "(training" not in script("status").stdout
    finally:
        script("stop", check=False)
