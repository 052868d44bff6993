"""The G1 in the viewer: its visual meshes, sent once, posed per frame by MuJoCo forward kinematics.

`RobotModel` holds the MJCF's model and does the kinematics; `RobotMeshes` is one drawn copy of the robot
(the clip's robot, or an eval's reference drawn translucent as a ghost).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from holodata.core.robot import RobotSpec

VISUAL_GROUP = 2  # menagerie's G1 puts its visual meshes in geom group 2 and its collision meshes in 3
GHOST_COLOR = (110, 170, 255)
GHOST_OPACITY = 0.35


@dataclass(frozen=True)
class Pose:
    """The robot at one frame, world frame: geom_pos (G, 3) m and geom_quat (G, 4) wxyz of the visual geoms,
    body_pos (B, 3) m of the spec's bodies, joint_pos (29, 3) m of the hinges' anchors."""

    geom_pos: np.ndarray
    geom_quat: np.ndarray
    body_pos: np.ndarray
    joint_pos: np.ndarray


class RobotModel:
    """The MJCF of `spec` with its visual meshes; `pose(qpos)` runs forward kinematics of one frame."""

    def __init__(self, spec: RobotSpec):
        self.spec = spec
        self.model = mujoco.MjModel.from_xml_path(str(spec.xml_path))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.geoms = [g for g in range(m.ngeom)
                      if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and m.geom_group[g] == VISUAL_GROUP]
        self._bodies = np.array([m.body(n).id for n in spec.body_names])
        self._joints = np.array([m.joint(n).id for n in spec.joint_names])

    def mesh(self, geom: int) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3) in the geom frame, faces (F, 3)) of a mesh geom."""
        m = self.model
        mesh = m.geom_dataid[geom]
        v0, nv = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
        f0, nf = m.mesh_faceadr[mesh], m.mesh_facenum[mesh]
        return m.mesh_vert[v0:v0 + nv].copy(), m.mesh_face[f0:f0 + nf].copy()

    def pose(self, qpos: np.ndarray) -> Pose:
        """The pose at generalised positions qpos (36,): root xyz m, root wxyz, joints rad."""
        d = self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        quats = np.empty((len(self.geoms), 4))
        for i, g in enumerate(self.geoms):
            mujoco.mju_mat2Quat(quats[i], d.geom_xmat[g])
        return Pose(d.geom_xpos[self.geoms].copy(), quats, d.xpos[self._bodies].copy(),
                    d.xanchor[self._joints].copy())


class RobotMeshes:
    """One drawn copy of the robot under scene node `name`: in the MJCF's colours, or all `color` at
    `opacity` (a ghost)."""

    def __init__(self, server, robot: RobotModel, name: str, color: tuple[int, int, int] | None = None,
                 opacity: float | None = None):
        self.robot = robot
        self.handles = []
        for g in robot.geoms:
            vertices, faces = robot.mesh(g)
            rgb = color or tuple(int(round(255 * c)) for c in robot.model.geom_rgba[g, :3])
            self.handles.append(server.scene.add_mesh_simple(f"{name}/geom_{g}", vertices, faces, color=rgb,
                                                             opacity=opacity, cast_shadow=opacity is None))

    def place(self, pose: Pose) -> None:
        for h, p, q in zip(self.handles, pose.geom_pos, pose.geom_quat, strict=True):
            h.position, h.wxyz = p, q

    def show(self, visible: bool) -> None:
        for h in self.handles:
            h.visible = visible
