# HalfCheetah-v5 as Gymnasium 1.4.0 defines it: a task file of implant_core (docs/your-robot.md says every key).
name: HalfCheetah
gym_id: HalfCheetah-v5
model: half_cheetah.xml         # the MJCF, relative to this file (Gymnasium's but for settotalmass: total_mass)
total_mass: 14.0                # bodies' masses and inertias scaled to this total after compiling
actuators: 6
frame_skip: 5
max_episode_steps: 1000
observation:
  exclude_qpos: [rootx]
  qvel_clip: null
reward:
  forward: rootx
  forward_weight: 1.0
  ctrl_cost_weight: 0.1
  healthy_reward: 0.0
termination: null               # never ends early (only the time limit)
reset:
  noise_scale: 0.1
  qvel_noise: normal
planning: {budget: 2, horizon: 10}
nuisance: {velocity_threshold: 6.0}
