"""Dense reference of the smoother's block problem (issue 9 item 9).

The banded block solve (`fusion.smoother._block.fit_blocks`: interleaved bands split into the z₁
and (z₂, z₃) systems, polynomial interval grams, a Schur-complemented bias border, many blocks
stacked in one factorisation) is checked against the same objective assembled as a literal dense
least-squares problem from independent pieces:

- the B-spline basis and its derivatives from `scipy.interpolate.BSpline` (not the block's own
  power-basis polynomials), on knots t0 + (m − 3)·h;
- the chart coordinates f_i of the samples and the gyro targets g_j recomputed with
  `scipy.spatial.transform.Rotation` from the block's geodesic γ (the linearisation point is an
  input of the least-squares problem, so it is taken from the fit);
- penalty rows from the definitions: snap = jumps of z‴ at interior knots (z‴ from scipy, per
  interval), crackle and pop = their first and second differences over h, acceleration =
  ∫|z_c'' + a_c² z_c|² by 6-point Gauss–Legendre quadrature;
- the bias prior as 3 rows of weight 1/BIAS_PRIOR_SIGMA.

The dense problem is solved with `numpy.linalg.lstsq` (QR/SVD on the weighted rows, not normal
equations).
"""

import numpy as np
import pytest
from scipy.interpolate import BSpline
from scipy.spatial.transform import Rotation

from fusion.smoother import _block
from fusion.smoother._block import (
    BIAS_PRIOR_SIGMA,
    BlockSpec,
    SampleBuffers,
    SolverSettings,
    fit_blocks,
)

DEG = np.pi / 180
GYRO_SIGMA = 0.01
SIGMA = np.array([0.2 * DEG, 1.0 * DEG])  # per source: imu, camera

#: The banded solve adds a ridge of RIDGE_RELATIVE (1e-10) × the block's mean diagonal; relative
#: to the solution that moves coefficients by ≲ 1e-10 · cond. Coefficients are O(1e-2) rad;
#: 1e-9 rad absolute is far above round-off of both solvers (~1e-13) and the ridge effect, and
#: far below any real assembly mistake (a wrong basis row or penalty weight moves z by ≳ 1e-4).
COEF_TOLERANCE = 1e-9
#: Bias (rad/s): the same argument; it is determined by the gyro rows, O(1e-2) rad/s.
BIAS_TOLERANCE = 1e-9


def truth(t):
    e = np.column_stack([0.4 * np.sin(0.9 * t), 0.08 * np.sin(1.7 * t + 1), 0.06 * np.cos(1.3 * t)])
    return Rotation.from_euler("ZYX", e)


def body_rate(t, dt=1e-6):
    return (truth(t - dt).inv() * truth(t + dt)).as_rotvec() / (2 * dt)


def buffers(seed, t0, t1, gyro=True, bias=(0.01, -0.02, 0.015)):
    rng = np.random.default_rng(seed)
    to = np.arange(t0, t1 + 1e-9, 1 / 60)
    src = (np.arange(to.size) % 3 == 0).astype(np.int64)  # every third sample from the camera
    x = truth(to) * Rotation.from_rotvec(rng.normal(0, 1, (to.size, 3)) * SIGMA[src][:, None])
    tg = np.arange(t0, t1 + 1e-9, 1 / 150) if gyro else np.empty(0)
    wg = body_rate(tg) + np.asarray(bias) + rng.normal(0, GYRO_SIGMA, (tg.size, 3))
    buf = SampleBuffers(
        to, x.as_quat(), SIGMA[src], np.arange(to.size), src, tg, wg.reshape(-1, 3) if gyro else wg
    )
    return buf


def spec_for(buf, start, end):
    i0, i1 = (
        np.searchsorted(buf.t, [start, end], side="left")[0],
        np.searchsorted(buf.t, end, side="right"),
    )
    g0 = np.searchsorted(buf.gyro_t, start, side="left")
    g1 = np.searchsorted(buf.gyro_t, end, side="right")
    return BlockSpec(start, end, int(i0), int(i1), int(g0), int(g1))


def settings(penalty, lam, knot_spacing=0.1, estimate_bias=True):
    return SolverSettings(
        knot_spacing,
        dict.fromkeys(("acceleration", "jerk", "snap", "crackle", "pop"), lam),
        penalty,
        GYRO_SIGMA,
        None,  # robust=None: a plain weighted least-squares problem
        2.5,
        estimate_bias,
        False,
    )


def rx(theta):
    """Rotation about e₁ by θ (M,), as scipy Rotation."""
    return Rotation.from_rotvec(np.column_stack([theta, np.zeros((theta.size, 2))]))


def dense_problem(fit, buf, spec, cfg, gyro_target_shift=None):
    """Rows A, b of the block objective in the unknowns (c (K+3, 3) row-major, bias (3,))."""
    geo = fit.geodesic
    n_int = round((fit.end - fit.start) / fit.h)
    n_coef = n_int + 3
    knots = fit.start + (np.arange(n_int + 7) - 3) * fit.h
    spline = BSpline(knots, np.eye(n_coef), 3, extrapolate=True)
    P = geo.frame
    a = 0.5 * geo.omega
    n_unk = 3 * n_coef + 3
    rows, rhs = [], []

    def kron_rows(basis, comp):
        """(M, n_unk) rows selecting component `comp` of z with `basis` (M, K+3)."""
        out = np.zeros((basis.shape[0], n_unk))
        out[:, comp : 3 * n_coef : 3] = basis
        return out

    # Orientation: √w (z(t_i) − f_i), f_i = R(θ_i) Pᵀ cay⁻¹(γ(t_i)⁻¹ x_i).
    sl = slice(spec.i0, spec.i1)
    t = buf.t[sl]
    rel = Rotation.from_quat(geo.quat(t)).inv() * Rotation.from_quat(buf.quat[sl])
    qr = rel.as_quat()
    qr *= np.sign(qr[:, 3:])
    v = 2.0 * qr[:, :3] / qr[:, 3:]
    f = rx(a * (t - geo.t_ref)).apply(v @ P)  # rows: (Pᵀ v)ᵀ = vᵀ P
    sw = 1.0 / buf.sigma[sl]
    basis = spline(t)
    for c in range(3):
        rows.append(sw[:, None] * kron_rows(basis, c))
        rhs.append(sw * f[:, c])

    # Gyro: √w^g (z' + a e₁ × z + R(θ_j) Pᵀ b − g_j), g_j = R(θ_j) Pᵀ ω_j − ω e₁.
    gs = slice(spec.g0, spec.g1)
    tg = buf.gyro_t[gs]
    if tg.size:
        rot = rx(a * (tg - geo.t_ref))
        g = rot.apply(buf.gyro_w[gs] @ P)
        g[:, 0] -= geo.omega
        if gyro_target_shift is not None:
            g = g - gyro_target_shift
        bg, dg = spline(tg), spline.derivative(1)(tg)
        m = rot.as_matrix() @ P.T  # body-frame bias b enters in frame coordinates as R(θ) Pᵀ b
        wsq = 1.0 / GYRO_SIGMA
        e1_cross = {1: (2, -1.0), 2: (1, 1.0)}  # (e₁ × z)_1 = −z₃, (e₁ × z)_2 = z₂
        for c in range(3):
            r = kron_rows(dg, c)
            if c in e1_cross:
                other, sign = e1_cross[c]
                r += sign * a * kron_rows(bg, other)
            if cfg.estimate_bias:
                r[:, 3 * n_coef :] = m[:, c, :]
            rows.append(wsq * r)
            rhs.append(wsq * g[:, c])
        if cfg.estimate_bias:
            rows.append(np.hstack([np.zeros((3, 3 * n_coef)), np.eye(3) / BIAS_PRIOR_SIGMA]))
            rhs.append(np.zeros(3))

    # Penalty.
    lam = fit.lam
    penalty = cfg.penalty if cfg.penalty != "auto" else ("snap" if tg.size else "acceleration")
    if penalty in ("snap", "crackle", "pop"):
        # z‴ is constant per interval; its jumps J at the n_int − 1 interior knots. Higher
        # orders k difference the jumps k − 4 more times, divided by h each (z⁽ᵏ⁾ ≈ Δᵏ⁻⁴J/hᵏ⁻⁴
        # per knot, weight h as the snap rows).
        mid = fit.start + (np.arange(n_int) + 0.5) * fit.h
        d3 = spline.derivative(3)(mid)
        jump = d3[1:] - d3[:-1]
        extra = {"snap": 0, "crackle": 1, "pop": 2}[penalty]
        jump = np.diff(jump, n=extra, axis=0) / fit.h**extra
        for c in range(3):
            rows.append(np.sqrt(lam / fit.h) * kron_rows(jump, c))
            rhs.append(np.zeros(jump.shape[0]))
    else:
        x, w = np.polynomial.legendre.leggauss(6)  # exact for degree ≤ 11; integrand ≤ 6
        left = fit.start + np.arange(n_int) * fit.h
        tq = (left[:, None] + 0.5 * fit.h * (x + 1)).ravel()
        wq = np.tile(0.5 * fit.h * w, n_int)
        b0, d2 = spline(tq), spline.derivative(2)(tq)
        if penalty == "jerk":
            b0, d2 = spline.derivative(1)(tq), spline.derivative(3)(tq)
        for c in range(3):
            ac2 = 0.0 if c == 0 else a * a
            rows.append(np.sqrt(lam * wq)[:, None] * kron_rows(d2 + ac2 * b0, c))
            rhs.append(np.zeros(tq.size))
    A = np.vstack(rows)
    if not cfg.estimate_bias or not tg.size:
        A = A[:, : 3 * n_coef]
    return A, np.concatenate(rhs), n_coef


def dense_solve(fit, buf, spec, cfg, gyro_target_shift=None):
    A, y, n_coef = dense_problem(fit, buf, spec, cfg, gyro_target_shift)
    x = np.linalg.lstsq(A, y, rcond=None)[0]
    coef = x[: 3 * n_coef].reshape(n_coef, 3)
    # The bias unknowns of the dense rows are body-frame already (R(θ) Pᵀ b in the rows).
    bias = x[3 * n_coef :] if x.size > 3 * n_coef else np.zeros(3)
    return coef, bias


@pytest.mark.parametrize(
    ("penalty", "lam", "gyro"),
    [
        ("snap", 1e-3, True),
        ("crackle", 1e-5, True),
        ("pop", 1e-7, True),
        ("jerk", 2.0, True),
        ("acceleration", 200.0, False),
    ],
)
def test_banded_block_equals_dense_least_squares(monkeypatch, penalty, lam, gyro):
    # One solve (IRLS_MAX_ITER = 1): with robust=None and the gyro not yet re-linearised the
    # block problem is exactly the linear least-squares problem assembled densely here.
    monkeypatch.setattr(_block, "IRLS_MAX_ITER", 1)
    buf = buffers(0, 0.0, 2.0, gyro=gyro)
    cfg = settings(penalty, lam)
    spec = spec_for(buf, 0.3, 1.4)
    (fit,) = fit_blocks(buf, [spec], cfg)
    assert fit.iterations == 1
    coef, bias = dense_solve(fit, buf, spec, cfg)
    assert coef.shape == fit.coef.shape
    assert np.abs(coef).max() > 1e-4  # a non-trivial offset field (the comparison means something)
    assert np.abs(fit.coef - coef).max() < COEF_TOLERANCE
    assert np.abs(fit.bias - bias).max() < BIAS_TOLERANCE
    if gyro:
        assert np.abs(bias - (0.01, -0.02, 0.015)).max() < 0.01  # and it is the bias we put in


def test_chunk_of_blocks_equals_dense_per_block(monkeypatch):
    # Several blocks stacked in one banded factorisation (the chunk) each equal their own dense
    # problem: stacking does not couple them.
    monkeypatch.setattr(_block, "IRLS_MAX_ITER", 1)
    buf = buffers(1, 0.0, 4.0)
    cfg = settings("snap", 1e-3)
    specs = [spec_for(buf, a, b) for a, b in ((0.0, 1.2), (0.9, 2.3), (2.0, 3.1), (2.8, 4.0))]
    fits = fit_blocks(buf, specs, cfg)
    for fit, spec in zip(fits, specs, strict=True):
        coef, bias = dense_solve(fit, buf, spec, cfg)
        assert np.abs(fit.coef - coef).max() < COEF_TOLERANCE
        assert np.abs(fit.bias - bias).max() < BIAS_TOLERANCE


def test_converged_block_is_the_fixed_point_of_the_relinearised_gyro():
    # With all iterations, the gyro targets carry the exact-minus-linear rate of the estimate
    # (the closed form `gyro_correction`). Independently: the exact body rate from the block's
    # own curve (`BlockFit.evaluate`, the general formula) in frame coordinates, minus the linear
    # model of the dense rows, shifts the dense targets; the dense solve must return the block.
    buf = buffers(2, 0.0, 2.0, bias=(0.0, 0.0, 0.0))
    # A faster turn so that the non-linear part matters.
    t = buf.t
    fast = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 0.8])) * truth(t)
    buf.quat = fast.as_quat()
    tg = buf.gyro_t
    dt = 1e-6
    rate = (
        (Rotation.from_rotvec(np.outer(tg - dt, [0, 0, 0.8])) * truth(tg - dt)).inv()
        * (Rotation.from_rotvec(np.outer(tg + dt, [0, 0, 0.8])) * truth(tg + dt))
    ).as_rotvec() / (2 * dt)
    buf.gyro_w = rate + np.random.default_rng(3).normal(0, GYRO_SIGMA, rate.shape)
    cfg = settings("snap", 1e-3)
    spec = spec_for(buf, 0.2, 1.8)
    (fit,) = fit_blocks(buf, [spec], cfg)
    assert fit.iterations > 1
    geo = fit.geodesic
    gs = slice(spec.g0, spec.g1)
    ts = buf.gyro_t[gs]
    a = 0.5 * geo.omega
    rot = rx(a * (ts - geo.t_ref))
    w_exact = fit.evaluate(ts)[1]
    exact = rot.apply(w_exact @ geo.frame)
    exact[:, 0] -= geo.omega
    z, z1 = fit.z(ts, 1)[:2]
    linear = z1 + a * np.column_stack([np.zeros(ts.size), -z[:, 2], z[:, 1]])
    shift = exact - linear
    assert np.abs(shift).max() > 1e-7  # the correction is not negligible here
    coef, bias = dense_solve(fit, buf, spec, cfg, gyro_target_shift=shift)
    # IRLS stops once coefficients move < IRLS_TOLERANCE (1e-6 rad); the fixed-point map
    # contracts, so the remaining distance is of that order: 1e-5 rad allows a factor 10.
    assert np.abs(fit.coef - coef).max() < 1e-5
    assert np.abs(fit.bias - bias).max() < 1e-5
