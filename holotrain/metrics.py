"""Tracking metrics of a rollout against its reference: pure functions of aligned arrays.

Every per-frame function takes frame-aligned arrays (frame t of the robot against frame t of the
reference, world frame, Z-up, metres, radians) and returns one value per frame; `clip_metrics` reduces them
to one row per clip in the report's units (mm, rad, mm/frame).

Definitions (the report's "Evaluation Metrics"; where the report is silent, HoloMotion's public
MuJoCo evaluation is followed and the choice is named):

- MPKPE (report E_mpkpe): mean over bodies of ‖p_b − p̂_b‖₂ in the world frame (HoloMotion's `mpjpe_g`).
- Root-relative MPKPE (HoloMotion's `mpjpe_l`): each side's bodies expressed in its own pelvis frame,
  R_rootᵀ (p_b − p_root), rotation included (PHC's `mpjpe_l` subtracts the root position only).
- Procrustes-aligned MPKPE (`mpjpe_pa`): per frame, the similarity transform (scale, rotation,
  translation) that best maps the robot's bodies onto the reference's (Umeyama), then the mean error.
- MPJPE (report E_mpjpe, rad): mean over joints of |q_j − q̂_j|.
- Root velocity error (report E_vel, mm/frame): ‖Δp_root − Δp̂_root‖₂ with Δp_t = p_{t+1} − p_t the
  pelvis displacement per frame (the report's root velocity; PHC's `vel_dist` averages all bodies).
- Success (report SR): |z_root − ẑ_root| ≤ 0.25 m at every frame of the whole clip; the failure frame is the
  first frame where it is exceeded. The report's definition is followed: HoloMotion's public code varies
  (its MuJoCo sim-to-sim evaluation tests the pelvis height; one released `metrics.py` instead requires the
  largest body-link position error to stay ≤ 0.25 m, a stricter test).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holodata.core import rotations as rot

SUCCESS_HEIGHT_M = 0.25
MM_PER_M = 1000.0


def body_position_error(pos: np.ndarray, ref_pos: np.ndarray) -> np.ndarray:
    """Mean over bodies of the Euclidean distance. pos, ref_pos: (T, B, 3) m → (T,) m."""
    return np.linalg.norm(pos - ref_pos, axis=-1).mean(axis=-1)


def root_frame_positions(pos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    """Bodies in the pelvis frame, R_rootᵀ (p_b − p_root). pos (T, B, 3), root_pos (T, 3), root_quat (T, 4)
    wxyz → (T, B, 3) m."""
    q = np.broadcast_to(rot.quat_conj(root_quat)[:, None], pos.shape[:-1] + (4,))
    return rot.quat_apply(q, pos - root_pos[:, None])


def root_relative_error(pos: np.ndarray, root_quat: np.ndarray, ref_pos: np.ndarray,
                        ref_root_quat: np.ndarray) -> np.ndarray:
    """Body error after expressing each side in its own pelvis frame (body 0 is the pelvis).

    pos, ref_pos (T, B, 3) m; root_quat, ref_root_quat (T, 4) wxyz → (T,) m.
    """
    local = root_frame_positions(pos, pos[:, 0], root_quat)
    ref_local = root_frame_positions(ref_pos, ref_pos[:, 0], ref_root_quat)
    return body_position_error(local, ref_local)


def procrustes_align(pos: np.ndarray, ref_pos: np.ndarray) -> np.ndarray:
    """`pos` moved by the per-frame similarity transform s·R·x + t closest to `ref_pos` in least squares.

    pos, ref_pos: (T, B, 3) → (T, B, 3). Umeyama's solution: R from the SVD of the cross-covariance, a sign
    flip on the smallest singular direction so that R is a rotation, never a reflection.
    """
    mu, ref_mu = pos.mean(axis=1, keepdims=True), ref_pos.mean(axis=1, keepdims=True)
    x, y = pos - mu, ref_pos - ref_mu
    cov = np.einsum("tbi,tbj->tij", y, x)  # Σ_b y_b x_bᵀ
    u, sigma, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    flip = np.ones_like(sigma)
    flip[:, -1] = d
    r = u @ (flip[:, :, None] * vt)
    var = np.maximum((x**2).sum(axis=(1, 2)), 1e-12)
    s = (sigma * flip).sum(axis=-1) / var
    return s[:, None, None] * np.einsum("tij,tbj->tbi", r, x) + ref_mu


def procrustes_error(pos: np.ndarray, ref_pos: np.ndarray) -> np.ndarray:
    """Body error after Procrustes alignment (scale, rotation, translation) per frame. (T, B, 3) → (T,) m."""
    return body_position_error(procrustes_align(pos, ref_pos), ref_pos)


def joint_error(dof_pos: np.ndarray, ref_dof_pos: np.ndarray) -> np.ndarray:
    """Mean absolute joint-angle error. (T, J) rad → (T,) rad."""
    return np.abs(dof_pos - ref_dof_pos).mean(axis=-1)


def root_velocity_error(root_pos: np.ndarray, ref_root_pos: np.ndarray) -> np.ndarray:
    """Error of the pelvis displacement per frame, ‖Δp − Δp̂‖₂. (T, 3) m → (T − 1,) m/frame."""
    return np.linalg.norm(np.diff(root_pos, axis=0) - np.diff(ref_root_pos, axis=0), axis=-1)


def height_failure_frame(root_z: np.ndarray, ref_root_z: np.ndarray,
                         threshold: float = SUCCESS_HEIGHT_M) -> int | None:
    """First frame where |z − ẑ| > threshold, or None if there is none. root_z, ref_root_z: (T,) m."""
    bad = np.flatnonzero(np.abs(root_z - ref_root_z) > threshold)
    return int(bad[0]) if bad.size else None


@dataclass(frozen=True)
class ClipMetrics:
    """One clip's metrics in the report's units; errors are means over the evaluated frames.

    `frames` is how many frames were evaluated (the whole clip, or up to and including the failure frame);
    `failure_frame` is None for a successful clip. NaN where a metric needs more frames than there are.
    """

    frames: int
    mpkpe_mm: float
    mpkpe_local_mm: float
    mpkpe_pa_mm: float
    mpjpe_rad: float
    root_vel_err_mm_per_frame: float
    success: bool
    failure_frame: int | None


def _mean(x: np.ndarray) -> float:
    return float(x.mean()) if x.size else float("nan")


def clip_metrics(body_pos: np.ndarray, body_quat: np.ndarray, dof_pos: np.ndarray,
                 ref_body_pos: np.ndarray, ref_body_quat: np.ndarray, ref_dof_pos: np.ndarray,
                 clip_frames: int) -> ClipMetrics:
    """Metrics of a rollout of T ≤ clip_frames frames against the first T reference frames.

    body_pos (T, B, 3) m, body_quat (T, B, 4) wxyz (only the pelvis, body 0, is read), dof_pos (T, J) rad;
    ref_* the same shapes. A rollout shorter than the clip without a height failure inside it (the simulation
    stopped for another reason) counts as a failure at its first missing frame, since success needs the whole
    clip.
    """
    T = dof_pos.shape[0]
    if not 0 < T <= clip_frames or ref_dof_pos.shape[0] != T:
        raise ValueError(f"rollout has {T} frames, reference {ref_dof_pos.shape[0]}, clip {clip_frames}")
    failure = height_failure_frame(body_pos[:, 0, 2], ref_body_pos[:, 0, 2])
    if failure is None and T < clip_frames:
        failure = T
    return ClipMetrics(
        frames=T,
        mpkpe_mm=MM_PER_M * _mean(body_position_error(body_pos, ref_body_pos)),
        mpkpe_local_mm=MM_PER_M * _mean(root_relative_error(body_pos, body_quat[:, 0], ref_body_pos,
                                                            ref_body_quat[:, 0])),
        mpkpe_pa_mm=MM_PER_M * _mean(procrustes_error(body_pos, ref_body_pos)),
        mpjpe_rad=_mean(joint_error(dof_pos, ref_dof_pos)),
        root_vel_err_mm_per_frame=MM_PER_M * _mean(root_velocity_error(body_pos[:, 0], ref_body_pos[:, 0])),
        success=failure is None,
        failure_frame=failure,
    )
