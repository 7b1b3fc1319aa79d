"""Vectorised unit-quaternion helpers (scalar-last ``x, y, z, w``, as scipy).

scipy's `Rotation` composition, `from_euler` and `as_rotvec` cost seconds for millions of
samples (scipy 1.17), while `from_quat` is cheap; hour-long 1 kHz drives therefore do their
arithmetic here on plain arrays and build one `Rotation` at the end.
"""

from __future__ import annotations

import numpy as np

#: Below this rotation angle (rad) exp/log use Taylor series to avoid 0/0.
_SMALL_ANGLE = 1e-6


def from_euler_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Quaternions (M, 4) of ``Rz(yaw) · Ry(pitch) · Rx(roll)`` (intrinsic ZYX)."""
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    q = np.empty((np.size(yaw), 4))
    q[:, 0] = cy * cp * sr - sy * sp * cr
    q[:, 1] = cy * sp * cr + sy * cp * sr
    q[:, 2] = sy * cp * cr - cy * sp * sr
    q[:, 3] = cy * cp * cr + sy * sp * sr
    return q


def multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q``, i.e. the rotation matrix product ``P · Q``, (M, 4)."""
    px, py, pz, pw = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    qx, qy, qz, qw = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[:, 0] = pw * qx + px * qw + py * qz - pz * qy
    out[:, 1] = pw * qy - px * qz + py * qw + pz * qx
    out[:, 2] = pw * qz + px * qy - py * qx + pz * qw
    out[:, 3] = pw * qw - px * qx - py * qy - pz * qz
    return out


def conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of unit quaternions, (M, 4)."""
    out = q.copy()
    out[:, :3] *= -1.0
    return out


def exp(rotvec: np.ndarray) -> np.ndarray:
    """Quaternions (M, 4) of rotation vectors (M, 3) (axis × angle, rad)."""
    angle = np.linalg.norm(rotvec, axis=1)
    half = 0.5 * angle
    small = angle < _SMALL_ANGLE
    # sin(θ/2)/θ → 1/2 − θ²/48 for small θ.
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    q = np.empty((rotvec.shape[0], 4))
    q[:, :3] = rotvec * scale[:, None]
    q[:, 3] = np.cos(half)
    return q


def log(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (M, 3), angle in [0, π], of unit quaternions (M, 4)."""
    q = np.where(q[:, 3:4] < 0.0, -q, q)  # q and −q are the same rotation; take angle ≤ π
    vnorm = np.linalg.norm(q[:, :3], axis=1)
    angle = 2.0 * np.arctan2(vnorm, q[:, 3])
    small = vnorm < _SMALL_ANGLE
    # θ/|v| with θ = 2 atan2(|v|, w) → 2/w as |v| → 0 (error O(|v|²)).
    scale = np.where(
        small, 2.0 / np.where(small, q[:, 3], 1.0), angle / np.where(small, 1.0, vnorm)
    )
    return q[:, :3] * scale[:, None]


def canonical(q: np.ndarray) -> np.ndarray:
    """Sign-flipped copies with ``w ≥ 0`` (as a CAN encoder sends them), (M, 4)."""
    return np.where(q[:, 3:4] < 0.0, -q, q)


def continuous(q: np.ndarray) -> np.ndarray:
    """Sign-flipped copies so consecutive quaternions have non-negative dot product, (M, 4).

    The first quaternion gets ``w ≥ 0``; plots of the components then have no sign jumps.
    """
    if q.shape[0] == 0:
        return q.copy()
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    flips = np.concatenate(([q[0, 3] < 0.0], dots < 0.0))
    sign = np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)
    return q * sign[:, None]
