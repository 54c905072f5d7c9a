"""implant_msgs: every type round-trips through CDR and over a real publisher/subscriber pair."""

from __future__ import annotations

import importlib
import pkgutil

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

import implant_msgs.msg
import implant_msgs.srv
from tests.conftest import spin_until

MESSAGE_TYPES = [getattr(implant_msgs.msg, name) for name in dir(implant_msgs.msg) if name[0].isupper()]
SERVICE_TYPES = [getattr(implant_msgs.srv, name) for name in dir(implant_msgs.srv)
                 if name[0].isupper() and not name.endswith(("_Request", "_Response", "_Event"))]


def _sample_value(field_type: str, rng: np.random.Generator):
    """A non-default value for a rosidl field type string."""
    if field_type.startswith("sequence<"):
        inner = field_type[len("sequence<"):-1]
        return [_sample_value(inner, rng) for _ in range(3)]
    if field_type in ("double", "float"):
        return float(rng.normal())
    if field_type == "boolean":
        return True
    if field_type == "string":
        return "text-" + str(int(rng.integers(1000)))
    if field_type.startswith(("int", "uint")):
        return int(rng.integers(1, 100))
    module, _, name = field_type.partition("/")
    msg_type = getattr(importlib.import_module(f"{module}.msg"), name)
    return filled(msg_type, rng)


def filled(msg_type, rng: np.random.Generator):
    """An instance of ``msg_type`` with every field, nested ones included, set to a non-default value."""
    msg = msg_type()
    for field, field_type in msg_type.get_fields_and_field_types().items():
        setattr(msg, field, _sample_value(field_type, rng))
    return msg


def test_every_interface_is_listed_in_the_package():
    modules = {m.name for m in pkgutil.iter_modules(implant_msgs.msg.__path__)}
    assert len(MESSAGE_TYPES) == len([m for m in modules if m.startswith("_")]) == 7
    assert {t.__name__ for t in SERVICE_TYPES} == {"ManageLifecycleNodes", "ResetEpisode", "StepSimulation"}


@pytest.mark.parametrize("msg_type", MESSAGE_TYPES + [s.Request for s in SERVICE_TYPES]
                         + [s.Response for s in SERVICE_TYPES], ids=lambda t: t.__name__)
def test_cdr_round_trip(msg_type):
    original = filled(msg_type, np.random.default_rng(0))
    assert original != msg_type(), "the sample must differ from the default message"
    decoded = deserialize_message(serialize_message(original), msg_type)
    assert decoded == original


@pytest.mark.parametrize("msg_type", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_publisher_subscriber_round_trip(executor, ros_context, msg_type):
    from rclpy.node import Node

    from implant_ros.qos import LOOP_QOS

    node = Node("msgs_round_trip", context=ros_context)
    executor.add_node(node)
    received = []
    node.create_subscription(msg_type, "round_trip", received.append, LOOP_QOS)
    publisher = node.create_publisher(msg_type, "round_trip", LOOP_QOS)
    assert spin_until(executor, lambda: publisher.get_subscription_count() > 0)
    sent = [filled(msg_type, np.random.default_rng(seed)) for seed in range(3)]
    for msg in sent:
        publisher.publish(msg)
    assert spin_until(executor, lambda: len(received) == len(sent))
    assert received == sent
