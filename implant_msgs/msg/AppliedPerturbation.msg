# What the perturbation node injected for one step, so that a recording shows exactly what was applied.
# header.stamp is the stamp of the joint_states message (state) of the step.
std_msgs/Header header

# none | motor | transition | action_nuisance | state_nuisance
string kind
# Noise standard deviation (motor, transition), 0 otherwise.
float64 sigma
# The action as the planner sent it, and as forwarded to the simulator (equal unless motor noise is on).
float64[] nominal_action
float64[] applied_action
# The noise drawn: per action dimension (motor), per qpos then qvel entry (transition), or the nuisance features.
float64[] noise
