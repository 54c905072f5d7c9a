implant_sim:
  ros__parameters:
    environment: Walker2d
    seed: 1
    mode: realtime
    real_time_factor: 1.0
    max_episode_steps: 1000
    auto_reset: true
    expect_state_perturbation: false
    start_paused: true
implant_perturbation:
  ros__parameters:
    environment: Walker2d
    kind: transition
    sigma: 0.005
    threshold: 2.5
    mode: test
    seed: 1
    enabled: true
implant_planner:
  ros__parameters:
    bundle: /work/main/models/walker2d/gail
    environment: Walker2d
    method: implant
    budget: 20
    horizon: 50
    gamma: 0.995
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
    output: /work/main/results/realtime/runs/Walker2d__implant__transition_0.005__seed1/run.mcap
    compression: zstd
    run_metadata: '{"environment": "Walker2d", "method": "implant", "B": 20, "H":
      50, "gamma": 0.995, "rollout_policy": "mean", "mode": "realtime", "real_time_factor":
      1.0, "perturbation_kind": "transition", "perturbation_sigma": 0.005, "perturbation_mode":
      "test", "seeds": {"episode": 1, "planner": 1, "perturbation": 1}, "bundle":
      "/work/main/models/walker2d/gail", "bundle_kind": "gail", "bundle_card": {"command":
      "implant-train gail --demos models/walker2d/demos.npz --run /work/train_runs/walker2d_gail
      --out models/walker2d/gail --seed 0 --steps 1500000 --n-steps 5000", "commit":
      "81f37bdb94a8fcc9bfe3f87a12a281a993174885-dirty", "created": "2026-12-14T15:13:12Z",
      "algorithm": "GAIL (TRPO generator, sb3-contrib)", "seed": 0, "steps": 1500000,
      "pairs": 200, "expert_noise": 0.0, "hyperparameters": {"n_steps": 5000, "cg_damping":
      0.1, "n_critic_updates": 5, "gae_lambda": 0.97, "gamma": 0.995}, "training_wall_time_s":
      1381, "evaluation": {"return_mean": 3496.7, "return_std": 57.9, "episodes":
      10, "seeds": "100..109", "returns": [3427.4, 3453.1, 3498.5, 3642.4, 3538.1,
      3465.8, 3459.4, 3506.1, 3462.3, 3513.9]}}, "commit": "aa1a435c79fbf31d1403588a3fcef44eadd72bec-dirty",
      "config": {"environment": "Walker2d", "method": "implant", "bundle": "/work/main/models/walker2d/gail",
      "budget": 20, "horizon": 50, "gamma": 0.995, "rollout_policy": "mean", "seed":
      1, "episodes": 1, "max_episode_steps": 1000, "mode": "realtime", "real_time_factor":
      1.0, "deadline_ms": 0.0, "warm_start": true, "latency_compensation": true, "adaptive_horizon":
      true, "preempt": true, "threads": 1, "perturbation": {"kind": "transition",
      "sigma": 0.005, "mode": "test", "threshold": 2.5, "seed": 1}, "record": true,
      "compression": "zstd", "output": "/work/main/results/realtime/runs/Walker2d__implant__transition_0.005__seed1",
      "domain_id": 88, "startup_timeout_s": 60.0, "report": true}}'
