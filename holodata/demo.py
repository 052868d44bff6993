"""A procedurally generated human motion, written as an AMASS SMPL-H file, for `holo demo`.

A person walks forward along world +X at a steady pace, swinging the arms against the legs, then stands.
Joint angles are SMPL body-pose axis-angles in the SMPL model frame (Y-up, facing +Z, left +X): hip and knee
flexion are rotations about X, arm abduction about Z. No data files or licences are involved, so every
user (and CI) can run the whole pipeline on it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from holodata.core.npzio import save_npz
from holodata.core.rotations import quat_from_axis, quat_mul, quat_to_rotvec

FPS = 30.0
# SMPL body-joint indices (pose vector rows 1..21, root is row 0).
_L_HIP, _R_HIP, _SPINE1, _L_KNEE, _R_KNEE, _L_ANKLE, _R_ANKLE = 1, 2, 3, 4, 5, 7, 8
_L_SHOULDER, _R_SHOULDER, _L_ELBOW, _R_ELBOW = 16, 17, 18, 19


def walking_poses(seconds: float = 4.0, stand_seconds: float = 1.0, fps: float = FPS,
                  cadence_hz: float = 0.9) -> dict[str, np.ndarray]:
    """AMASS SMPL-H arrays: poses (T, 156), trans (T, 3) world m Z-up, betas (16,), gender, frame rate.

    `cadence_hz` is full gait cycles per second; the walk eases in and out so that it starts and ends at rest.
    """
    T = int(round((seconds + stand_seconds) * fps)) + 1
    t = np.arange(T) / fps
    # Envelope: 0 at rest, 1 while walking, 0 again for the final stand; 0.5 s smootherstep ramps keep the
    # jerk bounded (a plain linear ramp would put a jerk spike at each end).
    ramp = np.clip(t / 0.5, 0, 1) * np.clip((seconds - t) / 0.5, 0, 1)
    env = ramp**3 * (ramp * (6 * ramp - 15) + 10)
    phase = 2 * np.pi * cadence_hz * t
    body = np.zeros((T, 22, 3))
    swing = env * np.sin(phase)
    # Hip flexion (thigh forward) is a negative rotation about the model's X axis; knees flex positive.
    body[:, _L_HIP, 0] = -0.45 * swing
    body[:, _R_HIP, 0] = 0.45 * swing
    # A leg swings forward while cos(phase) > 0 (left) / < 0 (right); its knee bends most mid-swing and
    # is straight at mid-stance, smoothly (no kink, so no jerk spike).
    body[:, _L_KNEE, 0] = env * 0.9 * ((1 + np.cos(phase)) / 2) ** 2 + 0.05
    body[:, _R_KNEE, 0] = env * 0.9 * ((1 - np.cos(phase)) / 2) ** 2 + 0.05
    body[:, _L_ANKLE, 0] = 0.15 * env * np.sin(phase + 0.6)
    body[:, _R_ANKLE, 0] = -0.15 * env * np.sin(phase + 0.6)
    body[:, _SPINE1, 1] = 0.08 * swing  # counter-rotation of the trunk
    # Arms hang 70° down from the T-pose and swing opposite to the legs.
    for joint, side, s in ((_L_SHOULDER, -1.0, 1.0), (_R_SHOULDER, 1.0, -1.0)):
        down = quat_from_axis("z", np.full(T, side * 1.2))
        fwd = quat_from_axis("x", s * 0.35 * swing)
        body[:, joint] = quat_to_rotvec(quat_mul(down, fwd))
    body[:, _L_ELBOW, 1] = 0.3
    body[:, _R_ELBOW, 1] = -0.3
    # Root: model Y-up/Z-forward → world Z-up facing +X is Rz(90°)·Rx(90°).
    root = quat_mul(quat_from_axis("z", np.full(T, np.pi / 2)), quat_from_axis("x", np.full(T, np.pi / 2)))
    body[:, 0] = quat_to_rotvec(root)
    trans = _planted_root_path(body, stance_left=np.cos(phase) <= 0)
    poses = np.zeros((T, 156))
    poses[:, :66] = body.reshape(T, 66)
    return {
        "poses": poses.astype(np.float64),
        "trans": trans,
        "betas": np.zeros(16),
        "gender": np.array("neutral"),
        "mocap_framerate": np.array(fps),
    }


def _planted_root_path(body_pose: np.ndarray, stance_left: np.ndarray) -> np.ndarray:
    """AMASS `trans` (T, 3) that keeps the stance foot planted: no sliding, no floating.

    The body moves forward by exactly as much as the stance foot moves backward relative to the pelvis,
    and the pelvis height puts the lowest foot joint on z = 0 (template skeleton, zero shape).
    """
    from holodata.formats.smpl import SMPL_JOINT_NAMES, TEMPLATE_HEIGHT_M, smpl_fk, template_rest_joints

    rest = template_rest_joints(TEMPLATE_HEIGHT_M)
    T = body_pose.shape[0]
    rel, _ = smpl_fk(body_pose, np.zeros((T, 3)), rest)
    feet = {side: [SMPL_JOINT_NAMES.index(f"{side}_{j}") for j in ("ankle", "foot")] for side in ("left", "right")}
    low = {side: rel[:, idx, 2].min(axis=1) for side, idx in feet.items()}
    stance_x = np.where(stance_left, rel[:, feet["left"][1], 0], rel[:, feet["right"][1], 0])
    step = -np.diff(stance_x)
    switch = np.flatnonzero(stance_left[1:] != stance_left[:-1])
    step[switch] = 0.5 * (step[np.maximum(switch - 1, 0)] + step[np.minimum(switch + 1, len(step) - 1)])
    # Hand-over between feet puts a kink in speed and height; a short Gaussian blur (σ = 2 frames, i.e.
    # millimetres of foot motion) keeps the root's jerk realistic.
    x = np.concatenate([[0.0], np.cumsum(_blur(step))])
    z = _blur(-np.minimum(low["left"], low["right"]))
    # SMPL adds the unrotated rest pelvis J0 (model frame) to `trans`: its model-Y (up) component lands on
    # world Y, so cancel it to walk along y = 0.
    return np.stack([x, np.full(T, -rest[0, 1]), z], axis=1)


def _blur(x: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    k = np.exp(-0.5 * (np.arange(-3 * sigma, 3 * sigma + 1) / sigma) ** 2)
    pad = len(k) // 2
    return np.convolve(np.pad(x, pad, mode="edge"), k / k.sum(), mode="valid")


def write_demo_amass(path: str | os.PathLike, **kwargs) -> Path:
    """Write the procedural walk as an AMASS-style NPZ (loads with allow_pickle=False)."""
    path = Path(path)
    save_npz(path, walking_poses(**kwargs))
    return path
