"""Vectorised unit-quaternion helpers (scalar last, scipy's order) for the smoother's hot loops.

`scipy.spatial.transform.Rotation` composes in ~1 ms per call here regardless of size; these
plain-numpy versions cost a few µs plus O(M), which matters with thousands of blocks.
"""

from __future__ import annotations

import numpy as np

__all__ = ["qapply_inv", "qconj", "qexp", "qlog", "qmul"]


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
    angle = 2.0 * np.arctan2(s, q[..., 3:])
    # angle / s → 2 / w as s → 0 (w ≈ 1): use 2/w·(angle/2)/tan… simply guard the ratio.
    ratio = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / q[..., 3:])
    return ratio * q[..., :3]


def qapply_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors by the inverse of q: q̄ v q, (M, 3)."""
    u = -q[..., :3]
    w = q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)
