"""Subscriptions read in batches: a second node that no executor spins holds them, and its owner takes what waits.

A node that reads a high-rate topic a few times a second (the recorder, the run monitor) would otherwise take one
executor callback per message: on a real-time stack about a thousand a second, a good part of a core of this
machine's two, and a wake-up beside the simulator's timer each. Messages wait in the middleware's queue (size it
with the QoS depth) until :meth:`Tap.take`; each comes with the middleware's receive time, so a batch moves no
message in time.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

TAP_SUFFIX = "_tap"  # a tap node is named after its owner and this (what a graph check looks for)


class Tap:
    """The unspun node of ``owner`` (same context and namespace) that holds its batched subscriptions."""

    def __init__(self, owner: Node) -> None:
        # Not the process's arguments: a remapped node name would make the tap its owner's twin.
        self.node = Node(owner.get_name() + TAP_SUFFIX, namespace=owner.get_namespace(), context=owner.context,
                         use_global_arguments=False, start_parameter_services=False, enable_rosout=False)

    def subscribe(self, msg_type, topic: str, qos: QoSProfile, raw: bool = False) -> Subscription:
        """A subscription whose messages wait until taken (``raw``: they come as CDR bytes)."""
        return self.node.create_subscription(msg_type, topic, lambda *_: None, qos, raw=raw)

    @staticmethod
    def take(subscription: Subscription, raw: bool = False) -> Iterator[tuple[object, int, int]]:
        """Every message waiting in ``subscription`` now, oldest first, with its receive and source times (ns
        since the epoch; now, where the middleware gives none)."""
        with subscription.handle:
            while (message := subscription.handle.take_message(subscription.msg_type, raw)) is not None:
                data, info = message
                received = info.get("received_timestamp") or time.time_ns()
                yield data, received, info.get("source_timestamp") or received

    def unsubscribe(self, subscription: Subscription) -> None:
        self.node.destroy_subscription(subscription)

    def destroy(self) -> None:
        self.node.destroy_node()
