"""The differential IK of one clip: mink tasks and limits, solved frame by frame."""

from __future__ import annotations

import time
from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from holodata.core.robot import RobotSpec, build_kinematic_model, g1
from holodata.retarget.config import RetargetConfig, check_config
from holodata.retarget.limits import FloorLimit, SelfCollisionLimit, collision_geoms
from holodata.retarget.rest import robot_rest
from holodata.retarget.targets import Targets, heading_only

SOLVER = "daqp"
# The first frame is solved until a solve removes less than this share of the remaining error.
SETTLE_TOL = 0.01
# Geoms whose bounding box comes closer to the floor than this enter the floor limit (one QP row each). A fast
# foot can still cross the floor within one solve from further away, or through the limit's linearisation;
# `Retargeter._lift_above_floor` catches both after the frame, so the horizon only trades rows for lifts.
FLOOR_DETECTION_M = 0.05
# Self-collision pairs closer than the margin plus this enter the collision limit.
SELF_DETECTION_M = 0.01


@dataclass(frozen=True)
class SolveStats:
    """iterations: (T,) solves per frame · seconds: wall time of the IK loop."""

    iterations: np.ndarray
    seconds: float


class Retargeter:
    """mink IK for one robot and one mapping config, reused across clips (one model, data and task set).

    Tasks: one `FrameTask` per mapped body plus a `PostureTask` towards the default pose. Limits, passed to
    `mink.solve_ik` by keyword: `ConfigurationLimit`, `VelocityLimit` on every hinge, `FloorLimit`, and (when
    `ik.self_collision`) a `SelfCollisionLimit` over the config's geom-group pairs.
    """

    def __init__(self, config: RetargetConfig, spec: RobotSpec | None = None):
        self.spec = spec or g1()
        check_config(config, self.spec)
        self.config = config
        self.model = build_kinematic_model(self.spec, floor=True)
        self.rest = robot_rest(self.model, self.spec)
        self.configuration = mink.Configuration(self.model)
        ik = config.ik
        # Bodies that only shape the targets (both weights zero, never a contact foot) get no task.
        self._task_cols = [k for k, b in enumerate(config.bodies)
                           if b.position_weight > 0 or b.orientation_weight > 0 or b.robot in config.contact.robot]
        self.tasks = [mink.FrameTask(config.bodies[k].robot, "body", position_cost=config.bodies[k].position_weight,
                                     orientation_cost=config.bodies[k].orientation_weight) for k in self._task_cols]
        # Per-dof posture cost (tangent space: 6 free-joint dofs, which PostureTask ignores, then the hinges).
        posture_cost = np.full(self.model.nv, ik.posture_weight)
        arm = [6 + i for i, n in enumerate(self.spec.joint_names) if "shoulder" in n or "elbow" in n]
        posture_cost[arm] = ik.arm_posture_weight
        self.posture = mink.PostureTask(self.model, cost=posture_cost)
        self.q_default = np.concatenate([[0.0, 0.0, self.spec.default_root_height, 1.0, 0.0, 0.0, 0.0],
                                         self.spec.default_dof_pos])
        self.posture.set_target(self.q_default)
        self._body_ids = np.array([self.model.body(config.bodies[k].robot).id for k in self._task_cols])
        floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self.floor_limit = FloorLimit(self.model, collision_geoms(self.model, self.spec.body_names), floor,
                                      margin=ik.floor_margin_m, detection=FLOOR_DETECTION_M)
        self.velocity_limit = mink.VelocityLimit(self.model, {j: ik.max_joint_speed for j in self.spec.joint_names})
        self.limits: list[mink.Limit] = [mink.ConfigurationLimit(self.model), self.velocity_limit, self.floor_limit]
        self._self_pairs = np.zeros((0, 2), dtype=np.int64)
        self.self_limit: SelfCollisionLimit | None = None
        if ik.self_collision and config.collision_pairs:
            g = {name: collision_geoms(self.model, bodies) for name, bodies in config.collision_groups.items()}
            limit = SelfCollisionLimit(
                self.model, [(g[a], g[b]) for a, b in config.collision_pairs], gain=0.85,
                minimum_distance_from_collisions=ik.self_margin_m,
                collision_detection_distance=ik.self_margin_m + SELF_DETECTION_M)
            self.limits.append(limit)
            self.self_limit = limit
            self._self_pairs = np.array(limit.geom_id_pairs, dtype=np.int64).reshape(-1, 2)
        self._fromto = np.empty(6)
        # The current frame's target poses (wxyz_xyz) and costs of the tasked bodies; the tasks' targets are
        # views of the rows (set without `set_target`'s defensive copy: the buffer is ours).
        self._targets = np.tile([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], (len(self.tasks), 1))
        for task, row in zip(self.tasks, self._targets, strict=True):
            task.transform_target_to_world = mink.SE3(row)
        self._pw = np.array([t.cost[0] for t in self.tasks])
        self._ow = np.array([t.cost[3] for t in self.tasks])

    def _lift_above_floor(self) -> None:
        """Raise the robot if a geom ended a frame below the floor margin.

        The floor limit is a linearisation: a large rotation within one solve (an ankle at toe-off) can still
        carry a geom a few millimetres through the floor. Lifting the root by that depth fixes it exactly.
        """
        fl, d = self.floor_limit, self.configuration.data
        lowest = min((p[2] for _, p in fl.lowest_points(d, fl.margin)), default=fl.margin)
        if lowest < fl.margin:
            q = self.configuration.q.copy()
            q[2] += fl.margin - lowest
            self.configuration.update(q)

    def _any_self_penetration(self) -> bool:
        """Whether any guarded pair interpenetrates: every pair whose bounding spheres overlap is measured."""
        if self.self_limit is None:
            return False
        d, lim = self.configuration.data, self.self_limit
        diff = d.geom_xpos[lim.pair_a] - d.geom_xpos[lim.pair_b]
        near = np.flatnonzero(np.einsum("ij,ij->i", diff, diff) < lim.touch_reach)
        return any(mujoco.mj_geomDistance(self.model, d, int(lim.pair_a[i]), int(lim.pair_b[i]), 0.0,
                                          self._fromto) < 0.0 for i in near.tolist())

    def _undo_penetration(self, q_frame: np.ndarray) -> None:
        """Shorten this frame's motion from `q_frame` (the previous frame, free of contact) until no guarded pair
        interpenetrates. A pair that started outside the limit's detection range and crossed it within one
        fast solve is the only way one can, so this is rare."""
        if not self._any_self_penetration():
            return
        total = np.empty(self.model.nv)
        mujoco.mj_differentiatePos(self.model, total, 1.0, q_frame, self.configuration.q)
        q = np.empty(self.model.nq)
        for fraction in (0.5, 0.25, 0.125, 0.0):
            q[:] = q_frame
            mujoco.mj_integratePos(self.model, q, total, fraction)
            self.configuration.update(q)
            if not self._any_self_penetration():
                return

    def _self_penetrating(self) -> bool:
        """Whether a guarded geom pair interpenetrates at the current configuration.

        The collision limit is linear in the step; convex-hull distances of rotating meshes are not, so a
        fast wrist can still pass through the other one within a solve. Only the pairs that were within
        detection range at the last solve are measured: no other pair can have reached contact.
        """
        if self.self_limit is None:
            return False
        d = self.configuration.data
        pairs = self._self_pairs[self.self_limit.active]
        return any(mujoco.mj_geomDistance(self.model, d, int(a), int(b), 0.0, self._fromto) < 0.0
                   for a, b in pairs)

    def _set_frame(self, wxyz_xyz: np.ndarray, targets: Targets, t: int, weights_changed: bool) -> None:
        cols = self._task_cols
        # One copy into the buffer every task's target pose is a view of.
        self._targets[:] = wxyz_xyz[t, cols]
        if weights_changed:
            # Only the feet's weights change (easing in and out of contact); written straight into the
            # task's cost vector (position rows, then orientation rows), as `set_*_cost` would after checks.
            for i in np.flatnonzero((targets.position_weight[t, cols] != self._pw)
                                    | (targets.orientation_weight[t, cols] != self._ow)):
                self.tasks[i].cost[:3] = targets.position_weight[t, cols[i]]
                self.tasks[i].cost[3:] = targets.orientation_weight[t, cols[i]]
            self._pw = targets.position_weight[t, cols]
            self._ow = targets.orientation_weight[t, cols]

    def _error(self) -> float:
        """Weighted squared task error at the current configuration: Σ (w_p·‖Δp‖)² + (w_o·angle)², m and rad.

        The stopping rule's measure, vectorised over bodies from MuJoCo's body poses.
        """
        d = self.configuration.data
        dp = d.xpos[self._body_ids] - self._targets[:, 4:]
        dot = np.abs(np.einsum("ij,ij->i", d.xquat[self._body_ids], self._targets[:, :4]))
        angle = 2.0 * np.arccos(np.minimum(dot, 1.0))
        return float(np.sum(self._pw**2 * np.einsum("ij,ij->i", dp, dp)) + np.sum((self._ow * angle) ** 2))

    def _iterate(self, dt: float, max_iters: int, residual: float = 0.0, settle: bool = False) -> tuple[int, float]:
        """Solve the current frame with at most `max_iters` solves.

        Stopping rule on the weighted task error: stop once what this frame added to the error is down to
        `stop_tol` of it, i.e. the error is below r + stop_tol·(e₀ − r), with e₀ its value before the frame's
        first solve and r = `residual`, the previous frame's final error (what the robot could not reach there,
        which no solve here removes either); once a solve removes less than `stop_tol` of what is left; or once
        it is below `stop_abs`. With `settle` (the first frame, from the default pose) only
        the last two count, with the tighter `SETTLE_TOL`: what the first frame leaves unsolved, the next ones
        would solve as a lurch. Returns the number of solves and the final error.
        """
        ik = self.config.ik
        cfg = self.configuration
        tasks = [*self.tasks, self.posture]
        err = err0 = self._error()
        q_frame = cfg.q.copy()
        moved = np.zeros(self.model.nv)
        for it in range(1, max_iters + 1):
            q = cfg.q.copy()
            # The joint speed limit holds per frame, not per solve: later solves get what is left of it (a
            # symmetric bound of v·dt − |moved| keeps the frame's total within ±v·dt). The first frame, which
            # starts from a guess rather than from motion, gets the full limit on every solve.
            vl = self.velocity_limit
            if not settle:
                mujoco.mj_differentiatePos(self.model, moved, dt, q_frame, q)
            vl.limit = np.maximum(ik.max_joint_speed - np.abs(moved[vl.indices]), 0.0)
            v = mink.solve_ik(cfg, tasks, dt, SOLVER, damping=ik.damping, limits=self.limits)
            cfg.integrate_inplace(v, dt)
            new = self._error()
            # A Gauss-Newton step can overshoot far from the solution (large rotations): halve it until the
            # error drops. Every shortened step stays inside the limits, which are linear in the step.
            for _ in range(3):
                if new <= err:
                    break
                v *= 0.5
                cfg.update(q)
                cfg.integrate_inplace(v, dt)
                new = self._error()
            for _ in range(3):
                if not self._self_penetrating():
                    break
                v *= 0.5
                cfg.update(q)
                cfg.integrate_inplace(v, dt)
                new = self._error()
            if new > err or self._self_penetrating():
                cfg.update(q)
                return it, err
            tol = SETTLE_TOL if settle else ik.stop_tol
            floor = min(residual, err0)
            if new < ik.stop_abs or (not settle and new < floor + tol * (err0 - floor)) or err - new < tol * err:
                return it, new
            err = new
        return max_iters, err

    def solve(self, targets: Targets, fps: float, settle_iters: int = 50) -> tuple[np.ndarray, SolveStats]:
        """qpos (T, 36) for the targets; frame 0 starts from the default pose under the first pelvis target
        and is solved to convergence (`settle_iters` solves at most), so the clip never depends on a guess."""
        T = len(targets.pos)
        dt = 1.0 / fps
        q0 = self.q_default.copy()
        root = targets.bodies.index(next(b.robot for b in self.config.bodies if b.anchor == "root"))
        q0[:2] = targets.pos[0, root, :2]
        q0[3:7] = heading_only(targets.quat[0, root])
        self.configuration.update(q0)
        out = np.empty((T, self.model.nq))
        iters = np.zeros(T, dtype=np.int64)
        changed = np.ones(T, dtype=bool)
        changed[1:] = (np.any(targets.position_weight[1:] != targets.position_weight[:-1], axis=1)
                       | np.any(targets.orientation_weight[1:] != targets.orientation_weight[:-1], axis=1))
        start = time.perf_counter()
        wxyz_xyz = np.concatenate([targets.quat, targets.pos], axis=-1)
        residual = 0.0
        for t in range(T):
            self._set_frame(wxyz_xyz, targets, t, bool(changed[t]))
            q_frame = self.configuration.q.copy()
            iters[t], residual = (self._iterate(dt, settle_iters, settle=True) if t == 0
                                  else self._iterate(dt, self.config.ik.max_iters, residual))
            if t > 0:
                self._undo_penetration(q_frame)
            self._lift_above_floor()
            out[t] = self.configuration.q
        return out, SolveStats(iters, time.perf_counter() - start)
