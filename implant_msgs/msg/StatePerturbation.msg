# A perturbation of the simulated state: the simulator adds these deltas to the state right after it applies the
# action of the step identified by header.stamp (the stamp of the joint_states message that step started from).
# Used for transition noise; in lockstep the simulator applies an action and its perturbation together.
std_msgs/Header header

# The qpos entries delta_position refers to, by name (any order; the simulator maps them by name, missing ones get
# no delta): a slide or hinge joint's name, a free joint's <joint>:x, y, z, qw, qx, qy, qz.
string[] joint_names
# The qvel entries delta_velocity refers to: empty when they are joint_names' (every joint a slide or hinge),
# otherwise by name, a free joint's <joint>:vx, vy, vz, wx, wy, wz.
string[] velocity_names
# Deltas added to those positions (qpos) and velocities (qvel).
float64[] delta_position
float64[] delta_velocity
