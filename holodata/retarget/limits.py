"""The two mink limits of retargeting, both linear in the step: the floor and self-collision."""

from __future__ import annotations

import mink
import mujoco
import numpy as np


def collision_geoms(model: mujoco.MjModel, bodies) -> list[int]:
    ids = {model.body(b).id for b in bodies}
    return [g for g in range(model.ngeom)
            if model.geom_bodyid[g] in ids and (model.geom_contype[g] or model.geom_conaffinity[g])]


class FloorLimit(mink.Limit):
    """Collision geoms stay at least `margin` (m) above the floor plane z = 0: a mink limit, linear in the step.

    Per solve, each geom whose lowest point is within `detection` of the margin contributes one row: that
    point may approach the margin by at most `gain` of the gap, and a point already below it must rise. The
    lowest point is exact (a sphere's bottom, else MuJoCo's plane distance, which for a mesh is its convex
    hull as in collisions), after a vectorised cull on oriented bounding boxes, so far geoms cost nothing.
    """

    def __init__(self, model: mujoco.MjModel, geoms, floor: int, margin: float = 0.0,
                 detection: float = 0.05, gain: float = 0.85):
        self.model = model
        self.geoms = np.asarray(geoms, dtype=np.int64)
        self.floor, self.margin, self.detection, self.gain = floor, margin, detection, gain
        self.sphere = model.geom_type[self.geoms] == mujoco.mjtGeom.mjGEOM_SPHERE
        self.radius = model.geom_size[self.geoms, 0]
        self.box_center = model.geom_aabb[self.geoms, :3]
        self.box_half = model.geom_aabb[self.geoms, 3:]
        self.body = model.geom_bodyid[self.geoms]
        self._jac = np.empty((3, model.nv))
        self._fromto = np.empty(6)

    def lowest_points(self, data: mujoco.MjData, horizon: float) -> list[tuple[int, np.ndarray]]:
        """(index into `geoms`, lowest point (3,)) of each geom reaching below z = `horizon`."""
        g = self.geoms
        up = data.geom_xmat[g, 6:9]  # third row of each rotation: the box axes' z components
        box_low = (data.geom_xpos[g, 2] + np.einsum("ij,ij->i", up, self.box_center)
                   - np.einsum("ij,ij->i", np.abs(up), self.box_half))
        out = []
        for i in np.flatnonzero(box_low < horizon).tolist():
            geom = int(g[i])
            if self.sphere[i]:
                point = data.geom_xpos[geom].copy()
                point[2] -= self.radius[i]
            else:
                mujoco.mj_geomDistance(self.model, data, self.floor, geom, horizon + 1.0, self._fromto)
                point = self._fromto[3:].copy()
            if point[2] < horizon:
                out.append((i, point))
        return out

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        m, d = self.model, configuration.data
        near = self.lowest_points(d, self.margin + self.detection)
        if not near:
            return mink.Constraint()
        G = np.empty((len(near), m.nv))
        h = np.empty(len(near))
        for row, (i, point) in enumerate(near):
            mujoco.mj_jac(m, d, self._jac, None, point, int(self.body[i]))
            # z + J_z·Δq ≥ margin + (1 − gain)·(z − margin)  ⇔  −J_z·Δq ≤ gain·(z − margin)
            G[row] = -self._jac[2]
            h[row] = self.gain * (point[2] - self.margin)
        return mink.Constraint(G=G, h=h)


class SelfCollisionLimit(mink.CollisionAvoidanceLimit):
    """mink's geom-pair collision avoidance, with its pair filtering, rows and sign convention, but:

    - the bound is on the step: a pair at distance d may close by at most gain·(d − d_min) per solve. mink
      bounds it by gain·(d − d_min)/dt, which at 50 fps lets a pair close 42× its gap in one solve;
    - only pairs within detection range are measured (bounding spheres culled in one vectorised pass) and
      only their rows reach the QP, instead of one row per guarded pair, almost all unbounded;
    - `active` (pair indices) records them, so the retargeter can re-measure just those after a step.
    """

    def __init__(self, model: mujoco.MjModel, geom_pairs, gain: float, minimum_distance_from_collisions: float,
                 collision_detection_distance: float):
        super().__init__(model, geom_pairs, gain=gain,
                         minimum_distance_from_collisions=minimum_distance_from_collisions,
                         collision_detection_distance=collision_detection_distance)
        pairs = np.array(self.geom_id_pairs, dtype=np.int64).reshape(-1, 2)
        self.pair_a, self.pair_b = pairs[:, 0], pairs[:, 1]
        self._reach = (model.geom_rbound[self.pair_a] + model.geom_rbound[self.pair_b]
                       + collision_detection_distance) ** 2
        self.touch_reach = (model.geom_rbound[self.pair_a] + model.geom_rbound[self.pair_b]) ** 2
        self.active = np.zeros(0, dtype=np.int64)

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        m, d = self.model, configuration.data
        diff = d.geom_xpos[self.pair_a] - d.geom_xpos[self.pair_b]
        near = np.flatnonzero(np.einsum("ij,ij->i", diff, diff) <= self._reach)
        rows, bounds, active = [], [], []
        dmax, dmin = self.collision_detection_distance, self.minimum_distance_from_collisions
        for i in near.tolist():
            ga, gb = int(self.pair_a[i]), int(self.pair_b[i])
            dist = mujoco.mj_geomDistance(m, d, ga, gb, dmax, self._fromto)
            if dist >= dmax:
                continue
            row = mink.limits.collision_avoidance_limit.compute_contact_normal_jacobian(
                m, d, ga, gb, self._fromto, self._normal, self._jac1, self._jac2)
            rows.append(-row if dist >= 0 else row)
            bounds.append(self.gain * (dist - dmin) if dist > dmin else 0.0)
            active.append(i)
        self.active = np.array(active, dtype=np.int64)
        if not rows:
            return mink.Constraint()
        return mink.Constraint(G=np.array(rows), h=np.array(bounds))
