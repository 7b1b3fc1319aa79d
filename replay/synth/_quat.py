"""Quaternion helpers of the truth generator (scalar-last ``x, y, z, w``, as scipy).

scipy's `Rotation` composition, `from_euler` and `as_rotvec` cost seconds for millions of
samples (scipy 1.17), while `from_quat` is cheap; hour-long 1 kHz drives therefore do their
arithmetic on plain arrays and build one `Rotation` at the end. Products, exp, log and the
ZYX Euler construction are `fusion.quaternion`'s; this module adds the sign conventions.
"""

from __future__ import annotations

import numpy as np

__all__ = ["canonical", "continuous"]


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
