"""Compiled (numba) per-sample and per-point kernels of the SO(3) nearly cubic spline.

Each kernel fuses what the numpy implementation does in ~10–30 array passes into one loop,
without temporaries. The numpy code stays as the reference: ``tests/test_kernels.py``
asserts kernel == numpy to 1e-12 on random splines, in the Taylor branch and at knots.

Quaternions are scalar last (scipy's order). Everything here is private and takes plain
arrays; validation happens in the callers. ``cache=True`` stores the machine code next to
this module (``__pycache__``) or, when that folder is not writable (a read-only install),
in numba's user-wide cache (``NUMBA_CACHE_DIR`` if set, else ``~/.cache/numba``): only the
first call on a machine compiles.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._quat import QLOG_SMALL

__all__ = [
    "accumulated_rate",
    "evaluate_attitude",
    "evaluate_rates",
    "geodesic_normal_sums",
    "lspline_moments",
    "nearly_cubic_fit",
    "nearly_cubic_moments",
    "offset_coordinates",
]

# `qmul_components` and `qlog_components` are building blocks of other kernels (here and in
# `fusion.smoother._block_kernels`), compiled into their callers: not entry points.


@njit(cache=True)
def qmul_components(px, py, pz, pw, qx, qy, qz, qw):
    """Hamilton product p ⊗ q of two quaternions given by components (scalar last)."""
    return (
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
        pw * qw - px * qx - py * qy - pz * qz,
    )


#: Below this |q_xyz| / q_w, `qlog_components` replaces atan2 by its series (to r⁸: the
#: first neglected term r¹⁰/11 < 1e-21 relative), the common case of small steps and residuals.
QLOG_SERIES = 0.01


@njit(cache=True)
def qlog_components(x, y, z, w):
    """Rotation vector of a unit quaternion, as `qlog` (angle/|q_xyz| → 2/q_w near 0)."""
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < QLOG_SERIES * w:  # 2 atan(r)/s with r = s/w: (2/w)(1 − r²/3 + r⁴/5 − r⁶/7 + r⁸/9)
        r2 = (s / w) ** 2
        ratio = (2.0 / w) * (1.0 - r2 * ((1 / 3) - r2 * ((1 / 5) - r2 * ((1 / 7) - r2 * (1 / 9)))))
    elif s > QLOG_SMALL:
        ratio = 2.0 * math.atan2(s, w) / s
    else:
        ratio = 2.0 / w
    return ratio * x, ratio * y, ratio * z


@njit(cache=True)
def accumulated_rate(t, quat):
    """Least-squares slope of the accumulated body increments Σ log(x_{j}⁻¹ x_{j+1}) vs t, (3,).

    Consecutive relative rotations are small even when the total turn is many half-turns, so
    their running sum unwraps the motion; on a geodesic every increment is exactly h·r.
    """
    n = t.size
    out = np.zeros(3)
    if n < 2:
        return out
    t_mean = 0.0
    for i in range(n):
        t_mean += t[i]
    t_mean /= n
    cx = cy = cz = 0.0
    sx = sy = sz = 0.0
    stt = 0.0
    for i in range(n):
        if i > 0:
            rx, ry, rz, rw = qmul_components(
                -quat[i - 1, 0], -quat[i - 1, 1], -quat[i - 1, 2], quat[i - 1, 3],
                quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3],
            )  # fmt: skip
            dx, dy, dz = qlog_components(rx, ry, rz, rw)
            cx += dx
            cy += dy
            cz += dz
        d = t[i] - t_mean
        sx += d * cx
        sy += d * cy
        sz += d * cz
        stt += d * d
    if stt > 0.0:
        out[0], out[1], out[2] = sx / stt, sy / stt, sz / stt
    return out


#: `geodesic_normal_sums` re-evaluates sin, cos of ωs/2 with libm every this many samples and
#: steps between by angle addition: the drift stays below ~32 ulp (7e-15), far inside what a
#: linearisation point needs (any γ gives the exact interpolant; the fit is to 1e-10 rad).
RECURRENCE_ANCHOR = 16


@njit(cache=True)
def geodesic_normal_sums(s, quat, centre, rate, series_threshold):
    """Sums of one Gauss–Newton step of `Geodesic.fit` (see `_geodesic._normal_sums`).

    Returns (scalars (5,), vectors (4, 3)): Σs, Σβ, Σγ, Σs², Σ(2sγ − β² − ω²γ²) and Σw, Σsw,
    Σβw, Σγw, with w_i = log(C⁻¹ x_i exp(−s_i r)) and β, γ the left-Jacobian weights.
    """
    omega = math.sqrt(rate[0] ** 2 + rate[1] ** 2 + rate[2] ** 2)
    inv_omega = 1.0 / omega if omega > 0.0 else 0.0
    cx, cy, cz, cw = -centre[0], -centre[1], -centre[2], centre[3]
    s_sum = beta_sum = gamma_sum = ss_sum = quad_sum = 0.0
    w0 = w1 = w2 = sw0 = sw1 = sw2 = bw0 = bw1 = bw2 = gw0 = gw1 = gw2 = 0.0
    half_prev = sin_half = 0.0
    cos_half = 1.0
    for i in range(s.size):
        si = s[i]
        theta = abs(si) * omega
        half = 0.5 * si * omega
        step = half - half_prev
        if i % RECURRENCE_ANCHOR == 0 or abs(step) > 0.1:
            sin_half, cos_half = math.sin(half), math.cos(half)
        else:  # angle addition with a cheap small-angle sin/cos: ≤ 2 ulp per step
            ds, dc = _small_sincos(step)
            sin_half, cos_half = sin_half * dc + cos_half * ds, cos_half * dc - sin_half * ds
        half_prev = half
        sh = sin_half * inv_omega if omega > 0.0 else 0.5 * si
        # exp(−s r) = (−sin(ωs/2) r/ω, cos(ωs/2))
        ex, ey, ez, ew = -sh * rate[0], -sh * rate[1], -sh * rate[2], cos_half
        y = qmul_components(cx, cy, cz, cw, quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3])
        yx, yy, yz, yw = qmul_components(y[0], y[1], y[2], y[3], ex, ey, ez, ew)
        wx, wy, wz = qlog_components(yx, yy, yz, yw)
        if theta < series_threshold:
            t2 = theta * theta
            p = 0.5 - t2 * ((1 / 24) - t2 * ((1 / 720) - t2 * (1 / 40320)))
            q = (1 / 6) - t2 * ((1 / 120) - t2 * ((1 / 5040) - t2 * (1 / 362880)))
        else:  # 1 − cos θ = 2 sin²(θ/2), sin θ = 2 sin(θ/2) cos(θ/2): no new libm calls
            inv_t2 = 1.0 / (theta * theta)
            p = 2.0 * sin_half * sin_half * inv_t2
            sin_abs_half = sin_half if half >= 0.0 else -sin_half  # sin(θ/2), θ = 2|half|
            q = (theta - 2.0 * sin_abs_half * cos_half) * inv_t2 / theta
        beta = si * si * p
        gamma = si * si * si * q
        s_sum += si
        beta_sum += beta
        gamma_sum += gamma
        ss_sum += si * si
        quad_sum += 2.0 * si * gamma - beta * beta - omega * omega * gamma * gamma
        w0 += wx
        w1 += wy
        w2 += wz
        sw0 += si * wx
        sw1 += si * wy
        sw2 += si * wz
        bw0 += beta * wx
        bw1 += beta * wy
        bw2 += beta * wz
        gw0 += gamma * wx
        gw1 += gamma * wy
        gw2 += gamma * wz
    scalars = np.array([s_sum, beta_sum, gamma_sum, ss_sum, quad_sum])
    vectors = np.array([[w0, w1, w2], [sw0, sw1, sw2], [bw0, bw1, bw2], [gw0, gw1, gw2]])
    return scalars, vectors


@njit(cache=True)
def _offset_into(i, t, quat, t_ref, start, rate, omega, inv_omega, frame, margin, tan_half, z):
    """Row i of `offset_coordinates` into tan_half[i], z[i]; −1, or the angle of a half-turn."""
    si = t[i] - t_ref
    half = 0.5 * si * omega
    sn, c = math.sin(half), math.cos(half)
    sh = sn * inv_omega if omega > 0.0 else 0.5 * si
    g = qmul_components(start[0], start[1], start[2], start[3], sh * rate[0], sh * rate[1],
              sh * rate[2], c)  # fmt: skip
    rx, ry, rz, rw = qmul_components(-g[0], -g[1], -g[2], g[3], quat[i, 0], quat[i, 1], quat[i, 2],
                           quat[i, 3])  # fmt: skip
    norm_xyz = math.sqrt(rx * rx + ry * ry + rz * rz)
    if abs(rw) < margin:
        tan_half[i] = math.inf
        return 2.0 * math.atan2(norm_xyz, abs(rw))
    tan_half[i] = norm_xyz / abs(rw)
    k = 2.0 / rw
    vx, vy, vz = k * rx, k * ry, k * rz
    # Pᵀ V, then turn the normal plane by θ = ω s / 2
    w0 = frame[0, 0] * vx + frame[1, 0] * vy + frame[2, 0] * vz
    w1 = frame[0, 1] * vx + frame[1, 1] * vy + frame[2, 1] * vz
    w2 = frame[0, 2] * vx + frame[1, 2] * vy + frame[2, 2] * vz
    z[i, 0] = w0
    z[i, 1] = c * w1 - sn * w2
    z[i, 2] = sn * w1 + c * w2
    return -1.0


@njit(cache=True)
def offset_coordinates(t, quat, t_ref, start, rate, frame, half_turn_margin):
    """tan(d_i/2) of the distances d_i = d(x_i, γ(t_i)), frame coordinates z_i of
    V_i = cay⁻¹(γ(t_i)⁻¹ x_i), the first bad index and its angle.

    Fuses `Geodesic.quat`, `qmul`, `qangle`, `cayley_inverse_quat` and `frame_coordinates`.
    tan(d/2) = |q_xyz|/|q_w| is monotone in d, so µ = 2 atan(max) costs no atan2 per sample.
    A sample with |q_w| < `half_turn_margin` sets the bad index (the first, −1 if none) and
    its angle d; its outputs are left unset (tan = inf) and the caller raises.
    """
    n = t.size
    omega = math.sqrt(rate[0] ** 2 + rate[1] ** 2 + rate[2] ** 2)
    inv_omega = 1.0 / omega if omega > 0.0 else 0.0
    tan_half = np.empty(n)
    z = np.empty((n, 3))
    bad = -1
    bad_angle = 0.0
    for i in range(n):
        angle = _offset_into(i, t, quat, t_ref, start, rate, omega, inv_omega, frame,
                             half_turn_margin, tan_half, z)  # fmt: skip
        if angle >= 0.0 and bad < 0:
            bad, bad_angle = i, angle
    return tan_half, z, bad, bad_angle


@njit(cache=True)
def nearly_cubic_fit(
    t, quat, t_ref, start, rate, frame, half_turn_margin, a, alpha_coeffs, beta_coeffs,
    series_threshold,
):  # fmt: skip
    """`offset_coordinates` and `nearly_cubic_moments` (a = ω/2 given) in one forward sweep.

    Row j + 2 of the offsets is computed just before the elimination step that needs it, so
    the per-sample work (sin, cos, quaternion products: throughput-bound) overlaps the
    elimination's chain of divisions (latency-bound). Stops at the first half-turn sample
    and returns its index (−1 if none) and angle; the other outputs are then incomplete.
    Returns tan_half (N,), z (N, 3), moments (N, 3), bad, bad_angle.
    """
    n_pts = t.size
    omega = math.sqrt(rate[0] ** 2 + rate[1] ** 2 + rate[2] ** 2)
    inv_omega = 1.0 / omega if omega > 0.0 else 0.0
    tan_half = np.empty(n_pts)
    f = np.empty((n_pts, 3))
    m = np.zeros((n_pts, 3))
    for i in range(min(2, n_pts)):
        angle = _offset_into(i, t, quat, t_ref, start, rate, omega, inv_omega, frame,
                             half_turn_margin, tan_half, f)  # fmt: skip
        if angle >= 0.0:
            return tan_half, f, m, i, angle
    n = n_pts - 1
    if n < 2:
        return tan_half, f, m, -1, 0.0
    interior = n - 1
    inv_d0 = np.empty(interior)
    inv_d1 = np.empty(interior)
    up0 = np.empty(interior)
    up1 = np.empty(interior)
    rhs = np.empty((interior, 3))
    h = t[1] - t[0]
    _, be0_prev, _, k0_prev = _interval_coefficients(h, 0.0, alpha_coeffs, beta_coeffs,
                                                    series_threshold)  # fmt: skip
    _, be1_prev, c1_prev, k1_prev = _interval_coefficients(h, a, alpha_coeffs, beta_coeffs,
                                                          series_threshold)  # fmt: skip
    for j in range(interior):
        angle = _offset_into(j + 2, t, quat, t_ref, start, rate, omega, inv_omega, frame,
                             half_turn_margin, tan_half, f)  # fmt: skip
        if angle >= 0.0:
            return tan_half, f, m, j + 2, angle
        h = t[j + 2] - t[j + 1]
        al0, be0, _, k0 = _interval_coefficients(h, 0.0, alpha_coeffs, beta_coeffs,
                                                 series_threshold)  # fmt: skip
        al1, be1, c1, k1 = _interval_coefficients(h, a, alpha_coeffs, beta_coeffs,
                                                  series_threshold)  # fmt: skip
        r0 = k0 * (f[j + 2, 0] - f[j + 1, 0]) - k0_prev * (f[j + 1, 0] - f[j, 0])
        r1 = k1 * (f[j + 2, 1] - c1 * f[j + 1, 1]) - k1_prev * (c1_prev * f[j + 1, 1] - f[j, 1])
        r2 = k1 * (f[j + 2, 2] - c1 * f[j + 1, 2]) - k1_prev * (c1_prev * f[j + 1, 2] - f[j, 2])
        d0 = be0_prev + be0
        d1 = be1_prev + be1
        if j > 0:
            w0 = up0[j - 1] * inv_d0[j - 1]
            w1 = up1[j - 1] * inv_d1[j - 1]
            d0 -= w0 * up0[j - 1]
            d1 -= w1 * up1[j - 1]
            r0 -= w0 * rhs[j - 1, 0]
            r1 -= w1 * rhs[j - 1, 1]
            r2 -= w1 * rhs[j - 1, 2]
        inv_d0[j] = 1.0 / d0
        inv_d1[j] = 1.0 / d1
        up0[j] = -al0
        up1[j] = -al1
        rhs[j, 0], rhs[j, 1], rhs[j, 2] = r0, r1, r2
        be0_prev, k0_prev = be0, k0
        be1_prev, c1_prev, k1_prev = be1, c1, k1
    last = interior - 1
    m[interior, 0] = rhs[last, 0] * inv_d0[last]
    m[interior, 1] = rhs[last, 1] * inv_d1[last]
    m[interior, 2] = rhs[last, 2] * inv_d1[last]
    for j in range(interior - 2, -1, -1):
        m[j + 1, 0] = (rhs[j, 0] - up0[j] * m[j + 2, 0]) * inv_d0[j]
        m[j + 1, 1] = (rhs[j, 1] - up1[j] * m[j + 2, 1]) * inv_d1[j]
        m[j + 1, 2] = (rhs[j, 2] - up1[j] * m[j + 2, 2]) * inv_d1[j]
    return tan_half, f, m, -1, 0.0


@njit(cache=True)
def _series(coeffs, x2, terms):
    """Σ_{k<terms} coeffs[k] x2^k by Horner's rule."""
    out = 0.0
    for k in range(terms - 1, -1, -1):
        out = out * x2 + coeffs[k]
    return out


#: Largest x at which K = 1, 2, … Taylor terms in x² reach 1e-17 (`_lspline._TERM_LIMITS`).
SERIES_TERM_LIMITS = tuple(float(np.pi * 10.0 ** (-17.0 / (2.0 * k))) for k in range(1, 7))


@njit(cache=True)
def _interval_coefficients(h, a, alpha_coeffs, beta_coeffs, series_threshold):
    """α(h), β(h), cos(a h) and a / sin(a h) of one interval (see `_lspline._alpha_beta`)."""
    if a == 0.0:  # the natural cubic spline
        return h * (-1 / 6), h * (1 / 3), 1.0, 1.0 / h
    x = a * h
    if x < series_threshold:
        s, c = _small_sincos(x)
        x2 = x * x
        # only the terms that reach 1e-17 at this x (the tables' tails decay like π^−2k)
        terms = 1
        while terms < alpha_coeffs.size and x > SERIES_TERM_LIMITS[terms - 1]:
            terms += 1
        alpha = _series(alpha_coeffs, x2, terms)
        return h * alpha, h * _series(beta_coeffs, x2, terms), c, a / s
    s, c = math.sin(x), math.cos(x)
    x_over_s = x / s
    inv_d = 1.0 / (2.0 * x * s)
    return h * (x_over_s * c - 1.0) * inv_d, h * (x_over_s - c) * inv_d, c, a / s


@njit(cache=True)
def lspline_moments(knots, f, a, alpha_coeffs, beta_coeffs, series_threshold):
    """m = Lz at the knots (n + 1, C) of the natural L-splines of the columns of f, one `a`.

    The symmetric tridiagonal C¹ system (see `NaturalLSpline._solve`) is positive definite
    and diagonally dominant for a·h < π (β − |α| > 0), so elimination without pivoting
    (Thomas) is stable; one factorisation serves every column. The system is assembled and
    eliminated in the same forward sweep.
    """
    n = knots.size - 1
    cols = f.shape[1]
    m = np.zeros((n + 1, cols))
    if n < 2:
        return m
    interior = n - 1
    diag = np.empty(interior)  # after elimination
    upper = np.empty(interior)  # upper[j] couples unknown j and j + 1
    rhs = np.empty((interior, cols))  # after elimination
    inv_prev = 1.0
    _, be_prev, c_prev, k_prev = _interval_coefficients(
        knots[1] - knots[0], a, alpha_coeffs, beta_coeffs, series_threshold
    )
    for j in range(interior):
        al, be, c, k = _interval_coefficients(
            knots[j + 2] - knots[j + 1], a, alpha_coeffs, beta_coeffs, series_threshold
        )
        d = be_prev + be
        w = upper[j - 1] * inv_prev if j > 0 else 0.0
        d -= w * upper[j - 1] if j > 0 else 0.0
        diag[j] = d
        inv_prev = 1.0 / d
        upper[j] = -al
        for col in range(cols):
            r = k * (f[j + 2, col] - c * f[j + 1, col]) - k_prev * (
                c_prev * f[j + 1, col] - f[j, col]
            )
            if j > 0:
                r -= w * rhs[j - 1, col]
            rhs[j, col] = r
        c_prev, k_prev, be_prev = c, k, be
    for col in range(cols):
        m[interior, col] = rhs[interior - 1, col] / diag[interior - 1]
    for j in range(interior - 2, -1, -1):
        inv = 1.0 / diag[j]
        for col in range(cols):
            m[j + 1, col] = (rhs[j, col] - upper[j] * m[j + 2, col]) * inv
    return m


@njit(cache=True)
def nearly_cubic_moments(knots, f, a, alpha_coeffs, beta_coeffs, series_threshold):
    """`lspline_moments` for the nearly cubic spline's three columns in one sweep.

    Column 0 has a = 0 (the cubic along γ), columns 1, 2 share `a` (across it): two
    tridiagonal systems, assembled and eliminated together so that their dependency chains
    (one division per row each) overlap. Same arithmetic as `lspline_moments` per system.
    """
    n = knots.size - 1
    m = np.zeros((n + 1, 3))
    if n < 2:
        return m
    interior = n - 1
    inv_d0 = np.empty(interior)  # 1 / eliminated diagonal, cubic system
    inv_d1 = np.empty(interior)  # ... L system
    up0 = np.empty(interior)
    up1 = np.empty(interior)
    rhs = np.empty((interior, 3))
    h = knots[1] - knots[0]
    _, be0_prev, _, k0_prev = _interval_coefficients(h, 0.0, alpha_coeffs, beta_coeffs,
                                                    series_threshold)  # fmt: skip
    _, be1_prev, c1_prev, k1_prev = _interval_coefficients(h, a, alpha_coeffs, beta_coeffs,
                                                          series_threshold)  # fmt: skip
    for j in range(interior):
        h = knots[j + 2] - knots[j + 1]
        al0, be0, _, k0 = _interval_coefficients(h, 0.0, alpha_coeffs, beta_coeffs,
                                                 series_threshold)  # fmt: skip
        al1, be1, c1, k1 = _interval_coefficients(h, a, alpha_coeffs, beta_coeffs,
                                                  series_threshold)  # fmt: skip
        r0 = k0 * (f[j + 2, 0] - f[j + 1, 0]) - k0_prev * (f[j + 1, 0] - f[j, 0])
        r1 = k1 * (f[j + 2, 1] - c1 * f[j + 1, 1]) - k1_prev * (c1_prev * f[j + 1, 1] - f[j, 1])
        r2 = k1 * (f[j + 2, 2] - c1 * f[j + 1, 2]) - k1_prev * (c1_prev * f[j + 1, 2] - f[j, 2])
        d0 = be0_prev + be0
        d1 = be1_prev + be1
        if j > 0:
            w0 = up0[j - 1] * inv_d0[j - 1]
            w1 = up1[j - 1] * inv_d1[j - 1]
            d0 -= w0 * up0[j - 1]
            d1 -= w1 * up1[j - 1]
            r0 -= w0 * rhs[j - 1, 0]
            r1 -= w1 * rhs[j - 1, 1]
            r2 -= w1 * rhs[j - 1, 2]
        inv_d0[j] = 1.0 / d0
        inv_d1[j] = 1.0 / d1
        up0[j] = -al0
        up1[j] = -al1
        rhs[j, 0], rhs[j, 1], rhs[j, 2] = r0, r1, r2
        be0_prev, k0_prev = be0, k0
        be1_prev, c1_prev, k1_prev = be1, c1, k1
    last = interior - 1
    m[interior, 0] = rhs[last, 0] * inv_d0[last]
    m[interior, 1] = rhs[last, 1] * inv_d1[last]
    m[interior, 2] = rhs[last, 2] * inv_d1[last]
    for j in range(interior - 2, -1, -1):
        m[j + 1, 0] = (rhs[j, 0] - up0[j] * m[j + 2, 0]) * inv_d0[j]
        m[j + 1, 1] = (rhs[j, 1] - up1[j] * m[j + 2, 1]) * inv_d1[j]
        m[j + 1, 2] = (rhs[j, 2] - up1[j] * m[j + 2, 2]) * inv_d1[j]
    return m


@njit(cache=True)
def _series_terms(x, term_limits):
    """Taylor terms needed at x: the first K with x ≤ term_limits[K − 1] (≥ 1)."""
    k = 1
    while k < term_limits.size and x > term_limits[k - 1]:
        k += 1
    return k


@njit(cache=True)
def _parity_series(coeffs, x2, v, terms, odd):
    """Σ_{k<terms} x^{2k} p_k(v), p_k = v^odd Σ_j coeffs[k, j] v^{2j} (degree k + 1 in v²)."""
    w = v * v
    out = 0.0
    for k in range(terms - 1, -1, -1):
        q = 0.0
        for j in range(k + 1, -1, -1):
            q = q * w + coeffs[k, j]
        out = out * x2 + q
    return out * v if odd else out


@njit(cache=True)
def _small_sincos(y):
    """sin y, cos y for |y| ≤ 0.1 by their Taylor series to y¹¹ / y¹²: the first neglected
    terms are below 2e-23 relative, so this matches libm to rounding at a fraction of the cost.
    """
    y2 = y * y
    # products with reciprocals, not divisions: LLVM keeps x / 6.0 as a (slow) division
    sin = y * (1.0 - y2 * (1 / 6) * (1.0 - y2 * (1 / 20) * (1.0 - y2 * (1 / 42) * (
        1.0 - y2 * (1 / 72) * (1.0 - y2 * (1 / 110))))))  # fmt: skip
    cos = 1.0 - y2 * 0.5 * (1.0 - y2 * (1 / 12) * (1.0 - y2 * (1 / 30) * (1.0 - y2 * (1 / 56) * (
        1.0 - y2 * (1 / 90) * (1.0 - y2 * (1 / 132))))))  # fmt: skip
    return sin, cos


@njit(cache=True)
def _locate(knots, t, i, n):
    """Interval j with knots[j] ≤ t < knots[j + 1] (last one closed), as `interval_index`,
    starting from the previous interval `i`: sorted times mostly stay in it or move to the
    next one; otherwise a binary search."""
    if knots[i] <= t < knots[i + 1]:
        return i
    if i + 2 <= n and knots[i + 1] <= t < knots[i + 2]:
        return i + 1
    lo, hi = 0, n + 1
    while lo < hi:
        mid = (lo + hi) >> 1
        if knots[mid] <= t:
            lo = mid + 1
        else:
            hi = mid
    return min(max(lo - 1, 0), n - 1)


@njit(cache=True)
def _interval_state(knots, values, moments, a, t_ref, i, term_limits, series_threshold):
    """What the evaluators load once per interval i: h, 1/h, h², the knot values and moments
    at both ends, and for a > 0 x = a·h, sin x, cos x, 1/sin x, 1/(2x sin² x), whether the
    Taylor branch applies and its term count, and sin, cos of θ_i = a (knots[i] − t_ref)."""
    h = knots[i + 1] - knots[i]
    x = sx = cx = inv_sin = inv_den = s_theta_i = c_theta_i = 0.0
    terms = 1
    small = True
    if a > 0.0:
        x = a * h
        sx, cx = math.sin(x), math.cos(x)
        inv_sin = 1.0 / sx
        inv_den = 1.0 / (2.0 * x * sx * sx)
        small = x < series_threshold
        terms = _series_terms(x, term_limits)
        theta_i = a * (knots[i] - t_ref)
        s_theta_i, c_theta_i = math.sin(theta_i), math.cos(theta_i)
    return (
        h, 1.0 / h, h * h, values[i, 0], values[i, 1], values[i, 2], values[i + 1, 0],
        values[i + 1, 1], values[i + 1, 2], moments[i, 0], moments[i, 1], moments[i, 2],
        moments[i + 1, 0], moments[i + 1, 1], moments[i + 1, 2], x, sx, cx, inv_sin, inv_den,
        small, terms, s_theta_i, c_theta_i,
    )  # fmt: skip


@njit(cache=True)
def _axis_turn(start, rate, a):
    """start ⊗ (r̂, 0), r̂ = rate/ω (0 for ω = 2a = 0): γ(t) = cos θ·start + sin θ·that."""
    omega = 2.0 * a
    inv_omega = 1.0 / omega if omega > 0.0 else 0.0
    return qmul_components(
        start[0], start[1], start[2], start[3],
        rate[0] * inv_omega, rate[1] * inv_omega, rate[2] * inv_omega, 0.0,
    )  # fmt: skip


@njit(cache=True)
def evaluate_attitude(
    times, knots, values, moments, a, t_ref, start, rate, frame, phi_odd, term_limits,
    series_threshold,
):  # fmt: skip
    """x(t) = γ(t)·cay(V(t)) as quaternions (M, 4), one pass per point.

    Fuses the interval search, the L-spline basis of component 0 (cubic) and components 1, 2
    (L = D² + a², Taylor series or closed form per interval), the turn of the normal plane
    by θ = a (t − t_ref) (`_spline._rotate_normal_plane`), V = P y, the Cayley map and the
    product with γ(t) (`_spline.curve_from_offset`). Everything that depends only on the
    interval (knot values, moments, sin/cos of a·h and of θ_i) is loaded once per interval,
    and γ(t) = cos θ·start + sin θ·(start ⊗ r̂) is linear in (cos θ, sin θ). `moments` are
    m = Lz at the knots (n + 1, 3); `phi_odd` the Taylor table of Φ (odd in v) in powers of
    v², `term_limits` the largest x at which 1, 2, … terms reach 1e-17.
    """
    n = knots.size - 1
    out = np.empty((times.size, 4))
    ux, uy, uz, uw = _axis_turn(start, rate, a)
    i, last = 0, -1
    for p in range(times.size):
        t = times[p]
        i = _locate(knots, t, i, n)
        if i != last:
            last = i
            (_h, inv_h, h2, fa0, fa1, fa2, fb0, fb1, fb2, ma0, ma1, ma2, mb0, mb1, mb2, x, sx,
             cx, inv_sin, inv_den, small, terms, s_theta_i, c_theta_i) = _interval_state(
                knots, values, moments, a, t_ref, i, term_limits, series_threshold
            )  # fmt: skip
        v = (t - knots[i]) * inv_h
        w = 1.0 - v
        g_l = h2 * (w * w * w - w) * (1 / 6)
        g_r = h2 * (v * v * v - v) * (1 / 6)
        z0 = fa0 * w + ma0 * g_l + fb0 * v + mb0 * g_r
        if a > 0.0:
            xv = a * (t - knots[i])
            if small:
                sv, cv = _small_sincos(xv)
            else:
                sv, cv = math.sin(xv), math.cos(xv)
            sw = sx * cv - cx * sv
            s_l, s_r = sw * inv_sin, sv * inv_sin
            if small:
                x2 = x * x
                g_l = h2 * _parity_series(phi_odd, x2, w, terms, True)
                g_r = h2 * _parity_series(phi_odd, x2, v, terms, True)
            else:
                cw = cx * cv + sx * sv
                g_l = h2 * (cx * sw - w * sx * cw) * inv_den
                g_r = h2 * (cx * sv - v * sx * cv) * inv_den
            st = s_theta_i * cv + c_theta_i * sv
            ct = c_theta_i * cv - s_theta_i * sv
        else:
            s_l, s_r = w, v
            st, ct = 0.0, 1.0
        z1 = fa1 * s_l + ma1 * g_l + fb1 * s_r + mb1 * g_r
        z2 = fa2 * s_l + ma2 * g_l + fb2 * s_r + mb2 * g_r
        y1 = ct * z1 + st * z2
        y2 = ct * z2 - st * z1
        vx = frame[0, 0] * z0 + frame[0, 1] * y1 + frame[0, 2] * y2
        vy = frame[1, 0] * z0 + frame[1, 1] * y1 + frame[1, 2] * y2
        vz = frame[2, 0] * z0 + frame[2, 1] * y1 + frame[2, 2] * y2
        inv = 1.0 / math.sqrt(1.0 + 0.25 * (vx * vx + vy * vy + vz * vz))
        gx = ct * start[0] + st * ux
        gy = ct * start[1] + st * uy
        gz = ct * start[2] + st * uz
        gw = ct * start[3] + st * uw
        # γ ⊗ cay(V) = (γ + γ ⊗ (V/2, 0)) / √(1 + |V|²/4)
        px, py, pz, pw = qmul_components(gx, gy, gz, gw, 0.5 * vx, 0.5 * vy, 0.5 * vz, 0.0)
        out[p, 0] = (gx + px) * inv
        out[p, 1] = (gy + py) * inv
        out[p, 2] = (gz + pz) * inv
        out[p, 3] = (gw + pw) * inv
    return out


@njit(cache=True)
def _frame_vector(frame, z0, re, im, ct, st):
    """V = P y with y = (z0, R(−θ)(re, im)): the normal-plane turn and the frame in one."""
    y1 = ct * re + st * im
    y2 = ct * im - st * re
    return (
        frame[0, 0] * z0 + frame[0, 1] * y1 + frame[0, 2] * y2,
        frame[1, 0] * z0 + frame[1, 1] * y1 + frame[1, 2] * y2,
        frame[2, 0] * z0 + frame[2, 1] * y1 + frame[2, 2] * y2,
    )


@njit(cache=True)
def evaluate_rates(
    times, knots, values, moments, a, t_ref, start, rate, frame, order, world,
    phi_odd, phi_v_even, term_limits, series_threshold,
):  # fmt: skip
    """Body (or, with `world`, world) rate (order 1) or acceleration (2), shape (M, 3).

    As `evaluate_attitude`, plus the derivatives of z (z'' from L z = m: z'' = −a² z +
    m_l S_l + m_r S_r, as L S = 0 and L G = S), of the normal-plane turn, and the Cayley
    map's body rate (V' − ½ V × V')/(1 + |V|²/4) with the carried rate q̄ r q
    (`_spline.curve_from_offset`). `phi_v_even` is the Taylor table of ∂Φ/∂v in v².
    """
    n = knots.size - 1
    out = np.empty((times.size, 3))
    ux, uy, uz, uw = _axis_turn(start, rate, a)
    i, last = 0, -1
    for p in range(times.size):
        t = times[p]
        i = _locate(knots, t, i, n)
        if i != last:
            last = i
            (h, inv_h, h2, fa0, fa1, fa2, fb0, fb1, fb2, ma0, ma1, ma2, mb0, mb1, mb2, x, sx,
             cx, inv_sin, inv_den_c, small, terms, s_theta_i, c_theta_i) = _interval_state(
                knots, values, moments, a, t_ref, i, term_limits, series_threshold
            )  # fmt: skip
        v = (t - knots[i]) * inv_h
        w = 1.0 - v
        # the cubic basis (component 0, and all three when a = 0)
        cg_l = h2 * (w * w * w - w) * (1 / 6)
        cg_r = h2 * (v * v * v - v) * (1 / 6)
        cd_l = h * (3.0 * w * w - 1.0) * (1 / 6)
        cd_r = h * (3.0 * v * v - 1.0) * (1 / 6)
        z0 = fa0 * w + ma0 * cg_l + fb0 * v + mb0 * cg_r
        d0 = (fb0 - fa0) * inv_h - ma0 * cd_l + mb0 * cd_r
        e0 = ma0 * w + mb0 * v
        if a > 0.0:
            xv = a * (t - knots[i])
            if small:
                sv, cv = _small_sincos(xv)
            else:
                sv, cv = math.sin(xv), math.cos(xv)
            sw = sx * cv - cx * sv
            cw = cx * cv + sx * sv
            s_l, s_r = sw * inv_sin, sv * inv_sin
            sd_l, sd_r = cw * (a * inv_sin), cv * (a * inv_sin)
            if small:
                x2 = x * x
                g_l = h2 * _parity_series(phi_odd, x2, w, terms, True)
                g_r = h2 * _parity_series(phi_odd, x2, v, terms, True)
                gd_l = h * _parity_series(phi_v_even, x2, w, terms, False)
                gd_r = h * _parity_series(phi_v_even, x2, v, terms, False)
            else:
                g_l = h2 * (cx * sw - w * sx * cw) * inv_den_c
                g_r = h2 * (cx * sv - v * sx * cv) * inv_den_c
                gd_l = h * ((x * cx - sx) * cw + w * x * sx * sw) * inv_den_c
                gd_r = h * ((x * cx - sx) * cv + v * x * sx * sv) * inv_den_c
            st = s_theta_i * cv + c_theta_i * sv
            ct = c_theta_i * cv - s_theta_i * sv
        else:
            s_l, s_r, sd_l, sd_r = w, v, inv_h, inv_h
            g_l, g_r, gd_l, gd_r = cg_l, cg_r, cd_l, cd_r
            st, ct = 0.0, 1.0
        z1 = fa1 * s_l + ma1 * g_l + fb1 * s_r + mb1 * g_r
        z2 = fa2 * s_l + ma2 * g_l + fb2 * s_r + mb2 * g_r
        d1 = -(fa1 * sd_l + ma1 * gd_l) + fb1 * sd_r + mb1 * gd_r
        d2 = -(fa2 * sd_l + ma2 * gd_l) + fb2 * sd_r + mb2 * gd_r
        a2 = a * a
        # y and derivatives: y₂ + i y₃ = e^{−iθ} (D − i a)^k ζ, ζ = z₁ + i z₂
        v0x, v0y, v0z = _frame_vector(frame, z0, z1, z2, ct, st)
        v1x, v1y, v1z = _frame_vector(frame, d0, d1 + a * z2, d2 - a * z1, ct, st)
        den = 1.0 + 0.25 * (v0x * v0x + v0y * v0y + v0z * v0z)
        inv = 1.0 / math.sqrt(den)
        qx, qy, qz, qw = 0.5 * v0x * inv, 0.5 * v0y * inv, 0.5 * v0z * inv, inv
        nx = v1x - 0.5 * (v0y * v1z - v0z * v1y)
        ny = v1y - 0.5 * (v0z * v1x - v0x * v1z)
        nz = v1z - 0.5 * (v0x * v1y - v0y * v1x)
        inv_den = inv * inv
        rqx, rqy, rqz = nx * inv_den, ny * inv_den, nz * inv_den
        # carried = Qᵀ (ω n) = q̄ r q
        px, py, pz = -qx, -qy, -qz
        tx = 2.0 * (py * rate[2] - pz * rate[1])
        ty = 2.0 * (pz * rate[0] - px * rate[2])
        tz = 2.0 * (px * rate[1] - py * rate[0])
        kx = rate[0] + qw * tx + (py * tz - pz * ty)
        ky = rate[1] + qw * ty + (pz * tx - px * tz)
        kz = rate[2] + qw * tz + (px * ty - py * tx)
        if order == 1:
            ox, oy, oz = kx + rqx, ky + rqy, kz + rqz
        else:
            e1 = -a2 * z1 + ma1 * s_l + mb1 * s_r  # z'' = −a² z + m_l S_l + m_r S_r
            e2 = -a2 * z2 + ma2 * s_l + mb2 * s_r
            v2x, v2y, v2z = _frame_vector(
                frame, e0, e1 + 2.0 * a * d2 - a2 * z1, e2 - 2.0 * a * d1 - a2 * z2, ct, st
            )
            dnx = v2x - 0.5 * (v0y * v2z - v0z * v2y)
            dny = v2y - 0.5 * (v0z * v2x - v0x * v2z)
            dnz = v2z - 0.5 * (v0x * v2y - v0y * v2x)
            dden = 0.5 * (v0x * v1x + v0y * v1y + v0z * v1z)
            f2 = dden * inv_den * inv_den
            ox = (ky * rqz - kz * rqy) + dnx * inv_den - nx * f2
            oy = (kz * rqx - kx * rqz) + dny * inv_den - ny * f2
            oz = (kx * rqy - ky * rqx) + dnz * inv_den - nz * f2
        if world:  # x v x̄, x = γ ⊗ cay(V), γ = cos θ·start + sin θ·(start ⊗ r̂)
            gx = ct * start[0] + st * ux
            gy = ct * start[1] + st * uy
            gz = ct * start[2] + st * uz
            gw = ct * start[3] + st * uw
            xx, xy, xz, xw = qmul_components(gx, gy, gz, gw, qx, qy, qz, qw)
            tx = 2.0 * (xy * oz - xz * oy)
            ty = 2.0 * (xz * ox - xx * oz)
            tz = 2.0 * (xx * oy - xy * ox)
            ox, oy, oz = (ox + xw * tx + (xy * tz - xz * ty), oy + xw * ty + (xz * tx - xx * tz),
                          oz + xw * tz + (xx * ty - xy * tx))  # fmt: skip
        out[p, 0], out[p, 1], out[p, 2] = ox, oy, oz
    return out
