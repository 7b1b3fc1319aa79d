"""Compiled kernels of the track-level slow-state solve (`fusion.smoother._track`).

The recursions (block-tridiagonal solve, gyro products) and the per-sample passes of each
Gauss–Newton iteration (residuals and their normalised squares, normal-equation sums),
which recompute what they need per sample from its time and segment instead of reading
stored per-sample arrays (memory: issue 13). The dense oracle in ``tests/track_oracle.py``
checks them against `numpy.linalg` on small problems; ``tests/test_track_kernels.py``
checks each against the numpy expressions it replaced.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Below this rotation angle (rad) exp and log use their Taylor series (relative error
#: < 5e-12): most increments and residuals are that small and sin/cos/atan cost 5× more.
SERIES_ANGLE = 0.05

#: Reciprocals of the series' denominators (multiplications instead of divisions).
_INV_3, _INV_5, _INV_7 = 1.0 / 3.0, 1.0 / 5.0, 1.0 / 7.0
_INV_48, _INV_384, _INV_3840 = 1.0 / 48.0, 1.0 / 384.0, 1.0 / 3840.0

__all__ = [
    "accumulate",
    "assemble_intervals",
    "band_counts",
    "gate_mask",
    "gyro_segments",
    "interval_products",
    "locate_samples",
    "node_interpolate",
    "normalised_squared",
    "orientation_residuals",
    "orientation_residuals_normalised",
    "predicted_variance",
    "preintegrate",
    "quat_chain",
    "quat_norms",
    "segment_index",
    "interval_jacobians",
    "segment_noise",
    "segment_products",
    "solve_block_tridiagonal",
    "solve_scaled",
]


@njit(cache=True)
def _cholesky(a: np.ndarray, lower: np.ndarray) -> bool:
    """Lower Cholesky factor of the small SPD matrix `a` into `lower`; False if not SPD."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for m in range(j):
            s -= lower[j, m] * lower[j, m]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        lower[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for m in range(j):
                s -= lower[i, m] * lower[j, m]
            lower[i, j] = s / d
        for i in range(j):
            lower[i, j] = 0.0
    return True


@njit(cache=True)
def _spd_inverse(lower, out):
    """out = (L Lᵀ)⁻¹ (symmetric, both triangles) from the lower factor L."""
    n = lower.shape[0]
    # X = L⁻¹ (lower triangular), by columns
    for c in range(n):
        for i in range(n):
            out[i, c] = 0.0
    for c in range(n):
        out[c, c] = 1.0 / lower[c, c]
        for i in range(c + 1, n):
            s = 0.0
            for m in range(c, i):
                s += lower[i, m] * out[m, c]
            out[i, c] = -s / lower[i, i]
    # (L Lᵀ)⁻¹ = L⁻ᵀ L⁻¹: entry (i, j) = Σ_{m ≥ max(i, j)} X[m, i] X[m, j]
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for m in range(j, n):
                s += out[m, i] * out[m, j]
            out[j, i] = s  # column i of X is not read again once row j of it is written
    for i in range(n):
        for j in range(i + 1, n):
            out[i, j] = out[j, i]


@njit(cache=True)
def solve_block_tridiagonal(diag, upper, rhs, want_cov):
    """Solve the SPD block-tridiagonal system and its selected inverse (RTS / Takahashi form).

    Parameters
    ----------
    diag : (K, n, n) diagonal blocks A[k, k].
    upper : (K-1, n, n) off-diagonal blocks A[k, k+1] (A[k+1, k] = upper[k]ᵀ).
    rhs : (K, n).
    want_cov : also return the diagonal and first off-diagonal blocks of A⁻¹.

    Returns
    -------
    status : -1 on success, else the index of the first block whose pivot is not SPD.
    x : (K, n) solution.
    cov : (K, n, n) Σ[k, k] (zeros unless `want_cov`).
    cov_next : (K-1, n, n) Σ[k, k+1].
    pivot, pivot_rhs : (n, n), (n,) the last Schur pivot S[K-1] and its reduced right-hand
        side: the information form of the last node once all earlier ones are eliminated.

    Block LDLᵀ: S₀ = A₀₀, Gₖ = Sₖ⁻¹ A[k, k+1], Sₖ₊₁ = A[k+1, k+1] − A[k, k+1]ᵀ Gₖ;
    yₖ₊₁ = bₖ₊₁ − Gₖᵀ yₖ; x_last = S⁻¹ y; xₖ = Sₖ⁻¹ yₖ − Gₖ xₖ₊₁.
    Selected inverse: Σ_last = S_last⁻¹, Σ[k, k+1] = −Gₖ Σ[k+1, k+1],
    Σ[k, k] = Sₖ⁻¹ − Σ[k, k+1] Gₖᵀ.

    Sₖ⁻¹ is formed once per node (from its Cholesky factor) and serves the gain, the solution
    and the covariance; the symmetric products (Aᵀ G, Σ[k, k]) are computed on one triangle.
    2.5× fewer cycles than solving with the factor column by column (measured on the
    bench's 2400-node track); equal to that to ~5e-14 relative.
    """
    return _solve_in_place(diag.copy(), upper.copy(), rhs, want_cov)


@njit(cache=True)
def _solve_in_place(work, coupling, rhs, want_cov):
    """`solve_block_tridiagonal` in the system's own storage: `work` (K, n, n) holds A[k, k]
    and `coupling` (K-1, n, n) A[k, k+1]; both are overwritten — `work[k]` by Sₖ⁻¹ once Sₖ
    is formed, `coupling[k]` by Gₖ once Sₖ₊₁ is formed from it, then by Σ[k, k] and
    Σ[k, k+1] in the backward pass — and returned as cov, cov_next (zeros on failure or
    without `want_cov`). The same operations in the same order as with separate arrays
    (bit-identical); Sₖ₊₁ and yₖ₊₁ are formed right after Gₖ, while A[k, k+1] is still there.
    """
    K, n = rhs.shape
    lower = np.zeros((n, n))  # the node's Cholesky factor, only needed for its inverse
    g = np.zeros((n, n))  # Gₖ before it replaces A[k, k+1]
    y = rhs.copy()
    s = work[0].copy()
    status = -1
    for k in range(K):
        if not _cholesky(s, lower):
            status = k
            break
        _spd_inverse(lower, work[k])  # A[k, k] was only needed for Sₖ
        if k < K - 1:
            for i in range(n):
                for j in range(n):
                    acc = 0.0
                    for m in range(n):
                        acc += work[k, i, m] * coupling[k, m, j]
                    g[i, j] = acc
            # S_{k+1} = D_{k+1} − U_kᵀ G_k (lower triangle; Cholesky reads only it)
            for i in range(n):
                for j in range(i + 1):
                    acc = 0.0
                    for m in range(n):
                        acc += coupling[k, m, i] * g[m, j]
                    s[i, j] = work[k + 1, i, j] - acc
                acc = 0.0
                for j in range(n):
                    acc += g[j, i] * y[k, j]
                y[k + 1, i] -= acc
            coupling[k] = g
    x = np.zeros((K, n))
    pivot = s.copy()
    for i in range(n):
        for j in range(i + 1, n):
            pivot[i, j] = pivot[j, i]
    pivot_rhs = y[K - 1].copy()
    if status >= 0:
        work[:] = 0.0
        coupling[:] = 0.0
        return status, x, work, coupling, pivot, pivot_rhs
    inv, gains = work, coupling
    for k in range(K - 1, -1, -1):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += inv[k, i, j] * y[k, j]
            if k < K - 1:
                for j in range(n):
                    acc -= gains[k, i, j] * x[k + 1, j]
            x[k, i] = acc
    if not want_cov:
        work[:] = 0.0
        coupling[:] = 0.0
        return status, x, work, coupling, pivot, pivot_rhs
    # Σ[K−1, K−1] = S⁻¹ is in place; Σ[k, k] replaces Sₖ⁻¹ (each entry read before it is
    # written; the upper triangle, written early, is not read), Σ[k, k+1] replaces Gₖ
    # (copied first: Σ[k, k] needs it after)
    cov, cov_next = work, coupling
    tmp = np.empty((n, n))
    for k in range(K - 2, -1, -1):
        g[:, :] = gains[k]
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for m in range(n):
                    acc += g[i, m] * cov[k + 1, m, j]
                tmp[i, j] = acc
                cov_next[k, i, j] = -acc
        for i in range(n):
            for j in range(i + 1):
                acc = inv[k, i, j]
                for m in range(n):
                    acc += tmp[i, m] * g[j, m]
                cov[k, i, j] = acc
                cov[k, j, i] = acc
    return status, x, cov, cov_next, pivot, pivot_rhs
    for k in range(K - 1, -1, -1):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += inv[k, i, j] * y[k, j]
            if k < K - 1:
                for j in range(n):
                    acc -= gains[k, i, j] * x[k + 1, j]
            x[k, i] = acc
    if want_cov:
        tmp = np.empty((n, n))
        cov[K - 1] = inv[K - 1]
        for k in range(K - 2, -1, -1):
            for i in range(n):
                for j in range(n):
                    acc = 0.0
                    for m in range(n):
                        acc += gains[k, i, m] * cov[k + 1, m, j]
                    tmp[i, j] = acc
                    cov_next[k, i, j] = -acc
            for i in range(n):
                for j in range(i + 1):
                    acc = inv[k, i, j]
                    for m in range(n):
                        acc += tmp[i, m] * gains[k, j, m]
                    cov[k, i, j] = acc
                    cov[k, j, i] = acc
    return status, x, cov, cov_next, pivot, pivot_rhs


@njit(cache=True)
def solve_scaled(diag, upper, rhs, want_cov, overwrite=False):
    """`solve_block_tridiagonal` on the Jacobi-scaled system D^-½ A D^-½ (see
    `_track._solve`), results in the original variables.

    The same element-wise products in the same order as the numpy expressions it replaces
    (``diag * scale[:, :, None] * scale[:, None, :]`` is (a·sᵢ)·sⱼ, …): bit-identical to
    them, without their temporaries: the scaled system is built in one copy of `diag` and
    `upper` (with `overwrite`, in them: their contents are lost) and solved in it, the
    covariances ending up there (`_solve_in_place`). Returns what
    `solve_block_tridiagonal` returns.
    """
    K, n = rhs.shape
    scale = np.empty((K, n))
    for k in range(K):
        for i in range(n):
            scale[k, i] = 1.0 / np.sqrt(diag[k, i, i])
    d_s = diag if overwrite else np.empty_like(diag)
    u_s = upper if overwrite else np.empty_like(upper)
    r_s = np.empty_like(rhs)
    for k in range(K):
        for i in range(n):
            r_s[k, i] = rhs[k, i] * scale[k, i]
            for j in range(n):
                d_s[k, i, j] = diag[k, i, j] * scale[k, i] * scale[k, j]
                if k < K - 1:
                    u_s[k, i, j] = upper[k, i, j] * scale[k, i] * scale[k + 1, j]
    status, x, cov, cov_next, pivot, pivot_rhs = _solve_in_place(d_s, u_s, r_s, want_cov)
    for k in range(K):
        for i in range(n):
            x[k, i] = x[k, i] * scale[k, i]
            for j in range(n):
                cov[k, i, j] = cov[k, i, j] * scale[k, i] * scale[k, j]
                if k < K - 1:
                    cov_next[k, i, j] = cov_next[k, i, j] * scale[k, i] * scale[k + 1, j]
    for i in range(n):
        pivot_rhs[i] = pivot_rhs[i] / scale[K - 1, i]
        for j in range(n):
            pivot[i, j] = pivot[i, j] / (scale[K - 1, i] * scale[K - 1, j])
    return status, x, cov, cov_next, pivot, pivot_rhs


@njit(cache=True, inline="always")
def _variance_diagonal(c, a, d, dc):
    """(E c Eᵀ)_aa with E = [I] on x (``dc < 0``) or [I, I] on (x, δ) (δ's axis a at row and
    column d): Var(x_a) or Var(x_a + δ_a)."""
    if dc < 0:
        return c[a, a]
    return (c[a, a] + c[d, a]) + (c[a, d] + c[d, d])


@njit(cache=True)
def predicted_variance(cov, cov_next, drift_col, present):
    """Per-axis variance parts of the error state at a sample, per interval and source.

    For a sample of source s in interval k at w, the predicted variance per axis a is
    (1−w)² A + w² B + 2w(1−w) C, A, B, C from Σ = cov[k], cov[k+1], cov_next[k] and E = [I]
    on x (absolute source, ``drift_col[s] < 0``) or [I, I] on (x, δ_d) (``drift_col[s]`` =
    6 + 3d): the diagonal (E Σ Eᵀ)_aa, ``einsum("kai,kai->ka", E Σ, E)``. (Until this
    session the numpy code summed ``"kai,kaj->ka"``, the row sums of E Σ, twice Var(x + δ)
    plus cross terms for a drifting source: found by the trk helper, docs/notes/trk.md.)
    Returns (3, K−1, S, 3): A, B, C; zero for sources not `present`.
    """
    m = cov_next.shape[0]
    n_src = drift_col.shape[0]
    out = np.zeros((3, m, n_src, 3))
    for s in range(n_src):
        if not present[s]:
            continue
        dc = drift_col[s]
        for k in range(m):
            for a in range(3):
                d = dc + a
                out[0, k, s, a] = _variance_diagonal(cov[k], a, d, dc)
                out[1, k, s, a] = _variance_diagonal(cov[k + 1], a, d, dc)
                out[2, k, s, a] = _variance_diagonal(cov_next[k], a, d, dc)
    return out


@njit(cache=True)
def quat_norms(q):
    """‖q_i‖ (N,) of quaternions (N, 4): √(((x² + y²) + z²) + w²), numpy's
    ``np.linalg.norm(q, axis=1)`` operation for operation (bit-identical)."""
    n = q.shape[0]
    out = np.empty(n)
    for i in range(n):
        acc = q[i, 0] * q[i, 0]
        acc = acc + q[i, 1] * q[i, 1]
        acc = acc + q[i, 2] * q[i, 2]
        acc = acc + q[i, 3] * q[i, 3]
        out[i] = np.sqrt(acc)
    return out


@njit(cache=True)
def gyro_segments(tau, g):
    """The gyro segments of `_track._gyro_segments`: the node times and the gyro times
    strictly inside (τ₀, τ_last), merged without duplicates (``np.union1d``), as segment
    starts (S,) and lengths (S,) (``np.diff``), the gyro sample held at each start
    (int32, ``searchsorted(g, start, "right") − 1`` clipped to [0, G − 1]) and the node interval
    of each start (``searchsorted(tau, start, "right") − 1`` clipped to [0, K − 2]). One
    merge pass over the two sorted arrays instead of a sort and two binary searches.
    """
    K, G = tau.size, g.size
    lo, hi = tau[0], tau[K - 1]
    bp = np.empty(K + G)
    n, i, p = 0, 0, 0
    while p < G and not g[p] > lo:
        p += 1
    while i < K or (p < G and g[p] < hi):
        inside = p < G and g[p] < hi
        if inside and (i >= K or g[p] < tau[i]):
            x = g[p]
            p += 1
        else:
            x = tau[i]
            i += 1
            if inside and g[p] == x:
                p += 1
        bp[n] = x
        n += 1
    m = n - 1
    start = bp[:m].copy()
    length = np.empty(m)
    held = np.empty(m, dtype=np.int32)
    interval = np.empty(m, dtype=np.int32)
    c_g, c_t = 0, 0  # samples / nodes ≤ the current start
    for s in range(m):
        x = bp[s]
        length[s] = bp[s + 1] - x
        while c_g < G and g[c_g] <= x:
            c_g += 1
        while c_t < K and tau[c_t] <= x:
            c_t += 1
        held[s] = min(max(c_g - 1, 0), G - 1)
        interval[s] = min(max(c_t - 1, 0), K - 2)
    return start, length, held, interval


@njit(cache=True)
def interval_jacobians(quat, dR, dt, small_log, small_angle):
    """`_Problem.assemble`'s per-interval matrices in one loop: Mᵀ_k = R(q_{k+1})ᵀ (K−1, 3, 3)
    of the node attitudes `quat` (K, 4), and J_b,k = −Δ_k J_r(log ΔR_k) (K−1, 3, 3) of the
    preintegrated products `dR` (K−1, 4) over the node spacings `dt` (K−1,). The same
    formulas as `_quat_matrix`, `fusion._quat.qlog` (`small_log`: its QLOG_SMALL) and
    `right_jacobian` (`small_angle`: its series switch), to rounding
    (``tests/test_track_kernels.py``)."""
    m = dR.shape[0]
    mt = np.empty((m, 3, 3))
    jb = np.empty((m, 3, 3))
    for k in range(m):
        x, y, z, w = quat[k + 1, 0], quat[k + 1, 1], quat[k + 1, 2], quat[k + 1, 3]
        # R(q)ᵀ: the transpose of `_quat_matrix`'s rows
        mt[k, 0, 0] = 1 - 2 * (y * y + z * z)
        mt[k, 1, 0] = 2 * (x * y - z * w)
        mt[k, 2, 0] = 2 * (x * z + y * w)
        mt[k, 0, 1] = 2 * (x * y + z * w)
        mt[k, 1, 1] = 1 - 2 * (x * x + z * z)
        mt[k, 2, 1] = 2 * (y * z - x * w)
        mt[k, 0, 2] = 2 * (x * z - y * w)
        mt[k, 1, 2] = 2 * (y * z + x * w)
        mt[k, 2, 2] = 1 - 2 * (x * x + y * y)
        qx, qy, qz, qw = dR[k, 0], dR[k, 1], dR[k, 2], dR[k, 3]
        if qw < 0.0:
            qx, qy, qz, qw = -qx, -qy, -qz, -qw
        sn = np.sqrt(qx * qx + qy * qy + qz * qz)
        ratio = 2.0 / qw if sn <= small_log else 2.0 * np.arctan2(sn, qw) / sn
        px, py, pz = ratio * qx, ratio * qy, ratio * qz
        theta2 = px * px + py * py + pz * pz
        theta = np.sqrt(theta2)
        if theta < small_angle:
            a = 0.5 - theta2 / 24.0
            b = 1.0 / 6.0 - theta2 / 120.0
        else:
            a = (1.0 - np.cos(theta)) / theta**2
            b = (theta - np.sin(theta)) / theta**3
        # J_r = I − a φ^ + b φ^²; φ^² = φφᵀ − θ² I
        h = ((0.0, -pz, py), (pz, 0.0, -px), (-py, px, 0.0))
        for i in range(3):
            for j in range(3):
                hh = h[i][0] * h[0][j] + h[i][1] * h[1][j] + h[i][2] * h[2][j]
                eye = 1.0 if i == j else 0.0
                jb[k, i, j] = -dt[k] * (eye - a * h[i][j] + b * hh)
    return mt, jb


@njit(cache=True)
def segment_noise(g, held, length, interval, typical, n_intervals, scale):
    """Σ over each interval's segments of length · hold (``np.bincount`` in segment order),
    the hold of a segment being the gap after its gyro sample (`typical` after the last),
    times ``scale[j]`` of its sample j where `scale` (G,) is given (empty: 1)."""
    out = np.zeros(n_intervals)
    last = g.size - 1
    scaled = scale.size > 0
    for s in range(held.size):
        j = held[s]
        h = g[j + 1] - g[j] if j < last else typical
        if scaled:
            out[interval[s]] += length[s] * h * scale[j]
        else:
            out[interval[s]] += length[s] * h
    return out


@njit(cache=True)
def locate_samples(t, seg_start, seg_interval, tau, noise_var, white_var, source):
    """Per orientation sample: its gyro segment (``searchsorted(seg_start, t, "right") − 1``
    clipped), node interval k, fraction w = (t − τ_k)/(τ_{k+1} − τ_k), time into the
    segment and variance noise_var[k]·w·(1 − w) + σ²_source — `_track.solve_track`'s numpy
    expressions operation for operation (bit-identical); `t` sorted."""
    n, S = t.size, seg_start.size
    seg = np.empty(n, dtype=np.int32)
    interval = np.empty(n, dtype=np.int32)
    frac = np.empty(n)
    into = np.empty(n)
    var = np.empty(n)
    c = 0  # segment starts ≤ t[i]
    for i in range(n):
        x = t[i]
        while c < S and seg_start[c] <= x:
            c += 1
        s = min(max(c - 1, 0), S - 1)
        k = seg_interval[s]
        w = (x - tau[k]) / (tau[k + 1] - tau[k])
        seg[i] = s
        interval[i] = k
        frac[i] = w
        into[i] = x - seg_start[s]
        v = noise_var[k] * w
        v = v * (1.0 - w)
        var[i] = v + white_var[source[i]]
    return seg, interval, frac, into, var


@njit(cache=True)
def node_interpolate(t, tau, values):
    """values[k]·(1 − w) + values[k+1]·w (M, C) at times `t` (M,) inside [τ₀, τ_last]:
    k = ``searchsorted(tau, t, "right") − 1`` clipped to [0, K − 2], w = (t − τ_k) /
    (τ_{k+1} − τ_k) — `_track.TrackSolution`'s numpy expressions operation for operation
    (bit-identical), without their (M, C) temporaries."""
    m, c = t.size, values.shape[1]
    K = tau.size
    out = np.empty((m, c))
    for i in range(m):
        x = t[i]
        lo, hi = 0, K
        while lo < hi:
            mid = (lo + hi) // 2
            if tau[mid] <= x:
                lo = mid + 1
            else:
                hi = mid
        k = min(max(lo - 1, 0), K - 2)
        w = (x - tau[k]) / (tau[k + 1] - tau[k])
        u = 1 - w
        for a in range(c):
            out[i, a] = values[k, a] * u + values[k + 1, a] * w
    return out


@njit(cache=True)
def band_counts(x, slot, s, lo, hi):
    """Of the x with ``slot == s``: how many are < lo, how many lie in [lo, hi] and how
    many are NaN (scalar accumulators, branch-free: the comparisons are coin flips near a
    median), and the values in the band; for an exact order statistic by selecting in the
    band only (`_track._source_medians`)."""
    below, inside, nan = 0, 0, 0
    for i in range(x.size):
        v = x[i]
        mine = slot[i] == s
        a = v < lo
        below += mine and a
        inside += mine and (v <= hi) and not a
        nan += mine and v != v
    band = np.empty(inside)
    n = 0
    for i in range(x.size):
        v = x[i]
        if slot[i] == s and v >= lo and v <= hi:
            band[n] = v
            n += 1
    return below, inside, nan, band


@njit(cache=True)
def segment_index(t, seg_start):
    """``searchsorted(seg_start, t, "right") − 1`` clipped to [0, S − 1] (N,) int32, `t`
    sorted (one merge pass)."""
    n, m = t.size, seg_start.size
    out = np.empty(n, dtype=np.int32)
    c = 0
    for i in range(n):
        while c < m and seg_start[c] <= t[i]:
            c += 1
        out[i] = min(max(c - 1, 0), m - 1)
    return out


@njit(cache=True)
def interval_products(rates, held, start, end, interval, bias_int, n_intervals):
    """ΔR per interval (K-1, 4): `preintegrate`'s products with the same operations in the
    same order (bit-identical), from the gyro samples (`rates` (G, 3), the sample `held` at
    each segment start) and the segment starts (length ``start[j + 1] − start[j]``, `end`
    after the last, as `segment_products`), without the (S, 4) partial products."""
    m = held.shape[0]
    dR = np.empty((n_intervals, 4))
    qx, qy, qz, qw = 0.0, 0.0, 0.0, 1.0
    prev = -1
    for i in range(m):
        k = interval[i]
        if k != prev:
            if prev >= 0:
                dR[prev, 0], dR[prev, 1], dR[prev, 2], dR[prev, 3] = qx, qy, qz, qw
            qx, qy, qz, qw = 0.0, 0.0, 0.0, 1.0
            prev = k
        h = (start[i + 1] if i + 1 < m else end) - start[i]
        g = held[i]
        ex, ey, ez, ew = _qe(
            (rates[g, 0] - bias_int[k, 0]) * h,
            (rates[g, 1] - bias_int[k, 1]) * h,
            (rates[g, 2] - bias_int[k, 2]) * h,
        )
        qx, qy, qz, qw = _qm(qx, qy, qz, qw, ex, ey, ez, ew)
    if prev >= 0:
        dR[prev, 0], dR[prev, 1], dR[prev, 2], dR[prev, 3] = qx, qy, qz, qw
    return dR


@njit(cache=True)
def gate_mask(d2, slot, threshold):
    """``d2 <= threshold[slot]`` (N,) bool, without the (N,) gathered thresholds."""
    out = np.empty(d2.size, dtype=np.bool_)
    for i in range(d2.size):
        out[i] = d2[i] <= threshold[slot[i]]
    return out


@njit(cache=True)
def quat_chain(start, increments, reset):
    """Running products q ← q ⊗ incᵢ (scalar-last), restarting at `start[j]` where reset ≥ 0.

    Parameters
    ----------
    start : (J, 4) quaternions to restart from.
    increments : (M, 4).
    reset : (M,) int, index into `start` to restart from *before* step i, or -1.

    Returns
    -------
    (M, 4) the product *before* each increment is applied, and (M, 4) after.
    """
    m = increments.shape[0]
    before = np.empty((m, 4))
    after = np.empty((m, 4))
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for i in range(m):
        if reset[i] >= 0:
            q = start[reset[i]].copy()
        before[i] = q
        px, py, pz, pw = q[0], q[1], q[2], q[3]
        qx, qy, qz, qw = increments[i, 0], increments[i, 1], increments[i, 2], increments[i, 3]
        q = np.array(
            [
                pw * qx + px * qw + py * qz - pz * qy,
                pw * qy - px * qz + py * qw + pz * qx,
                pw * qz + px * qy - py * qx + pz * qw,
                pw * qw - px * qx - py * qy - pz * qz,
            ]
        )
        after[i] = q
    return before, after


@njit(cache=True, inline="always")
def _qm(ax, ay, az, aw, bx, by, bz, bw):
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


@njit(cache=True, inline="always")
def _qe(vx, vy, vz):
    """Quaternion of the rotation vector v."""
    a2 = vx * vx + vy * vy + vz * vz
    if a2 < SERIES_ANGLE**2:
        # sin(a/2)/a and cos(a/2) to a⁴; the next terms are < 4e-13 at SERIES_ANGLE. Horner
        # with reciprocal constants: no division (a division costs ~10 multiplications)
        k = 0.5 + a2 * (-_INV_48 + a2 * _INV_3840)
        c = 1.0 + a2 * (-0.125 + a2 * _INV_384)
    else:
        a = np.sqrt(a2)
        k = np.sin(0.5 * a) / a
        c = np.cos(0.5 * a)
    return k * vx, k * vy, k * vz, c


@njit(cache=True, inline="always")
def _ql(x, y, z, w):
    """Rotation vector of a unit quaternion, angle in [0, π]."""
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s2 = x * x + y * y + z * z
    if s2 < (SERIES_ANGLE * w) ** 2:
        # 2 atan(u)/s with u = s/w: (2/w)(1 − u²/3 + u⁴/5 − u⁶/7); next term u⁸/9 < 5e-12.
        # One division (1/w), the rest Horner with reciprocal constants.
        iw = 1.0 / w
        u2 = s2 * (iw * iw)
        r = (2.0 * iw) * (1.0 + u2 * (-_INV_3 + u2 * (_INV_5 - u2 * _INV_7)))
    else:
        s = np.sqrt(s2)
        r = 2.0 * np.arctan2(s, w) / s
    return r * x, r * y, r * z


@njit(cache=True)
def preintegrate(rate, length, interval, bias_int, n_intervals):
    """Bias-corrected gyro products per interval (segments sorted by time, held rates).

    Returns the product *before* each segment (S, 4), restarting at identity at each
    interval's first segment, and ΔR per interval (K-1, 4).
    """
    m = rate.shape[0]
    before = np.empty((m, 4))
    dR = np.empty((n_intervals, 4))
    qx, qy, qz, qw = 0.0, 0.0, 0.0, 1.0
    prev = -1
    for i in range(m):
        k = interval[i]
        if k != prev:
            if prev >= 0:
                dR[prev, 0], dR[prev, 1], dR[prev, 2], dR[prev, 3] = qx, qy, qz, qw
            qx, qy, qz, qw = 0.0, 0.0, 0.0, 1.0
            prev = k
        before[i, 0], before[i, 1], before[i, 2], before[i, 3] = qx, qy, qz, qw
        h = length[i]
        ex, ey, ez, ew = _qe(
            (rate[i, 0] - bias_int[k, 0]) * h,
            (rate[i, 1] - bias_int[k, 1]) * h,
            (rate[i, 2] - bias_int[k, 2]) * h,
        )
        qx, qy, qz, qw = _qm(qx, qy, qz, qw, ex, ey, ez, ew)
    if prev >= 0:
        dR[prev, 0], dR[prev, 1], dR[prev, 2], dR[prev, 3] = qx, qy, qz, qw
    return before, dR


@njit(cache=True, inline="always")
def _held_sample(times, x):
    """Index of the gyro sample held at time x: searchsorted(times, x, "right") − 1, ≥ 0."""
    lo, hi = 0, times.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if times[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return max(lo - 1, 0)


@njit(cache=True)
def segment_products(times, rates, start, end, first, interval, bias_int, seg):
    """`preintegrate`'s product *before* segment ``seg[i]``, recomputed (M, 4).

    The same operations in the same order as `preintegrate` (identical numbers), over the
    segments ``first[interval[i]] … seg[i] − 1`` only, so the solution need not keep the
    (S, 4) array: segment lengths are ``start[j + 1] − start[j]`` (``end`` after the last),
    exactly `_track._gyro_segments`'s ``np.diff``, and a segment's rate is that of the gyro
    sample (`times`, `rates`) held at its start, as there.
    """
    n = seg.shape[0]
    m = start.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        s = seg[i]
        k = interval[i]
        qx, qy, qz, qw = 0.0, 0.0, 0.0, 1.0
        for j in range(first[k], s):
            h = (start[j + 1] if j + 1 < m else end) - start[j]
            g = _held_sample(times, start[j])
            ex, ey, ez, ew = _qe(
                (rates[g, 0] - bias_int[k, 0]) * h,
                (rates[g, 1] - bias_int[k, 1]) * h,
                (rates[g, 2] - bias_int[k, 2]) * h,
            )
            qx, qy, qz, qw = _qm(qx, qy, qz, qw, ex, ey, ez, ew)
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = qx, qy, qz, qw
    return out


@njit(cache=True, inline="always")
def _residual(
    bx, by, bz, bw, rx, ry, rz, k, h, w, i, node_q, bias_int, gyro_res, offset, heading_ref,
    meas, d,
):  # fmt: skip
    """Sample i's residual e_i (3 floats), see `orientation_residuals`: (bx, by, bz, bw) the
    partial product before its segment, (rx, ry, rz) the gyro rate held there, k its node
    interval, h the time into the segment, w its fraction of the interval, d its offset
    row."""
    ex, ey, ez, ew = _qe(
        (rx - bias_int[k, 0]) * h, (ry - bias_int[k, 1]) * h, (rz - bias_int[k, 2]) * h
    )
    px, py, pz, pw = _qm(bx, by, bz, bw, ex, ey, ez, ew)
    px, py, pz, pw = _qm(node_q[k, 0], node_q[k, 1], node_q[k, 2], node_q[k, 3], px, py, pz, pw)
    cx, cy, cz, cw = _qe(w * gyro_res[k, 0], w * gyro_res[k, 1], w * gyro_res[k, 2])
    px, py, pz, pw = _qm(px, py, pz, pw, cx, cy, cz, cw)
    # R_meas R̂ᵀ
    mx, my, mz, mw = _qm(meas[i, 0], meas[i, 1], meas[i, 2], meas[i, 3], -px, -py, -pz, pw)
    psi = heading_ref[d]
    if psi != 0.0:
        hz, hw = -np.sin(0.5 * psi), np.cos(0.5 * psi)
        mx, my, mz, mw = _qm(0.0, 0.0, hz, hw, mx, my, mz, mw)
    if d < offset.shape[0] - 1:  # the last row (absolute sources) is zero: no offset
        ox = (1.0 - w) * offset[d, k, 0] + w * offset[d, k + 1, 0]
        oy = (1.0 - w) * offset[d, k, 1] + w * offset[d, k + 1, 1]
        oz = (1.0 - w) * offset[d, k, 2] + w * offset[d, k + 1, 2]
        if ox != 0.0 or oy != 0.0 or oz != 0.0:
            dx, dy, dz, dw = _qe(-ox, -oy, -oz)
            mx, my, mz, mw = _qm(dx, dy, dz, dw, mx, my, mz, mw)
    return _ql(mx, my, mz, mw)


@njit(cache=True, inline="always")
def _located(i, t, seg, start, seg_interval, tau):
    """Sample i's segment s, node interval k, fraction w of the interval and time h into
    the segment: `locate_samples`' expressions."""
    s = seg[i]
    k = seg_interval[s]
    x = t[i]
    w = (x - tau[k]) / (tau[k + 1] - tau[k])
    return s, k, w, x - start[s]


@njit(cache=True, inline="always")
def _variance(k, w, noise_var, white_var):
    """noise_var[k]·w·(1 − w) + σ²: `locate_samples`' expression."""
    v = noise_var[k] * w
    v = v * (1.0 - w)
    return v + white_var


@njit(cache=True)
def _residual_pass(
    node_q, rates, held, start, end, seg_interval, bias_int, gyro_res, offset, heading_ref,
    meas, t, seg, tau, drift_of, source, noise_var, white_var, da, db, dc, with_d2,
):  # fmt: skip
    n = meas.shape[0]
    e = np.empty((n, 3))
    d2 = np.empty(n if with_d2 else 0)
    # the partial product before segment `cs`, built as `preintegrate` builds it (the same
    # operations in the same order: bit-identical) while walking the segments in time order
    cs = 0
    bx, by, bz, bw = 0.0, 0.0, 0.0, 1.0
    for i in range(n):
        s, k, w, h = _located(i, t, seg, start, seg_interval, tau)
        while cs < s:
            k0 = seg_interval[cs]
            if seg_interval[cs + 1] != k0:
                bx, by, bz, bw = 0.0, 0.0, 0.0, 1.0
            else:
                g0 = held[cs]
                h0 = start[cs + 1] - start[cs]
                ex, ey, ez, ew = _qe(
                    (rates[g0, 0] - bias_int[k0, 0]) * h0,
                    (rates[g0, 1] - bias_int[k0, 1]) * h0,
                    (rates[g0, 2] - bias_int[k0, 2]) * h0,
                )
                bx, by, bz, bw = _qm(bx, by, bz, bw, ex, ey, ez, ew)
            cs += 1
        g = held[s]
        src = source[i]
        ex, ey, ez = _residual(
            bx, by, bz, bw, rates[g, 0], rates[g, 1], rates[g, 2], k, h, w, i, node_q,
            bias_int, gyro_res, offset, heading_ref, meas, drift_of[src],
        )  # fmt: skip
        e[i, 0], e[i, 1], e[i, 2] = ex, ey, ez
        if with_d2:
            var = _variance(k, w, noise_var, white_var[src])
            d2[i] = _normalised(ex, ey, ez, var, w, k, src, da, db, dc)
    return e, d2


@njit(cache=True)
def orientation_residuals(
    node_q, rates, held, start, end, seg_interval, bias_int, gyro_res, offset, heading_ref,
    meas, t, seg, tau, drift_of, source,
):  # fmt: skip
    """e_i = log(exp(−δ̂(t_i)) Rz(−ψ_d) R_meas,i R̂(t_i)ᵀ) (N, 3).

    R̂(t_i) = R̂_k ⊗ P(t_i) ⊗ exp(w_i r_k), P(t_i) the partial gyro product from τ_k to t_i
    (recomputed while walking the segments in time order: `t` sorted; the gyro rate of a
    segment is ``rates[held[s]]``, its length ``start[s + 1] − start[s]``); ψ_d the drifting
    source's heading reference (`heading_ref`, 0 for absolute sources), d =
    ``drift_of[source[i]]``. See `_track._Problem.reference`.
    """
    e, _ = _residual_pass(
        node_q, rates, held, start, end, seg_interval, bias_int, gyro_res, offset,
        heading_ref, meas, t, seg, tau, drift_of, source, tau, tau,
        np.zeros((1, 1, 1)), np.zeros((1, 1, 1)), np.zeros((1, 1, 1)), False,
    )  # fmt: skip
    return e


@njit(cache=True)
def orientation_residuals_normalised(
    node_q, rates, held, start, end, seg_interval, bias_int, gyro_res, offset, heading_ref,
    meas, t, seg, tau, drift_of, source, noise_var, white_var, da, db, dc,
):  # fmt: skip
    """`orientation_residuals` and `normalised_squared` of them in one pass: (N, 3), (N,),
    each the same operations as the two kernels (bit-identical)."""
    return _residual_pass(
        node_q, rates, held, start, end, seg_interval, bias_int, gyro_res, offset,
        heading_ref, meas, t, seg, tau, drift_of, source, noise_var, white_var, da, db, dc,
        True,
    )  # fmt: skip


@njit(cache=True, inline="always")
def _normalised(ex, ey, ez, var, w, k, j, da, db, dc):
    """Σ_a e_a² / (σ² + (1−w)² A_a + w² B_a + 2w(1−w) C_a) of one sample."""
    u = 1.0 - w
    acc = 0.0
    for a in range(3):
        ea = ex if a == 0 else (ey if a == 1 else ez)
        p = var + u * u * da[k, j, a] + w * w * db[k, j, a] + 2.0 * u * w * dc[k, j, a]
        acc += ea * ea / p
    return acc


@njit(cache=True)
def accumulate(
    e, weight, t, seg, start, seg_interval, tau, noise_var, white_var, slot, n_intervals
):
    """Per (interval, slot) sums Σc(1−w)², Σc w(1−w), Σc w² (m, S, 3) and Σc(1−w)e, Σc w e,
    c = weight / σ², σ² and w as `locate_samples` computes them; `weight` (N,) float, or
    uint8 for 0/1 weights (1/σ² and 0/σ²: the same numbers as with their float array)."""
    n_slots = white_var.size
    s = np.zeros((n_intervals, n_slots, 3))
    v0 = np.zeros((n_intervals, n_slots, 3))
    v1 = np.zeros((n_intervals, n_slots, 3))
    for i in range(e.shape[0]):
        _, k, w, _ = _located(i, t, seg, start, seg_interval, tau)
        j = slot[i]
        ci = weight[i] / _variance(k, w, noise_var, white_var[j])
        u = 1.0 - w
        s[k, j, 0] += ci * u * u
        s[k, j, 1] += ci * u * w
        s[k, j, 2] += ci * w * w
        for a in range(3):
            v0[k, j, a] += ci * u * e[i, a]
            v1[k, j, a] += ci * w * e[i, a]
    return s, v0, v1


@njit(cache=True)
def normalised_squared(e, t, seg, start, seg_interval, tau, noise_var, white_var, slot, da, db, dc):
    """d²_i = Σ_a e_a² / (σ_i² + (1−w)² A_a + w² B_a + 2w(1−w) C_a), per-axis predicted var."""
    n = e.shape[0]
    out = np.empty(n)
    for i in range(n):
        _, k, w, _ = _located(i, t, seg, start, seg_interval, tau)
        j = slot[i]
        var = _variance(k, w, noise_var, white_var[j])
        out[i] = _normalised(e[i, 0], e[i, 1], e[i, 2], var, w, k, j, da, db, dc)
    return out


@njit(cache=True)
def assemble_intervals(
    n, upto, mt, jb, gyro_res, gyro_info, bias_diff, bias_info,
    off_coef, off_res, off_info, sums, v0, v1, source_drift,
):  # fmt: skip
    """Node-level normal equations of the interval factors (see `_track._Problem.assemble`).

    Per interval k (only k < `upto`), in the local layout [node k | node k+1] of 2n columns
    (node: x 0:3, b 3:6, δ_d 6+3d:9+3d):
    gyro r ≈ r0 + M(x_{k+1} − x_k) − ½J_b(db_k + db_{k+1}) with weight `gyro_info`;
    bias random walk; offset processes δ_{k+1,a} − c δ_{k,a}; orientation sums with
    E = [I, I] (x and the source's δ) or [I] for absolute sources (`source_drift` < 0).
    Returns diag (upto+1, n, n), upper (upto, n, n), grad (upto+1, n) — without priors.
    """
    m = upto
    n_drift = off_coef.shape[0]
    n_src = sums.shape[1]
    diag = np.zeros((m + 1, n, n))
    upper = np.zeros((m, n, n))
    grad = np.zeros((m + 1, n))
    h = np.zeros((2 * n, 2 * n))
    g = np.zeros(2 * n)
    jac = np.zeros((3, 2 * n))
    for k in range(m):
        h[:, :] = 0.0
        g[:] = 0.0
        # gyro
        jac[:, :] = 0.0
        for a in range(3):
            for b in range(3):
                jac[a, b] = -mt[k, a, b]
                jac[a, n + b] = mt[k, a, b]
                jac[a, 3 + b] = -0.5 * jb[k, a, b]
                jac[a, n + 3 + b] = -0.5 * jb[k, a, b]
        cols = (0, 1, 2, 3, 4, 5, n, n + 1, n + 2, n + 3, n + 4, n + 5)
        w = gyro_info[k]
        for ii in range(12):
            i = cols[ii]
            acc = 0.0
            for a in range(3):
                acc += jac[a, i] * gyro_res[k, a]
            g[i] += w * acc
            for jj in range(12):
                j = cols[jj]
                acc = 0.0
                for a in range(3):
                    acc += jac[a, i] * jac[a, j]
                h[i, j] += w * acc
        # bias random walk
        w = bias_info[k]
        for a in range(3):
            i0, i1 = 3 + a, n + 3 + a
            h[i0, i0] += w
            h[i1, i1] += w
            h[i0, i1] -= w
            h[i1, i0] -= w
            g[i0] -= w * bias_diff[k, a]
            g[i1] += w * bias_diff[k, a]
        # offset processes
        for d in range(n_drift):
            for a in range(3):
                i0, i1 = 6 + 3 * d + a, n + 6 + 3 * d + a
                c = off_coef[d, k, a]
                w = off_info[d, k, a]
                r = off_res[d, k, a]
                h[i0, i0] += c * c * w
                h[i1, i1] += w
                h[i0, i1] -= c * w
                h[i1, i0] -= c * w
                g[i0] -= c * r * w
                g[i1] += r * w
        # orientation samples: Hessian [[s00, s01], [s01, s11]] ⊗ EᵀE, gradient −[Eᵀv0, Eᵀv1]
        for s in range(n_src):
            d = source_drift[s]
            s00, s01, s11 = sums[k, s, 0], sums[k, s, 1], sums[k, s, 2]
            if s00 == 0.0 and s11 == 0.0:
                continue
            nb = 1 if d < 0 else 2
            for p in range(nb):
                for q in range(nb):
                    bp = 0 if p == 0 else 6 + 3 * d
                    bq = 0 if q == 0 else 6 + 3 * d
                    for a in range(3):
                        h[bp + a, bq + a] += s00
                        h[bp + a, n + bq + a] += s01
                        h[n + bp + a, bq + a] += s01
                        h[n + bp + a, n + bq + a] += s11
                for a in range(3):
                    g[bp + a] -= v0[k, s, a]
                    g[n + bp + a] -= v1[k, s, a]
        for i in range(n):
            grad[k, i] += g[i]
            grad[k + 1, i] += g[n + i]
            for j in range(n):
                diag[k, i, j] += h[i, j]
                diag[k + 1, i, j] += h[n + i, n + j]
                upper[k, i, j] = h[i, n + j]
    return diag, upper, grad
