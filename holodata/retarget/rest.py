"""Rest geometry: the robot at q = 0 and the human's rest skeleton, in metres."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from holodata.core import rotations as rot
from holodata.core.robot import RobotSpec
from holodata.formats.human import HumanMotion


@dataclass(frozen=True)
class RobotRest:
    """The robot at q = 0 (upright, facing +X, pelvis origin at the world origin).

    pos / quat: body name → (3,) m, (4,) wxyz · pelvis_height_m: pelvis height with the feet flat on z = 0 ·
    foot_height_m: height of a foot body origin above the floor when that foot is flat on it.
    """

    pos: dict[str, np.ndarray]
    quat: dict[str, np.ndarray]
    pelvis_height_m: float
    foot_height_m: float
    sole: np.ndarray  # (S, 3) lowest points of the foot's collision geoms, foot body frame, m


def robot_rest(model: mujoco.MjModel, spec: RobotSpec) -> RobotRest:
    """The robot's rest geometry from forward kinematics at q = 0."""
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    mujoco.mj_kinematics(model, data)
    names = spec.body_names
    pos = {n: data.xpos[model.body(n).id].copy() for n in names}
    quat = {n: data.xquat[model.body(n).id].copy() for n in names}
    foot = model.body(spec.foot_bodies[0]).id
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == foot and model.geom_contype[g]]
    sole = min(data.geom_xpos[g, 2] - model.geom_rbound[g] for g in geoms)
    # Foot body frame = world at q = 0 up to the origin; sphere bottoms are exact, other geoms' centres rough.
    points = np.array([data.geom_xpos[g] - data.xpos[foot] - [0.0, 0.0, model.geom_rbound[g]] for g in geoms])
    return RobotRest(pos, quat, float(-sole), float(data.xpos[foot, 2] - sole), points)


def human_rest_positions(human: HumanMotion) -> np.ndarray:
    """(J, 3) joint positions of the human's rest pose (world axes, root at the origin), m.

    With rest-relative joint rotations, p_child − p_parent = R_parent · (rest bone), so each rest bone is
    R_parentᵀ (p_child − p_parent); averaging over frames absorbs float noise of the importer.
    """
    par = human.parents
    k = np.arange(1, len(par))
    bones = rot.quat_apply(rot.quat_conj(human.joint_quat_w[:, par[k]]),
                           human.joint_pos_w[:, k] - human.joint_pos_w[:, par[k]]).mean(axis=0)
    rest = np.zeros((len(par), 3))
    for j in k:
        rest[j] = rest[par[j]] + bones[j - 1]
    return rest


def align_quat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The shortest rotation (4,) taking direction a onto direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.array([1.0, 0.0, 0.0, 0.0])
        # Opposite directions: any perpendicular axis does.
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return np.concatenate([[0.0], perp / np.linalg.norm(perp)])
    return rot.quat_from_rotvec(axis / s * np.arctan2(s, c))
