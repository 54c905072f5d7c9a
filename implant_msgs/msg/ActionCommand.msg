# An action for the simulator, stamped with the state it answers: planner -> perturbation node -> simulator.
# header.stamp is the sim time of the newest simulator state the decision used; the simulator measures the age of
# the action it applies from it. (Plain forward-command clients send std_msgs/Float64MultiArray on sim/commands.)
std_msgs/Header header

# Sim time of the step the action was computed for: header.stamp, or a later step when the planner planned from
# the state it predicted for the moment the action acts (latency compensation).
builtin_interfaces/Time target_stamp

# One value per actuator, in the simulator's command order.
float64[] action

# The actions planned for the steps after target_stamp, len(action) values a step (row-major): the simulator follows
# them, one a step, until a newer command arrives, then holds the last (a time-indexed plan, as mujoco_mpc's
# planners give one). Empty: hold `action`.
float64[] plan
