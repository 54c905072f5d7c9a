"""``implant-bag play``: republish a recording onto ROS topics at its recorded timing."""

from __future__ import annotations

import time

from implant_recording.interfaces import message_class
from implant_recording.reader import Recording
from implant_ros.qos import LOOP_QOS


def play(recording: Recording, rate: float = 1.0, loop: bool = False, topics: list[str] | None = None,
         node=None, stop=None, discovery_wait: float = 2.0) -> int:
    """Republish the recording's messages at their recorded timing (``rate`` x); returns messages sent.

    Waits up to ``discovery_wait`` seconds for every topic to have a subscriber first, so the start of the
    recording is not published into the void.
    """
    if rate <= 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    selected = [m for m in recording.messages if not topics or m.topic in topics]
    publishers = {}
    for m in selected:
        if m.topic not in publishers:
            publishers[m.topic] = node.create_publisher(message_class(m.type_name), m.topic, LOOP_QOS)
    deadline = time.monotonic() + discovery_wait
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in publishers.values()):
        time.sleep(0.02)
    sent = 0
    while selected:
        start_wall, start_log = time.monotonic(), selected[0].log_time
        for m in selected:
            if stop is not None and stop():
                return sent
            delay = (m.log_time - start_log) / 1e9 / rate - (time.monotonic() - start_wall)
            if delay > 0:
                time.sleep(delay)
            publishers[m.topic].publish(m.data)
            sent += 1
        if not loop:
            break
    return sent
