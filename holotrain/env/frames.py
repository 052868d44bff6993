"""Frame transforms used every control step, written out component-wise for speed.

`holodata.core.rotations.quat_apply` goes through `np.cross`, whose axis handling costs more than the arithmetic
at the environment's small batch shapes (a fifth of a 32-environment step in a profile); these do the same
maths on the w x y z components directly. Shapes broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np

from holodata.core import rotations as rot


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for (..., 3) arrays."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)·v for unit quaternions q (..., 4) wxyz and vectors v (..., 3): v + 2w(u×v) + 2u×(u×v)."""
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + q[..., :1] * t + cross(u, t)


def to_local(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World vectors v (..., 3) in the frame of q (..., 4): R(q)ᵀ·v."""
    return rotate(rot.quat_conj(q), v)


GRAVITY_W = np.array([0.0, 0.0, -1.0])


def projected_gravity(q: np.ndarray) -> np.ndarray:
    """Unit gravity direction in the body frame, R(q)ᵀ·(0, 0, −1): (..., 4) → (..., 3)."""
    return to_local(q, np.broadcast_to(GRAVITY_W, q.shape[:-1] + (3,)))


def heading_to_local(heading: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World vectors v (N, ..., 3) in the heading frame (rotated by `heading` (N,) rad about world +Z)."""
    shape = (heading.shape[0],) + (1,) * (v.ndim - 2)
    c, s = np.cos(heading).reshape(shape), np.sin(heading).reshape(shape)
    x, y = v[..., 0], v[..., 1]
    return np.stack([c * x + s * y, c * y - s * x, v[..., 2]], axis=-1)


def rotation_columns(q: np.ndarray) -> np.ndarray:
    """The first two columns of R(q) (the rotated frame's x and y axes), (..., 4) wxyz → (..., 2, 3)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    cols = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
                     2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], axis=-1)
    return cols.reshape(q.shape[:-1] + (2, 3))


def rot6d(q: np.ndarray) -> np.ndarray:
    """First two columns of the rotation matrix, (..., 4) → (..., 6): continuous, unlike quaternions."""
    return rotation_columns(q).reshape(q.shape[:-1] + (6,))
