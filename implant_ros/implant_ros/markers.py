"""visualization_msgs/MarkerArray views of the robot and of the planner's candidate rollouts (for Foxglove, RViz).

The robot: one marker per geom (a capsule is a cylinder and two spheres, the floor a thin box), in frame
``world``, built once and only re-posed each step, so publishing them costs little. The candidates: the path of
the robot's root over the horizon for each of the B candidates, colored from red (lowest estimated return) to
green (highest), the chosen one thicker and blue, and a text saying the depth reached and any fallback.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from implant_core.envs import Environment
from implant_core.geometry import GeomPoser, GeomShape, robot_geoms
from implant_ros.conversions import WORLD_FRAME, time_from_ns

FRAME = WORLD_FRAME
FLOOR_LENGTH = 1000.0  # m: a MuJoCo plane of size 0 is infinite; the robots run along x


class RobotMarkers:
    """The robot's geoms as markers; :meth:`update` poses them for the simulator's current state."""

    def __init__(self, env: Environment, frame: str = FRAME) -> None:
        self.env = env
        self.shapes = robot_geoms(env)
        self.poser = GeomPoser(env)
        self.array = MarkerArray()
        self._parts: list[tuple[GeomShape, str, Marker]] = []  # (shape, part, marker); part: body, end0, end1
        for shape in self.shapes:
            color = ColorRGBA(r=shape.rgba[0], g=shape.rgba[1], b=shape.rgba[2], a=shape.rgba[3])
            if shape.kind in ("capsule", "cylinder"):
                radius, half = shape.size[0], shape.size[1]
                self._add(shape, "body", Marker.CYLINDER, (2 * radius, 2 * radius, 2 * half), color, frame)
                if shape.kind == "capsule":
                    self._add(shape, "end0", Marker.SPHERE, (2 * radius,) * 3, color, frame)
                    self._add(shape, "end1", Marker.SPHERE, (2 * radius,) * 3, color, frame)
            elif shape.kind == "sphere":
                self._add(shape, "body", Marker.SPHERE, (2 * shape.size[0],) * 3, color, frame)
            elif shape.kind == "ellipsoid":
                self._add(shape, "body", Marker.SPHERE, tuple(2 * s for s in shape.size), color, frame)
            elif shape.kind == "box":
                self._add(shape, "body", Marker.CUBE, tuple(2 * s for s in shape.size), color, frame)
            elif shape.kind == "plane":
                length = 2 * shape.size[0] if shape.size[0] > 0 else FLOOR_LENGTH
                width = 2 * shape.size[1] if shape.size[1] > 0 else FLOOR_LENGTH
                self._add(shape, "floor", Marker.CUBE, (max(length, FLOOR_LENGTH), min(width, 4.0), 0.01), color,
                          frame)

    def _add(self, shape: GeomShape, part: str, kind: int, scale, color: ColorRGBA, frame: str) -> None:
        marker = Marker(ns=f"robot/{shape.name}", id=len(self._parts), type=kind, action=Marker.ADD)
        marker.header.frame_id = frame
        marker.scale.x, marker.scale.y, marker.scale.z = (float(s) for s in scale)
        marker.color = color
        marker.pose.orientation.w = 1.0
        self._parts.append((shape, part, marker))
        self.array.markers.append(marker)

    def update(self, data, stamp_ns: int) -> MarkerArray:
        """Pose every marker for ``data`` (the simulator's MjData) at ``stamp_ns``; returns the array."""
        stamp = time_from_ns(stamp_ns)
        positions, quats = self.poser.poses(data)
        ends: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # one computation per capsule for its two spheres
        for shape, part, marker in self._parts:
            marker.header.stamp = stamp
            p = marker.pose.position
            if part == "floor":
                x, y, z = positions[shape.index]
                p.x, p.y, p.z = float(x), float(y), float(z) - 0.005
                continue
            if part == "body":
                x, y, z = positions[shape.index]
                w, qx, qy, qz = quats[shape.index]
                o = marker.pose.orientation
                o.w, o.x, o.y, o.z = float(w), float(qx), float(qy), float(qz)
            else:
                if shape.index not in ends:
                    ends[shape.index] = self.poser.capsule_ends(shape, data)
                x, y, z = ends[shape.index][0 if part == "end0" else 1]
            p.x, p.y, p.z = float(x), float(y), float(z)
        return self.array


def candidate_markers(root_paths: np.ndarray, returns: np.ndarray, chosen: int, stamp_ns: int, text: str,
                      frame: str = FRAME) -> MarkerArray:
    """The B candidate rollouts of one decision: each candidate's root path (x, y, z over the horizon),
    colored by estimated return, the chosen one highlighted, and ``text`` above the chosen path's start."""
    stamp = time_from_ns(stamp_ns)
    array = MarkerArray(markers=[Marker(action=Marker.DELETEALL, ns="candidates")])
    array.markers[0].header.frame_id = frame
    finite = returns[np.isfinite(returns)] if len(returns) else returns
    low, high = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    for i, path in enumerate(root_paths):
        marker = Marker(ns="candidates", id=i, type=Marker.LINE_STRIP, action=Marker.ADD)
        marker.header.frame_id, marker.header.stamp = frame, stamp
        marker.pose.orientation.w = 1.0
        marker.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in path]
        share = 0.5 if high <= low or i >= len(returns) or not np.isfinite(returns[i]) else \
            (float(returns[i]) - low) / (high - low)
        if i == chosen:
            marker.scale.x = 0.03
            marker.color = ColorRGBA(r=0.1, g=0.4, b=1.0, a=1.0)
        else:
            marker.scale.x = 0.01
            marker.color = ColorRGBA(r=1.0 - share, g=share, b=0.0, a=0.6)
        array.markers.append(marker)
    if len(root_paths):
        label = Marker(ns="candidates", id=len(root_paths), type=Marker.TEXT_VIEW_FACING, action=Marker.ADD,
                       text=text)
        label.header.frame_id, label.header.stamp = frame, stamp
        start = root_paths[chosen if 0 <= chosen < len(root_paths) else 0][0]
        label.pose.position.x, label.pose.position.y = float(start[0]), float(start[1])
        label.pose.position.z = float(start[2]) + 0.6
        label.pose.orientation.w = 1.0
        label.scale.z = 0.12
        label.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        array.markers.append(label)
    return array
