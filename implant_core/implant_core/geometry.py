"""What a robot looks like: its MuJoCo geoms (shape, size, color) and their poses in a state, without ROS.

One definition for the simulator's 3D markers (``sim/robot_markers``) and the matplotlib views of ``implant-bag
render`` (the side view of a planar robot, exact: Hopper, HalfCheetah and Walker2d move in the world's x-z plane;
the 3D projection of any other).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from implant_core.envs import Environment

KINDS = {mujoco.mjtGeom.mjGEOM_PLANE: "plane", mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
         mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule", mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid",
         mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder", mujoco.mjtGeom.mjGEOM_BOX: "box"}


@dataclass(frozen=True)
class GeomShape:
    """One geom: ``kind`` (plane, sphere, capsule, ellipsoid, cylinder, box), MuJoCo's ``size`` (capsule: radius
    and half-length; box: half-sizes; plane: half-extents), color as RGBA in [0, 1]."""

    index: int
    name: str
    kind: str
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


def robot_geoms(env: Environment) -> list[GeomShape]:
    """Every geom of the model that a viewer can draw (meshes and height fields are left out)."""
    model = env.model
    shapes = []
    for i in range(model.ngeom):
        kind = KINDS.get(mujoco.mjtGeom(int(model.geom_type[i])))
        if kind is None:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or f"geom{i}"
        shapes.append(GeomShape(i, name, kind, tuple(float(s) for s in model.geom_size[i]),
                                tuple(float(c) for c in model.geom_rgba[i])))
    return shapes


class GeomPoser:
    """Poses of an environment's geoms for a state (forward kinematics only, nothing is stepped)."""

    def __init__(self, env: Environment) -> None:
        self.env = env
        self.data = mujoco.MjData(env.model)
        self._quat = np.zeros(4)

    def set_state(self, qpos: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.env.model, self.data)

    def poses(self, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(positions (ngeom, 3), quaternions (ngeom, 4) as w, x, y, z) of ``data`` (default: the last state set)."""
        data = self.data if data is None else data
        quats = np.empty((self.env.model.ngeom, 4))
        for i in range(self.env.model.ngeom):
            mujoco.mju_mat2Quat(quats[i], data.geom_xmat[i])
        return data.geom_xpos.copy(), quats

    def capsule_ends(self, shape: GeomShape, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A capsule's (or cylinder's) two axis end points in world coordinates."""
        data = self.data if data is None else data
        axis = data.geom_xmat[shape.index].reshape(3, 3)[:, 2] * shape.size[1]
        centre = data.geom_xpos[shape.index]
        return centre - axis, centre + axis
