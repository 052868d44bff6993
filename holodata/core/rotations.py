"""Quaternion and rotation math, vectorised over leading axes.

Quaternions are **w x y z** (MuJoCo's order) everywhere in memory; files that store x y z w are converted
at the file boundary with `xyzw_to_wxyz` / `wxyz_to_xyzw`. All functions take arrays of shape (..., 4),
(..., 3) or (..., 3, 3) and broadcast over the leading axes.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_normalize(q: np.ndarray) -> np.ndarray:
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)


def quat_positive(q: np.ndarray) -> np.ndarray:
    """The same rotation with w ≥ 0 (one hemisphere), for comparisons and storage."""
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b (apply b first, then a)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_left_matrix(a: np.ndarray) -> np.ndarray:
    """(4, 4) L with a ⊗ b = L @ b, for applying one fixed rotation to many quaternions as a matmul."""
    w, x, y, z = a
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def quat_right_matrix(b: np.ndarray) -> np.ndarray:
    """(4, 4) R with a ⊗ b = R @ a."""
    w, x, y, z = b
    return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])


def quat_apply(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_from_rotvec(rv: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis·angle, rad) → unit quaternions, smooth through angle 0.

    sin(θ/2)/θ is written with numpy's sinc, which has no singularity at θ = 0.
    """
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * theta
    scale = 0.5 * np.sinc(half / np.pi)  # sin(θ/2)/θ
    return np.concatenate([np.cos(half), rv * scale], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Unit quaternions → rotation vectors with angle in [0, π]; exact near the identity."""
    q = quat_positive(q)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    # angle/s → 2/w as s → 0; the Taylor form keeps full precision for tiny rotations.
    small = s < 1e-7
    factor = np.where(small, 2.0 / np.maximum(q[..., :1], _EPS), angle / np.where(small, 1.0, s))
    return xyz * factor


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) → unit quaternions with w ≥ 0 (Shepperd's branch-free form)."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    cand = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                      m[..., 1, 0] - m[..., 0, 1]], -1),
            np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0],
                      m[..., 0, 2] + m[..., 2, 0]], -1),
            np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22,
                      m[..., 1, 2] + m[..., 2, 1]], -1),
            np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                      1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    # Pick the candidate with the largest diagonal term: it is the numerically stable one.
    best = np.argmax(np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                               1 - m00 - m11 + m22], -1), axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    return quat_positive(quat_normalize(q))


_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def quat_from_axis(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotation about a principal axis ('x', 'y' or 'z') by `angle` (..., rad)."""
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * _AXES[axis.lower()]], axis=-1)


def quat_from_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (..., 3) in rad, applied in `order` (e.g. "ZYX": R = Rz·Ry·Rx).

    This is the BVH convention: channels listed as Zrotation Yrotation Xrotation compose as Rz·Ry·Rx.
    """
    q = quat_from_axis(order[0], angles[..., 0])
    for i in (1, 2):
        q = quat_mul(q, quat_from_axis(order[i], angles[..., i]))
    return q


def quat_slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation between unit quaternions, shortest arc; `t` (...,) in [0, 1]."""
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    safe = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def quat_yaw(q: np.ndarray) -> np.ndarray:
    """Heading angle (rad) about world +Z of the body's x axis."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle (rad, [0, π]) between unit quaternions."""
    d = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


# How an angular velocity is derived from a quaternion track (see `angular_velocity_world`).
ANG_VEL_CONVENTIONS = ("forward", "central")


def angular_velocity_world(quat: np.ndarray, dt: float, convention: str) -> np.ndarray:
    """World-frame angular velocity (T, ..., 3) rad/s from a quaternion track (T, ..., 4).

    `convention` "forward" (HoloMotion's training loader): log(q_{t+1} ⊗ q_t*) / dt, zero on the last frame;
    "central": log(q_{t+1} ⊗ q_{t-1}*) / 2dt, one-sided at the ends. Both use the quaternion log, never Euler
    angles, so nothing blows up at gimbal lock.
    """
    if convention not in ANG_VEL_CONVENTIONS:
        raise ValueError(f"angular velocity convention must be one of {', '.join(ANG_VEL_CONVENTIONS)}, "
                         f"got {convention!r}")
    T = quat.shape[0]
    omega = np.zeros(quat.shape[:-1] + (3,), dtype=np.float64)
    if T < 2:
        return omega
    if convention == "forward":
        omega[:-1] = quat_to_rotvec(quat_mul(quat[1:], quat_conj(quat[:-1]))) / dt
        return omega
    if T > 2:
        omega[1:-1] = quat_to_rotvec(quat_mul(quat[2:], quat_conj(quat[:-2]))) / (2.0 * dt)
    omega[0] = quat_to_rotvec(quat_mul(quat[1], quat_conj(quat[0]))) / dt
    omega[-1] = quat_to_rotvec(quat_mul(quat[-1], quat_conj(quat[-2]))) / dt
    return omega


def central_diff(x: np.ndarray, dt: float) -> np.ndarray:
    """Time derivative along axis 0 by central differences (one-sided at the ends); zeros for T < 2."""
    if x.shape[0] < 2:
        return np.zeros_like(x, dtype=np.float64)
    return np.gradient(x, dt, axis=0)
