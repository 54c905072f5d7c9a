# A perturbation of the simulated state: the simulator adds these deltas to the state right after it applies the
# action of the step identified by header.stamp (the stamp of the joint_states message that step started from).
# Used for transition noise; in lockstep the simulator applies an action and its perturbation together.
std_msgs/Header header

# Joint names the deltas refer to (any order; the simulator maps them by name, missing joints get no delta).
string[] joint_names
# Deltas added to the joints' positions (qpos) and velocities (qvel).
float64[] delta_position
float64[] delta_velocity
