"""Recorder and bag tools: nothing lost, two independent readers agree with what was published, damage."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.writer import Writer
from rclpy.node import Node
from sensor_msgs.msg import JointState

from implant_core.bundle import ModelBundle
from implant_msgs.msg import AppliedPerturbation, EpisodeStep, PlannerDiagnostics
from implant_msgs.srv import ResetEpisode
from implant_recording.reader import BagError, read_recording
from implant_recording.recorder import RecorderNode
from implant_recording.report import format_report, write_report
from implant_recording.summary import info
from implant_ros import topics
from implant_ros.managed import bring_up
from implant_ros.qos import LOOP_QOS
from tests.conftest import call_service, foxglove_scripts, spin_until
from tests.test_stack_nodes import params, start_stack

STACK_TOPICS = ["/joint_states", "/sim/episode_step", "/sim/action", "/sim/state_perturbation", "/planner/action",
                "/planner/diagnostics", "/perturbation/applied", "/clock"]


class Everything(Node):
    """Subscribes to the stack's topics and keeps every message, as the ground truth of what was published."""

    def __init__(self, context) -> None:
        super().__init__("ground_truth", context=context)
        self.received: dict[str, list] = {}
        for topic, cls in [("/joint_states", JointState), ("/sim/episode_step", EpisodeStep),
                           ("/planner/diagnostics", PlannerDiagnostics),
                           ("/perturbation/applied", AppliedPerturbation)]:
            self.received[topic] = []
            self.create_subscription(cls, topic, self.received[topic].append, LOOP_QOS)


@pytest.fixture
def recorded_run(executor, ros_context, tmp_path):
    """A full (short) episode of sim + perturbation (motor noise) + planner, recorded in process."""
    bundle = ModelBundle.random("Hopper", seed=7, kind="gail").save(tmp_path / "bundle")
    nodes = start_stack(executor, ros_context, bundle, sim={"max_episode_steps": 80},
                        planner={"method": "implant", "budget": 4, "horizon": 3},
                        perturbation={"kind": "motor", "sigma": 0.1, "seed": 3})
    recorder = bring_up(RecorderNode(context=ros_context, parameter_overrides=params(
        output=str(tmp_path / "run" / "run.mcap"), run_metadata=json.dumps({"environment": "Hopper", "B": 4}),
        flush_period=0.02)))  # several chunks in a short episode
    truth = Everything(ros_context)
    executor.add_node(recorder)
    executor.add_node(truth)
    assert spin_until(executor, lambda: set(STACK_TOPICS) <= set(recorder.recorded_topics()), timeout=20)
    # Matched at the DDS level (what the graph shows can run ahead of it): each recorder subscription sees every
    # publisher of its topic.
    matched = lambda: all(recorder.subscriptions_by_topic[t].get_publisher_count()  # noqa: E731
                          >= len(recorder.get_publishers_info_by_topic(t)) > 0 for t in STACK_TOPICS)
    assert spin_until(executor, matched, timeout=20)
    # Start counting from a fresh episode: everything published from here on must be recorded.
    for topic in truth.received:
        truth.received[topic].clear()
    before = recorder.counts()
    client = nodes["client"]
    reset = client.create_client(ResetEpisode, topics.RESET_SERVICE)
    response = call_service(executor, reset, ResetEpisode.Request(use_seed=True, seed=5))
    assert response.success
    episode = response.episode
    done = lambda: any(m.episode == episode and (m.terminated or m.truncated)  # noqa: E731
                       for m in truth.received["/sim/episode_step"])
    assert spin_until(executor, done, timeout=60)
    nodes["sim"].paused = True  # stop stepping; wait until the recorder holds as many as the test's subscriber
    spin_until(executor, lambda: False, timeout=0.5)  # the answers to the last state, in flight, come in to both
    caught_up = lambda: all(recorder.counts().get(t, 0) - before.get(t, 0) >= len(m)  # noqa: E731
                            for t, m in truth.received.items())
    spin_until(executor, caught_up, timeout=10)
    after = recorder.counts()
    executor.remove_node(recorder)
    recorder.destroy_node()
    return tmp_path / "run" / "run.mcap", truth, before, after, episode


def test_nothing_lost_and_both_readers_agree_with_what_was_published(recorded_run):
    path, truth, before, after, episode = recorded_run
    recording = read_recording(path)
    assert recording.indexed and not recording.damage

    def stamp(m) -> int:
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec

    # The window: everything stamped from the reset of the recorded episode on (all four topics have headers).
    t0 = min(stamp(m) for m in truth.received["/sim/episode_step"] if m.episode == episode)
    for topic, received in truth.received.items():
        published = [m for m in received if stamp(m) >= t0]
        recorded = [m for _, m in recording.decoded(topic) if stamp(m) >= t0]
        assert len(recorded) == len(published) > 0, topic
    assert all(after[t] >= before[t] for t in before)
    # Taken in batches, written in receive-time order: the file's own order is log-time order.
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        log_times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert log_times == sorted(log_times)
    fields = ["episode", "step", "reward", "episode_return", "terminated", "truncated", "reason"]
    published_steps = [m for m in truth.received["/sim/episode_step"] if stamp(m) >= t0]
    recorded_steps = [m for _, m in recording.decoded("/sim/episode_step") if stamp(m) >= t0]
    assert [[getattr(m, f) for f in fields] for m in recorded_steps] == \
           [[getattr(m, f) for f in fields] for m in published_steps]

    # rosbags: an independent reader and deserializer.
    from rosbags.highlevel import AnyReader

    with AnyReader([path.parent]) as reader:
        connections = [c for c in reader.connections if c.topic == "/joint_states"]
        decoded = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=connections)]
        assert {c.topic for c in reader.connections} >= set(STACK_TOPICS)
    published = [m for m in truth.received["/joint_states"] if stamp(m) >= t0]
    tail = [m for m in decoded if stamp(m) >= t0]
    assert [list(m.position) for m in tail] == [list(m.position) for m in published]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in tail] == \
           [(m.header.stamp.sec, m.header.stamp.nanosec) for m in published]

    published = [m for m in truth.received["/planner/diagnostics"] if stamp(m) >= t0]
    diagnostics = [m for _, m in recording.decoded("/planner/diagnostics") if stamp(m) >= t0]
    assert [list(m.candidate_returns) for m in diagnostics] == [list(m.candidate_returns) for m in published]


def test_rosbag2_conventions(recorded_run):
    path, *_ = recorded_run
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.chunk_count >= 1
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
            assert "reliability:" in channel.metadata["offered_qos_profiles"]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "version: 9" in metadata["rosbag2"]["serialized_metadata"]
        assert json.loads(metadata["implant_run"]["B"]) == 4
        compressions = {c.compression for c in summary.chunk_indexes}
        assert compressions == {"zstd"}
    assert (path.parent / "metadata.yaml").exists()


def test_report_gives_the_known_return(recorded_run, tmp_path):
    path, truth, *_, number = recorded_run
    steps = truth.received["/sim/episode_step"]
    final = next(m for m in steps if m.episode == number and (m.terminated or m.truncated))
    expected_return = sum(m.reward for m in steps if m.episode == number and m.reason != "reset")
    result = write_report(read_recording(path), tmp_path / "report")
    episode = next(e for e in result["episodes"] if e["episode"] == number)
    assert episode["return"] == pytest.approx(expected_return, rel=1e-9) == final.episode_return
    assert episode["length"] == final.step
    assert episode["end"] == final.reason != "incomplete"
    ended = {m.episode for _, m in read_recording(path).decoded("/sim/episode_step") if m.terminated or m.truncated}
    for e in result["episodes"]:  # an episode the recording stopped in is labelled, not passed off as finished
        assert (e["end"] == "incomplete") == (e["episode"] not in ended)
    assert result["planning"]["decisions"] > 0 and result["planning"]["latency_ms"]["p50"] > 0
    assert sum(result["planning"]["chosen_index_histogram"].values()) == result["planning"]["decisions"]
    motor = result["injected_noise"]["motor"]
    assert abs(motor["std"] - 0.1) < 0.03
    for name in ("returns.png", "joint_positions.png", "actions.png", "planning_latency.png"):
        assert (tmp_path / "report" / name).stat().st_size > 1000
    assert "return" in format_report(result)
    summary = info(read_recording(path))
    assert summary["topics"]["/joint_states"]["type"] == "sensor_msgs/msg/JointState"


def _publisher_script(domain: int, seconds: float) -> str:
    return f"""
import os, time, rclpy
from sensor_msgs.msg import JointState
from implant_ros.qos import LOOP_QOS
rclpy.init(domain_id={domain})
node = rclpy.create_node('kill_test_publisher')
pub = node.create_publisher(JointState, 'joint_states', LOOP_QOS)
deadline = time.monotonic() + 20
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:  # matched: nothing is sent into the void
    time.sleep(0.05)
start = time.monotonic(); n = 0
while time.monotonic() - start < {seconds}:
    msg = JointState(name=['j'], position=[float(n)], velocity=[0.0])
    pub.publish(msg); n += 1
    print(n, time.monotonic(), flush=True)
    time.sleep(0.005)
"""


def _start_recorder(tmp_path: Path) -> subprocess.Popen:
    return subprocess.Popen([str(Path(sys.prefix) / "bin" / "implant_recorder"), "--ros-args", "-p",
                             f"output:={tmp_path / 'bag' / 'run.mcap'}", "-p", "topics:=[/joint_states]"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_recorder_stopped_by_a_signal(tmp_path, sig, monkeypatch):
    from tests.conftest import next_domain_id

    domain = next_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    recorder = _start_recorder(tmp_path)
    publisher = subprocess.Popen([sys.executable, "-c", _publisher_script(domain, 60.0)], stdout=subprocess.PIPE,
                                 text=True)
    lines = []
    start = time.monotonic()
    while time.monotonic() - start < 30:
        line = publisher.stdout.readline()
        if not line:
            break
        lines.append(line)
        if len(lines) >= 300:  # about 1.5 s of publishing
            break
    os.killpg(recorder.pid, sig)
    killed_at = time.monotonic()
    recorder.wait(timeout=30)
    publisher.kill()
    sent_before = [float(line.split()[1]) for line in lines]
    assert len(sent_before) >= 300
    recording = read_recording(tmp_path / "bag")
    positions = [m.position[0] for _, m in recording.decoded("/joint_states")]
    assert positions == list(range(len(positions))), "messages come back in order, none missing"
    if sig == signal.SIGKILL:
        assert recording.damage and not recording.indexed
        safe = sum(1 for t in sent_before if t < killed_at - 1.2)
        assert len(positions) >= safe, "all but about the last second survive a SIGKILL"
    else:
        assert recording.indexed and not recording.damage, "a clean stop finishes the file with its index"
        assert len(positions) >= len(sent_before) - 5


def test_truncated_file_is_read_up_to_the_damage(recorded_run, tmp_path):
    path, *_ = recorded_run
    from mcap.reader import make_reader

    complete = read_recording(path)
    with path.open("rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 2, "the periodic flush writes several chunks"
    last = chunks[-1]
    data = path.read_bytes()
    cut = tmp_path / "cut" / "run.mcap"
    cut.parent.mkdir()
    cut.write_bytes(data[: last.chunk_start_offset + last.chunk_length // 2])  # through the last chunk
    damaged = read_recording(cut)
    assert "damaged" in damaged.damage and "lost" in damaged.damage
    intact = [m for m in complete.messages if m.log_time < last.message_start_time]
    assert len(damaged.messages) >= len(intact) > 0
    assert len(damaged.messages) < len(complete.messages)
    assert {(m.topic, m.log_time) for m in damaged.messages} <= {(m.topic, m.log_time) for m in complete.messages}
    result = subprocess.run([str(Path(sys.prefix) / "bin" / "implant-bag"), "info", str(cut)],
                            capture_output=True, text=True)
    assert result.returncode == 0 and "damaged" in result.stderr


def test_files_that_are_not_ros2_mcap_get_a_clear_error(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(BagError, match="not an MCAP file"):
        read_recording(text)
    other = tmp_path / "json.mcap"
    with other.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test")
        schema = writer.register_schema("point", "jsonschema", b"{}")
        channel = writer.register_channel("/points", "json", schema)
        writer.add_message(channel, 1, b'{"x": 1}', 1)
        writer.finish()
    with pytest.raises(BagError, match="not a ROS 2 recording"):
        read_recording(other)
    with pytest.raises(BagError, match="does not exist"):
        read_recording(tmp_path / "missing.mcap")
    result = subprocess.run([str(Path(sys.prefix) / "bin" / "implant-bag"), "info", str(other)],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "not a ROS 2 recording" in result.stderr


def test_play_republishes_at_recorded_timing(recorded_run, executor, ros_context):
    from implant_recording.player import play

    path, *_ = recorded_run
    recording = read_recording(path)
    listener = Node("play_listener", context=ros_context)
    got = []
    listener.create_subscription(EpisodeStep, "/sim/episode_step", got.append, LOOP_QOS)
    player = Node("player", context=ros_context)
    executor.add_node(listener)
    executor.add_node(player)
    expected = [m for _, m in recording.decoded("/sim/episode_step")]
    import threading

    sent = []
    thread = threading.Thread(target=lambda: sent.append(play(recording, rate=50.0, topics=["/sim/episode_step"],
                                                              node=player)))
    thread.start()  # play sleeps between messages while this thread spins the listener
    spin_until(executor, lambda: not thread.is_alive() and len(got) == len(expected), timeout=30)
    thread.join()
    assert sent[0] == len(expected)
    assert [(m.episode, m.step, m.reward) for m in got] == [(m.episode, m.step, m.reward) for m in expected]


# ------------------------------------------------------------------------------------ Foxglove's own readers


def _plain(value):
    """A decoded ROS message (mcap-ros2-support's dynamic classes) as JSON-like data, for comparison."""
    if hasattr(value, "__slots__"):
        return {k: _plain(getattr(value, k)) for k in value.__slots__}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, bytes):
        return list(value)
    return value


def _close(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return a == b or (a != a and b != b) or abs(a - b) <= 1e-12 * max(1.0, abs(a))
    return a == b


def test_schemas_name_dependencies_as_rosbag2_does():
    from implant_recording.interfaces import ros2msg_schema

    def dependencies(type_name):
        return [line[5:] for line in ros2msg_schema(type_name).splitlines() if line.startswith("MSG: ")]

    assert dependencies("sensor_msgs/msg/JointState") == ["std_msgs/Header", "builtin_interfaces/Time"]
    # Unqualified fields belong to the file's own package; dependencies in sorted order, depth first.
    assert dependencies("std_msgs/msg/Float64MultiArray") == ["std_msgs/MultiArrayLayout",
                                                               "std_msgs/MultiArrayDimension"]
    assert dependencies("diagnostic_msgs/msg/DiagnosticArray") == [
        "diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue", "std_msgs/Header", "builtin_interfaces/Time"]
    text = ros2msg_schema("std_msgs/msg/Header")
    header = (Path(sys.prefix) / "share" / "std_msgs" / "msg" / "Header.msg").read_text()
    time_msg = (Path(sys.prefix) / "share" / "builtin_interfaces" / "msg" / "Time.msg").read_text()
    assert text == header + "\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n" + time_msg


def test_every_recorded_message_decodes_in_foxglove_readers(recorded_run):
    """What Foxglove does with a bag: @mcap/core reads it, @foxglove/rosmsg parses each schema,
    @foxglove/rosmsg2-serialization decodes each message; the values equal mcap-ros2-support's and rosbags'."""
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    path, *_ = recorded_run
    script = foxglove_scripts() / "decode.mjs"
    result = subprocess.run(["node", str(script), str(path)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    foxglove = [json.loads(line) for line in result.stdout.splitlines()]
    recording = read_recording(path)
    assert len(foxglove) == len(recording.messages) > 0
    types = {m["schema"] for m in foxglove}
    assert {"sensor_msgs/msg/JointState", "implant_msgs/msg/EpisodeStep", "implant_msgs/msg/PlannerDiagnostics",
            "implant_msgs/msg/AppliedPerturbation", "implant_msgs/msg/ActionCommand",
            "visualization_msgs/msg/MarkerArray"} <= types
    assert {"/sim/robot_markers", "/planner/candidates"} <= {m["topic"] for m in foxglove}
    python = {(m.topic, m.log_time): _plain(decoded) for m, decoded in recording.decoded()}
    mismatched = [(m["topic"], m["log_time"]) for m in foxglove
                  if not _close(m["message"], python[(m["topic"], int(m["log_time"]))])]
    assert not mismatched, f"{len(mismatched)} messages decode differently, first {mismatched[:3]}"
    # rosbags reads the same schema texts (its own .msg parser) and the same values.
    store = get_typestore(Stores.EMPTY)
    for m in recording.messages:
        if m.type_name not in store.types:
            store.register(get_types_from_msg(m.schema.data.decode(), m.type_name))
    markers = [m for m in recording.messages if m.type_name == "visualization_msgs/msg/MarkerArray"]
    for m in recording.messages[:200] + markers:
        decoded = store.deserialize_cdr(m.data, m.type_name)
        assert decoded.__msgtype__ == m.type_name


def test_info_reads_like_ros2_bag_info_and_survives_a_closed_pipe(recorded_run):
    path, *_ = recorded_run
    bag = str(Path(sys.prefix) / "bin" / "implant-bag")
    table = subprocess.run([bag, "info", str(path)], capture_output=True, text=True, timeout=60)
    assert table.returncode == 0, table.stderr
    lines = table.stdout.splitlines()
    for field_name in ("Files:", "Bag size:", "Storage id:", "Duration:", "Start:", "End:", "Messages:",
                       "Compression:", "Topic information:"):
        assert any(line.startswith(field_name) for line in lines), field_name
    assert "zstd" in next(line for line in lines if line.startswith("Compression:"))
    summary = json.loads(subprocess.run([bag, "info", "--json", str(path)], capture_output=True, text=True,
                                        timeout=60).stdout)
    joint_line = next(line for line in lines if "Topic: /joint_states " in line)
    assert "Type: sensor_msgs/msg/JointState" in joint_line
    assert f"Count: {summary['topics']['/joint_states']['count']}" in joint_line.replace("Count:  ", "Count: ")
    assert joint_line.endswith("Serialization Format: cdr")
    assert summary["messages"] == sum(t["count"] for t in summary["topics"].values())
    assert summary["size_bytes"] == path.stat().st_size
    piped = subprocess.run(f"'{bag}' info --json '{path}' | head -n 2", shell=True, capture_output=True, text=True,
                           timeout=60)
    assert len(piped.stdout.splitlines()) == 2
    # A reader that leaves at once (`true` reads nothing): every write meets a closed pipe.
    closed = subprocess.run(f"'{bag}' info '{path}' | true", shell=True, capture_output=True, text=True, timeout=60)
    for result in (piped, closed):
        assert "Traceback" not in result.stderr and "BrokenPipe" not in result.stderr, result.stderr


def test_the_achieved_real_time_factor_is_measured_within_episodes():
    """Each episode's clock restarts at zero: the rate over two episodes is their simulated over their wall time,
    and the pause between them (a reset) is not counted."""
    from implant_recording.report import _TimingStats

    timing = _TimingStats()
    ms = 1_000_000
    for k in range(11):  # episode 1: 10 steps of 8 ms in 100 ms of wall time (a factor of 0.8)
        timing.step(log_time=k * 10 * ms, stamp=k * 8 * ms, episode=1, age=0, lag=0)
    for k in range(11):  # episode 2, a second later: 10 steps of 8 ms in 60 ms (a factor of 4/3)
        timing.step(log_time=(1100 + k * 6) * ms, stamp=k * 8 * ms, episode=2, age=0, lag=0)
    assert timing.summary({})["achieved_real_time_factor"] == pytest.approx((80 + 80) / (100 + 60))


def _recorder_matched_with_a_talker(ros_context, executor, tmp_path, topic: str, **parameters):
    """A recorder (spun by ``executor``) writing tmp_path/bag/run.mcap, and a node publishing JointState on
    /``topic``, once the recorder subscribes to it and each sees the other at the DDS level."""
    recorder = bring_up(RecorderNode(context=ros_context, parameter_overrides=params(
        output=str(tmp_path / "bag" / "run.mcap"), **parameters)))
    talker = Node(topic, context=ros_context)
    publisher = talker.create_publisher(JointState, f"/{topic}", LOOP_QOS)
    executor.add_node(recorder)
    assert spin_until(executor, lambda: f"/{topic}" in recorder.recorded_topics(), timeout=20)
    assert spin_until(executor, lambda: publisher.get_subscription_count() > 0
                      and recorder.subscriptions_by_topic[f"/{topic}"].get_publisher_count() > 0, timeout=20)
    return recorder, talker, publisher


def test_what_reached_the_recorder_before_its_deactivate_is_written(ros_context, executor, tmp_path):
    """A node brought down just before the recorder says its last word on the way: the messages that reached the
    recorder's subscriptions but not yet its callbacks are in the file (nothing spins the recorder here after its
    subscription matched, so all of them are waiting when it is deactivated)."""
    recorder, talker, publisher = _recorder_matched_with_a_talker(ros_context, executor, tmp_path, "last_words")
    # A witness on the same topic, spun here: once it has all 25, loopback has delivered them to every reader,
    # the recorder's (not spun) included: a condition to wait for instead of a fixed sleep.
    witness = Node("witness", context=ros_context)
    heard = []
    witness.create_subscription(JointState, "/last_words", heard.append, LOOP_QOS)
    executor.remove_node(recorder)
    executor.add_node(witness)
    assert spin_until(executor, lambda: publisher.get_subscription_count() >= 2, timeout=20)
    for k in range(25):
        publisher.publish(JointState(name=[f"j{k}"]))
    assert spin_until(executor, lambda: len(heard) == 25, timeout=20)
    executor.remove_node(witness)
    witness.destroy_node()
    recorder.trigger_deactivate()
    recorder.trigger_cleanup()
    recorder.destroy_node()
    talker.destroy_node()
    names = [m.name[0] for _, m in read_recording(tmp_path / "bag" / "run.mcap").decoded("/last_words")]
    assert names == [f"j{k}" for k in range(25)]


def test_what_is_still_on_its_way_at_deactivate_is_written(ros_context, executor, tmp_path):
    """The simulator's last state goes out after the episode step that ends a run, and the recorder is brought
    down right after: messages published while its deactivate runs are in the file (it takes until none has come
    for drain_period), and the deactivate ends soon after they stop."""
    import threading

    recorder, talker, publisher = _recorder_matched_with_a_talker(ros_context, executor, tmp_path, "late_words",
                                                                  drain_period=0.25)
    executor.remove_node(recorder)

    def speak() -> None:
        for k in range(10):
            publisher.publish(JointState(name=[f"j{k}"]))
            time.sleep(0.01)

    late = threading.Timer(0.05, speak)  # starts after the deactivate has begun, ends well within its drain
    late.start()
    began = time.monotonic()
    recorder.trigger_deactivate()
    took = time.monotonic() - began
    late.join()
    recorder.trigger_cleanup()
    recorder.destroy_node()
    talker.destroy_node()
    names = [m.name[0] for _, m in read_recording(tmp_path / "bag" / "run.mcap").decoded("/late_words")]
    assert names == [f"j{k}" for k in range(10)]
    assert took < 2.0, f"the drain ends once the messages stop ({took:.2f} s)"
