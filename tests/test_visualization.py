"""The robot and the planner's candidates as markers, `implant-bag render`, and the report's GIFs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rclpy.parameter import Parameter
from visualization_msgs.msg import Marker, MarkerArray

from implant_core.envs import Environment
from implant_planner_node.planner_node import PlannerNode
from implant_recording.reader import read_recording
from implant_recording.render import frames_of, render
from implant_recording.report import write_report
from implant_ros import topics
from implant_ros.managed import bring_up
from implant_ros.qos import LOOP_QOS
from implant_sim_node.sim_node import SimNode
from tests.conftest import spin_until
from tests.ros_clients import SimClient
from tests.test_recording import recorded_run  # noqa: F401 (a fixture)

BAG = str(Path(sys.prefix) / "bin" / "implant-bag")


def test_the_simulator_draws_the_robot_as_mujoco_poses_it_and_only_for_a_subscriber(executor, ros_context):
    sim = bring_up(SimNode(context=ros_context, parameter_overrides=[Parameter("seed", value=3)]))
    client = SimClient(ros_context)
    executor.add_node(sim)
    executor.add_node(client)
    assert spin_until(executor, lambda: client.states and client.connected())
    built = []
    update = sim.robot_markers.update
    sim.robot_markers.update = lambda data, stamp: built.append(stamp) or update(data, stamp)
    client.send([0.3, -0.2, 0.1])
    assert spin_until(executor, lambda: sim.counters["steps"] == 1)
    assert built == [], "nobody subscribes: no markers are built"

    arrays: list[MarkerArray] = []
    client.create_subscription(MarkerArray, topics.ROBOT_MARKERS, arrays.append, LOOP_QOS)
    assert spin_until(executor, lambda: sim.marker_pub.get_subscription_count() == 1)
    client.send([0.3, -0.2, 0.1])
    assert spin_until(executor, lambda: arrays)
    markers = arrays[-1].markers
    env = sim.env
    assert len(markers) == 1 + 3 * 4, "Hopper: the floor and four capsules (a cylinder and two spheres each)"
    assert all(m.header.frame_id == "world" for m in markers)
    data = sim.sim.data
    torso = env.model.geom("torso_geom").id
    cylinder = next(m for m in markers if m.ns == "robot/torso_geom" and m.type == Marker.CYLINDER)
    np.testing.assert_allclose([cylinder.pose.position.x, cylinder.pose.position.y, cylinder.pose.position.z],
                               data.geom_xpos[torso], atol=1e-12)
    radius, half = env.model.geom_size[torso][:2]
    assert (cylinder.scale.x, cylinder.scale.z) == (2 * radius, 2 * half)
    axis = data.geom_xmat[torso].reshape(3, 3)[:, 2]
    ends = sorted([m for m in markers if m.ns == "robot/torso_geom" and m.type == Marker.SPHERE],
                  key=lambda m: m.pose.position.z)
    np.testing.assert_allclose([ends[1].pose.position.x, ends[1].pose.position.z],
                               (data.geom_xpos[torso] + abs(half) * axis * np.sign(axis[2]))[[0, 2]], atol=1e-9)
    assert built, "with a subscriber, the markers are built"


def test_the_planner_draws_its_candidates_colored_by_return_with_the_chosen_one_highlighted(
        executor, ros_context, hopper_bundle):
    planner = bring_up(PlannerNode(context=ros_context, parameter_overrides=[
        Parameter("bundle", value=str(hopper_bundle)), Parameter("budget", value=6), Parameter("horizon", value=5),
        Parameter("candidate_markers_period", value=0.0)]))
    sim = bring_up(SimNode(context=ros_context, parameter_overrides=[Parameter("seed", value=2)]))
    client = SimClient(ros_context)
    arrays: list[MarkerArray] = []
    client.create_subscription(MarkerArray, topics.PLANNER_CANDIDATES, arrays.append, LOOP_QOS)
    for node in (planner, sim, client):
        executor.add_node(node)
    assert spin_until(executor, lambda: planner.candidates_pub.get_subscription_count() == 1 and client.states)
    sim.publish_state()  # the waiting state once more, now that the markers' subscriber is matched
    assert spin_until(executor, lambda: arrays)
    markers = arrays[-1].markers
    assert markers[0].action == Marker.DELETEALL
    strips = [m for m in markers if m.type == Marker.LINE_STRIP]
    assert len(strips) == 6 and all(len(m.points) == 5 + 1 for m in strips)
    qpos = np.array(client.states[-1].position)
    assert all((m.points[0].x, m.points[0].z) == (qpos[0], qpos[1]) for m in strips), "paths start at the root"
    highlighted = [m for m in strips if m.scale.x > 0.02]
    assert len(highlighted) == 1
    text = next(m for m in markers if m.type == Marker.TEXT_VIEW_FACING)
    assert text.text.startswith("H 5/5")


def _gif_frames(path: Path) -> int:
    return Image.open(path).n_frames


def test_render_draws_one_frame_per_recorded_step_in_the_range(recorded_run, tmp_path):  # noqa: F811
    path, *_ = recorded_run
    recording = read_recording(path)
    states = recording.counts()["/joint_states"]
    result = subprocess.run([BAG, "render", str(path), "--out", str(tmp_path / "all.gif"), "--no-progress"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert f"rendered {states} frames" in result.stdout
    assert _gif_frames(tmp_path / "all.gif") == states
    env = Environment.named("Hopper")
    # A range inside the recorded episode, whatever its length: both bounds are steps, and both are drawn.
    assert states >= 8
    last = min(30, states - 2)
    start_s, end_s = (last // 3) * env.dt, last * env.dt
    in_range = len(frames_of(recording, env, start_s=start_s, end_s=end_s))
    assert in_range == last - last // 3 + 1
    assert render(recording, tmp_path / "part.gif", start_s=start_s, end_s=end_s, progress=False) == in_range
    assert _gif_frames(tmp_path / "part.gif") == in_range
    import imageio_ffmpeg

    assert render(recording, tmp_path / "part.mp4", start_s=start_s, end_s=end_s, progress=False) == in_range
    assert imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "part.mp4"))[0] == in_range


def test_a_bag_cut_short_renders_up_to_the_damage(recorded_run, tmp_path):  # noqa: F811
    path, *_ = recorded_run
    cut = tmp_path / "cut" / "run.mcap"
    cut.parent.mkdir()
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])  # what a recorder killed mid-write leaves
    recording = read_recording(cut)
    assert recording.damage
    states = recording.counts().get("/joint_states", 0)
    assert states > 0
    assert render(recording, tmp_path / "cut.gif", progress=False) == states
    assert _gif_frames(tmp_path / "cut.gif") == states


def test_the_report_shows_the_best_and_the_worst_episode(recorded_run, tmp_path):  # noqa: F811
    path, *_ = recorded_run
    result = write_report(read_recording(path), tmp_path / "report")
    assert set(result["videos"]) in ({"episode"}, {"best", "worst"})
    for video in result["videos"].values():
        assert _gif_frames(Path(video)) > 5
    text = (tmp_path / "report" / "report.md").read_text()
    assert all(f"({Path(v).name})" in text for v in result["videos"].values())
    assert "(returns.png)" in text


def check_layout_against(recording, only_for_3d=("/sim/odometry",)) -> None:
    """Every panel of docs/foxglove-layout.json shows a topic and field ``recording`` has (``only_for_3d``: topics
    a planar robot's recording has not: a floating base's)."""
    import json
    import re

    layout = json.loads((Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json").read_text())

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])
    recorded = set(recording.counts())
    config = layout["configById"]
    assert set(config["3D!robot"]["topics"]) <= recorded | set(only_for_3d)
    assert config["DiagnosticSummary!nodes"]["topicToRender"] == topics.DIAGNOSTICS
    for panel, settings in config.items():
        for plot in settings.get("paths", []):
            topic, field, index = re.fullmatch(r"(/[\w/]+)\.(\w+)(?:\[(\d+)\])?", plot["value"]).groups()
            assert topic in recorded, (panel, topic)
            values = [getattr(m, field) for _, m in recording.decoded(topic)]
            if index is None:
                assert all(isinstance(v, (int, float)) for v in values), (panel, plot["value"])
            else:
                assert any(int(index) < len(v) for v in values), (panel, plot["value"])


def test_the_foxglove_layout_shows_topics_and_fields_a_recording_has(recorded_run):  # noqa: F811
    path, *_ = recorded_run
    check_layout_against(read_recording(path))


def test_a_range_with_nothing_to_draw_says_what_the_recording_holds(recorded_run, tmp_path):  # noqa: F811
    from implant_recording.render import RenderError

    path, *_ = recorded_run
    recording = read_recording(path)
    episodes = sorted({e for e in (f.episode for f in frames_of(recording, Environment.named("Hopper"))) if e >= 0})
    for kwargs in ({"episode": max(episodes) + 5}, {"start_s": 1e6}):
        with pytest.raises(RenderError, match=f"it holds .*episode {episodes[0]} from [0-9.]+ s to [0-9.]+ s"):
            render(recording, tmp_path / "none.gif", progress=False, **kwargs)
