# What the standard messages of a state (joint_states, sim/odometry) do not carry to the bit, for the stack's own
# nodes, with the stamp of the state's joint_states message. The simulator publishes it for a robot with a floating
# base or observed MjData rows, and the planner and perturbation nodes take a state from joint_states and this:
# planning and the perturbations' noise are keyed by the state's exact bits, and sim/odometry's twist (REP 105: in
# the body's frame) comes back to MuJoCo's frames only to rounding.
std_msgs/Header header

# The free joints' qpos and qvel entries as MuJoCo holds them (per free joint: x, y, z, qw, qx, qy, qz, and vx,
# vy, vz in the parent's frame, wx, wy, wz in the body's), in the model's joint order.
float64[] base_position
float64[] base_velocity
# The MjData rows the task observes beside qpos and qvel (Ant's contact forces cfrc_ext), as the simulator read them
# after the step: the task file's observation.data in order, each field's rows flattened.
float64[] observed_data
