"""Vectorised unit-quaternion helpers (scalar last, scipy's order) for hot paths.

`scipy.spatial.transform.Rotation` composes in ~1 ms per call here regardless of size; these
plain-numpy versions cost a few µs plus O(M), which matters with thousands of blocks.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "QLOG_SMALL",
    "cross",
    "euler_zyx",
    "from_euler_zyx",
    "matvec",
    "qangle",
    "qapply",
    "qapply_inv",
    "qconj",
    "qexp",
    "qlog",
    "qmul",
]


#: Below this |q_xyz| the ratio angle/|q_xyz| of `qlog` is replaced by its limit 2/q_w: the
#: relative error of the limit is ~|q_xyz|²/3 ≈ 3e-25, far below rounding.
QLOG_SMALL = 1e-12


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (M, 3) arrays (2× faster than `np.cross` for large M)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def matvec(matrix: np.ndarray, v: np.ndarray) -> np.ndarray:
    """`matrix` (3, 3) applied to each row of v (M, 3); einsum beats `v @ matrix.T` 5× here."""
    return np.einsum("ij,mj->mi", matrix, v)


def qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p ⊗ q of (M, 4) (or broadcastable (4,)) quaternions."""
    px, py, pz, pw = np.moveaxis(np.asarray(p), -1, 0)
    qx, qy, qz, qw = np.moveaxis(np.asarray(q), -1, 0)
    return np.stack(
        [
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
            pw * qw - px * qx - py * qy - pz * qz,
        ],
        axis=-1,
    )


def qconj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def qexp(v: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector v (M, 3): (sin(|v|/2) v/|v|, cos(|v|/2))."""
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    # sin(x/2)/x = ½ sinc(x/2π) in numpy's normalised sinc: exact at 0.
    k = 0.5 * np.sinc(angle / (2 * np.pi))
    return np.concatenate([k * v, np.cos(0.5 * angle)], axis=-1)


def qlog(q: np.ndarray) -> np.ndarray:
    """Rotation vector (M, 3) of unit quaternions q (M, 4), angle in [0, π]."""
    q = q * np.where(q[..., 3:] < 0, -1.0, 1.0)
    s = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    w = q[..., 3:]
    angle = 2.0 * np.arctan2(s, w)
    # angle / s → 2 / w as s → 0 (then w ≈ 1). Each branch is computed only where it is used:
    # a half-turn has w = 0, and evaluating 2 / w there would warn (divide by zero).
    small = s <= QLOG_SMALL
    ratio = np.divide(angle, s, out=np.empty_like(s), where=~small)
    np.divide(2.0, w, out=ratio, where=small)
    return ratio * q[..., :3]


def qapply_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors by the inverse of q: q̄ v q, (M, 3)."""
    u = -q[..., :3]
    w = q[..., 3:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def qapply(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors by q: q v q̄, (M, 3)."""
    u = q[..., :3]
    w = q[..., 3:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def qangle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in [0, π] of unit quaternions (M, 4)."""
    return 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), np.abs(q[..., 3]))


def from_euler_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Quaternions (M, 4) of ``Rz(yaw) · Ry(pitch) · Rx(roll)`` (intrinsic ZYX), angles (M,)."""
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    q = np.empty((np.size(yaw), 4))
    q[:, 0] = cy * cp * sr - sy * sp * cr
    q[:, 1] = cy * sp * cr + sy * cp * sr
    q[:, 2] = sy * cp * cr - cy * sp * sr
    q[:, 3] = cy * cp * cr + sy * sp * sr
    return q


def euler_zyx(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (M, 3) (yaw, pitch, roll) of unit quaternions (M, 4), the inverse of
    `from_euler_zyx`: scipy's ``as_euler("ZYX")`` away from the singularity at pitch ±90°,
    without its per-call cost."""
    x, y, z, w = q.T
    return np.column_stack(
        [
            np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
            np.arcsin(np.clip(2.0 * (w * y - x * z), -1.0, 1.0)),
            np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
        ]
    )
