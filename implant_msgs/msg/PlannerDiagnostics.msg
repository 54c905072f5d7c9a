# One planning decision of the planner node (published for every decision).
# header.stamp is the stamp of the joint_states message the decision was made for (sim time).
std_msgs/Header header

# Method that chose the action: implant | policy | reward_only | expert.
string method
# Environment name (a shipped one, Hopper | HalfCheetah | Walker2d | Ant | Humanoid, or a task file's robot).
string environment
# Planning budget B (number of candidate first actions) and horizon H (rollout steps); 0 for non-planning methods.
uint32 budget
uint32 horizon
# Discount used in the return estimate.
float64 gamma
# Rollout policy after the first action: mean | sample | uniform | mixture ("" for non-planning methods).
string rollout_policy

# Action dimension; candidate_actions holds budget * action_dim values, candidate by candidate.
uint32 action_dim
# The action published on the action topic.
float64[] chosen_action
# Every candidate's first action, row-major (budget rows of action_dim values).
float64[] candidate_actions
# Every candidate's estimated return: sum_{t<H} gamma^t r(s_t, a_t) + gamma^H V(s_H) (no bootstrap past termination).
float64[] candidate_returns
# Index of the chosen candidate in candidate_actions (-1 when no candidate was scored, e.g. a fallback).
int32 chosen_index

# Real time: the horizon the plan was started with (adaptive) and the depth every candidate reached (a deadline
# or a newer state can stop a plan early); in lockstep both are the configured horizon.
uint32 horizon_started
uint32 horizon_reached
# Real time: the sim time of the step the action was computed for (header.stamp plus the compensated steps), the
# steps the planner predicted ahead through the actions in flight (latency compensation), and whether candidate 0
# was the previous plan shifted (warm start).
builtin_interfaces/Time target_stamp
uint32 compensated_steps
bool warm_started

# Wall-clock time spent planning, milliseconds (real time: from the state's arrival to the action's publication).
float64 planning_time_ms
# Deadline in milliseconds (0 = no deadline, as in lockstep).
float64 deadline_ms
# False when the deadline passed before planning finished.
bool deadline_met
# What was published instead of a finished plan: "" (none), "policy_mean" or "best_so_far" (the deadline passed),
# "preempted" (a newer state arrived; the best candidate so far).
string fallback
# Decisions made and deadlines missed since the node started.
uint64 decisions
uint64 deadline_misses
