implant_sim:
  ros__parameters:
    environment: Hopper
    seed: 1
    mode: realtime
    real_time_factor: 1.0
    max_episode_steps: 1000
    auto_reset: true
    expect_state_perturbation: false
    start_paused: true
implant_perturbation:
  ros__parameters:
    environment: Hopper
    kind: motor
    sigma: 0.2
    threshold: 2.0
    mode: test
    seed: 1
    enabled: true
    per_state_transition_noise: true
implant_planner:
  ros__parameters:
    bundle: /work/main/models/hopper/gail
    environment: Hopper
    method: policy
    budget: 20
    horizon: 50
    gamma: 0.99
    rollout_policy: mean
    seed: 1
    threads: 1
    deadline_ms: 0.0
    mode: realtime
    real_time_factor: 1.0
    warm_start: true
    latency_compensation: true
    adaptive_horizon: true
    preempt: true
implant_recorder:
  ros__parameters:
    output: /work/main/results/realtime/runs/Hopper__policy__motor_0.2__seed1/run.mcap
    compression: zstd
    run_metadata: '{"environment": "Hopper", "method": "policy", "B": 20, "H": 50,
      "gamma": 0.99, "rollout_policy": "mean", "mode": "realtime", "real_time_factor":
      1.0, "perturbation_kind": "motor", "perturbation_sigma": 0.2, "perturbation_mode":
      "test", "seeds": {"episode": 1, "planner": 1, "perturbation": 1}, "bundle":
      "/work/main/models/hopper/gail", "bundle_kind": "gail", "bundle_card": {"command":
      "implant-train gail --demos models/hopper/demos.npz --run /work/train_runs/hopper_gail
      --out models/hopper/gail --seed 0 --steps 2000000", "commit": "a2ef481b9d87fa88a48b4aebda55441b3731ba91",
      "created": "2026-12-14T12:16:08Z", "algorithm": "GAIL (TRPO generator, sb3-contrib)",
      "seed": 0, "steps": 2000896, "pairs": 200, "expert_noise": 0.0, "hyperparameters":
      {"n_steps": 1024, "cg_damping": 0.01, "n_critic_updates": 3, "gae_lambda": 0.98,
      "gamma": 0.99}, "training_wall_time_s": 1665, "evaluation": {"return_mean":
      3102.5, "return_std": 2.4, "episodes": 10, "seeds": "100..109", "returns": [3105.4,
      3105.4, 3101.5, 3098.6, 3103.0, 3103.5, 3098.8, 3100.9, 3102.1, 3105.2]}}, "commit":
      "74405ec189fc85b0773edebfc5f9f7d13db0e5b2-dirty", "config": {"environment":
      "Hopper", "method": "policy", "bundle": "/work/main/models/hopper/gail", "budget":
      20, "horizon": 50, "gamma": 0.99, "rollout_policy": "mean", "seed": 1, "episodes":
      1, "max_episode_steps": 1000, "mode": "realtime", "real_time_factor": 1.0, "deadline_ms":
      0.0, "warm_start": true, "latency_compensation": true, "adaptive_horizon": true,
      "preempt": true, "threads": 1, "perturbation": {"kind": "motor", "sigma": 0.2,
      "mode": "test", "threshold": 2.0, "seed": 1}, "record": true, "compression":
      "zstd", "output": "/work/main/results/realtime/runs/Hopper__policy__motor_0.2__seed1",
      "domain_id": 88, "startup_timeout_s": 60.0, "report": true}}'
