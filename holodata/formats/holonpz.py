"""HoloMotion's per-clip NPZ format (its `ref_*` arrays and `metadata` JSON), read and written exactly as
HoloMotion's tools expect.

On disk: float32 arrays, quaternions **x y z w**, and a `metadata` JSON string. In memory: a `RobotMotion`
with w x y z quaternions and float64 arrays. holo's own metadata (provenance, reports) rides in the same
JSON object beside HoloMotion's keys, which HoloMotion ignores.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from holodata.core import rotations as rot
from holodata.core.errors import HoloError, HoloWarning
from holodata.core.npzio import json_array, load_npz, read_json_array, save_npz
from holodata.core.robot import RobotSpec, g1
from holodata.formats.motion import ANG_VEL_KEY, DEFAULT_ANG_VEL, BodyStates, RobotMotion

REF_KEYS = (
    "ref_dof_pos",
    "ref_dof_vel",
    "ref_global_translation",
    "ref_global_rotation_quat",
    "ref_global_velocity",
    "ref_global_angular_velocity",
)
# Quaternions whose norm is within this of 1 are renormalised with a warning; beyond it they are refused.
QUAT_NORM_TOL = 0.05
QUAT_NORM_SILENT = 1e-3


def holomotion_metadata(motion: RobotMotion, spec: RobotSpec, motion_key: str) -> dict:
    """HoloMotion's metadata keys (plus holo's own, already in `motion.metadata`)."""
    T = motion.num_frames
    return {
        **motion.metadata,
        "motion_key": motion_key,
        "raw_motion_key": motion.metadata.get("raw_motion_key", motion_key),
        "motion_fps": float(motion.fps),
        "num_frames": T,
        "wallclock_len": T / motion.fps,
        "num_dofs": spec.num_dofs,
        "num_bodies": spec.num_bodies,
        "clip_length": T,
        "valid_prefix_len": T,
    }


def motion_arrays(motion: RobotMotion, spec: RobotSpec | None = None, prefix: str = "ref",
                  ang_vel: str = DEFAULT_ANG_VEL) -> dict:
    """The float32 `<prefix>_*` arrays of a motion (body states computed if missing, angular velocities by
    convention `ang_vel`)."""
    spec = spec or g1()
    b = motion.with_bodies(spec, ang_vel).bodies
    f32 = lambda x: np.ascontiguousarray(x, dtype=np.float32)  # noqa: E731
    return {
        f"{prefix}_dof_pos": f32(motion.dof_pos),
        f"{prefix}_dof_vel": f32(b.dof_vel),
        f"{prefix}_global_translation": f32(b.body_pos_w),
        f"{prefix}_global_rotation_quat": f32(rot.wxyz_to_xyzw(b.body_quat_w)),
        f"{prefix}_global_velocity": f32(b.body_lin_vel_w),
        f"{prefix}_global_angular_velocity": f32(b.body_ang_vel_w),
    }


def write_holomotion_npz(path: str | os.PathLike, motion: RobotMotion, spec: RobotSpec | None = None,
                         extra: dict[str, np.ndarray] | None = None, ang_vel: str = DEFAULT_ANG_VEL) -> Path:
    """Write one clip atomically. `extra` adds arrays such as the `robot_*` states of an eval dump (made with
    the same `ang_vel` convention); the metadata names the convention of the angular velocities."""
    spec = spec or g1()
    path = Path(path)
    arrays = motion_arrays(motion, spec, ang_vel=ang_vel)
    arrays.update(extra or {})
    arrays["metadata"] = json_array({**holomotion_metadata(motion, spec, path.stem), ANG_VEL_KEY: ang_vel})
    save_npz(path, arrays)
    return path


def read_holomotion_npz(path: str | os.PathLike, spec: RobotSpec | None = None) -> RobotMotion:
    """Load and check one clip; the first problem found is raised as a one-line `HoloError`.

    Slightly off-unit quaternions are renormalised with a `HoloWarning`; zero or far-off ones are refused.
    """
    spec = spec or g1()
    path = Path(path)
    z = load_npz(path)
    return motion_from_arrays(path, z, spec)


def motion_from_arrays(path: Path, z: dict[str, np.ndarray], spec: RobotSpec, prefix: str = "ref") \
        -> RobotMotion:
    """A `RobotMotion` from the `<prefix>_*` arrays of a HoloMotion NPZ (checked)."""
    for key in (*REF_KEYS, "metadata"):
        key = key.replace("ref", prefix, 1) if key != "metadata" else key
        if key not in z:
            raise HoloError(path, f"missing key '{key}'")
    meta = read_json_array(path, z["metadata"])
    fps = meta.get("motion_fps")
    if not isinstance(fps, (int, float)) or not np.isfinite(fps) or fps <= 0:
        raise HoloError(path, f"metadata motion_fps must be a positive number, got {fps!r}")
    a = {k: z[k.replace("ref", prefix, 1)] for k in REF_KEYS}
    T = a["ref_dof_pos"].shape[0] if a["ref_dof_pos"].ndim == 2 else -1
    J, B = spec.num_dofs, spec.num_bodies
    shapes = {
        "ref_dof_pos": (T, J), "ref_dof_vel": (T, J),
        "ref_global_translation": (T, B, 3), "ref_global_rotation_quat": (T, B, 4),
        "ref_global_velocity": (T, B, 3), "ref_global_angular_velocity": (T, B, 3),
    }
    for key, shape in shapes.items():
        name = key.replace("ref", prefix, 1)
        arr = a[key]
        if arr.dtype != np.float32:
            raise HoloError(path, f"'{name}' must be float32, got {arr.dtype}")
        if arr.shape != shape:
            raise HoloError(path, f"'{name}' has shape {arr.shape}, expected {_shape_text(shape)}")
        if not np.isfinite(arr).all():
            bad = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise HoloError(path, f"'{name}' has NaN or Inf (first at frame {bad})")
    if T == 0:
        raise HoloError(path, "clip has zero frames")
    quat = rot.xyzw_to_wxyz(a["ref_global_rotation_quat"].astype(np.float64))
    quat = checked_unit_quat(path, quat, prefix + "_global_rotation_quat")
    bodies = BodyStates(
        body_pos_w=a["ref_global_translation"].astype(np.float64),
        body_quat_w=quat,
        body_lin_vel_w=a["ref_global_velocity"].astype(np.float64),
        body_ang_vel_w=a["ref_global_angular_velocity"].astype(np.float64),
        dof_vel=a["ref_dof_vel"].astype(np.float64),
        ang_vel_convention=meta.get(ANG_VEL_KEY) if meta.get(ANG_VEL_KEY) in rot.ANG_VEL_CONVENTIONS else None,
    )
    return RobotMotion(
        fps=float(fps),
        root_pos_w=bodies.body_pos_w[:, 0].copy(),
        root_quat_w=quat[:, 0].copy(),
        dof_pos=a["ref_dof_pos"].astype(np.float64),
        metadata=meta,
        bodies=bodies,
    )


def checked_unit_quat(path, quat: np.ndarray, name: str) -> np.ndarray:
    """Quaternions (..., 4) renormalised when slightly off-unit (warning); zero/far-off ones refused."""
    norm = np.linalg.norm(quat, axis=-1)
    dev = np.abs(norm - 1.0)
    worst = float(dev.max(initial=0.0))
    if worst > QUAT_NORM_TOL:
        idx = np.unravel_index(int(np.argmax(dev)), dev.shape)
        raise HoloError(path, f"'{name}' has a non-unit quaternion (norm {norm[idx]:.3g} at frame {idx[0]})")
    if worst <= QUAT_NORM_SILENT:
        return quat  # float32 rounding; renormalising would only break byte-exact round trips
    warnings.warn(HoloWarning(f"{path}: '{name}' quaternions off unit norm by up to {worst:.2g}; "
                              "renormalised"), stacklevel=2)
    return quat / norm[..., None]


def _shape_text(shape) -> str:
    return "(" + ", ".join("T" if s == -1 or i == 0 else str(s) for i, s in enumerate(shape)) + ")"
