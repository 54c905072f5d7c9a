"""The lifecycle manager node (#27): a script brings the stack up and down through its services, and a node that
stops answering is noticed by its heartbeat and named, the others brought down."""

from __future__ import annotations

import threading
import time

import pytest
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from implant_bringup.lifecycle_manager_node import LifecycleManagerNode
from implant_bringup.run_config import RunConfig
from implant_bringup.stack import NODE_NAMES, node_parameters
from implant_core.bundle import ModelBundle
from implant_msgs.srv import ManageLifecycleNodes
from implant_perturbation_node.perturbation_node import PerturbationNode
from implant_planner_node.planner_node import PlannerNode
from implant_sim_node.sim_node import SimNode

ROLES = ("perturbation", "planner", "sim")


@pytest.fixture
def stack_nodes(ros_context, tmp_path):
    """The loop's three nodes, unconfigured (autostart off), each on an executor and a thread of its own, and the
    manager node on a multi-threaded executor, as a user's integration test would have them."""
    bundle = ModelBundle.random("Hopper", seed=1, kind="gail").save(tmp_path / "hopper")
    config = RunConfig(bundle=str(bundle), budget=2, horizon=2, record=False, max_episode_steps=50).resolved()
    parameters = node_parameters(config)
    classes = {"sim": SimNode, "perturbation": PerturbationNode, "planner": PlannerNode}
    nodes = {role: classes[role](context=ros_context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {**parameters[role], "diagnostics_period": 0.2}.items()])
        for role in ROLES}
    manager = LifecycleManagerNode(context=ros_context, parameter_overrides=[
        Parameter("node_names", value=[NODE_NAMES[r] for r in ROLES]), Parameter("heartbeat_timeout", value=1.5)])
    caller = Node("manager_caller", context=ros_context)
    executors = {role: SingleThreadedExecutor(context=ros_context) for role in ROLES}
    for role, executor in executors.items():
        executor.add_node(nodes[role])
    executors["manager"] = MultiThreadedExecutor(num_threads=4, context=ros_context)
    executors["manager"].add_node(manager)
    executors["caller"] = SingleThreadedExecutor(context=ros_context)
    executors["caller"].add_node(caller)
    threads = [threading.Thread(target=e.spin, daemon=True) for e in executors.values()]
    for thread in threads:
        thread.start()
    yield nodes, manager, caller, executors
    for executor in executors.values():
        executor.shutdown()
    for node in [*nodes.values(), manager, caller]:
        node.destroy_node()


def call(caller: Node, service_type, name: str, request, timeout: float = 30.0):
    client = caller.create_client(service_type, name)
    assert client.wait_for_service(timeout_sec=10.0), name
    future = client.call_async(request)
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    assert done.wait(timeout), f"no answer from {name}"
    return future.result()


def manage(caller: Node, command: int):
    return call(caller, ManageLifecycleNodes, "/lifecycle_manager/manage_nodes",
                ManageLifecycleNodes.Request(command=command))


def is_active(caller: Node):
    return call(caller, Trigger, "/lifecycle_manager/is_active", Trigger.Request())


def states(nodes) -> dict[str, str]:
    return {role: node._state_machine.current_state[1] for role, node in nodes.items()}


def test_a_script_brings_the_stack_up_and_down_through_the_managers_services(stack_nodes):
    nodes, manager, caller, _ = stack_nodes
    assert not is_active(caller).success
    response = manage(caller, ManageLifecycleNodes.Request.STARTUP)
    assert response.success, response.message
    assert states(nodes) == dict.fromkeys(ROLES, "active") and is_active(caller).success
    assert manage(caller, ManageLifecycleNodes.Request.PAUSE).success
    assert states(nodes) == dict.fromkeys(ROLES, "inactive") and not is_active(caller).success
    assert manage(caller, ManageLifecycleNodes.Request.RESUME).success
    assert states(nodes) == dict.fromkeys(ROLES, "active") and is_active(caller).success
    assert manage(caller, ManageLifecycleNodes.Request.RESET).success
    assert states(nodes) == dict.fromkeys(ROLES, "unconfigured")
    # Up again after a reset (the run sequence of a second run), then down for good.
    assert manage(caller, ManageLifecycleNodes.Request.STARTUP).success
    assert manage(caller, ManageLifecycleNodes.Request.SHUTDOWN).success
    assert states(nodes) == dict.fromkeys(ROLES, "finalized")
    refused = manage(caller, 9)
    assert not refused.success and "unknown command 9" in refused.message


def test_a_node_that_stops_answering_is_named_and_the_others_brought_down(stack_nodes):
    nodes, manager, caller, executors = stack_nodes
    assert manage(caller, ManageLifecycleNodes.Request.STARTUP).success
    # The planner's process hangs: its executor stops (no callback of it runs again, /diagnostics included).
    executors["planner"].shutdown()
    deadline = time.monotonic() + 10.0
    while not is_active(caller).message.startswith("implant_planner") and time.monotonic() < deadline:
        time.sleep(0.1)
    answer = is_active(caller)
    assert not answer.success and answer.message.startswith("implant_planner stopped answering"), answer.message
    assert states(nodes)["sim"] == "unconfigured" and states(nodes)["perturbation"] == "unconfigured"


def test_implant_run_brings_its_nodes_up_through_the_manager_node_which_a_script_can_drive(tmp_path):
    """implant-run's nodes are brought up by /lifecycle_manager: a script in the run's domain sees it active, pauses
    the whole stack mid-episode through it (the simulator stops), resumes it, and the run ends as asked."""
    import subprocess
    import sys
    from pathlib import Path

    import rclpy
    from lifecycle_msgs.srv import GetState
    from rclpy.context import Context

    from tests.conftest import next_domain_id

    domain = next_domain_id()
    bundle = ModelBundle.random("HalfCheetah", seed=2, kind="gail").save(tmp_path / "cheetah")
    # 300 steps (15 s of real time): long enough that the pause lands mid-episode on a loaded machine (CI once
    # saw 100 steps hang after the resume, the episode's end and the pause having crossed).
    run = subprocess.Popen([str(Path(sys.prefix) / "bin" / "implant-run"), "--env", "HalfCheetah", "--bundle",
                            str(bundle), "--method", "policy", "--mode", "realtime", "--steps", "300", "--episodes",
                            "1", "--perturbation", "none", "--set", f"domain_id={domain}", "--set", "record=false",
                            "--output", str(tmp_path / "run"), "--no-progress"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    caller = Node("a_script", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(caller)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 120
        while not is_active(caller).success:  # up once the manager has configured and activated every node
            assert run.poll() is None and time.monotonic() < deadline, "the run's manager never reported active"
            time.sleep(0.1)
        assert manage(caller, ManageLifecycleNodes.Request.PAUSE).success
        sim_state = call(caller, GetState, "/implant_sim/get_state", GetState.Request()).current_state.label
        assert sim_state == "inactive" and not is_active(caller).success
        time.sleep(1.0)  # paused for 20 simulator steps' worth of wall time
        assert manage(caller, ManageLifecycleNodes.Request.RESUME).success and is_active(caller).success
        output, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
        executor.shutdown()
        caller.destroy_node()
        rclpy.shutdown(context=context)
    assert run.returncode == 0, output[-3000:]
    assert "episode 1: return" in output and "over 300 steps (time_limit)" in output, output[-3000:]
