"""Small client nodes the in-process tests drive the stack's nodes with."""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from implant_msgs.msg import ActionCommand, EpisodeStep, StateComplement, StatePerturbation
from implant_ros import topics
from implant_ros.conversions import make_action_command, ns_from_time
from implant_ros.qos import CLOCK_QOS, LOOP_QOS, STATE_QOS


class SimClient(Node):
    """Records everything the simulator publishes and sends it commands and state perturbations."""

    def __init__(self, context, name: str = "sim_client") -> None:
        super().__init__(name, context=context)
        self.states: list[JointState] = []
        self.steps: list[EpisodeStep] = []
        self.clock: list[int] = []
        self.odometry: list[Odometry] = []
        self.complements: list[StateComplement] = []
        self.create_subscription(JointState, topics.JOINT_STATES, self.states.append, STATE_QOS)
        self.create_subscription(Odometry, topics.ODOMETRY, self.odometry.append, STATE_QOS)
        self.create_subscription(StateComplement, topics.STATE_COMPLEMENT, self.complements.append, STATE_QOS)
        self.create_subscription(EpisodeStep, topics.EPISODE_STEP, self.steps.append, LOOP_QOS)
        self.create_subscription(Clock, topics.CLOCK, lambda m: self.clock.append(ns_from_time(m.clock)), CLOCK_QOS)
        self.command_pub = self.create_publisher(ActionCommand, topics.SIM_ACTION, LOOP_QOS)
        self.untagged_pub = self.create_publisher(Float64MultiArray, topics.SIM_COMMANDS, LOOP_QOS)
        self.perturbation_pub = self.create_publisher(StatePerturbation, topics.STATE_PERTURBATION, LOOP_QOS)

    @property
    def last_stamp(self) -> int:
        return ns_from_time(self.states[-1].header.stamp)

    def send(self, action, tagged: bool = True, stamp: int | None = None, target: int | None = None) -> None:
        """A stamped command on sim/action (for the newest state unless ``stamp``), or an untagged one."""
        if not tagged:
            self.send_raw(action)
            return
        stamp = self.last_stamp if stamp is None else stamp
        self.command_pub.publish(make_action_command(np.asarray(action, dtype=float), stamp, target))

    def send_raw(self, values) -> None:
        """An untagged forward-command message on sim/commands."""
        msg = Float64MultiArray()
        msg.data = [float(v) for v in values]
        self.untagged_pub.publish(msg)

    def perturb(self, joint_names, dqpos, dqvel, stamp: int | None = None) -> None:
        msg = StatePerturbation()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.last_stamp if stamp is None else stamp,
                                                                1_000_000_000)
        msg.joint_names = list(joint_names)
        msg.delta_position = [float(x) for x in dqpos]
        msg.delta_velocity = [float(x) for x in dqvel]
        self.perturbation_pub.publish(msg)

    def connected(self, count: int = 1) -> bool:
        return min(self.command_pub.get_subscription_count(), self.untagged_pub.get_subscription_count()) >= count


class LifecycleClient(Node):
    """Drives one managed node through its lifecycle services, as `ros2 lifecycle set` does."""

    def __init__(self, context, node_name: str) -> None:
        from lifecycle_msgs.srv import ChangeState, GetState

        super().__init__(f"lifecycle_client_for_{node_name}", context=context)
        self.change_client = self.create_client(ChangeState, f"{node_name}/change_state")
        self.state_client = self.create_client(GetState, f"{node_name}/get_state")

    def state(self, executor) -> str:
        from lifecycle_msgs.srv import GetState

        from tests.conftest import call_service

        return call_service(executor, self.state_client, GetState.Request()).current_state.label

    def change(self, executor, transition: int) -> bool:
        from lifecycle_msgs.srv import ChangeState

        from tests.conftest import call_service

        request = ChangeState.Request()
        request.transition.id = transition
        return call_service(executor, self.change_client, request).success
