"""The live view: the Foxglove bridge node's WebSocket server, watched by Foxglove's own client.

The client is @foxglove/ws-protocol's FoxgloveClient (tests/foxglove/live.mjs), with Foxglove's ros2msg parser and
CDR reader decoding every message; what it gets is compared with the recording of the same run. The server's
bounds (a slow client's drops, refused requests) are checked with Python ``websockets`` clients.
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest

from implant_bringup.run_config import RunConfig
from implant_bringup.schema import NODE_NAMES
from implant_bringup.stack import InProcessStack, LifecycleError
from implant_core.perturbations import PerturbationConfig
from implant_recording.reader import read_recording
from tests.conftest import foxglove_scripts, next_domain_id, spin_until

RUN = str(Path(sys.prefix) / "bin" / "implant-run")
# What a run publishes on every step (the topics a viewer must see all of).
EVERY_STEP = ("/joint_states", "/sim/episode_step", "/sim/robot_markers", "/sim/action", "/sim/state_perturbation",
              "/planner/action", "/planner/diagnostics", "/perturbation/applied", "/clock")


class Viewer:
    """tests/foxglove/live.mjs watching ``url``: its JSON lines are read on a thread until it ends."""

    def __init__(self, url: str, *options: str) -> None:
        import tempfile

        script = foxglove_scripts() / "live.mjs"
        self.stderr = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe nobody drains
        self.process = subprocess.Popen(["node", str(script), url, *options], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, stderr=self.stderr, text=True)
        self.events: list[dict] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.events.append(json.loads(line))

    def wait_for(self, event: str, timeout: float = 60.0, count: int = 1) -> None:
        deadline = time.monotonic() + timeout
        while sum(e["event"] == event for e in self.events) < count:
            assert self.process.poll() is None or any(e["event"] == event for e in self.events), self.errors()
            assert time.monotonic() < deadline, f"no {event!r} from the viewer in {timeout} s: {self.events[-5:]}"
            time.sleep(0.05)

    def wait_until(self, predicate, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while not any(predicate(e) for e in list(self.events)):
            assert self.process.poll() is None, self.errors()
            assert time.monotonic() < deadline, f"not seen in {timeout} s: {self.events[-5:]}"
            time.sleep(0.05)

    def finish(self) -> list[dict]:
        """Close its stdin (it disconnects and exits) and return every event."""
        self.process.stdin.close()
        code = self.process.wait(timeout=30)
        self.reader.join(timeout=10)
        assert code == 0, self.errors()
        return self.events

    def errors(self) -> str:
        self.stderr.seek(0)
        return self.stderr.read()

    def messages(self, topic: str) -> list[dict]:
        return [e for e in self.events if e["event"] == "message" and e["topic"] == topic]

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


@pytest.fixture
def viewer_of():
    """Viewer(url, *options), each killed after the test whatever happened."""
    made: list[Viewer] = []

    def make(url: str, *options: str) -> Viewer:
        made.append(Viewer(url, *options))
        return made[-1]

    yield make
    for viewer in made:
        viewer.kill()


def bridge_watches(stack: InProcessStack, topics: tuple[str, ...], timeout: float = 10.0) -> None:
    """Until the bridge's ROS subscriptions to ``topics`` exist and the graph shows them (the publishers see them
    then; the lockstep loop re-sends a state that a late match missed)."""
    bridge = stack.nodes["bridge"]
    deadline = time.monotonic() + timeout
    while True:
        present = [t for t in topics if t in bridge.subscriptions_by_topic and any(
            i.node_name == "implant_foxglove_bridge_tap" for i in bridge.get_subscriptions_info_by_topic(t))]
        if len(present) == len(topics):
            return
        assert time.monotonic() < deadline, f"the bridge watches only {present} of {topics}"
        time.sleep(0.05)


def joint_state_positions(recording) -> list[list[float]]:
    return [list(m.position) for _, m in recording.decoded("/joint_states")]


def live_config(tmp_path: Path, bundle, **settings) -> RunConfig:
    """A Hopper run with the live view on a port the system picks ('' bundle: the shipped one)."""
    return RunConfig(environment="Hopper", bundle=str(bundle), output=str(tmp_path / "run"), foxglove=True,
                     nodes={"bridge": {"port": 0}}, **settings)


def test_a_viewer_decodes_every_message_the_recording_holds_and_may_only_watch(tmp_path, hopper_bundle, viewer_of):
    config = live_config(tmp_path, hopper_bundle, method="implant", budget=4, horizon=5, max_episode_steps=40)
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        bridge = stack.nodes["bridge"]
        viewer = viewer_of(f"ws://127.0.0.1:{bridge.server.port}", "--try-forbidden")
        viewer.wait_for("subscribed")
        bridge_watches(stack, EVERY_STEP)
        result = stack.run_episodes(1)[0]
        deadline = time.monotonic() + 30  # the last messages are on their way
        while (min(len(viewer.messages(t)) for t in EVERY_STEP) < result.length + 1
               or not viewer.messages("/diagnostics")) and time.monotonic() < deadline:
            time.sleep(0.05)
        clients = bridge.diagnostics()[1]["clients"]
        events = viewer.finish()
        diagnostics = bridge.diagnostics()[1]  # after the viewer's last message (a client that left is in the sums)
    info = next(e["info"] for e in events if e["event"] == "serverInfo")
    assert info["capabilities"] == [] and info["name"].startswith("implant")
    advertised = {t: s for e in events if e["event"] == "advertise" for t, s in zip(e["topics"], e["schemas"])}
    assert advertised["/joint_states"] == "sensor_msgs/msg/JointState"
    assert advertised["/sim/robot_markers"] == "visualization_msgs/msg/MarkerArray"

    recording = read_recording(tmp_path / "run" / "run.mcap")
    counts = recording.counts()
    seen = Counter(e["topic"] for e in events if e["event"] == "message")
    assert counts["/joint_states"] == result.length + 1
    for topic in EVERY_STEP:
        assert seen[topic] == counts[topic], (topic, seen[topic], counts[topic])
    assert seen["/planner/candidates"] == counts["/planner/candidates"] > 0
    # The same joint states, in the same order, as the bag holds (Foxglove's CDR reader against mcap's).
    live = [m["message"]["position"] for m in viewer.messages("/joint_states")]
    assert live == joint_state_positions(recording)
    markers = viewer.messages("/sim/robot_markers")[-1]["message"]
    assert markers["markers"] > 0
    # Each node's /diagnostics (once a second, and a last word when deactivated), decoded.
    names = {s["name"] for e in viewer.messages("/diagnostics") for s in e["message"]["status"]}
    assert names and names <= set(NODE_NAMES.values()), names

    # A watcher only: five requests refused, each answered with an error status, and counted.
    statuses = [e for e in events if e["event"] == "status"]
    assert len(statuses) == 5 and all(s["level"] == 2 and "refused" in s["message"] for s in statuses)
    assert diagnostics["requests_refused"] == 5 and diagnostics["messages_dropped"] == 0
    assert clients == 1 and diagnostics["messages_sent"] >= sum(seen.values())
    assert diagnostics["messages_from_clients"] == 0  # nothing a client sent reached ROS


def test_a_viewer_that_reconnects_sees_the_rest_and_the_run_is_undisturbed(tmp_path, viewer_of):
    # The shipped expert keeps Hopper up for the whole clean episode (run 0's GAIL falls within a few hundred
    # steps, the expert too under motor noise): long enough (about 2 s) to reconnect during it.
    steps, clean = 1000, PerturbationConfig(kind="none")
    unwatched = RunConfig(environment="Hopper", method="expert", max_episode_steps=steps, perturbation=clean,
                          output=str(tmp_path / "alone"))
    with InProcessStack(unwatched, domain_id=next_domain_id()) as stack:
        alone = stack.run_episodes(1)[0]
    assert alone.length == steps, f"the expert fell at step {alone.length}: too short a run to reconnect during"
    config = live_config(tmp_path, "", method="expert", max_episode_steps=steps, perturbation=clean)
    # The joint states alone, with room to queue all of them: a lockstep run outpaces a viewer decoding everything
    # (it would lose its oldest messages, as designed; the test of that is the slow client's below).
    config.nodes["bridge"]["backlog"] = 100_000
    with InProcessStack(config, domain_id=next_domain_id()) as stack:
        bridge = stack.nodes["bridge"]
        viewer = viewer_of(f"ws://127.0.0.1:{bridge.server.port}", "--reconnect-after", "20", "--only",
                           "/joint_states")
        viewer.wait_for("subscribed")
        bridge_watches(stack, ("/joint_states",))
        # Lockstep runs as fast as it can: the viewer's reconnection happens while the run goes on.
        watched = stack.run_episodes(1)[0]
        viewer.wait_until(lambda e: e["event"] == "subscribed" and e["reconnected"])
        last = list(stack.nodes["sim"].joint_state().position)  # the state the simulator published last
        deadline = time.monotonic() + 30
        while not any(m["message"]["position"] == last for m in viewer.messages("/joint_states")[-3:]):
            assert time.monotonic() < deadline, "the viewer never got the run's last state"
            time.sleep(0.05)
        diagnostics = bridge.diagnostics()[1]
        events = viewer.finish()
    assert any(e["event"] == "disconnected" for e in events)
    assert diagnostics["messages_dropped"] == 0, diagnostics
    # The run is the same run, watched or not (lockstep is exact).
    assert (watched.length, watched.episode_return) == (alone.length, alone.episode_return)
    recorded = joint_state_positions(read_recording(tmp_path / "run" / "run.mcap"))
    assert len(recorded) > steps
    live = [(m["connection"], m["message"]["position"]) for m in events
            if m["event"] == "message" and m["topic"] == "/joint_states"]
    first = [position for connection, position in live if connection == 1]
    rest = [position for connection, position in live if connection == 2]
    assert len(first) == 20 and first == recorded[:20]
    # After the reconnection: the recorded states from some step to the last (what was published while away is
    # gone, the rest all there).
    assert rest, "the viewer reconnected after the run's end: nothing to compare"
    # The first may be a state the simulator sent twice (resend_after: the loop waited
    # while the bridge subscribed again), one copy on each side of that moment: copies in a row count once.
    def once(states):
        return [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]

    recorded, rest = once(recorded), once(rest)
    start = recorded.index(rest[0])
    assert start > 20 and rest == recorded[start:]
    assert diagnostics["clients"] == 1 and diagnostics["messages_dropped"] == 0, diagnostics


def test_a_slow_client_loses_only_its_own_oldest_messages_and_never_blocks_the_server():
    """The server without ROS: one client reads everything, one subscribes and never reads again. Publishing never
    waits for either; the reader gets every message, the stalled one loses its oldest, counted for it alone."""
    from websockets.asyncio.client import connect

    from implant_recording.live_server import LiveServer

    server = LiveServer(port=0, backlog=16)
    port = server.start()
    channel = server.add_channel("/big", "cdr", "std_msgs/msg/String", "string data", "ros2msg")
    payload = bytes(64 * 1024)
    total = 400
    received: list[int] = []

    # The stalled client: a raw socket that does the handshake, subscribes, then reads nothing.
    stalled = socket.create_connection(("127.0.0.1", port))
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                    b"Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n")
    assert b"101" in stalled.recv(1024).split(b"\r\n")[0]
    request = json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel}]}).encode()
    mask = b"\x00\x00\x00\x00"  # a client's frames are masked; a zero mask leaves the text as it is
    stalled.sendall(bytes([0x81, 0x80 | len(request)]) + mask + request if len(request) < 126 else
                    bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(request)) + mask + request)

    async def reader() -> tuple[list[str], float]:
        statuses = []
        async with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"],
                           max_size=None) as ws:
            await ws.recv(), await ws.recv()  # serverInfo, advertise
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 9, "channelId": channel}]}))
            await ws.send(json.dumps({"op": "advertise", "channels": []}))
            await ws.send(b"\x01\x00\x00\x00\x00")
            # Ids that are not uint32 (they would break every client's frames later): refused, the client stays.
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": -1, "channelId": channel}, {"id": 2**40, "channelId": channel},
                {"id": 1.5, "channelId": channel}, {"id": float("inf"), "channelId": channel}]}))
            await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [[1], {"a": 2}]}))  # ignored
            while len(statuses) < 6:
                statuses.append(json.loads(await ws.recv())["message"])
            deadline = time.monotonic() + 10
            while server.subscribed_channels() != {channel} or server.totals()["clients"] < 2 or \
                    sum(c.subscriptions for c in server.client_stats()) < 2:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.01)
            longest = 0.0
            for n in range(total):  # paced by the reader, so that its own queue never overflows
                began = time.perf_counter()
                server.publish([(channel, n, payload)])
                longest = max(longest, time.perf_counter() - began)
                frame = await ws.recv()
                _, subscription, log_time = struct.unpack("<BIQ", frame[:13])
                assert subscription == 9 and frame[13:] == payload
                received.append(log_time)
        return statuses, longest

    try:
        statuses, longest = asyncio.run(reader())
        stats = {c.address: c for c in server.client_stats()}
        totals = server.totals()
        # Stopping does not wait for the stalled client (its socket full, its connection still open).
        began = time.monotonic()
        server.stop()
        stop_s = time.monotonic() - began
    finally:
        stalled.close()
        server.stop()
    assert received == list(range(total))
    assert len(statuses) == 6 and all("refused" in s for s in statuses), statuses
    assert totals["refused"] == 6 and totals["dropped"] > 0
    # The stalled client lost its oldest messages, nothing else: at most the backlog queued, one frame on its way.
    # (Were it still stalled SEND_TIMEOUT_S later, it would have been disconnected: then it is no longer listed.)
    stalled_stats = [c for c in stats.values() if c.sent < total]
    assert all(c.sent + c.dropped >= total - 16 - 1 and c.dropped > 0 for c in stalled_stats)
    assert stop_s < 3.0, stop_s
    # publish() queues and returns: the stalled client's full socket never made it wait (it would for seconds).
    assert longest < 0.5, longest


def test_implant_run_foxglove_serves_the_whole_run_to_a_viewer_it_waits_for(tmp_path, viewer_of):
    with socket.socket() as probe:  # a free port for the run's server
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    viewer = viewer_of(f"ws://127.0.0.1:{port}", "--retry", "60")
    out = tmp_path / "run"
    result = subprocess.run([RUN, "--method", "policy", "--steps", "40",
                             "--foxglove", str(port), "--wait-for-viewer", "--set", f"domain_id={next_domain_id()}",
                             "--output", str(out), "--no-progress"], capture_output=True, text=True, timeout=300)
    events = viewer.finish()
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert f"live view ws://127.0.0.1:{port}" in result.stdout
    recording = read_recording(out / "run.mcap")
    live = [e["message"]["position"] for e in events if e["event"] == "message" and e["topic"] == "/joint_states"]
    assert live == joint_state_positions(recording) and len(live) == 41
    seen = Counter(e["topic"] for e in events if e["event"] == "message")
    assert seen["/sim/robot_markers"] == recording.counts()["/sim/robot_markers"] > 0
    assert seen["/diagnostics"] > 0


def test_live_view_mistakes_are_refused_with_the_reason(tmp_path, hopper_bundle):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        config = live_config(tmp_path, hopper_bundle, method="policy", max_episode_steps=5, record=False)
        config.nodes = {"bridge": {"port": port}}
        with pytest.raises(LifecycleError, match=rf"implant_foxglove_bridge failed to configure: .*127.0.0.1:{port}"
                                                 r".*address already in use"):
            with InProcessStack(config, domain_id=next_domain_id()):
                pass
    with pytest.raises(ValueError, match="wait_for_viewer needs foxglove"):
        RunConfig(wait_for_viewer=True).validate()
    result = subprocess.run([RUN, "--foxglove", "--set", "bridge.port=70000", "--dry-run"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2 and "bridge.port must be in [0, 65535], got 70000" in result.stderr


def test_clients_publish_only_where_the_user_allows_it(executor, ros_context, tmp_path, viewer_of):
    """client_publish on: Foxglove's client writes a Float64MultiArray as CDR and publishes it on sim/commands (the
    default client_publish_topics), and a ROS subscriber gets it; a channel on another topic, parameters and service
    calls are still refused."""
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    from implant_recording.bridge import FoxgloveBridgeNode
    from implant_recording.interfaces import ros2msg_schema
    from implant_ros.managed import bring_up
    from tests.test_stack_nodes import params

    bridge = bring_up(FoxgloveBridgeNode(context=ros_context, parameter_overrides=params(port=0,
                                                                                        client_publish=True)))
    listener = Node("commands_listener", context=ros_context)
    got = []
    listener.create_subscription(Float64MultiArray, "/sim/commands", got.append, 10)
    executor.add_node(bridge)
    executor.add_node(listener)
    schema = tmp_path / "Float64MultiArray.msg"
    schema.write_text(ros2msg_schema("std_msgs/msg/Float64MultiArray"))
    message = {"layout": {"dim": [], "data_offset": 0}, "data": [0.25, -0.5, 0.75]}
    viewer = viewer_of(f"ws://127.0.0.1:{bridge.server.port}", "--publish", "/sim/commands",
                    "std_msgs/msg/Float64MultiArray", str(schema), json.dumps(message), "--try-forbidden")
    # Sent every 0.1 s: the first, published as soon as the bridge made its publisher, may precede the DDS match.
    assert spin_until(executor, lambda: len(got) >= 3 or viewer.process.poll() is not None, timeout=30)
    assert spin_until(executor, lambda: sum(e["event"] == "status" for e in viewer.events) >= 5, timeout=30)
    events = viewer.finish()
    diagnostics = bridge.diagnostics()[1]
    info = next(e["info"] for e in events if e["event"] == "serverInfo")
    assert info["capabilities"] == ["clientPublish"] and info["supportedEncodings"] == ["cdr"]
    assert len(got) >= 3 and all(list(m.data) == [0.25, -0.5, 0.75] for m in got)
    refused = [e["message"] for e in events if e["event"] == "status"]
    assert any("publishing on /sim/action: not one of client_publish_topics ['/sim/commands']" in r for r in refused)
    assert len(refused) == 5 and diagnostics["requests_refused"] == 5
    assert diagnostics["messages_from_clients"] >= len(got)
