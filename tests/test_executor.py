"""LeanExecutor keeps SingleThreadedExecutor's contract: every kind of entity, over real DDS on loopback."""

from __future__ import annotations

import threading
import time

import pytest
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64
from std_srvs.srv import SetBool

from implant_ros.executor import LeanExecutor
from tests.conftest import close_executor

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(params=[SingleThreadedExecutor, LeanExecutor], ids=lambda e: e.__name__)
def lean(ros_context, request):
    """Both executors, so that every test says what rclpy's own does and that LeanExecutor does the same."""
    executor = request.param(context=ros_context)
    try:
        yield executor
    finally:
        close_executor(executor)


def negate(request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
    response.success = not request.data
    response.message = f"was {request.data}"
    return response


def spin_until(executor, condition, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.05)
    return condition()


def test_every_message_arrives_in_order_to_plain_and_message_info_callbacks(ros_context, lean):
    node = Node("lean_pubsub", context=ros_context)
    lean.add_node(node)
    plain, with_info = [], []
    node.create_subscription(Int64, "numbers", lambda msg: plain.append(msg.data), RELIABLE)
    node.create_subscription(Int64, "numbers", lambda msg, info: with_info.append((msg.data, info)), RELIABLE)
    pub = node.create_publisher(Int64, "numbers", RELIABLE)
    assert spin_until(lean, lambda: pub.get_subscription_count() == 2)
    for i in range(300):
        pub.publish(Int64(data=i))
    assert spin_until(lean, lambda: len(plain) == 300 and len(with_info) == 300)
    assert plain == list(range(300))
    assert [n for n, _ in with_info] == list(range(300))
    assert with_info[0][1]["source_timestamp"] > 0


def test_timers_services_clients_and_guard_conditions_run(ros_context, lean):
    node = Node("lean_entities", context=ros_context)
    lean.add_node(node)
    ticks, guarded = [], []
    timer = node.create_timer(0.01, lambda: ticks.append(time.monotonic()))
    node.create_service(SetBool, "negate", negate)
    client = node.create_client(SetBool, "negate")
    guard = node.create_guard_condition(lambda: guarded.append(1))

    assert spin_until(lean, lambda: len(ticks) >= 5)
    timer.cancel()
    count = len(ticks)
    lean.spin_once(timeout_sec=0.1)
    assert len(ticks) == count  # a cancelled timer stays quiet

    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(SetBool.Request(data=True))
    lean.spin_until_future_complete(future, timeout_sec=5.0)
    assert future.done() and future.result().success is False and future.result().message == "was True"

    guard.trigger()
    assert spin_until(lean, lambda: guarded == [1])


def test_services_and_qos_events_are_served_while_a_timer_keeps_the_executor_busy(ros_context, lean):
    node = Node("lean_busy", context=ros_context)
    lean.add_node(node)
    ticks, matched = [], []
    node.create_timer(0.0005, lambda: ticks.append(1))  # every wait ends within half a millisecond
    node.create_service(SetBool, "busy_negate", negate)
    node.create_publisher(Int64, "busy_numbers", RELIABLE,
                          event_callbacks=PublisherEventCallbacks(matched=lambda s: matched.append(s.current_count)))
    other = Node("lean_busy_client", context=ros_context)
    helper = SingleThreadedExecutor(context=ros_context)
    helper.add_node(other)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [helper.spin_once(timeout_sec=0.02) for _ in iter(stop.is_set, True)],
                               daemon=True)
    spinner.start()
    try:
        client = other.create_client(SetBool, "busy_negate")
        other.create_subscription(Int64, "busy_numbers", lambda msg: None, RELIABLE)
        assert client.wait_for_service(timeout_sec=5.0)
        assert spin_until(lean, lambda: len(ticks) >= 50)  # the loop is busy from here on
        answers = []
        for flag in (True, False, True):
            future = client.call_async(SetBool.Request(data=flag))
            assert spin_until(lean, future.done, timeout=5.0), f"no answer to request {len(answers)}"
            answers.append(future.result().success)
        assert answers == [False, True, False]
        assert spin_until(lean, lambda: matched == [1], timeout=5.0)
        before = len(ticks)
        assert spin_until(lean, lambda: len(ticks) >= before + 20), "the timer ran on"
    finally:
        stop.set()
        spinner.join(timeout=5.0)
        close_executor(helper)


def test_coroutine_callbacks_and_tasks_run_to_the_end(ros_context, lean):
    node = Node("lean_coroutines", context=ros_context)
    lean.add_node(node)
    # A callback that awaits a service needs the client and the service outside its mutually exclusive group,
    # whatever the executor.
    reentrant = ReentrantCallbackGroup()
    node.create_service(SetBool, "negate_async", negate, callback_group=reentrant)
    client = node.create_client(SetBool, "negate_async", callback_group=reentrant)
    answers = []

    async def on_number(msg: Int64) -> None:  # awaits a service call from inside a subscription callback
        response = await client.call_async(SetBool.Request(data=msg.data > 0))
        answers.append(response.message)

    node.create_subscription(Int64, "async_numbers", on_number, RELIABLE)
    pub = node.create_publisher(Int64, "async_numbers", RELIABLE)
    assert client.wait_for_service(timeout_sec=5.0)
    assert spin_until(lean, lambda: pub.get_subscription_count() == 1)
    pub.publish(Int64(data=9))
    assert spin_until(lean, lambda: answers == ["was True"])

    async def task_body() -> bool:
        response = await client.call_async(SetBool.Request(data=False))
        return response.success

    task = lean.create_task(task_body)
    lean.spin_until_future_complete(task, timeout_sec=5.0)
    assert task.result() is True


def test_an_entity_destroyed_by_a_callback_of_the_same_round_is_skipped(ros_context, lean):
    node = Node("lean_destroy", context=ros_context)
    lean.add_node(node)
    seen = []
    victim = None

    def first(msg: Int64) -> None:
        seen.append(("first", msg.data))
        if victim is not None:
            node.destroy_subscription(victim)

    node.create_subscription(Int64, "destroy", first, RELIABLE)
    victim = node.create_subscription(Int64, "destroy", lambda msg: seen.append(("victim", msg.data)), RELIABLE)
    pub = node.create_publisher(Int64, "destroy", RELIABLE)
    assert spin_until(lean, lambda: pub.get_subscription_count() == 2)
    pub.publish(Int64(data=1))
    pub.publish(Int64(data=2))
    assert spin_until(lean, lambda: ("first", 2) in seen)
    for _ in range(5):
        lean.spin_once(timeout_sec=0.02)
    assert [s for s in seen if s[0] == "first"] == [("first", 1), ("first", 2)]
    assert all(s[0] == "first" for s in seen)  # destroyed before its turn in the round


def test_spin_once_honours_its_timeout_and_shutdown_wakes_a_blocked_spin(ros_context, lean):
    node = Node("lean_idle", context=ros_context)
    lean.add_node(node)
    start = time.monotonic()
    lean.spin_once(timeout_sec=0.2)
    assert 0.15 <= time.monotonic() - start < 2.0
    start = time.monotonic()
    lean.spin_once(timeout_sec=0)
    assert time.monotonic() - start < 0.1

    spinner = threading.Thread(target=lean.spin, daemon=True)
    spinner.start()
    time.sleep(0.2)
    lean.shutdown(timeout_sec=5.0)
    spinner.join(timeout=5.0)
    assert not spinner.is_alive()


def test_an_exception_in_a_callback_reaches_the_spinning_thread(ros_context, lean):
    node = Node("lean_raise", context=ros_context)
    lean.add_node(node)

    def broken(msg: Int64) -> None:
        raise RuntimeError(f"callback failed on {msg.data}")

    node.create_subscription(Int64, "raise", broken, RELIABLE)
    pub = node.create_publisher(Int64, "raise", RELIABLE)
    assert spin_until(lean, lambda: pub.get_subscription_count() == 1)
    pub.publish(Int64(data=7))
    with pytest.raises(RuntimeError, match="callback failed on 7"):
        for _ in range(100):
            lean.spin_once(timeout_sec=0.05)


def test_a_task_waiting_on_an_unanswered_call_does_not_make_the_executor_spin(ros_context, lean):
    node = Node("lean_parked", context=ros_context)
    lean.add_node(node)
    client = node.create_client(SetBool, "nobody_serves_this", callback_group=ReentrantCallbackGroup())

    async def parked() -> None:
        await client.call_async(SetBool.Request(data=True))  # never answered

    task = lean.create_task(parked)
    calls, start = 0, time.monotonic()
    while time.monotonic() - start < 1.0:
        lean.spin_once(timeout_sec=0.1)
        calls += 1
    assert not task.done()
    assert calls <= 40  # a busy loop would make thousands of calls; blocking waits make about 10 to 20


def test_shutdown_from_a_callback_ends_the_round_cleanly(ros_context, lean):
    node = Node("lean_stop", context=ros_context)
    lean.add_node(node)
    ticks = []
    node.create_timer(0.001, lambda: ticks.append(1))  # ready in the same round as the message, most rounds
    node.create_subscription(Int64, "stop", lambda msg: lean.shutdown(timeout_sec=0), RELIABLE)
    pub = node.create_publisher(Int64, "stop", RELIABLE)
    assert spin_until(lean, lambda: pub.get_subscription_count() == 1 and len(ticks) > 2)
    time.sleep(0.01)
    pub.publish(Int64(data=1))
    deadline = time.monotonic() + 5.0
    while not lean._is_shutdown and time.monotonic() < deadline:
        lean.spin_once(timeout_sec=0.05)  # must not raise once the callback shut the executor down
    assert lean._is_shutdown
    lean.spin_once(timeout_sec=0.05)  # and a spin after shutdown returns quietly
