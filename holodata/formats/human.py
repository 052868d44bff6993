"""The canonical human motion every importer produces and retargeting consumes.

`HumanMotion` holds world joint positions and orientations of one skeleton:

- `joint_pos_w: (T, J, 3)` joint centres in the world, m, Z-up (X forward, Y left).
- `joint_quat_w: (T, J, 4)` wxyz, each joint frame relative to the skeleton's rest pose (T- or A-pose)
  expressed in the world: identity means "as in the rest pose, standing upright and facing +X". The yaw of
  the root quaternion is therefore the body's heading.
- `parents: (J,)` parent indices, −1 for the root, every parent listed before its children.

Its NPZ file (`save_human` / `load_human`, schema version `SCHEMA_VERSION`) stores these arrays as float32
plus `fps`, `joint_names`, `parents`, `schema_version` and a `metadata` JSON string. Processing steps
(`trim`, `resample`, `align_ground`, `normalize_heading`) are pure functions that return a new motion and
record what they did in its metadata.
"""

from __future__ import annotations

import math
import os
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from holodata.core.errors import HoloError
from holodata.core.npzio import json_array, load_npz, read_json_array, save_npz
from holodata.core.rotations import quat_apply, quat_from_axis, quat_mul, quat_slerp, quat_yaw

SCHEMA_VERSION = 1

REQUIRED_METADATA = (
    "fps", "source_format", "source_file", "source_sha256", "skeleton", "height_m", "gender", "betas",
    "body_model", "fps_source", "schema_version",
)
_ARRAY_KEYS = ("schema_version", "fps", "joint_names", "parents", "joint_pos_w", "joint_quat_w", "metadata")
_QUAT_NORM_TOL = 1e-3


@dataclass(frozen=True)
class HumanMotion:
    """One human clip. Shapes: joint_pos_w (T, J, 3) world m Z-up; joint_quat_w (T, J, 4) wxyz."""

    fps: float
    joint_names: tuple[str, ...]
    parents: np.ndarray
    joint_pos_w: np.ndarray
    joint_quat_w: np.ndarray
    metadata: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.joint_pos_w.shape[0])

    @property
    def duration_s(self) -> float:
        """Frames / fps: the time the clip covers when each frame lasts 1/fps."""
        return self.num_frames / self.fps

    @property
    def skeleton(self) -> str:
        return str(self.metadata.get("skeleton", "bvh"))

    @property
    def height_m(self) -> float:
        return float(self.metadata["height_m"])

    def index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise HoloError(self.metadata.get("source_file"), f"no joint named {name!r}") from None

    def foot_indices(self) -> np.ndarray:
        """Indices of the joints that touch the floor (ankles and toes) of this motion's skeleton."""
        return foot_joint_indices(self.skeleton, self.joint_names)


# --- skeleton profiles --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SkeletonProfile:
    """What the pipeline needs to know about a named skeleton.

    `required` are joint names whose presence identifies the skeleton; `feet` the floor-contact joints
    (ankle, toe, per side); `unit_m` metres per file unit when the format does not say (BVH).
    """

    name: str
    required: frozenset[str]
    feet: tuple[str, ...]
    head: str
    pelvis: str
    left_hip: str
    right_hip: str
    unit_m: float | None = None


SMPL_PROFILE = SkeletonProfile(
    "smpl", frozenset({"pelvis", "left_hip", "right_hip", "head", "left_foot", "right_foot"}),
    ("left_ankle", "left_foot", "right_ankle", "right_foot"), "head", "pelvis", "left_hip", "right_hip")
# The CMU ASF files say "length 0.45": one unit is 1/0.45 inch.
CMU_UNIT_M = 0.0254 / 0.45
CMU_PROFILE = SkeletonProfile(
    "cmu", frozenset({"Hips", "LHipJoint", "RHipJoint", "LowerBack", "LeftToeBase", "RightToeBase", "Neck1",
               "Head"}),
    ("LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"), "Head", "Hips", "LeftUpLeg", "RightUpLeg",
    CMU_UNIT_M)
LAFAN1_PROFILE = SkeletonProfile(
    "lafan1", frozenset({"Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe", "RightToe", "Spine2",
                         "LeftForeArm", "RightForeArm", "Head"}),
    ("LeftFoot", "LeftToe", "RightFoot", "RightToe"), "Head", "Hips", "LeftUpLeg", "RightUpLeg", 0.01)
# Checked in this order: CMU's names are a superset of some LAFAN1 ones.
SKELETONS: dict[str, SkeletonProfile] = {p.name: p for p in (SMPL_PROFILE, CMU_PROFILE, LAFAN1_PROFILE)}


def detect_skeleton(joint_names: tuple[str, ...] | list[str]) -> SkeletonProfile | None:
    """The first profile whose identifying joints are all present, or None (an unnamed skeleton)."""
    names = set(joint_names)
    for profile in SKELETONS.values():
        if profile.required <= names:
            return profile
    return None


def _matches(name: str, words: tuple[str, ...]) -> bool:
    low = name.lower()
    return any(w in low for w in words)


def foot_joint_indices(skeleton: str, joint_names: tuple[str, ...]) -> np.ndarray:
    """Floor-contact joints: the profile's feet, or for an unnamed skeleton the joints named like feet.

    An unnamed skeleton with no foot-like names falls back to every leaf joint, so the lowest point of
    the body still defines the floor.
    """
    profile = SKELETONS.get(skeleton)
    if profile is not None and set(profile.feet) <= set(joint_names):
        return np.array([joint_names.index(n) for n in profile.feet], dtype=np.int64)
    idx = [i for i, n in enumerate(joint_names) if _matches(n, ("foot", "toe", "ankle", "heel"))]
    return np.array(idx, dtype=np.int64) if idx else np.arange(len(joint_names), dtype=np.int64)


# --- kinematics -----------------------------------------------------------------------------------------


def forward_kinematics(parents: np.ndarray, offsets: np.ndarray, root_pos: np.ndarray,
                       local_quat: np.ndarray, local_pos: np.ndarray | None = None,
                       quat_map: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World positions (T, J, 3) and orientations (T, J, 4) from local rotations, vectorised over frames.

    offsets: (J, 3) parent-relative joint positions in the parent's frame (used when `local_pos` is None);
    local_pos: optional (T, J, 3) per-frame parent-relative positions (BVH joints with position channels);
    root_pos: (T, 3); local_quat: (T, J, 4) wxyz, each joint relative to its parent; quat_map: optional
    (4, 4) linear map applied to every output quaternion (a constant change of frame, see
    `rotations.quat_left_matrix`). Fastest on chunks of a few thousand frames, which stay in cache.
    """
    T, J = local_quat.shape[:2]
    # Component-major (4, J, T) layout: each joint's update is a few dozen operations on contiguous length-T
    # rows, which is what makes this memory-bound loop fast for long clips and cheap for short ones.
    lq = np.ascontiguousarray(np.transpose(local_quat, (2, 1, 0)), dtype=np.float64)
    lp = None if local_pos is None else np.ascontiguousarray(np.transpose(local_pos, (2, 1, 0)))
    q = np.empty((4, J, T))
    p = np.empty((3, J, T))
    q[:, 0] = lq[:, 0]
    p[:, 0] = np.asarray(root_pos, dtype=np.float64).T
    for j in range(1, J):
        k = parents[j]
        aw, ax, ay, az = q[:, k]
        bw, bx, by, bz = lq[:, j]
        q[0, j] = aw * bw - ax * bx - ay * by - az * bz
        q[1, j] = aw * bx + ax * bw + ay * bz - az * by
        q[2, j] = aw * by - ax * bz + ay * bw + az * bx
        q[3, j] = aw * bz + ax * by - ay * bx + az * bw
        ox, oy, oz = offsets[j] if lp is None else lp[:, j]
        # v + 2w(u×v) + 2u×(u×v): the parent's rotation applied to this joint's offset.
        tx = 2.0 * (ay * oz - az * oy)
        ty = 2.0 * (az * ox - ax * oz)
        tz = 2.0 * (ax * oy - ay * ox)
        p[0, j] = p[0, k] + ox + aw * tx + (ay * tz - az * ty)
        p[1, j] = p[1, k] + oy + aw * ty + (az * tx - ax * tz)
        p[2, j] = p[2, k] + oz + aw * tz + (ax * ty - ay * tx)
    if quat_map is not None:
        q = np.einsum("ab,bjt->ajt", quat_map, q)
    return np.ascontiguousarray(np.transpose(p, (2, 1, 0))), np.ascontiguousarray(np.transpose(q, (2, 1, 0)))


def bone_lengths(m: HumanMotion) -> np.ndarray:
    """(T, J−1) distance of each non-root joint to its parent, m."""
    child = np.arange(1, len(m.parents))
    return np.linalg.norm(m.joint_pos_w[:, child] - m.joint_pos_w[:, m.parents[child]], axis=-1)


# --- processing -------------------------------------------------------------------------------------------


def _record(m: HumanMotion, step: dict, **fields) -> dict:
    return {**m.metadata, **fields, "processing": [*m.metadata.get("processing", []), step]}


def trim(m: HumanMotion, start: float | None = None, end: float | None = None) -> HumanMotion:
    """Keep frames k with start ≤ k/fps < end (seconds from the first frame); None means the clip's edge."""
    if start is None and end is None:
        return m
    s = 0.0 if start is None else float(start)
    e = m.duration_s if end is None else float(end)
    src = m.metadata.get("source_file")
    if s < 0 or not e > s:
        raise HoloError(src, f"trim window start {s:g} s, end {e:g} s is empty or negative")
    # A tolerance of a millionth of a frame keeps "2.0 s at 120 fps" from losing frame 240 to rounding.
    i0 = math.ceil(s * m.fps - 1e-6)
    i1 = min(math.ceil(e * m.fps - 1e-6), m.num_frames)
    if i0 >= i1:
        raise HoloError(src, f"trim window [{s:g}, {e:g}) s holds no frame of a {m.duration_s:.3f} s clip")
    meta = _record(m, {"step": "trim", "start_s": s, "end_s": e, "frames": [i0, i1]},
                   trim_s=[i0 / m.fps, i1 / m.fps])
    return replace(m, joint_pos_w=m.joint_pos_w[i0:i1], joint_quat_w=m.joint_quat_w[i0:i1], metadata=meta)


def resample(m: HumanMotion, fps: float) -> HumanMotion:
    """Resample to `fps` over the same time span: linear for positions, slerp for rotations."""
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise HoloError(m.metadata.get("source_file"), f"target fps must be > 0, got {fps:g}")
    if abs(fps - m.fps) < 1e-9:
        return m
    T = m.num_frames
    n = int(math.floor((T - 1) * fps / m.fps + 1e-6)) + 1
    u = np.arange(n) * (m.fps / fps)
    i = np.minimum(np.floor(u).astype(np.int64), max(T - 2, 0))
    a = (u - i) if T > 1 else np.zeros(n)
    j = np.minimum(i + 1, T - 1)
    pos = (1.0 - a)[:, None, None] * m.joint_pos_w[i] + a[:, None, None] * m.joint_pos_w[j]
    quat = quat_slerp(m.joint_quat_w[i], m.joint_quat_w[j], np.broadcast_to(a[:, None], (n, len(m.parents))))
    meta = _record(m, {"step": "resample", "from_fps": m.fps, "to_fps": fps}, fps=fps,
                   resampled_from_fps=m.fps)
    return replace(m, fps=fps, joint_pos_w=pos, joint_quat_w=quat, metadata=meta)


def _moving_median(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1 or len(x) < width:
        return x
    windows = np.lib.stride_tricks.sliding_window_view(x, width)
    return np.median(windows, axis=-1)


def align_ground(m: HumanMotion, window_s: float = 0.25) -> HumanMotion:
    """Shift vertically so the lowest foot point sits at z = 0.

    The per-frame lowest foot joint is median-filtered over `window_s` before taking its minimum, so a
    glitch shorter than half the window (a foot popping through the floor for a frame) does not lift the
    whole clip.
    """
    lowest = m.joint_pos_w[:, m.foot_indices(), 2].min(axis=1)
    width = max(1, int(round(window_s * m.fps)))
    offset = float(_moving_median(lowest, width).min())
    pos = m.joint_pos_w.copy()
    pos[..., 2] -= offset
    meta = _record(m, {"step": "align_ground", "window_s": window_s, "shift_z_m": -offset},
                   ground_offset_m=offset)
    return replace(m, joint_pos_w=pos, metadata=meta)


def normalize_heading(m: HumanMotion) -> HumanMotion:
    """Rotate about +Z and translate so frame 0's root is at the XY origin facing +X."""
    yaw = float(quat_yaw(m.joint_quat_w[0, 0]))
    rot = quat_from_axis("z", -yaw)
    origin = m.joint_pos_w[0, 0].copy()
    origin[2] = 0.0
    pos = quat_apply(rot, m.joint_pos_w - origin)
    quat = quat_mul(np.broadcast_to(rot, m.joint_quat_w.shape), m.joint_quat_w)
    meta = _record(m, {"step": "normalize_heading", "yaw_rad": yaw, "origin_xy_m": origin[:2].tolist()},
                   heading_yaw_rad=yaw)
    return replace(m, joint_pos_w=pos, joint_quat_w=quat, metadata=meta)


# --- NPZ schema -------------------------------------------------------------------------------------------


def save_human(m: HumanMotion, path: str | os.PathLike) -> Path:
    """Write `m` as a HumanMotion NPZ atomically (nothing is left behind if writing fails)."""
    validate(m, path)
    meta = {**m.metadata, "fps": float(m.fps), "schema_version": SCHEMA_VERSION,
            "num_frames": m.num_frames, "num_joints": len(m.joint_names)}
    path = Path(path)
    save_npz(path, {
        "schema_version": np.array(SCHEMA_VERSION, dtype=np.int64),
        "fps": np.array(m.fps, dtype=np.float64),
        "joint_names": np.array(m.joint_names, dtype=np.str_),
        "parents": np.asarray(m.parents, dtype=np.int64),
        "joint_pos_w": np.asarray(m.joint_pos_w, dtype=np.float32),
        "joint_quat_w": np.asarray(m.joint_quat_w, dtype=np.float32),
        "metadata": json_array(meta),
    })
    return path


def is_human_npz(path: str | os.PathLike) -> bool:
    """Whether `path` is a zip holding this schema's arrays (cheap: reads the member list only)."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except (OSError, zipfile.BadZipFile):
        return False
    return {"joint_pos_w.npy", "joint_quat_w.npy", "schema_version.npy"} <= names


def load_human(path: str | os.PathLike) -> HumanMotion:
    """Read and validate a HumanMotion NPZ; any problem raises one `HoloError` line naming it."""
    path = Path(path)
    arrays, _ = load_npz(path, keys=_ARRAY_KEYS)
    missing = [k for k in _ARRAY_KEYS if k not in arrays]
    if missing:
        raise HoloError(path, f"not a HumanMotion file: missing key '{missing[0]}'")

    version = arrays["schema_version"]
    if version.shape != () or version.dtype.kind not in "iu" or int(version) != SCHEMA_VERSION:
        raise HoloError(path, f"unsupported schema_version {version!r} (this holo reads {SCHEMA_VERSION})")
    names = arrays["joint_names"]
    if names.ndim != 1 or names.dtype.kind != "U":
        raise HoloError(path, f"'joint_names' must be a 1-D string array, got {names.dtype} {names.shape}")
    meta = read_json_array(path, arrays["metadata"])
    fps = arrays["fps"]
    if fps.shape != () or fps.dtype.kind != "f":
        raise HoloError(path, f"'fps' must be a float scalar, got {fps.dtype} {fps.shape}")
    m = HumanMotion(
        fps=float(fps),
        joint_names=tuple(str(n) for n in names),
        parents=arrays["parents"],
        joint_pos_w=arrays["joint_pos_w"].astype(np.float64),
        joint_quat_w=arrays["joint_quat_w"].astype(np.float64),
        metadata=meta,
    )
    for key in ("joint_pos_w", "joint_quat_w"):
        if arrays[key].dtype.kind != "f":
            raise HoloError(path, f"'{key}' must be floating point, got {arrays[key].dtype}")
    validate(m, path)
    missing = [k for k in REQUIRED_METADATA if k not in meta]
    if missing:
        raise HoloError(path, f"metadata lacks '{missing[0]}'")
    return m


def validate(m: HumanMotion, path=None) -> None:
    """Raise `HoloError` naming the first thing wrong with `m` (shapes, values, metadata)."""
    J = len(m.joint_names)
    if J == 0:
        raise HoloError(path, "no joints")
    if len(set(m.joint_names)) != J:
        raise HoloError(path, "joint names are not unique")
    if not (math.isfinite(m.fps) and m.fps > 0):
        raise HoloError(path, f"fps must be > 0, got {m.fps:g}")
    par = np.asarray(m.parents)
    if par.shape != (J,) or par.dtype.kind not in "iu":
        raise HoloError(path, f"'parents' must be {J} integers, got {par.dtype} {par.shape}")
    if par[0] != -1 or np.any(par[1:] < 0) or np.any(par[1:] >= np.arange(1, J)):
        raise HoloError(path, "'parents' must be -1 for the root and list each parent before its children")
    pos, quat = m.joint_pos_w, m.joint_quat_w
    if pos.ndim != 3 or pos.shape[1:] != (J, 3):
        raise HoloError(path, f"'joint_pos_w' must have shape (T, {J}, 3), got {pos.shape}")
    if quat.shape != pos.shape[:2] + (4,):
        raise HoloError(path, f"'joint_quat_w' must have shape ({pos.shape[0]}, {J}, 4), got {quat.shape}")
    if pos.shape[0] == 0:
        raise HoloError(path, "zero frames")
    for key, arr in (("joint_pos_w", pos), ("joint_quat_w", quat)):
        bad = ~np.isfinite(arr)
        if bad.any():
            raise HoloError(path, f"'{key}' has NaN or inf (first at frame {np.argwhere(bad)[0][0]})")
    err = np.abs(np.linalg.norm(quat, axis=-1) - 1.0)
    if err.max() > _QUAT_NORM_TOL:
        t, j = np.unravel_index(np.argmax(err), err.shape)
        raise HoloError(path, f"'joint_quat_w' is not unit length (norm off by {err[t, j]:.3g} at frame {t}, "
                              f"joint {m.joint_names[j]!r})")
    missing = [k for k in REQUIRED_METADATA if k not in m.metadata and k not in ("fps", "schema_version")]
    if missing:
        raise HoloError(path, f"metadata lacks '{missing[0]}'")
    if "fps" in m.metadata and abs(float(m.metadata["fps"]) - m.fps) > 1e-6:
        raise HoloError(path, f"metadata fps {m.metadata['fps']} disagrees with fps {m.fps}")
    if m.metadata["body_model"] not in ("exact", "template"):
        raise HoloError(path, f"metadata body_model must be 'exact' or 'template', "
                              f"got {m.metadata['body_model']!r}")
