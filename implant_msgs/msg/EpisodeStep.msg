# Per-step episode information from the simulator, published after every environment step and at each reset.
# header.stamp is the sim time of the state reached by this step (the same stamp as its joint_states message).
std_msgs/Header header

# Environment name (a shipped one, Hopper | HalfCheetah | Walker2d | Ant | Humanoid, or a task file's robot).
string environment
# Episode number since the node started (0-based) and its seed (-1 when drawn from the running generator).
uint32 episode
int64 seed
# Steps taken in this episode (0 for the message that announces a reset).
uint32 step
# Steps taken since the node started, over all episodes.
uint64 total_steps
# True reward of this step and the episode's undiscounted return so far.
float64 reward
float64 episode_return
# Root x position and forward velocity after the step.
float64 x_position
float64 x_velocity
# The action that was applied (after clipping to the action bounds).
float64[] action
# Age of the applied action in control periods: this step minus the step of the newest state the decision behind
# it used (0: decided from this step's own state, as in lockstep). -1: no stamped action yet (the initial hold at
# the start of an episode) or an untagged command.
int32 action_age
# Control periods between the step the applied action was computed for and this step (0: on time; 1 or more: it
# arrived late or is held past its step). -1 as for action_age.
int32 action_lag
# Real time: control periods from the publication of the state the applied action answers to the action's arrival
# at the simulator (the whole loop: transport both ways and the decision). -1 when unknown (lockstep, no action).
float64 action_latency
# Whether the episode ended at this step: terminated (unhealthy state) or truncated (time limit, instability).
bool terminated
bool truncated
# Why the episode ended: "" while running, "unhealthy", "time_limit", "unstable simulation: ..." or "reset".
string reason
