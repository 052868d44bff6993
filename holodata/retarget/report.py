"""How faithful and how physically clean one retargeted clip is."""

from __future__ import annotations

import mujoco
import numpy as np

from holodata.core.contacts import ContactChecker
from holodata.core.robot import RobotSpec
from holodata.retarget.config import RetargetConfig
from holodata.retarget.limits import collision_geoms
from holodata.retarget.solver import Retargeter, SolveStats
from holodata.retarget.targets import Targets, true_runs

# Joint-limit excess below this is float noise at the bound (the validator's tolerance).
LIMIT_TOL_RAD = 1e-3


def _report_kinematics(model: mujoco.MjModel, qpos: np.ndarray, bodies, feet, forward: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One FK pass over the clip for the report: positions (T, K, 3) of `bodies`; the lowest point of each
    foot's collision geoms over the floor (T, 2) m; the world point `forward` (T, 2) m ahead of each foot
    body's origin along its x axis (T, 2, 3)."""
    data = mujoco.MjData(model)
    ids = [model.body(b).id for b in bodies]
    foot_ids = [model.body(f).id for f in feet]
    geoms = [collision_geoms(model, [f]) for f in feet]
    T = len(qpos)
    pos, sole, pivot = np.empty((T, len(ids), 3)), np.empty((T, len(feet))), np.empty((T, len(feet), 3))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos[t] = data.xpos[ids]
        for i, (b, gs) in enumerate(zip(foot_ids, geoms, strict=True)):
            sole[t, i] = min(data.geom_xpos[g, 2] - model.geom_rbound[g] for g in gs)
            pivot[t, i] = data.xpos[b] + data.xmat[b].reshape(3, 3)[:, 0] * forward[t, i]
    return pos, sole, pivot


def key_bodies(config: RetargetConfig, spec: RobotSpec) -> list[str]:
    """The robot's key bodies (HoloMotion's tracking set) that the config maps: where faithfulness is measured."""
    mapped = set(config.body_names())
    return [b for b in spec.key_bodies if b in mapped]


def retarget_report(retargeter: Retargeter, qpos: np.ndarray, scaled: Targets, planted: Targets, fps: float,
                    checker: ContactChecker, stats: SolveStats) -> dict:
    """Faithfulness and physical cleanliness of one retargeted clip (plain JSON types).

    Key-body errors are against the scaled human targets before feet are planted: what the human did, not
    what the contact handling asked for. Contact errors are over planted frames only.
    """
    spec, cfg = retargeter.spec, retargeter.config
    keys = key_bodies(cfg, spec)
    cols = [scaled.bodies.index(k) for k in keys]
    body_pos, sole, pivots = _report_kinematics(retargeter.model, qpos, keys, cfg.contact.robot, planted.pivot_m)
    err = np.linalg.norm(body_pos - scaled.pos[:, cols], axis=-1)
    T = len(qpos)
    dof = qpos[:, 7:]
    excess = np.maximum(spec.dof_lower - dof, dof - spec.dof_upper)
    scan = checker.scan(qpos)
    slide = []
    for side in range(2):
        for a, b in true_runs(planted.contact[:, side]):
            xy = pivots[a:b, side, :2]
            slide.append(float(np.linalg.norm(xy - xy[0], axis=-1).max()))
    on = planted.contact
    dt = 1.0 / fps
    jerk = np.linalg.norm(np.diff(body_pos, n=3, axis=0), axis=-1) / dt**3 if T > 3 else np.zeros((1, len(keys)))
    joint_speed = np.abs(np.diff(dof, axis=0)).max() / dt if T > 1 else 0.0
    return {
        "frames": T,
        "fps": fps,
        "key_bodies": keys,
        "mean_err_mm": float(err.mean() * 1000),
        "max_err_mm": float(err.max() * 1000),
        "per_body_mean_err_mm": {k: round(float(e) * 1000, 2) for k, e in zip(keys, err.mean(axis=0), strict=True)},
        "contact_frames": [int(on[:, 0].sum()), int(on[:, 1].sum())],
        "contact_height_mean_mm": float(np.abs(sole[on]).mean() * 1000) if on.any() else 0.0,
        "contact_height_max_mm": float(np.abs(sole[on]).max() * 1000) if on.any() else 0.0,
        "contact_slide_max_mm": float(max(slide, default=0.0) * 1000),
        "limit_violations": int((excess > LIMIT_TOL_RAD).any(axis=1).sum()),
        "limit_worst_excess_rad": float(max(excess.max(), 0.0)),
        "max_penetration_m": float(scan.penetration_m.max()),
        "worst_penetration_frame": int(scan.penetration_m.argmax()),
        "self_collision_frames": int(scan.self_collision.sum()),
        "self_collision_first_frames": np.flatnonzero(scan.self_collision)[:10].tolist(),
        "self_collision_pairs": [list(p) for p in scan.self_pairs],
        "jerk_mean": float(jerk.mean()),
        "jerk_max": float(jerk.max()),
        "max_joint_speed": float(joint_speed),
        "iterations_mean": float(stats.iterations.mean()),
        "scale": {k: round(v, 4) if isinstance(v, float) else v for k, v in scaled.scale.items()},
    }
