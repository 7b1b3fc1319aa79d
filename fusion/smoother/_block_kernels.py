"""Compiled (numba) kernels of the block solve (`fusion.smoother._block`).

Per-sample kernels fuse a chain of numpy passes of `fit_blocks` over the chunk's orientation
or gyro entries into one loop without temporaries: the geodesic fit's passes, the Cayley-chart
coordinates of the samples with their distances to the geodesics, the gyro targets, the
orientation terms (through interval moments) and the gyro grams written straight into the two
split bands, the bias border, the gyro right-hand side, the gyro re-linearisation and the
residuals (the gated samples' on the manifold). Per-coefficient kernels: `factor_solve` runs
the λ copies' banded Cholesky factorisations and solves one copy at a time, LAPACK's
algorithms operation for operation (bit-identical factors here), and `knot_sigma` the
posterior σ at the knots. The λ search logic and the Schur border stay numpy in `_block`.

The numpy path of `fit_blocks` (``compiled=False``) is the oracle:
``tests/test_block_kernels.py`` asserts both paths agree (tolerances explained there);
``tests/test_block_solve_kernels.py`` checks the newer kernels one by one. Quaternions are
scalar last. Sums run over the entries in buffer order, as `np.bincount` does.
``cache=True``: machine code is cached on disk (see `fusion._kernels`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._kernels import qlog_components, qmul_components

__all__ = [
    "basis",
    "bias_border",
    "block_frames",
    "chart_and_distance",
    "chart_residual",
    "difference_band",
    "factor_solve",
    "first_minimum",
    "geodesic_passes",
    "gyro_correction",
    "gyro_rhs",
    "gyro_targets",
    "interval_bands",
    "interval_moments",
    "knot_sigma",
    "orientation_bands",
    "orientation_residual",
    "gated_residual",
]


@njit(cache=True)
def _conjugate_by(p, q):
    """p̄ ⊗ q ⊗ p of one quaternion q (4 components) by p (4,)."""
    x, y, z, w = qmul_components(-p[0], -p[1], -p[2], p[3], q[0], q[1], q[2], q[3])
    return qmul_components(x, y, z, w, p[0], p[1], p[2], p[3])


@njit(cache=True)
def chart_and_distance(t, quat, blk, t_ref, omega, p_quat, c_conj, entries, f, tan_half):
    """Frame coordinates f (N, 3) of samples `entries` in their block's Cayley chart, and
    the tangent of half their angle to the block's geodesic, `tan_half` (N,), in place.

    As `fit_blocks`: the sample in the block frame Pᵀ x P, relative to the geodesic
    γ'(t) = c' ⊗ (sin θ, 0, 0, cos θ) with θ = ω (t − t_ref)/2, Cayley coordinates 2 r_xyz/r_w
    of the relative quaternion r turned by R₁(θ)ᵀ. r is the conjugate by P of γ(t)⁻¹ x, so
    its angle is the sample's distance d to the geodesic, and tan(d/2) = |r_xyz| / |r_w|
    (∞ at r_w = 0, f then 0): the outlier gate compares it with tan(gate/2) instead of
    taking an arctangent per sample, and the chart comes from the same quaternion.
    """
    for e in entries:
        b = blk[e]
        th = 0.5 * (t[e] - t_ref[b]) * omega[b]
        s, c = math.sin(th), math.cos(th)
        gx, gy, gz, gw = qmul_components(
            c_conj[b, 0], c_conj[b, 1], c_conj[b, 2], c_conj[b, 3], s, 0.0, 0.0, c
        )
        dx, dy, dz, dw = _conjugate_by(p_quat[b], quat[e])
        x, y, z, w = qmul_components(-gx, -gy, -gz, gw, dx, dy, dz, dw)
        v = math.sqrt(x * x + y * y + z * z)
        if w == 0.0:
            tan_half[e] = math.inf
            f[e, 0] = f[e, 1] = f[e, 2] = 0.0
            continue
        tan_half[e] = v / abs(w)
        k = 2.0 / w  # the sign of w cancels in q_xyz / q_w
        vx, vy, vz = k * x, k * y, k * z
        f[e, 0] = vx
        f[e, 1] = c * vy - s * vz
        f[e, 2] = s * vy + c * vz


@njit(cache=True)
def block_frames(centre, rate):
    """Per block of a chunk: the parallel frame P (B, 3, 3) of its geodesic's rate (e₁ at
    ω = 0), P as a unit quaternion (B, 4), ω = |rate| (B,) and c' = P̄ ⊗ centre ⊗ P (B, 4):
    `_block._block_frames`'s numpy passes (`fusion._geodesic.parallel_frames`, scipy's
    `Rotation.from_matrix`, two `qmul`) in one loop over the blocks. The same formulas:
    the frame equals numpy's to rounding, the quaternion scipy's (the first largest of the
    diagonal and the trace picks the formula, as there) to rounding."""
    nb = rate.shape[0]
    frames = np.empty((nb, 3, 3))
    p_quat = np.empty((nb, 4))
    omega = np.empty(nb)
    c_conj = np.empty((nb, 4))
    for b in range(nb):
        ax, ay, az = rate[b, 0], rate[b, 1], rate[b, 2]
        om = math.sqrt(ax * ax + ay * ay + az * az)
        omega[b] = om
        if not om > 0.0:
            ax, ay, az = 1.0, 0.0, 0.0
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        nx, ny, nz = ax / norm, ay / norm, az / norm
        # helper axis: the coordinate axis of the smallest |n_i| (the first on ties)
        m = 0
        if abs(ny) < abs(nx):
            m = 1
        if abs(nz) < (abs(nx) if m == 0 else abs(ny)):
            m = 2
        hx, hy, hz = (1.0 if m == 0 else 0.0), (1.0 if m == 1 else 0.0), (1.0 if m == 2 else 0.0)
        ex, ey, ez = ny * hz - nz * hy, nz * hx - nx * hz, nx * hy - ny * hx
        norm = math.sqrt(ex * ex + ey * ey + ez * ez)
        ex, ey, ez = ex / norm, ey / norm, ez / norm
        fx, fy, fz = ny * ez - nz * ey, nz * ex - nx * ez, nx * ey - ny * ex
        f = frames[b]
        f[0, 0], f[1, 0], f[2, 0] = nx, ny, nz
        f[0, 1], f[1, 1], f[2, 1] = ex, ey, ez
        f[0, 2], f[1, 2], f[2, 2] = fx, fy, fz
        trace = f[0, 0] + f[1, 1] + f[2, 2]
        # scipy's choice: the first largest of (P₀₀, P₁₁, P₂₂, trace)
        choice = 0
        best = f[0, 0]
        for i in range(1, 3):
            if f[i, i] > best:
                best = f[i, i]
                choice = i
        if trace > best:
            choice = 3
        q = p_quat[b]
        if choice == 3:
            q[0] = f[2, 1] - f[1, 2]
            q[1] = f[0, 2] - f[2, 0]
            q[2] = f[1, 0] - f[0, 1]
            q[3] = 1.0 + trace
        else:
            i = choice
            j = (i + 1) % 3
            k = (j + 1) % 3
            q[i] = 1.0 - trace + 2.0 * f[i, i]
            q[j] = f[j, i] + f[i, j]
            q[k] = f[k, i] + f[i, k]
            q[3] = f[k, j] - f[j, k]
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        for i in range(4):
            q[i] = q[i] / norm
        x, y, z, w = _conjugate_by(q, centre[b])
        c_conj[b, 0], c_conj[b, 1], c_conj[b, 2], c_conj[b, 3] = x, y, z, w
    return frames, p_quat, omega, c_conj


@njit(cache=True)
def gyro_targets(tg, rates, gblk, t_ref, omega, p_quat):
    """Gyro targets g = R₁(θ)ᵀ Pᵀ ω_meas − ω e₁ (G, 3) and cos θ, sin θ (G,) of the border,
    θ = ω (t − t_ref)/2 (`fit_blocks`'s `g_meas`, `cos_theta`, `sin_theta`)."""
    n = tg.size
    g = np.empty((n, 3))
    cs = np.empty(n)
    sn = np.empty(n)
    for j in range(n):
        b = gblk[j]
        ux, uy, uz, uw = -p_quat[b, 0], -p_quat[b, 1], -p_quat[b, 2], p_quat[b, 3]
        vx, vy, vz = rates[j, 0], rates[j, 1], rates[j, 2]
        # q̄ v q with q = P (u = −q_xyz): v + w t + u × t, t = 2 u × v
        tx = 2.0 * (uy * vz - uz * vy)
        ty = 2.0 * (uz * vx - ux * vz)
        tz = 2.0 * (ux * vy - uy * vx)
        wx = vx + uw * tx + (uy * tz - uz * ty)
        wy = vy + uw * ty + (uz * tx - ux * tz)
        wz = vz + uw * tz + (ux * ty - uy * tx)
        th = 0.5 * omega[b] * (tg[j] - t_ref[b])
        c, s = math.cos(th), math.sin(th)
        g[j, 0] = wx - omega[b]
        g[j, 1] = c * wy - s * wz
        g[j, 2] = s * wy + c * wz
        cs[j], sn[j] = c, s
    return g, cs, sn


@njit(cache=True)
def gyro_rhs(g, wd, wab, cb, wg, cs, sn, gblk, n, n_blocks, with_bias):
    """Gyro terms of the rhs (n,) and the bias rhs (B, 3) for targets g (G, 3), linear in g.

    Row (r, c): w (d_r g_c + a b_r τ_c), τ = (0, g₃, −g₂) (`wd` = w d, `wab` = w a b, (G, 4));
    bias row: w Mᵀ g, M = R₁(θ)ᵀ (`_block.fit_blocks`'s `gyro_rhs`).
    """
    rhs = np.zeros(n)
    rhs_bias = np.zeros((n_blocks, 3))
    for j in range(wg.size):
        g0, g1, g2 = g[j, 0], g[j, 1], g[j, 2]
        k0 = cb[j]
        for r in range(4):
            row = 3 * (k0 + r)
            d = wd[j, r]
            ab = wab[j, r]
            rhs[row] += d * g0
            rhs[row + 1] += d * g1 + ab * g2
            rhs[row + 2] += d * g2 - ab * g1
        if with_bias:
            b = gblk[j]
            c, s = cs[j], sn[j]
            rhs_bias[b, 0] += wg[j] * g0
            rhs_bias[b, 1] += wg[j] * (c * g1 + s * g2)
            rhs_bias[b, 2] += wg[j] * (c * g2 - s * g1)
    return rhs, rhs_bias


@njit(cache=True)
def _z_at(coef, k0, basis, i):
    """Σ_r basis[i, r] coef[k0 + r] (3 components)."""
    z0 = z1 = z2 = 0.0
    for r in range(4):
        br = basis[i, r]
        z0 += br * coef[k0 + r, 0]
        z1 += br * coef[k0 + r, 1]
        z2 += br * coef[k0 + r, 2]
    return z0, z1, z2


@njit(cache=True)
def gyro_correction(coef, entries, cb, basis, dbasis, a, omega, out):
    """out[j] = ω_exact − ω_lin of the current estimate at gyro entries j (frame coordinates),
    the closed form of `_block.fit_blocks`'s `gyro_correction` (O(|z|²), no trigonometry)."""
    for j in entries:
        p, q, r = _z_at(coef, cb[j], basis, j)
        w0, w1, w2 = _z_at(coef, cb[j], dbasis, j)
        aj = a[j]
        w1 += aj * r
        w2 -= aj * q
        zz = p * p + q * q + r * r
        inv_n = 1.0 / (1.0 + 0.25 * zz)
        om = omega[j] * inv_n
        # z × w₁
        c0 = q * w2 - r * w1
        c1 = r * w0 - p * w2
        c2 = p * w1 - q * w0
        h = 0.25 * zz
        out[j, 0] = -(0.5 * c0 + h * w0) * inv_n - 0.5 * om * (q * q + r * r)
        out[j, 1] = -(0.5 * c1 + h * w1) * inv_n + om * (0.5 * p * q + h * r)
        out[j, 2] = -(0.5 * c2 + h * w2) * inv_n + om * (0.5 * p * r - h * q)


@njit(cache=True)
def chart_residual(coef, entries, cb, basis, f, sigma):
    """|z(t_i) − f_i| / σ_i at `entries` (M,): the Cayley-chart residual of the IRLS weights."""
    out = np.empty(entries.size)
    for m in range(entries.size):
        i = entries[m]
        z0, z1, z2 = _z_at(coef, cb[i], basis, i)
        d0, d1, d2 = z0 - f[i, 0], z1 - f[i, 1], z2 - f[i, 2]
        out[m] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) / sigma[i]
    return out


@njit(cache=True)
def orientation_residual(coef, cb, basis, f, sigma):
    """d(x(t_i), sample_i)/σ_i (N,) via cay(z)⁻¹·cay(f) ∝ ((f − z)/2 − z × f/4, 1 + z·f/4)
    (`_block.fit_blocks`'s `orientation_residual`; gated samples are the caller's)."""
    n = sigma.size
    out = np.empty(n)
    for i in range(n):
        z0, z1, z2 = _z_at(coef, cb[i], basis, i)
        f0, f1, f2 = f[i, 0], f[i, 1], f[i, 2]
        v0 = 0.5 * (f0 - z0) - 0.25 * (z1 * f2 - z2 * f1)
        v1 = 0.5 * (f1 - z1) - 0.25 * (z2 * f0 - z0 * f2)
        v2 = 0.5 * (f2 - z2) - 0.25 * (z0 * f1 - z1 * f0)
        scalar = 1.0 + 0.25 * (z0 * f0 + z1 * f1 + z2 * f2)
        out[i] = 2.0 * math.atan2(math.sqrt(v0 * v0 + v1 * v1 + v2 * v2), abs(scalar)) / sigma[i]
    return out


@njit(cache=True)
def geodesic_passes(blk, quat, w, ws, s_mean, wsum, ss, centre, rate, passes, tolerance):
    """The Gauss–Newton passes of `_block._fit_geodesics` for every block, in place.

    Per pass and live block: φ_i = log(C⁻¹ x_i), weighted line φ ≈ c + s r (sums over the
    block's entries), C ← C·exp(c), until |c| < `tolerance` (the block is then frozen).
    `centre` (B, 4) and `rate` (B, 3) hold the start and receive the result.
    """
    n = centre.shape[0]
    live = np.ones(n, dtype=np.bool_)
    phi_sum = np.zeros((n, 3))
    r_sum = np.zeros((n, 3))
    for _ in range(passes):
        phi_sum[:] = 0.0
        r_sum[:] = 0.0
        for e in range(blk.size):
            b = blk[e]
            if not live[b]:
                continue
            x, y, z, wq = qmul_components(
                -centre[b, 0], -centre[b, 1], -centre[b, 2], centre[b, 3],
                quat[e, 0], quat[e, 1], quat[e, 2], quat[e, 3],
            )  # fmt: skip
            px, py, pz = qlog_components(x, y, z, wq)
            we, wse = w[e], ws[e]
            phi_sum[b, 0] += we * px
            phi_sum[b, 1] += we * py
            phi_sum[b, 2] += we * pz
            r_sum[b, 0] += wse * px
            r_sum[b, 1] += wse * py
            r_sum[b, 2] += wse * pz
        any_live = False
        for b in range(n):
            if not live[b]:
                continue
            c = np.empty(3)
            for k in range(3):
                r = r_sum[b, k] / ss[b] if ss[b] > 0 else 0.0
                c[k] = phi_sum[b, k] / wsum[b] - s_mean[b] * r
                rate[b, k] = r
            angle = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
            k = 0.5 if angle == 0.0 else math.sin(0.5 * angle) / angle
            mx, my, mz, mw = qmul_components(
                centre[b, 0], centre[b, 1], centre[b, 2], centre[b, 3],
                k * c[0], k * c[1], k * c[2], math.cos(0.5 * angle),
            )  # fmt: skip
            norm = math.sqrt(mx * mx + my * my + mz * mz + mw * mw)
            centre[b, 0], centre[b, 1] = mx / norm, my / norm
            centre[b, 2], centre[b, 3] = mz / norm, mw / norm
            if angle < tolerance:
                live[b] = False
            else:
                any_live = True
        if not any_live:
            break


@njit(cache=True)
def basis(u, b, d, dd):
    """Uniform cubic B-spline weights b, u-derivatives d and second u-derivatives dd (each
    (M, 4), filled) at u (M,): `_block._basis` in one pass, the same operations in the same
    order (bit-identical)."""
    for i in range(u.size):
        x = u[i]
        x2 = x * x
        x3 = x2 * x
        w = 1.0 - x
        b[i, 0] = w * w * w / 6
        b[i, 1] = (3 * x3 - 6 * x2 + 4) / 6
        b[i, 2] = (-3 * x3 + 3 * x2 + 3 * x + 1) / 6
        b[i, 3] = x3 / 6
        d[i, 0] = -w * w / 2
        d[i, 1] = (3 * x2 - 4 * x) / 2
        d[i, 2] = (-3 * x2 + 2 * x + 1) / 2
        d[i, 3] = x2 / 2
        dd[i, 0] = w
        dd[i, 1] = 3 * x - 2
        dd[i, 2] = 1 - 3 * x
        dd[i, 3] = x


@njit(cache=True)
def first_minimum(blk, key, n, out):
    """out[b] = the first entry (lowest index) of block b with the smallest `key`, −1 for a
    block without entries: ``np.lexsort((key, blk))``'s first entry per block (a stable
    sort), in one pass instead of a sort."""
    best = np.full(n, np.inf)
    out[:] = -1
    for i in range(blk.size):
        b = blk[i]
        if out[b] < 0 or key[i] < best[b]:
            best[b] = key[i]
            out[b] = i


@njit(cache=True)
def difference_band(out, n, bandwidth, cstart, n_rows, scale, loc, rr, qq):
    """Add Σ_j scale_b loc_p at band entries (row 3(j + rr_p) + c, col 3(j + qq_p) + c) of
    the flat upper band `out` ((bandwidth + 1)·n), rows j = cstart_b … cstart_b + n_rows_b − 1
    of every block b, for each component c: `_block._difference_band`'s bincount for one
    difference order, summing in its order (component, block, row, stencil entry)."""
    for c in range(3):
        for b in range(cstart.size):
            s = scale[b]
            for m in range(n_rows[b]):
                j = cstart[b] + m
                for p in range(loc.size):
                    row = 3 * (j + rr[p]) + c
                    col = 3 * (j + qq[p]) + c
                    out[(bandwidth + row - col) * n + col] += s * loc[p]


@njit(cache=True)
def interval_moments(gi, u, w, out):
    """out[gi_i, p] += w_i u_iᵖ for p = 0 … out.shape[1] − 1 (`_block._interval_grams`'s
    bincounts: the power w uᵖ built by the same repeated products, summed in entry order)."""
    deg = out.shape[1] - 1
    for i in range(w.size):
        k = gi[i]
        pw = w[i]
        x = u[i]
        for p in range(deg + 1):
            out[k, p] += pw
            if p < deg:
                pw = pw * x


@njit(cache=True)
def factor_solve(data, pen, lam, ridge, blk, rhs, skip):
    """Banded Cholesky, log-determinants and solves of S stacked copies of a chunk's system.

    Copy s of the symmetric band (upper storage (p + 1, n), ``[p + i − j, j] = A[i, j]``) is
    A_s = data + λ_{s,b} pen (b = `blk` of the column) plus `ridge` (S, B) on the diagonal —
    `_block.fit_blocks`'s stacked matrices, one copy at a time in one work array instead of
    S copies side by side, rounded as numpy rounds them (this function has no fused
    multiply-adds). The work array is column-major (``w[j, p + i − j] = A[i, j]``: a
    column's band is contiguous). Each copy is then factored A_s = UᵀU and the rhs (n, m)
    solved by `_factor_solve_copy`, bit-identical to LAPACK. Blocks with ``skip[s, b]`` are
    left out (their results are unused).

    Returns the status (the first column whose pivot is not positive, or −1), log|A_s| per
    block (S, B; 2 Σ log U_jj), the solutions (S, n, m) and the last copy's factor U in the
    upper storage of the input (p + 1, n).
    """
    p = data.shape[0] - 1
    n = data.shape[1]
    n_s = lam.shape[0]
    logdet = np.zeros((n_s, lam.shape[1]))
    x = np.zeros((n_s, n, rhs.shape[1]))
    w = np.zeros((n, p + 1))
    status = -1
    for s in range(n_s):
        for j in range(n):
            b = blk[j]
            if skip[s, b]:
                continue
            lj = lam[s, b]
            for d in range(p + 1):
                w[j, d] = data[d, j] + pen[d, j] * lj
            w[j, p] = w[j, p] + ridge[s, b]
        st = _factor_solve_copy(w, blk, skip[s], rhs, logdet[s], x[s])
        if status < 0:
            status = st
    u = np.zeros((p + 1, n))
    for j in range(n):
        for d in range(p + 1):
            u[d, j] = w[j, d]
    return status, logdet, x, u


@njit(cache=True, fastmath={"contract"})
def _factor_solve_copy(w, blk, skip, rhs, logdet, x):
    """Factor the column-major band w (n, p + 1) in place (``w[j, p + i − j] = U[i, j]`` of
    A = UᵀU), add 2 log U_jj to `logdet` (B,) per block and solve x (n, m) = A⁻¹ rhs, with
    LAPACK's own algorithms, operation for operation: ``dpbtf2`` (the unblocked
    right-looking factorisation ``dpbtrf`` runs at these bandwidths: pivot square root, row
    scaled by its reciprocal, rank-1 update of the trailing band) and ``dpbtrs`` (``dtbsv``:
    a dot product per row forward, an axpy per column back, divisions by the pivots). With
    ``contract`` (fused multiply-adds, as OpenBLAS's kernels use) the factors and solutions
    are bit-identical to `scipy.linalg.cholesky_banded` / `cho_solve_banded` here (tested to
    rounding) — which matters: the pop penalty's systems are so ill-conditioned that a
    left-looking order moves the coefficients by 1e-7 relative. The rank-1 update reads the
    pivot row from a contiguous copy (as OpenBLAS's ``dsyr`` copies a strided vector), so
    every inner loop runs over contiguous memory; its products are element-wise, so
    vectorising them changes no rounding. The blocks' systems decouple and entries coupling
    blocks are zero, so each block's numbers do not depend on its neighbours. Columns of
    blocks in `skip` are left alone. Returns the first column with a non-positive pivot, or
    −1.
    """
    n = w.shape[0]
    p = w.shape[1] - 1
    status = -1
    row = np.empty(p + 1)
    for j in range(n):
        b = blk[j]
        if skip[b]:
            continue
        ajj = w[j, p]
        if not ajj > 0.0:
            if status < 0:
                status = j
            ajj = math.nan
        ajj = math.sqrt(ajj)
        w[j, p] = ajj
        logdet[b] += 2.0 * math.log(ajj)
        kn = min(p, n - 1 - j)
        r = 1.0 / ajj
        for c in range(1, kn + 1):
            v = w[j + c, p - c] * r  # U[j, j + c]
            w[j + c, p - c] = v
            row[c] = v
        for c in range(1, kn + 1):
            temp = -row[c]
            if temp != 0.0:
                # A[j + q, j + c] −= U[j, j + q] U[j, j + c], q = 1 … c
                jc = j + c
                o = p - c
                for q in range(1, c + 1):
                    w[jc, o + q] = w[jc, o + q] + row[q] * temp
    for c in range(rhs.shape[1]):
        for j in range(n):
            if not skip[blk[j]]:
                x[j, c] = rhs[j, c]
        for i in range(n):  # Uᵀ y = r: a dot product per row
            if skip[blk[i]]:
                continue
            ln = min(i, p)
            if ln > 0:
                dot = 0.0
                for t in range(ln):
                    dot = dot + w[i, p - ln + t] * x[i - ln + t, c]
                x[i, c] -= dot
            x[i, c] /= w[i, p]
        for i in range(n - 1, -1, -1):  # U x = y: an axpy per column
            if skip[blk[i]]:
                continue
            x[i, c] /= w[i, p]
            ln = min(i, p)
            t0 = -x[i, c]
            for t in range(ln):
                k = i - ln + t
                x[k, c] = x[k, c] + t0 * w[i, p - ln + t]
    return status


@njit(cache=True, inline="always")
def _band_entry(z, p, i, j):
    """Z[i, j] of a symmetric matrix in upper band storage (p + 1, n), |i − j| ≤ p."""
    if i <= j:
        return z[p + i - j, j]
    return z[p + j - i, i]


@njit(cache=True)
def knot_sigma(
    z1, z23, n_int, cstart, h, start, t_ref, omega, frames, coef,
    with_schur, schur, ainv_1, ainv_23,
):  # fmt: skip
    """Posterior 1σ of the attitude (3) and ω (3) at every knot of the chunk, (Σ (K_b + 1), 6):
    `_block._knot_covariance` and `_block._knot_sigma_chunk` fused per knot.

    The covariance of (z, z′) at knot m of block b from the selected inverses `z1` (of z₁,
    upper band (BANDWIDTH_1 + 1, K)) and `z23` (of (z₂, z₃) interleaved), plus the bias's
    Schur term when `with_schur` (schur (B, 3, 3), A⁻¹E columns `ainv_1` (K,), `ainv_23`
    (2K, 2)); carried to the attitude and ω by the closed-form Jacobian of
    `_block._frame_jacobian` in the block's parallel frame, turned by diag(P, P).
    """
    p1 = z1.shape[0] - 1
    p23 = z23.shape[0] - 1
    nb = n_int.size
    total = 0
    for b in range(nb):
        total += n_int[b] + 1
    out = np.empty((total, 6))
    bv = np.empty(4)
    dv = np.empty(4)
    c0 = np.empty((4, 4))
    c23 = np.empty((8, 8))
    rows = np.empty(8, dtype=np.int64)
    cov = np.zeros((6, 6))
    jac = np.zeros((6, 6))
    r1 = np.zeros((3, 3))
    m3 = np.empty((3, 3))
    mr = np.empty((3, 3))
    dvm = np.empty((3, 3))
    jl = np.empty((3, 3))
    i23 = (1, 2, 4, 5)
    row = 0
    for b in range(nb):
        hb = h[b]
        om = omega[b]
        a = 0.5 * om
        if with_schur:
            s00 = schur[b, 0, 0]
            det = schur[b, 1, 1] * schur[b, 2, 2] - schur[b, 1, 2] * schur[b, 2, 1]
            si00 = schur[b, 2, 2] / det
            si01 = -schur[b, 1, 2] / det
            si10 = -schur[b, 2, 1] / det
            si11 = schur[b, 1, 1] / det
        for m in range(n_int[b] + 1):
            j = min(m, n_int[b] - 1)
            x = float(m - j)
            x2 = x * x
            x3 = x2 * x
            w = 1.0 - x
            bv[0] = w * w * w / 6
            bv[1] = (3 * x3 - 6 * x2 + 4) / 6
            bv[2] = (-3 * x3 + 3 * x2 + 3 * x + 1) / 6
            bv[3] = x3 / 6
            dv[0] = -w * w / 2 / hb
            dv[1] = (3 * x2 - 4 * x) / 2 / hb
            dv[2] = (-3 * x2 + 2 * x + 1) / 2 / hb
            dv[3] = x2 / 2 / hb
            g = cstart[b] + j
            for r in range(4):
                for q in range(4):
                    c0[r, q] = _band_entry(z1, p1, g + r, g + q)
                rows[2 * r] = 2 * (g + r)
                rows[2 * r + 1] = 2 * (g + r) + 1
            for r in range(8):
                for q in range(8):
                    c23[r, q] = _band_entry(z23, p23, rows[r], rows[q])
            if with_schur:
                for r in range(4):
                    for q in range(4):
                        c0[r, q] += ainv_1[g + r] * ainv_1[g + q] / s00
                for r in range(8):
                    e0, e1 = ainv_23[rows[r], 0], ainv_23[rows[r], 1]
                    f0 = e0 * si00 + e1 * si10
                    f1 = e0 * si01 + e1 * si11
                    for q in range(8):
                        c23[r, q] += f0 * ainv_23[rows[q], 0] + f1 * ainv_23[rows[q], 1]
            # covariance of (z₁, z₂, z₃, z₁′, z₂′, z₃′)
            yzz = yzd = ydd = 0.0
            for r in range(4):
                for q in range(4):
                    c = c0[r, q]
                    yzz += bv[r] * c * bv[q]
                    yzd += bv[r] * c * dv[q]
                    ydd += dv[r] * c * dv[q]
            cov[0, 0], cov[0, 3], cov[3, 0], cov[3, 3] = yzz, yzd, yzd, ydd
            for ca in range(2):
                for cb in range(2):
                    szz = szd = sdz = sdd = 0.0
                    for r in range(4):
                        for q in range(4):
                            c = c23[2 * r + ca, 2 * q + cb]
                            szz += bv[r] * c * bv[q]
                            szd += bv[r] * c * dv[q]
                            sdz += dv[r] * c * bv[q]
                            sdd += dv[r] * c * dv[q]
                    cov[i23[ca], i23[cb]] = szz
                    cov[i23[ca], i23[2 + cb]] = szd
                    cov[i23[2 + ca], i23[cb]] = sdz
                    cov[i23[2 + ca], i23[2 + cb]] = sdd
            # z, z′ at the knot
            z = np.zeros(3)
            zd = np.zeros(3)
            for r in range(4):
                for c in range(3):
                    z[c] += bv[r] * coef[g + r, c]
                    zd[c] += dv[r] * coef[g + r, c]
            t = start[b] + hb * m
            th = 0.5 * om * (t - t_ref[b])
            cs, sn = math.cos(th), math.sin(th)
            r1[0, 0] = 1.0
            r1[1, 1], r1[1, 2], r1[2, 1], r1[2, 2] = cs, sn, -sn, cs
            zw0 = zd[0]
            zw1 = zd[1] + a * z[2]
            zw2 = zd[2] - a * z[1]
            v0 = z[0]
            v1 = cs * z[1] + sn * z[2]
            v2 = -sn * z[1] + cs * z[2]
            w0 = zw0
            w1 = cs * zw1 + sn * zw2
            w2 = -sn * zw1 + cs * zw2
            nn = 1.0 + 0.25 * (v0 * v0 + v1 * v1 + v2 * v2)
            # m = (I − ½ hat v)/n
            m3[0, 0], m3[0, 1], m3[0, 2] = 1.0 / nn, 0.5 * v2 / nn, -0.5 * v1 / nn
            m3[1, 0], m3[1, 1], m3[1, 2] = -0.5 * v2 / nn, 1.0 / nn, 0.5 * v0 / nn
            m3[2, 0], m3[2, 1], m3[2, 2] = 0.5 * v1 / nn, -0.5 * v0 / nn, 1.0 / nn
            for r in range(3):
                for q in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += m3[r, k] * r1[k, q]
                    mr[r, q] = acc
            # carried = rate + (−v × rate + ½ v × (v × rate))/n, rate = (ω, 0, 0)
            vr0, vr1, vr2 = 0.0, v2 * om, -v1 * om
            x0 = v1 * vr2 - v2 * vr1
            x1 = v2 * vr0 - v0 * vr2
            x2_ = v0 * vr1 - v1 * vr0
            k0 = om + (-vr0 + 0.5 * x0) / nn
            k1 = (-vr1 + 0.5 * x1) / nn
            k2 = (-vr2 + 0.5 * x2_) / nn
            # u = v1 − ½ v × v1
            u0 = w0 - 0.5 * (v1 * w2 - v2 * w1)
            u1 = w1 - 0.5 * (v2 * w0 - v0 * w2)
            u2 = w2 - 0.5 * (v0 * w1 - v1 * w0)
            # dv = hat(carried) m + ½ hat(v′)/n − u vᵀ/(2n²)
            for q in range(3):
                dvm[0, q] = -k2 * m3[1, q] + k1 * m3[2, q]
                dvm[1, q] = k2 * m3[0, q] - k0 * m3[2, q]
                dvm[2, q] = -k1 * m3[0, q] + k0 * m3[1, q]
            hn = 0.5 / nn
            dvm[0, 1] -= hn * w2
            dvm[0, 2] += hn * w1
            dvm[1, 0] += hn * w2
            dvm[1, 2] -= hn * w0
            dvm[2, 0] -= hn * w1
            dvm[2, 1] += hn * w0
            u2n = 1.0 / (2.0 * nn * nn)
            vv = (v0, v1, v2)
            uu = (u0, u1, u2)
            for r in range(3):
                for q in range(3):
                    dvm[r, q] -= uu[r] * vv[q] * u2n
            # lower-left block: dv r1 − a (mr hat(e₁)); hat(e₁) columns: (0, e₃, −e₂)
            for r in range(3):
                for q in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += dvm[r, k] * r1[k, q]
                    jl[r, q] = acc
                jl[r, 1] -= a * mr[r, 2]
                jl[r, 2] += a * mr[r, 1]
            # J = diag(P, P) [[mr, 0], [jl, mr]]
            pb = frames[b]
            for r in range(3):
                for q in range(3):
                    s_mr = 0.0
                    s_jl = 0.0
                    for k in range(3):
                        s_mr += pb[r, k] * mr[k, q]
                        s_jl += pb[r, k] * jl[k, q]
                    jac[r, q] = s_mr
                    jac[r, 3 + q] = 0.0
                    jac[3 + r, q] = s_jl
                    jac[3 + r, 3 + q] = s_mr
            for r in range(6):
                var = 0.0
                for k in range(6):
                    acc = 0.0
                    for q in range(6):
                        acc += cov[k, q] * jac[r, q]
                    var += jac[r, k] * acc
                out[row, r] = math.sqrt(max(var, 0.0))
            row += 1
    return out


@njit(cache=True)
def bias_border(dbasis, basis, a, wg, cs, sn, cb, n):
    """The gyro bias border (n, 3) of `_block.fit_blocks`: row (r, c), column k,
    Σ_j w_j (∂r_j/∂coef_{r,c})ᵀ M_j with M = R₁(θ)ᵀ; per basis function the five non-zero
    (c, k) entries d w, p, q, −q, p (p = d w c + a b w s, q = a b w c − d w s). Each entry
    receives its terms in the bincount's order (entries, then basis functions): bit-identical.
    """
    out = np.zeros((n, 3))
    for j in range(wg.size):
        wc = wg[j] * cs[j]
        ws = wg[j] * sn[j]
        for r in range(4):
            d = dbasis[j, r]
            ab = a[j] * basis[j, r]
            pp = d * wc + ab * ws
            qq = ab * wc - d * ws
            row = 3 * (cb[j] + r)
            out[row, 0] += d * wg[j]
            out[row + 1, 1] += pp
            out[row + 1, 2] += qq
            out[row + 2, 1] += -qq
            out[row + 2, 2] += pp
    return out


@njit(cache=True)
def gated_residual(
    coef, entries, cb, basis, t, quat, blk, t_ref, omega, p_quat, c_conj, sigma, out
):
    """out[i] = d(x(t_i), sample_i)/σ_i at `entries` (the gated samples, whose chart value is
    unset): `_block.fit_blocks`'s general path, x = γ'(t)·cay(R₁(θ) z) with γ'(t) =
    c' ⊗ (sin θ, 0, 0, cos θ), θ = ω (t − t_ref)/2, against the sample in the block frame
    Pᵀ x P: 2 atan2(|q_xyz|, |q_w|) of x⁻¹ ⊗ sample."""
    for i in entries:
        b = blk[i]
        z0, z1, z2 = _z_at(coef, cb[i], basis, i)
        th = 0.5 * (t[i] - t_ref[b]) * omega[b]
        s, c = math.sin(th), math.cos(th)
        v0, v1, v2 = z0, c * z1 + s * z2, -s * z1 + c * z2  # R₁(θ) z (turns 2, 3 by −θ)
        k = 1.0 / math.sqrt(1.0 + 0.25 * (v0 * v0 + v1 * v1 + v2 * v2))
        gx, gy, gz, gw = qmul_components(
            c_conj[b, 0], c_conj[b, 1], c_conj[b, 2], c_conj[b, 3], s, 0.0, 0.0, c
        )
        xx, xy, xz, xw = qmul_components(
            gx, gy, gz, gw, 0.5 * v0 * k, 0.5 * v1 * k, 0.5 * v2 * k, k
        )
        dx, dy, dz, dw = _conjugate_by(p_quat[b], quat[i])
        rx, ry, rz, rw = qmul_components(-xx, -xy, -xz, xw, dx, dy, dz, dw)
        out[i] = 2.0 * math.atan2(math.sqrt(rx * rx + ry * ry + rz * rz), abs(rw)) / sigma[i]


@njit(cache=True)
def interval_bands(band_1, band_23, bw_1, bw_23, int_base, grams, comps):
    """Add interval grams to the split upper bands in place: item m adds grams[m, k, 4r + q]
    at (row 3(base_k + r) + c_r, column 3(base_k + q) + c_q), (c_r, c_q) = comps[m], for the
    upper entries (3r + c_r ≤ 3q + c_q) — `_block._Layout.add` followed by `split`, without
    the index arrays, summing in the same order (items, intervals, (r, q)): bit-identical.
    Component 0 goes to band_1 (row k), components 1, 2 to band_23 (rows 2k, 2k + 1)."""
    for m in range(grams.shape[0]):
        cr, cq = comps[m, 0], comps[m, 1]
        for k in range(int_base.size):
            base = int_base[k]
            for r in range(4):
                for q in range(4):
                    if 3 * r + cr > 3 * q + cq:
                        continue
                    v = grams[m, k, 4 * r + q]
                    if cr == 0:
                        band_1[bw_1 + r - q, base + q] += v
                    else:
                        row = 2 * (base + r) + cr - 1
                        col = 2 * (base + q) + cq - 1
                        band_23[bw_23 + row - col, col] += v


@njit(cache=True)
def orientation_bands(
    band_1, band_23, rhs, bw_1, bw_23, cb, gi, int_base, u, basis, w, f, conv
):  # fmt: skip
    """Add the orientation terms Σ w_i b_r b_q (every component) to the split upper bands and
    Σ w_i b_r f_i,c to the interleaved rhs, in place, through interval moments as the numpy
    path assembles the grams: per entry the moments Σ w uᵖ of its interval (p ≤ 6, the same
    products summed in the same order as `interval_moments`) and the rhs; per interval the gram
    G[r, q] = Σ_p moments_p conv[4r + q, p] (`_block._product_poly` of the basis with
    itself), added to the split bands (1.3× faster than a per-entry gram at 1 kHz, 25
    samples per knot interval). band_1 (bw_1 + 1, K) is z₁ (row k), band_23 (bw_23 + 1, 2K)
    is (z₂, z₃) interleaved (rows 2k, 2k + 1), rhs (3K,) row 3k + c; entry (i ≤ j) at
    [bw + i − j, j] (upper storage)."""
    n_int = int_base.size
    deg = conv.shape[1] - 1
    mom = np.zeros((n_int, deg + 1))
    for i in range(w.size):
        wi = w[i]
        k = gi[i]
        x = u[i]
        pw = wi
        for p in range(deg + 1):
            mom[k, p] += pw
            if p < deg:
                pw = pw * x
        k0 = cb[i]
        for r in range(4):
            wb = wi * basis[i, r]
            row = 3 * (k0 + r)
            rhs[row] += wb * f[i, 0]
            rhs[row + 1] += wb * f[i, 1]
            rhs[row + 2] += wb * f[i, 2]
    for k in range(n_int):
        if mom[k, 0] == 0.0:
            continue  # no weighted entries in this interval
        base = int_base[k]
        for r in range(4):
            for q in range(r, 4):
                v = 0.0
                for p in range(deg + 1):
                    v += mom[k, p] * conv[4 * r + q, p]
                col = base + q
                band_1[bw_1 + r - q, col] += v
                band_23[bw_23 + 2 * (r - q), 2 * col] += v
                band_23[bw_23 + 2 * (r - q), 2 * col + 1] += v
