# Ant-v5 as Gymnasium 1.4.0 defines it (its defaults): a task file of implant_core (docs/your-robot.md says every key).
name: Ant
gym_id: Ant-v5
model: ant.xml                  # the MJCF, relative to this file (Gymnasium's, unchanged)
actuators: 8
frame_skip: 5
max_episode_steps: 1000
observation:
  exclude_qpos: ["root:x", "root:y"]   # a free joint's entries are <joint>:x, y, z, qw, qx, qy, qz
  qvel_clip: null
  data:                         # MjData rows appended after qpos and qvel, flattened
    - {field: cfrc_ext, from_row: 1, clip: [-1.0, 1.0]}   # the bodies' contact forces, the world's left out
reward:
  forward: {body: torso, axis: x}      # the x-velocity of the torso's origin
  forward_weight: 1.0
  ctrl_cost_weight: 0.5
  contact_cost: {weight: 5.0e-4, force_range: [-1.0, 1.0]}  # each cfrc_ext entry clipped, squared, summed
  healthy_reward: 1.0
termination:
  healthy:
    - {finite: state}
    - {qpos: "root:z", range: [0.2, 1.0], closed: true}
reset:
  noise_scale: 0.1
  qvel_noise: normal
planning: {budget: 20, horizon: 10}   # not the paper's (it has no Ant): H * dt = 0.5 s, as Hopper's 50 * 0.008 s
nuisance: {velocity_threshold: 2.0}   # ours, not yet checked against an Ant expert (#30 item 5)
reference_returns:                    # what published agents score, on v3 (whose contact forces read zero)
  source: "rl-baselines3-zoo benchmark.md, Ant-v3, 1M steps, one run each"
  returns: {SAC: 4616, TQC: 3339, TD3: 5813}
