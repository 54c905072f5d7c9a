# Humanoid-v5 as Gymnasium 1.4.0 defines it (its defaults): a task file of implant_core (docs/your-robot.md).
name: Humanoid
gym_id: Humanoid-v5
model: humanoid.xml             # the MJCF, relative to this file (Gymnasium's, unchanged)
actuators: 17
frame_skip: 5
max_episode_steps: 1000
observation:
  exclude_qpos: ["root:x", "root:y"]
  qvel_clip: null
  data:                         # MjData rows appended after qpos and qvel, flattened, unclipped
    - {field: cinert, from_row: 1}          # the bodies' inertia about the center of mass
    - {field: cvel, from_row: 1}            # their velocities at it
    - {field: qfrc_actuator, from_row: 6}   # the actuator forces on the joints (the root's six left out)
    - {field: cfrc_ext, from_row: 1}        # the contact forces
reward:
  forward: {center_of_mass: true, axis: x}  # the x-velocity of the robot's center of mass
  forward_weight: 1.25
  ctrl_cost_weight: 0.1
  ctrl_cost_of: ctrl            # Gymnasium squares MjData's float64 ctrl, not the action as given
  contact_cost: {weight: 5.0e-7, cost_max: 10.0}   # the squared contact forces' cost, capped at 10
  healthy_reward: 5.0
termination:
  healthy:
    - {qpos: "root:z", range: [1.0, 2.0]}
reset:
  noise_scale: 0.01
  qvel_noise: uniform
planning: {budget: 20, horizon: 10}   # not the paper's (it has no Humanoid): H * dt = 0.15 s
nuisance: {velocity_threshold: 1.0}   # ours, not checked against an expert (none trained here)
reference_returns:                    # what published agents score, on v3 (whose contact forces read zero)
  source: "rl-baselines3-zoo benchmark.md, Humanoid-v3, 2M steps, one run each"
  returns: {SAC: 6232, TQC: 7239, TD3: 5567}
