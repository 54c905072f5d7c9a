# Walker2d-v5 as Gymnasium 1.4.0 defines it: a task file of implant_core (docs/your-robot.md says every key).
name: Walker2d
gym_id: Walker2d-v5
model: walker2d_v5.xml
actuators: 6
frame_skip: 4
max_episode_steps: 1000
observation:
  exclude_qpos: [rootx]
  qvel_clip: 10.0
reward:
  forward: rootx
  forward_weight: 1.0
  ctrl_cost_weight: 0.001
  healthy_reward: 1.0
termination:
  healthy:
    - {qpos: rootz, range: [0.8, 2.0]}
    - {qpos: rooty, range: [-1.0, 1.0]}
reset:
  noise_scale: 0.005
  qvel_noise: uniform
planning: {budget: 20, horizon: 50}
nuisance: {velocity_threshold: 2.5}
