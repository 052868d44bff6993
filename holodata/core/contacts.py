"""Per-frame contact queries on the robot's collision geoms: floor penetration and self-collision.

MuJoCo's collision pipeline runs on the kinematic model with a floor plane. Parent–child body pairs are
excluded by MuJoCo itself (its `filterparent` flag), which is what "self-collision" should mean here.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from holodata.core.robot import RobotSpec, build_kinematic_model, g1

# Robot–robot contacts shallower than this are convex-hull artefacts of touching links, not collisions.
SELF_COLLISION_DEPTH_M = 0.005


@dataclass(frozen=True)
class ContactScan:
    """penetration_m: (T,) deepest robot-geom penetration below the floor (≥ 0) ·
    self_collision: (T,) any robot–robot contact deeper than the tolerance ·
    self_pairs: names of the body pairs found colliding (first few)."""

    penetration_m: np.ndarray
    self_collision: np.ndarray
    self_pairs: tuple[tuple[str, str], ...]


class ContactChecker:
    """Reusable MuJoCo model + data for contact scans of many clips."""

    def __init__(self, spec: RobotSpec | None = None, self_depth_m: float = SELF_COLLISION_DEPTH_M):
        self.spec = spec or g1()
        self.model = build_kinematic_model(self.spec, floor=True)
        self.data = mujoco.MjData(self.model)
        self.self_depth_m = self_depth_m
        self.floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        if self.floor < 0:  # the MJCF brought its own plane
            self.floor = int(np.flatnonzero(self.model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)[0])

    def scan(self, qpos: np.ndarray) -> ContactScan:
        """qpos: (T, 36) root xyz, root wxyz, joints → per-frame contact summary."""
        m, d = self.model, self.data
        T = qpos.shape[0]
        pen = np.zeros(T)
        selfc = np.zeros(T, dtype=bool)
        pairs: dict[tuple[str, str], None] = {}
        body = m.geom_bodyid
        for t in range(T):
            d.qpos[:] = qpos[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            n = d.ncon
            if n == 0:
                continue
            con = d.contact
            g1_, g2_, dist = con.geom1[:n], con.geom2[:n], con.dist[:n]
            on_floor = (g1_ == self.floor) | (g2_ == self.floor)
            if on_floor.any():
                pen[t] = max(0.0, -float(dist[on_floor].min()))
            deep = ~on_floor & (dist < -self.self_depth_m)
            if deep.any():
                selfc[t] = True
                if len(pairs) < 8:
                    for i in np.flatnonzero(deep):
                        pairs[(m.body(body[g1_[i]]).name, m.body(body[g2_[i]]).name)] = None
        return ContactScan(pen, selfc, tuple(pairs))
