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

import mujoco
import numpy as np
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from implant_core.envs import ENV_NAMES, Environment, canonical_env_name
from implant_msgs.msg import ActionCommand, StateComplement

WORLD_FRAME = "world"


def ros_transport_problem(env: Environment) -> str | None:
    """Why the nodes cannot carry ``env``'s state, or None when they can: ``joint_states`` carries the slide and
    hinge joints, ``sim/odometry`` a floating base (one free joint on a body of the world), and
    ``sim/state_complement`` that base to the bit and the MjData rows the task observes (Ant's contact forces)."""
    if env.ball_joints:
        return (f"{env.name} has ball joints ({', '.join(env.ball_joints)}), which no message of the nodes carries "
                "yet (offline evaluation and training run it)")
    if len(env.free_joints) > 1 or (env.free_joints and not env.free_joints[0].on_world):
        return (f"{env.name}'s free joints ({', '.join(f.joint for f in env.free_joints)}) are not one floating "
                "base: sim/odometry carries one free joint on a body of the world (offline evaluation and "
                "training run it)")
    return None


# The shipped environments the nodes run: those whose whole state the nodes' messages carry.
ROS_ENV_NAMES: tuple[str, ...] = tuple(n for n in ENV_NAMES if ros_transport_problem(Environment.named(n)) is None)
# In words, for the nodes' environment parameters.
ROS_ENVIRONMENTS = f"one of {', '.join(ROS_ENV_NAMES)}, or a task file's path (docs/your-robot.md)"


def ros_environment_problem(value: object) -> str | None:
    """Why the nodes cannot run ``value`` as their environment (a shipped name or a task file's path), or None."""
    try:
        env = Environment.named(canonical_env_name(value))  # type: ignore[arg-type]
    except ValueError as error:  # TaskFileError included: the file, the key, the reason
        return str(error)
    reason = ros_transport_problem(env)
    return f"not through the nodes: {reason}" if reason else None


def time_from_ns(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def ns_from_time(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def joint_state_from_state(
    env: Environment, qpos: np.ndarray, qvel: np.ndarray, effort: np.ndarray | None, stamp_ns: int,
) -> JointState:
    """A JointState with every slide and hinge joint's full (unclipped) position and velocity, by name, and its
    actuator effort (``effort``: one value per such joint). A floating base travels on :func:`odometry_from_state`.
    """
    reason = ros_transport_problem(env)
    if reason:
        raise ValueError(reason)
    msg = JointState()
    msg.header.stamp = time_from_ns(stamp_ns)
    msg.name = list(env.scalar_joints)
    msg.position = np.asarray(qpos, dtype=np.float64)[env.scalar_qpos].tolist()
    msg.velocity = np.asarray(qvel, dtype=np.float64)[env.scalar_qvel].tolist()
    if effort is not None:
        msg.effort = np.asarray(effort, dtype=np.float64).tolist()
    return msg


def _unit(quat: np.ndarray) -> np.ndarray:
    """The rotation a quaternion stands for: MuJoCo normalizes a free joint's (a reset's noise leaves it off unit
    length) wherever it uses it."""
    unit = np.array(quat, dtype=np.float64)
    mujoco.mju_normalize4(unit)
    return unit


def odometry_from_state(env: Environment, qpos: np.ndarray, qvel: np.ndarray, stamp_ns: int) -> Odometry:
    """The floating base's pose and twist as nav_msgs/Odometry (REP 105): frame ``world``, child frame the root
    body; the twist in the child frame (MuJoCo's free joint holds the linear velocity in the world frame: it is
    turned into the body's, the angular velocity is the body's already). The orientation is qpos' quaternion as it
    is (unit length but after a reset, whose noise MuJoCo normalizes away where it uses it), so that the state
    comes back whole. Covariances 0: a simulator's state."""
    root = env.free_joints[0]
    a, d = root.qpos_address, root.dof_address
    qpos, qvel = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
    msg = Odometry()
    msg.header.stamp = time_from_ns(stamp_ns)
    msg.header.frame_id, msg.child_frame_id = WORLD_FRAME, root.body
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = (float(v) for v in qpos[a:a + 3])
    o.w, o.x, o.y, o.z = (float(v) for v in qpos[a + 3:a + 7])
    inverse = np.empty(4)
    mujoco.mju_negQuat(inverse, _unit(qpos[a + 3:a + 7]))
    linear = np.empty(3)
    mujoco.mju_rotVecQuat(linear, qvel[d:d + 3], inverse)
    t = msg.twist.twist
    t.linear.x, t.linear.y, t.linear.z = (float(v) for v in linear)
    t.angular.x, t.angular.y, t.angular.z = (float(v) for v in qvel[d + 3:d + 6])
    return msg


def state_complement(env: Environment, qpos: np.ndarray, qvel: np.ndarray, features: np.ndarray | None,
                     stamp_ns: int) -> StateComplement:
    """What joint_states and sim/odometry do not carry of a state to the bit: the free joints' qpos and qvel
    entries as MuJoCo holds them and the observed MjData rows (:meth:`Simulation.data_features`)."""
    msg = StateComplement()
    msg.header.stamp = time_from_ns(stamp_ns)
    qpos, qvel = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
    msg.base_position = [float(v) for f in env.free_joints for v in qpos[f.qpos_address:f.qpos_address + 7]]
    msg.base_velocity = [float(v) for f in env.free_joints for v in qvel[f.dof_address:f.dof_address + 6]]
    if features is not None:
        msg.observed_data = np.asarray(features, dtype=np.float64).tolist()
    return msg


def state_from_messages(env: Environment, joint_state: JointState, odometry: Odometry | None = None,
                        complement: StateComplement | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The full state (qpos, qvel) of ``env`` from a JointState (joints matched by name, extra ones ignored) and,
    for a floating base, the same stamp's :class:`StateComplement` (exact: what the stack's nodes use) or
    Odometry (the twist comes back from the body's frame to rounding, about 1e-16 of the speed: a robot's own
    odometry, a bag of another source).

    :raises ValueError: when a joint or the floating base is missing, the arrays are inconsistent, or a value is
        not finite.
    """
    reason = ros_transport_problem(env)
    if reason:
        raise ValueError(reason)
    names = list(joint_state.name)
    if len(joint_state.position) != len(names) or len(joint_state.velocity) != len(names):
        raise ValueError(f"joint_states has {len(names)} names but {len(joint_state.position)} positions and "
                         f"{len(joint_state.velocity)} velocities")
    index = {name: i for i, name in enumerate(names)}
    missing = [j for j in env.scalar_joints if j not in index]
    if missing:
        raise ValueError(f"joint_states lacks joints {missing} of {env.name}")
    order = [index[j] for j in env.scalar_joints]
    qpos, qvel = np.zeros(env.nq), np.zeros(env.nv)
    qpos[env.scalar_qpos] = np.asarray(joint_state.position, dtype=np.float64)[order]
    qvel[env.scalar_qvel] = np.asarray(joint_state.velocity, dtype=np.float64)[order]
    if env.free_joints:
        root = env.free_joints[0]
        a, d = root.qpos_address, root.dof_address
        if complement is not None:
            if len(complement.base_position) != 7 or len(complement.base_velocity) != 6:
                raise ValueError(f"sim/state_complement has {len(complement.base_position)} base positions and "
                                 f"{len(complement.base_velocity)} velocities, {env.name}'s floating base 7 and 6")
            qpos[a:a + 7] = complement.base_position
            qvel[d:d + 6] = complement.base_velocity
        elif odometry is not None:
            if odometry.child_frame_id != root.body:
                raise ValueError(f"sim/odometry is of {odometry.child_frame_id!r}, not {env.name}'s root body "
                                 f"{root.body!r}")
            p, o = odometry.pose.pose.position, odometry.pose.pose.orientation
            qpos[a:a + 7] = (p.x, p.y, p.z, o.w, o.x, o.y, o.z)
            t = odometry.twist.twist
            linear = np.empty(3)
            mujoco.mju_rotVecQuat(linear, np.array([t.linear.x, t.linear.y, t.linear.z]), _unit(qpos[a + 3:a + 7]))
            qvel[d:d + 3] = linear
            qvel[d + 3:d + 6] = (t.angular.x, t.angular.y, t.angular.z)
        else:
            raise ValueError(f"{env.name}'s floating base needs the sim/state_complement (or sim/odometry) of the "
                             "same stamp")
    if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))):
        raise ValueError("the state holds non-finite positions or velocities")
    return qpos, qvel


def state_from_joint_state(env: Environment, msg: JointState) -> tuple[np.ndarray, np.ndarray]:
    """The full state of a robot without a floating base from its JointState (:func:`state_from_messages`)."""
    return state_from_messages(env, msg)


def features_from_complement(env: Environment, msg: StateComplement) -> np.ndarray:
    """The observed MjData rows of a ``sim/state_complement`` message.

    :raises ValueError: on a wrong length or a non-finite value."""
    features = np.asarray(msg.observed_data, dtype=np.float64)
    if features.shape != (env.data_dim,):
        raise ValueError(f"sim/state_complement has {features.size} observed values, {env.name} observes "
                         f"{env.data_dim}")
    if not np.all(np.isfinite(features)):
        raise ValueError("sim/state_complement holds non-finite observed values")
    return features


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
