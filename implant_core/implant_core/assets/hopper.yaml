# Hopper-v5 as Gymnasium 1.4.0 defines it: a task file of implant_core (docs/your-robot.md says every key).
name: Hopper
gym_id: Hopper-v5
model: hopper.xml               # the MJCF, relative to this file (Gymnasium's, unchanged)
actuators: 3                    # checked against the model
frame_skip: 4
max_episode_steps: 1000
observation:
  exclude_qpos: [rootx]         # qpos entries left out of the observation, by joint name
  qvel_clip: 10.0               # joint velocities clipped to +-this (null: not clipped)
reward:
  forward: rootx                # forward velocity: the rate of change of this qpos entry
  forward_weight: 1.0
  ctrl_cost_weight: 0.001
  healthy_reward: 1.0
termination:                    # healthy while every range holds (open intervals); unhealthy ends the episode
  healthy:
    - {qpos: rootz, range: [0.7, .inf]}
    - {qpos: rooty, range: [-0.2, 0.2]}
    - {state_from: 2, range: [-100.0, 100.0]}   # every entry of concat(qpos, qvel) from index 2 on
reset:
  noise_scale: 0.005
  qvel_noise: uniform           # uniform: U(-s, s); normal: s * N(0, 1)
planning: {budget: 20, horizon: 50}   # the paper's B and H
nuisance: {velocity_threshold: 2.0}   # forward velocity above which the state-nuisance flag is 1
