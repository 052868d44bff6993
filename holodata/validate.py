"""`holo validate`: check HoloMotion NPZ clips in MuJoCo.

Errors make a clip unusable (broken schema, values that contradict each other, physically impossible
speeds); warnings flag imperfect but usable data (small limit excess, feet through the floor, arms brushing
the torso). `strict=True` turns warnings into errors. Thresholds live in `ValidateConfig`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from holodata.core import rotations as rot
from holodata.core.contacts import ContactChecker
from holodata.core.errors import HoloError, HoloWarning
from holodata.core.robot import RobotSpec, g1
from holodata.formats.holonpz import read_holomotion_npz
from holodata.formats.motion import Kinematics, RobotMotion, compute_body_states


@dataclass(frozen=True)
class ValidateConfig:
    """Tolerances and limits. Lengths m, angles rad, speeds m/s and rad/s."""

    fk_pos_tol_m: float = 1e-3  # float32 storage of positions tens of metres from the origin stays well below
    fk_rot_tol_rad: float = 2e-3
    limit_tol_rad: float = 1e-3  # excess below this is float noise at the limit
    limit_error_rad: float = 0.1  # excess beyond this is a broken clip, not a rounding issue
    penetration_warn_m: float = 0.01
    # A quarter metre underground means a wrong offset or up axis. ProtoMotions' stricter 5 cm is a quality
    # threshold, applied by `holo score`, not a validity one: real mocap of falls touches it.
    body_below_floor_error_m: float = 0.25
    max_joint_speed: float = 40.0  # ProtoMotions' filter
    max_body_speed: float = 15.0
    root_height_range_m: tuple[float, float] = (0.05, 2.5)
    low_root_warn_m: float = 0.3
    strict: bool = False


@dataclass
class ClipReport:
    file: str
    ok: bool = True
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"file": self.file, "ok": self.ok, "errors": self.errors, "warnings": self.warnings,
                "metrics": self.metrics}


class Validator:
    """Validates many clips with one set of MuJoCo models."""

    def __init__(self, spec: RobotSpec | None = None, config: ValidateConfig | None = None):
        self.spec = spec or g1()
        self.config = config or ValidateConfig()
        self.kin = Kinematics(self.spec)
        self.contacts = ContactChecker(self.spec)

    def validate_file(self, path: str | Path) -> ClipReport:
        report = ClipReport(file=str(path))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", HoloWarning)
            try:
                motion = read_holomotion_npz(path, self.spec)
            except HoloError as e:
                report.errors.append(e.problem)
                report.ok = False
                return report
        report.warnings.extend(str(w.message).split(": ", 1)[-1] for w in caught
                               if issubclass(w.category, HoloWarning))
        self.check_motion(motion, report)
        return report

    def check_motion(self, motion: RobotMotion, report: ClipReport) -> ClipReport:
        """Fill `report` with the checks of an in-memory clip whose `bodies` are the stored states."""
        c, s = self.config, self.spec
        err, warn, met = report.errors, report.warnings, report.metrics
        T = motion.num_frames
        met["frames"] = T
        met["fps"] = motion.fps
        met["duration_s"] = T / motion.fps

        if motion.bodies is not None:
            fk = compute_body_states(motion.replace(bodies=None), s, self.kin)
            dpos = float(np.abs(fk.body_pos_w - motion.bodies.body_pos_w).max())
            drot = float(rot.quat_angle_between(fk.body_quat_w, motion.bodies.body_quat_w).max())
            met["fk_max_pos_err_m"], met["fk_max_rot_err_rad"] = dpos, drot
            if dpos > c.fk_pos_tol_m or drot > c.fk_rot_tol_rad:
                err.append(f"stored body states disagree with FK of the stored joints and root "
                           f"(max {dpos * 1000:.2f} mm, {drot:.4f} rad; tolerance {c.fk_pos_tol_m * 1000:.1f} mm, "
                           f"{c.fk_rot_tol_rad} rad)")
            bodies = motion.bodies
        else:
            bodies = compute_body_states(motion, s, self.kin)

        excess = np.maximum(s.dof_lower - motion.dof_pos, motion.dof_pos - s.dof_upper)
        worst = float(excess.max())
        viol_frames = int((excess > c.limit_tol_rad).any(axis=1).sum())
        met["limit_violation_frames"], met["limit_worst_excess_rad"] = viol_frames, max(worst, 0.0)
        if worst > c.limit_error_rad:
            j = int(np.unravel_index(np.argmax(excess), excess.shape)[1])
            err.append(f"joint {s.joint_names[j]} exceeds its limit by {worst:.3f} rad")
        elif viol_frames:
            warn.append(f"joint limits exceeded in {viol_frames} frames (worst {worst:.4f} rad)")

        scan = self.contacts.scan(motion.qpos())
        met["max_penetration_m"] = float(scan.penetration_m.max())
        met["penetration_frames"] = int((scan.penetration_m > c.penetration_warn_m).sum())
        met["self_collision_frames"] = int(scan.self_collision.sum())
        lowest_body = float(bodies.body_pos_w[..., 2].min())
        met["lowest_body_z_m"] = lowest_body
        if lowest_body < -c.body_below_floor_error_m:
            err.append(f"a body origin is {-lowest_body:.3f} m below the floor")
        elif met["penetration_frames"]:
            warn.append(f"collision geoms more than {c.penetration_warn_m * 100:.0f} cm below the floor in "
                        f"{met['penetration_frames']} frames (deepest {met['max_penetration_m'] * 100:.1f} cm)")
        if met["self_collision_frames"]:
            pairs = ", ".join(f"{a}/{b}" for a, b in scan.self_pairs[:3])
            warn.append(f"self-collision in {met['self_collision_frames']} frames ({pairs})")

        joint_speed = float(np.abs(bodies.dof_vel).max())
        body_speed = float(np.linalg.norm(bodies.body_lin_vel_w, axis=-1).max())
        met["max_joint_speed"], met["max_body_speed"] = joint_speed, body_speed
        if joint_speed > c.max_joint_speed:
            err.append(f"joint speed {joint_speed:.1f} rad/s exceeds {c.max_joint_speed:.0f} rad/s")
        if body_speed > c.max_body_speed:
            err.append(f"body speed {body_speed:.1f} m/s exceeds {c.max_body_speed:.0f} m/s")

        z = motion.root_pos_w[:, 2]
        met["root_height_min_m"], met["root_height_max_m"] = float(z.min()), float(z.max())
        lo, hi = c.root_height_range_m
        if z.min() < lo or z.max() > hi:
            err.append(f"implausible root height {z.min():.2f}..{z.max():.2f} m (allowed {lo}..{hi} m)")
        elif z.min() < c.low_root_warn_m:
            warn.append(f"root as low as {z.min():.2f} m (lying or crawling?)")

        if c.strict and warn:  # moved, not copied: each problem is reported once
            err.extend(f"strict: {w}" for w in warn)
            warn.clear()
        report.ok = not err
        return report
