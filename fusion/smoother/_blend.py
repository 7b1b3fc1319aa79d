"""C² blending of two attitude estimates on the manifold, with exact ω and α.

Over an overlap [t_a, t_b] the output is the normalised quaternion blend::

    p(t) = (1 − s(t))·q_a(t) + s(t)·q_b(t),   q(t) = p(t) / |p(t)|,
    s(t) = 6u⁵ − 15u⁴ + 10u³,  u = (t − t_a)/(t_b − t_a)   (quintic smoothstep)

s has s' = s'' = 0 at both ends, so q and its first two derivatives equal block a's at t_a and
block b's at t_b: the track-sum is C². q stays a unit quaternion (on SO(3)) and p never
vanishes because the blocks agree to within the noise (q_b's sign is aligned with q_a). The
body rate and acceleration follow from q', q'' exactly: ω = 2 vec(q̄ q'), α = 2 vec(q̄ q'')
(for unit q the vector part of q̄' q' vanishes).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._quat import qmul
from ._block import BlockFit

__all__ = ["blend", "evaluate_track", "quat_derivatives", "smoothstep", "track_sigma"]


def smoothstep(u: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic smoothstep s(u) and its time derivatives s', s'' (u = (t − t_a)/length)."""
    u = np.clip(u, 0.0, 1.0)
    s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u * u * (1.0 - u) ** 2 / length
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / length**2
    return s, ds, dds


def _pure(v: np.ndarray) -> np.ndarray:
    return np.concatenate([v, np.zeros((v.shape[0], 1))], 1)


def quat_derivatives(q: np.ndarray, w: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """q' = ½ q·ω and q'' = ½ q·α − ¼|ω|² q from body ω and α, each (M, 4)."""
    d1 = 0.5 * qmul(q, _pure(w))
    d2 = 0.5 * qmul(q, _pure(a)) - 0.25 * np.sum(w * w, 1)[:, None] * q
    return d1, d2


def blend(
    ea: tuple[np.ndarray, np.ndarray, np.ndarray],
    eb: tuple[np.ndarray, np.ndarray, np.ndarray],
    s: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blend (quat, body ω, body α) of two estimates with weights s = (s, s', s'')."""
    qa, wa, aa = ea
    qb, wb, ab = eb
    sign = np.where(np.sum(qa * qb, 1) < 0, -1.0, 1.0)[:, None]
    qb = qb * sign
    da1, da2 = quat_derivatives(qa, wa, aa)
    db1, db2 = quat_derivatives(qb, wb, ab)
    s0, s1, s2 = (x[:, None] for x in s)
    diff = qb - qa
    p = (1 - s0) * qa + s0 * qb
    p1 = (1 - s0) * da1 + s0 * db1 + s1 * diff
    p2 = (1 - s0) * da2 + s0 * db2 + 2 * s1 * (db1 - da1) + s2 * diff
    n = np.sqrt(np.sum(p * p, 1))[:, None]
    q = p / n
    n1 = np.sum(q * p1, 1)[:, None]
    n2 = (np.sum(p1 * p1, 1)[:, None] + np.sum(p * p2, 1)[:, None] - n1 * n1) / n
    q1 = (p1 - q * n1) / n
    q2 = (p2 - 2 * q1 * n1 - q * n2) / n
    qc = q * np.array([-1.0, -1.0, -1.0, 1.0])
    w = 2 * qmul(qc, q1)[:, :3]
    a = 2 * qmul(qc, q2)[:, :3]
    return q, w, a


def evaluate_track(
    blocks: Sequence[BlockFit], t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quaternions, body ω, body α (each (M, ·)) and bias (M, 3) of one track at times `t`.

    Block i alone on [hi_{i−1}, lo_{i+1}]; blocks i−1 and i blended on [lo_i, hi_{i−1}].
    """
    lo = np.array([b.start for b in blocks])
    hi = np.array([b.end for b in blocks])
    idx = np.clip(np.searchsorted(lo, t, side="right") - 1, 0, len(blocks) - 1)
    blending = np.zeros(t.size, dtype=bool)
    blending[idx > 0] = t[idx > 0] < hi[idx[idx > 0] - 1]
    q = np.empty((t.size, 4))
    w = np.empty((t.size, 3))
    a = np.empty((t.size, 3))
    bias = np.empty((t.size, 3))
    for i in np.unique(idx):
        sel = np.flatnonzero((idx == i) & ~blending)
        if sel.size:
            q[sel], w[sel], a[sel] = blocks[i].evaluate(t[sel])
            bias[sel] = blocks[i].bias
        sel = np.flatnonzero((idx == i) & blending)
        if sel.size:
            ts = t[sel]
            length = hi[i - 1] - lo[i]
            s = smoothstep((ts - lo[i]) / length, length)
            q[sel], w[sel], a[sel] = blend(blocks[i - 1].evaluate(ts), blocks[i].evaluate(ts), s)
            bias[sel] = (1 - s[0])[:, None] * blocks[i - 1].bias + s[0][:, None] * blocks[i].bias
    return q, w, a, bias


def track_sigma(blocks: Sequence[BlockFit], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1σ of the attitude (M, 3, rad) and body ω (M, 3, rad/s) of one track at `t` (M,).

    Each block's posterior σ (`BlockFit.sigma`); in a blend the σ's are blended with the same
    weight s as the estimates, (1 − s)·σ_a + s·σ_b: the σ of a weighted mean of two fully
    correlated estimates, an upper bound for the partly correlated ones of overlapping blocks.
    """
    lo = np.array([b.start for b in blocks])
    hi = np.array([b.end for b in blocks])
    idx = np.clip(np.searchsorted(lo, t, side="right") - 1, 0, len(blocks) - 1)
    blending = np.zeros(t.size, dtype=bool)
    blending[idx > 0] = t[idx > 0] < hi[idx[idx > 0] - 1]
    sig_r = np.empty((t.size, 3))
    sig_w = np.empty((t.size, 3))
    for i in np.unique(idx):
        sel = np.flatnonzero((idx == i) & ~blending)
        if sel.size:
            sig_r[sel], sig_w[sel] = blocks[i].sigma(t[sel])
        sel = np.flatnonzero((idx == i) & blending)
        if sel.size:
            ts = t[sel]
            length = hi[i - 1] - lo[i]
            s = smoothstep((ts - lo[i]) / length, length)[0][:, None]
            ra, wa = blocks[i - 1].sigma(ts)
            rb, wb = blocks[i].sigma(ts)
            sig_r[sel], sig_w[sel] = (1 - s) * ra + s * rb, (1 - s) * wa + s * wb
    return sig_r, sig_w
