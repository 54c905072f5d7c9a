"""Conversions between ROS messages and implant_core's arrays.

Stamps: the simulator stamps each state with its sim time, kept as an integer number of nanoseconds that grows
across episodes (never reset), so a stamp identifies one simulator step. Messages that belong to a step
(commands, state perturbations, nuisance features, planner diagnostics) carry the stamp of the state they were
computed from: actions travel as ``implant_msgs/ActionCommand`` (header stamp = the state the decision used,
``target_stamp`` = the step it was computed for). A plain ``std_msgs/Float64MultiArray`` on ``sim/commands`` has no
stamp and is taken as meant for the current step, as a forward-command client sends it.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from implant_core.envs import ENV_NAMES, Environment, canonical_env_name
from implant_msgs.msg import ActionCommand


def carried_by_joint_states(env: Environment) -> str | None:
    """Why a JointState cannot carry ``env``'s state through the nodes, or None when it can (every joint a
    1-dof slide or hinge, nothing observed beyond qpos and qvel)."""
    if not env.one_dof_joints:
        return (f"{env.name} has a free or ball joint: its pose needs sim/odometry, which the nodes do not publish "
                "yet (offline evaluation and training run it)")
    if env.data_dim:
        return (f"{env.name} observes MjData rows ({', '.join(f.field for f in env.spec.observed_data)}) that the "
                "nodes do not carry yet (offline evaluation and training run it)")
    return None


# The shipped environments the nodes run: those whose whole state a JointState carries.
ROS_ENV_NAMES: tuple[str, ...] = tuple(n for n in ENV_NAMES if carried_by_joint_states(Environment.named(n)) is None)
# In words, for the nodes' environment parameters.
ROS_ENVIRONMENTS = f"one of {', '.join(ROS_ENV_NAMES)}, or a task file's path (docs/your-robot.md)"


def ros_environment_problem(value: object) -> str | None:
    """Why the nodes cannot run ``value`` as their environment (a shipped name or a task file's path), or None."""
    try:
        env = Environment.named(canonical_env_name(value))  # type: ignore[arg-type]
    except ValueError as error:  # TaskFileError included: the file, the key, the reason
        return str(error)
    reason = carried_by_joint_states(env)
    return f"not through the nodes yet: {reason}" if reason else None


def time_from_ns(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def ns_from_time(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def joint_state_from_state(
    env: Environment, qpos: np.ndarray, qvel: np.ndarray, effort: np.ndarray | None, stamp_ns: int,
) -> JointState:
    """A JointState with every named joint's full (unclipped) position and velocity and its actuator effort."""
    reason = carried_by_joint_states(env)
    if reason:
        raise ValueError(reason)
    msg = JointState()
    msg.header.stamp = time_from_ns(stamp_ns)
    msg.name = list(env.joint_names)
    msg.position = np.asarray(qpos, dtype=np.float64).tolist()
    msg.velocity = np.asarray(qvel, dtype=np.float64).tolist()
    if effort is not None:
        msg.effort = np.asarray(effort, dtype=np.float64).tolist()
    return msg


def state_from_joint_state(env: Environment, msg: JointState) -> tuple[np.ndarray, np.ndarray]:
    """The full state (qpos, qvel) of ``env`` from a JointState, joints matched by name (extra ones ignored).

    :raises ValueError: when a joint is missing, the arrays are inconsistent, or a value is not finite.
    """
    reason = carried_by_joint_states(env)
    if reason:
        raise ValueError(reason)
    names = list(msg.name)
    if len(msg.position) != len(names) or len(msg.velocity) != len(names):
        raise ValueError(f"joint_states has {len(names)} names but {len(msg.position)} positions and "
                         f"{len(msg.velocity)} velocities")
    index = {name: i for i, name in enumerate(names)}
    missing = [j for j in env.joint_names if j not in index]
    if missing:
        raise ValueError(f"joint_states lacks joints {missing} of {env.name}")
    order = [index[j] for j in env.joint_names]
    qpos = np.asarray(msg.position, dtype=np.float64)[order]
    qvel = np.asarray(msg.velocity, dtype=np.float64)[order]
    if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))):
        raise ValueError("joint_states holds non-finite positions or velocities")
    return qpos, qvel


def make_action_command(action: np.ndarray, stamp_ns: int, target_stamp_ns: int | None = None,
                        plan: np.ndarray | None = None) -> ActionCommand:
    """An action answering the state of ``stamp_ns``, computed for the step ``target_stamp_ns`` (default: the
    same), with the actions ``plan`` (rows) planned for the steps after it."""
    msg = ActionCommand()
    msg.header.stamp = time_from_ns(stamp_ns)
    msg.target_stamp = time_from_ns(stamp_ns if target_stamp_ns is None else target_stamp_ns)
    msg.action = np.asarray(action, dtype=np.float64).tolist()
    if plan is not None and len(plan):
        msg.plan = np.asarray(plan, dtype=np.float64).ravel().tolist()
    return msg


def check_action(values, dim: int) -> np.ndarray:
    """The action values of a command as an array.

    :raises ValueError: on a wrong length or a non-finite value.
    """
    action = np.asarray(values, dtype=np.float64)
    if action.shape != (dim,):
        raise ValueError(f"command has {action.size} values, expected {dim}")
    if not np.all(np.isfinite(action)):
        raise ValueError(f"command holds non-finite values {action.tolist()}")
    return action


def parse_action_command(msg: ActionCommand, dim: int) -> tuple[int, int, np.ndarray]:
    """(state stamp, target stamp, actions) of a stamped command; ``actions`` has a row for the target step and
    one for each planned step after it.

    :raises ValueError: on a wrong length, a non-finite value, or a target before the state it answers.
    """
    stamp, target = ns_from_time(msg.header.stamp), ns_from_time(msg.target_stamp)
    if target < stamp:
        raise ValueError(f"target stamp {target} is before the state stamp {stamp}")
    first = check_action(msg.action, dim)
    if not len(msg.plan):
        return stamp, target, first[None]  # lockstep's command: no plan after it
    plan = np.asarray(msg.plan, dtype=np.float64)
    if plan.size % dim:
        raise ValueError(f"plan has {plan.size} values, not a multiple of {dim}")
    if not np.all(np.isfinite(plan)):
        raise ValueError("plan holds non-finite values")
    return stamp, target, np.vstack([first, plan.reshape(-1, dim)])


def dt_ns(env: Environment) -> int:
    """The environment's control period in integer nanoseconds (exact for all three environments)."""
    value = env.dt * 1e9
    assert math.isclose(value, round(value), abs_tol=1e-3)
    return int(round(value))
