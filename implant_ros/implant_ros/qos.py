"""QoS profiles of the stack's topics.

The lockstep loop waits on every message of the state/command cycle, so a dropped message would stall it:
those topics are reliable. ``/clock`` follows the ROS convention (best effort, depth 1).
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LOOP_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      durability=DurabilityPolicy.VOLATILE)
"""joint_states, commands, state perturbations, nuisance features, planner diagnostics, episode steps.

A reliable writer with keep-last history drops samples a slow reader has not acknowledged once its history is
full, so the depth is generous: bursts (stepping a paused simulator N steps, replaying a bag fast) fit in it."""

CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
"""/clock, as ROS's convention."""

DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
"""/diagnostics."""

STATE_QOS = LOOP_QOS
"""joint_states. Not latched (a latched depth would replay old states to a late joiner); instead the simulator
re-sends the state that waits for a command when a subscriber joins, so answer each stamp once."""
