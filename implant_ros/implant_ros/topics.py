"""Topic and service names of the stack (relative, so a namespace or remapping moves them together)."""

JOINT_STATES = "joint_states"
"""sensor_msgs/JointState: the simulator's full state, every step."""
SIM_ACTION = "sim/action"
"""implant_msgs/ActionCommand: the stamped action the simulator applies (from the perturbation node)."""
SIM_COMMANDS = "sim/commands"
"""std_msgs/Float64MultiArray: an untagged action for the current step, as ros2_control's forward-command clients
send it."""
STATE_PERTURBATION = "sim/state_perturbation"
"""implant_msgs/StatePerturbation: deltas the simulator adds to the next state (transition noise)."""
EPISODE_STEP = "sim/episode_step"
"""implant_msgs/EpisodeStep: true reward, return, termination, every step."""
RESET_SERVICE = "sim/reset"
PAUSE_SERVICE = "sim/set_pause"
STEP_SERVICE = "sim/step"

PLANNER_ACTION = "planner/action"
"""implant_msgs/ActionCommand: the planner's chosen action (into the perturbation node)."""
PLANNER_DIAGNOSTICS = "planner/diagnostics"
"""implant_msgs/PlannerDiagnostics: every decision."""

NUISANCE_FEATURES = "perturbation/nuisance"
"""implant_msgs/NuisanceFeatures: the confounding features the planner's observation carries."""
APPLIED_PERTURBATION = "perturbation/applied"
"""implant_msgs/AppliedPerturbation: what the perturbation node injected, every step."""

CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
