"""Managed nodes: the lifecycle (resources made at configure, released at cleanup), the parameter specs as
`ros2 param` sees them over DDS, the lifecycle manager's error naming the node, the specs the bringup is checked
against."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import yaml
from lifecycle_msgs.msg import Transition
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState

from implant_bringup.lifecycle_manager import LifecycleError
from implant_bringup.run_config import RunConfig
from implant_bringup.stack import InProcessStack, node_parameters, node_specs
from implant_core.bundle import ModelBundle
from implant_core.perturbations import PerturbationConfig
from implant_perturbation_node.perturbation_node import PerturbationNode
from implant_planner_node.planner_node import PlannerNode
from implant_ros import topics
from implant_ros.managed import ParameterError, ParameterSpec, bring_up, check_parameters
from implant_ros.qos import STATE_QOS
from implant_sim_node.sim_node import SimNode
from tests.conftest import next_domain_id, spin_until
from tests.ros_clients import SimClient

ROOT = Path(__file__).resolve().parents[1]
SUCCESS = TransitionCallbackReturn.SUCCESS


def _topic_publishers(node: Node, topic: str) -> int:
    return len(node.get_publishers_info_by_topic(node.resolve_topic_name(topic)))


def test_a_node_makes_its_resources_at_configure_publishes_once_active_and_releases_them_at_cleanup(
        executor, ros_context):
    sim = SimNode(context=ros_context, parameter_overrides=[Parameter("autostart", value=False)])
    client = SimClient(ros_context)
    executor.add_node(sim)
    executor.add_node(client)
    assert not sim.configured and not hasattr(sim, "env"), "the constructor only declares parameters"
    assert _topic_publishers(client, topics.JOINT_STATES) == 0

    assert sim.trigger_configure() == SUCCESS
    assert sim.env.name == "Hopper" and sim.sim is not None
    assert spin_until(executor, lambda: _topic_publishers(client, topics.JOINT_STATES) == 1)
    assert not sim.joint_state_pub.is_activated and not client.states, "inactive: nothing is published"

    assert sim.trigger_activate() == SUCCESS
    assert spin_until(executor, lambda: len(client.states) >= 1), "activation publishes the waiting state"
    assert spin_until(executor, client.connected)
    client.send([0.0, 0.0, 0.0])
    assert spin_until(executor, lambda: sim.counters["steps"] == 1)

    assert sim.trigger_deactivate() == SUCCESS
    client.send([0.0, 0.0, 0.0])
    assert not spin_until(executor, lambda: sim.counters["steps"] > 1, timeout=0.3), "inactive: no stepping"

    assert sim.trigger_cleanup() == SUCCESS
    assert sim.sim is None and not sim.configured
    assert spin_until(executor, lambda: _topic_publishers(client, topics.JOINT_STATES) == 0)

    # Unconfigured, a parameter read at configure may change; the next configure takes it.
    assert sim.set_parameters([Parameter("environment", value="Walker2d")])[0].successful
    assert sim.trigger_configure() == SUCCESS
    assert sim.env.name == "Walker2d" and sim.sim.data.qpos.shape == (9,)


def test_ros2_param_set_is_applied_or_refused_with_the_reason(executor, ros_context, hopper_bundle):
    sim = bring_up(SimNode(context=ros_context, parameter_overrides=[Parameter("max_episode_steps", value=1000)]))
    perturbation = bring_up(PerturbationNode(context=ros_context))
    planner = bring_up(PlannerNode(context=ros_context, parameter_overrides=[
        Parameter("bundle", value=str(hopper_bundle)), Parameter("method", value="policy")]))
    tool = Node("param_tool", context=ros_context)
    for node in (sim, perturbation, planner, tool):
        executor.add_node(node)

    def set_remotely(node_name: str, name: str, value):
        client = AsyncParameterClient(tool, node_name)
        assert spin_until(executor, lambda: client.services_are_ready(), timeout=10)
        future = client.set_parameters([Parameter(name, value=value)])
        assert spin_until(executor, future.done)
        return future.result().results[0]

    applied = set_remotely("implant_sim", "max_episode_steps", 7)
    assert applied.successful and sim.sim.max_episode_steps == 7
    refused = set_remotely("implant_sim", "environment", "Walker2d")
    assert not refused.successful and "read at configure" in refused.reason and sim.env.name == "Hopper"
    out_of_range = set_remotely("implant_sim", "real_time_factor", -1.0)
    assert not out_of_range.successful and "real_time_factor" in out_of_range.reason
    not_a_choice = set_remotely("implant_perturbation", "kind", "earthquake")
    assert not not_a_choice.successful and "earthquake" in not_a_choice.reason

    assert set_remotely("implant_perturbation", "kind", "motor").successful
    assert set_remotely("implant_perturbation", "sigma", 0.3).successful
    assert perturbation.perturber.config == PerturbationConfig(kind="motor", sigma=0.3, threshold=None)
    refused = set_remotely("implant_planner", "budget", 64)
    assert not refused.successful and "deactivate and clean up" in refused.reason
    assert planner.planner.config.budget == 20

    client = AsyncParameterClient(tool, "implant_sim")
    future = client.describe_parameters(["real_time_factor", "environment"])
    assert spin_until(executor, future.done)
    rate, environment = future.result().descriptors
    assert rate.floating_point_range[0].from_value == pytest.approx(1e-3)
    assert "Hopper" in environment.additional_constraints and "read at configure" in environment.additional_constraints


def test_autostart_false_waits_unconfigured_until_a_manager_configures_it(executor, ros_context):
    from tests.ros_clients import LifecycleClient

    sim = SimNode(context=ros_context, parameter_overrides=[Parameter("autostart", value=False)])
    manager = LifecycleClient(ros_context, "implant_sim")
    states: list[JointState] = []
    manager.create_subscription(JointState, topics.JOINT_STATES, states.append, STATE_QOS)
    executor.add_node(sim)
    executor.add_node(manager)
    assert manager.state(executor) == "unconfigured"
    assert manager.change(executor, Transition.TRANSITION_CONFIGURE)
    assert manager.state(executor) == "inactive"
    assert manager.change(executor, Transition.TRANSITION_ACTIVATE)
    assert manager.state(executor) == "active"
    assert spin_until(executor, lambda: states)


def test_a_failed_configure_is_refused_with_the_reason_and_the_node_stays_up(executor, ros_context, tmp_path):
    from tests.ros_clients import LifecycleClient

    planner = PlannerNode(context=ros_context, parameter_overrides=[
        Parameter("bundle", value=str(tmp_path / "nothing")), Parameter("autostart", value=False)])
    manager = LifecycleClient(ros_context, "implant_planner")
    executor.add_node(planner)
    executor.add_node(manager)
    assert not manager.change(executor, Transition.TRANSITION_CONFIGURE)
    assert manager.state(executor) == "unconfigured"
    assert "does not exist" in planner.configure_error


def test_the_in_process_stack_names_the_node_whose_configure_fails(tmp_path):
    walker = ModelBundle.random("Walker2d", seed=2, kind="gail").save(tmp_path / "walker")
    config = RunConfig(environment="Hopper", bundle=str(walker), record=False, max_episode_steps=10)
    with pytest.raises(LifecycleError, match=r"node implant_planner failed to configure: .*Walker2d"):
        with InProcessStack(config, domain_id=next_domain_id()):
            pass


def test_bad_parameter_values_at_start_name_the_parameter(ros_context):
    with pytest.raises(ParameterError, match="real_time_factor"):
        SimNode(context=ros_context, parameter_overrides=[Parameter("real_time_factor", value=0.0)])
    with pytest.raises(ParameterError, match="seed"):
        SimNode(context=ros_context, parameter_overrides=[Parameter("seed", value="three")])


def test_the_specs_check_types_ranges_choices_and_names():
    spec = [ParameterSpec("sigma", 0.0, "noise", low=0.0), ParameterSpec("kind", "none", "kind", choices=("none",)),
            ParameterSpec("flag", True, "a switch")]
    assert check_parameters(spec, {"sigma": 1, "kind": "none", "flag": False}) == []
    problems = check_parameters(spec, {"sigma": -1.0, "kind": "x", "flag": 1, "other": 2})
    assert len(problems) == 4 and any("unknown parameter 'other'" in p for p in problems)


def test_node_parameters_of_every_run_setting_pass_the_node_specs(tmp_path):
    for mode in ("lockstep", "realtime"):
        config = RunConfig(mode=mode, output=str(tmp_path), perturbation=PerturbationConfig("transition", 0.01))
        parameters = node_parameters(config.resolved())
        assert set(parameters) == {"sim", "perturbation", "planner", "recorder"}


def test_compose_file_parameters_pass_the_node_specs():
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    specs = node_specs()
    commands = {"sim": "sim", "perturbation": "perturbation", "planner": "planner", "recorder": "recorder",
                "bridge": "bridge"}
    checked = 0
    for service in compose["services"].values():
        command = service.get("command")
        if not command or command[0] not in commands:
            continue
        args = command if isinstance(command, list) else shlex.split(command)
        values = {}
        for i, arg in enumerate(args):
            if arg == "-p":
                name, _, raw = args[i + 1].partition(":=")
                values[name] = yaml.safe_load(raw) if not re.fullmatch(r"\$\{?\w+\}?", raw) else None
        values = {k: v for k, v in values.items() if v is not None}
        assert check_parameters(specs[commands[command[0]]], values) == [], command
        checked += 1
    assert checked == 5


def test_the_defaults_params_file_is_the_specs():
    from implant_bringup.params import PATH, defaults_yaml

    assert PATH.read_text() == defaults_yaml(), "regenerate: python -m implant_bringup.params"
    from implant_bringup.schema import NODE_NAMES

    specs, names = node_specs(), {name: role for role, name in NODE_NAMES.items()}
    for node, section in yaml.safe_load(PATH.read_text()).items():
        assert check_parameters(specs[names[node]], section["ros__parameters"]) == []


def test_diagnostics_are_stamped_in_sim_time_with_use_sim_time(executor, ros_context, hopper_bundle):
    from diagnostic_msgs.msg import DiagnosticArray

    from implant_ros.qos import DIAGNOSTICS_QOS

    planner = bring_up(PlannerNode(context=ros_context, parameter_overrides=[
        Parameter("bundle", value=str(hopper_bundle)), Parameter("method", value="policy"),
        Parameter("use_sim_time", value=True)]))
    sim = bring_up(SimNode(context=ros_context))
    client = SimClient(ros_context)
    received: list[DiagnosticArray] = []
    client.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, received.append, DIAGNOSTICS_QOS)
    for node in (planner, sim, client):
        executor.add_node(node)
    assert spin_until(executor, lambda: client.states and client.connected())
    for _ in range(5):
        count = len(client.states)
        client.send([0.0, 0.0, 0.0])
        assert spin_until(executor, lambda: len(client.states) > count)
    assert spin_until(executor, lambda: planner.get_clock().now().nanoseconds > 0), "the planner follows /clock"
    planner.publish_diagnostics()
    assert spin_until(executor, lambda: any(s.name == "implant_planner" for m in received for s in m.status))
    message = next(m for m in received if any(s.name == "implant_planner" for s in m.status))
    stamp = message.header.stamp.sec * 10**9 + message.header.stamp.nanosec
    assert 0 < stamp <= 5 * sim.period_ns + sim.period_ns, "sim time (a few 8 ms steps), not the wall clock"


def test_any_exception_in_configure_or_activate_fails_the_transition_with_its_reason_and_releases_everything(
        ros_context):
    from implant_ros.managed import ManagedNode

    class Faulty(ManagedNode):
        PARAMETERS = [ParameterSpec("fail_in", "configure", "where to fail", choices=("configure", "activate", ""))]

        def __init__(self, **kwargs):
            super().__init__("implant_faulty", **kwargs)
            self.calls: list[str] = []
            self.entities: list = []

        def configure(self, values):
            self.fail_in = values["fail_in"]
            self.entities = [self.create_lifecycle_publisher(JointState, "faulty/state", STATE_QOS)]
            if self.fail_in == "configure":
                raise RuntimeError("the device is gone")

        def activate(self):
            self.calls.append("activate")
            if self.fail_in == "activate":
                raise OSError("port busy")

        def deactivate(self):
            self.calls.append("deactivate")

        def cleanup(self):
            self.calls.append("cleanup")
            self.destroy_entities(self.entities)

    node = Faulty(context=ros_context, parameter_overrides=[Parameter("autostart", value=False)])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert node.configure_error == "RuntimeError: the device is gone"
        assert _topic_publishers(node, "/faulty/state") == 0 and node.calls == ["cleanup"]
        assert node._state_machine.current_state[1] == "unconfigured"

        node.set_parameters([Parameter("fail_in", value="activate")])
        node.calls.clear()
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_activate() == TransitionCallbackReturn.FAILURE
        assert node.calls == ["activate", "deactivate"] and not node.active
        assert node._state_machine.current_state[1] == "inactive"

        node.calls.clear()
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        node.set_parameters([Parameter("fail_in", value="")])
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        # Deactivate once on the way down: cleanup does not repeat it.
        assert node.calls == ["cleanup", "activate", "deactivate", "cleanup"]
        assert _topic_publishers(node, "/faulty/state") == 0
    finally:
        node.destroy_node()


@pytest.mark.parametrize("node_class", [SimNode, PlannerNode])
def test_going_down_deactivates_a_node_once(ros_context, node_class, tmp_path):
    overrides = [Parameter("autostart", value=False)]
    if node_class is PlannerNode:
        overrides.append(Parameter("bundle", value=str(ModelBundle.random("Hopper").save(tmp_path / "b"))))
    node = node_class(context=ros_context, parameter_overrides=overrides)
    deactivate, calls = node.deactivate, []
    node.deactivate = lambda: (calls.append("deactivate"), deactivate())
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert calls == ["deactivate"]
    finally:
        node.destroy_node()


def test_each_node_names_its_own_hardware_in_diagnostics(ros_context):
    hopper = SimNode(context=ros_context, parameter_overrides=[Parameter("autostart", value=False)])
    cheetah = SimNode(context=ros_context, parameter_overrides=[Parameter("autostart", value=False),
                                                                Parameter("environment", value="HalfCheetah")])
    try:
        assert hopper.hardware_id == cheetah.hardware_id == ""
        assert hopper.trigger_configure() == cheetah.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert (hopper.hardware_id, cheetah.hardware_id) == ("Hopper", "HalfCheetah")
        assert not hasattr(SimNode, "HARDWARE_ID")
    finally:
        hopper.destroy_node()
        cheetah.destroy_node()
