"""Posterior σ of the block systems: selected inversion, dense oracle, calibration."""

import numpy as np
import pytest
from scipy.linalg import cholesky_banded
from test_smoother import body_rate, make_data, truth
from test_smoother_dense import buffers, dense_problem, settings, spec_for

from fusion import AttitudeSmoother
from fusion.smoother import _block
from fusion.smoother._block import _basis, fit_blocks
from fusion.smoother._posterior import selected_inverse, selected_inverse_reference

DEG = np.pi / 180


@pytest.mark.parametrize(("p", "n"), [(4, 40), (9, 61), (1, 7), (9, 10)])
def test_selected_inverse_equals_the_dense_inverse(p, n):
    rng = np.random.default_rng(p * n)
    a = np.zeros((n, n))
    for d in range(min(p, n - 1) + 1):
        v = rng.normal(size=n - d) * 0.3
        a += np.diag(v, d) + (np.diag(v, -d) if d else 0)
    a += np.eye(n) * (p + 2)  # diagonally dominant: SPD
    band = np.zeros((p + 1, n))
    for d in range(p + 1):
        j = np.arange(p - d, n)
        band[d, p - d :] = a[j - (p - d), j]
    chol = cholesky_banded(band)
    # Both are exact algorithms in floating point on a well-conditioned matrix (cond < 10):
    # they agree to a few ulps of the O(0.1) entries.
    assert np.abs(selected_inverse(chol) - selected_inverse_reference(chol)).max() < 1e-13


def test_knot_sigma_equals_the_dense_posterior(monkeypatch):
    # The dense rows of `test_smoother_dense` (scipy B-splines): posterior covariance of the
    # coefficients and bias = (AᵀA)⁻¹ (rows already weighted by 1/σ); at each knot the
    # (z, z′) covariance follows from the basis, and σ from the same Jacobian. The banded
    # pipeline (selected inverse + Schur term of the bias) must give the same σ.
    monkeypatch.setattr(_block, "IRLS_MAX_ITER", 1)
    buf = buffers(0, 0.0, 2.0)
    cfg = settings("snap", 1e-3)
    spec = spec_for(buf, 0.3, 1.4)
    (fit,) = fit_blocks(buf, [spec], cfg)
    a, _, n_coef = dense_problem(fit, buf, spec, cfg)
    cov = np.linalg.inv(a.T @ a)[: 3 * n_coef, : 3 * n_coef]  # bias marginalised out
    k = n_coef - 3
    knot_cov = np.zeros((k + 1, 6, 6))
    for m in range(k + 1):
        j = min(m, k - 1)
        b, d, _ = _basis(np.array([float(m - j)]))
        t_map = np.zeros((6, 3 * n_coef))
        for c in range(3):
            t_map[c, 3 * j + c : 3 * (j + 4) + c : 3] = b[0]
            t_map[3 + c, 3 * j + c : 3 * (j + 4) + c : 3] = d[0] / fit.h
        knot_cov[m] = t_map @ cov @ t_map.T
    banded = fit.knot_sigma.copy()
    fit.set_knot_sigma(knot_cov)
    # The banded solve's relative ridge (1e-10) and round-off: 1e-6 relative is far below
    # any assembly error (a missing Schur term changes σ of ω by > 10 %).
    np.testing.assert_allclose(banded, fit.knot_sigma, rtol=1e-6)
    assert np.all(banded > 0)


def test_block_sigma_is_calibrated_on_clean_data():
    # Blocks alone (no track-level model), clean IMU 0.2° + gyro 0.01 rad/s at 200 Hz with a
    # constant bias: the stated σ's are the truth's, λ by evidence: |error| < 1σ in 68 % ± 10 %
    # per axis, attitude and ω (measured 0.68–0.73 over seeds 0–5).
    cover_r, cover_w = [], []
    for seed in range(4):
        ori, gyro = make_data(seed, duration=12.0, gyro_bias=np.array([0.01, -0.02, 0.005]))
        res = AttitudeSmoother(track_level=False).fit(ori, gyro)
        t = np.arange(0.5, 11.5, 0.013)
        e = (res.attitude(t).inv() * truth(t)).as_rotvec()
        ew = res.angular_velocity(t) - body_rate(t)
        sr, sw = res.sigma(t)
        cover_r.append(np.abs(e) < sr)
        cover_w.append(np.abs(ew) < sw)
    fr = np.concatenate(cover_r).mean(axis=0)
    fw = np.concatenate(cover_w).mean(axis=0)
    assert np.all(np.abs(fr - 0.68) <= 0.10), fr
    assert np.all(np.abs(fw - 0.68) <= 0.10), fw


def test_interpolation_has_no_sigma():
    ori, _ = make_data(1, duration=3.0, gyro=False)
    res = AttitudeSmoother(smoothing=None).fit(ori)
    sr, sw = res.sigma(np.array([1.0, 2.0]))
    assert np.isnan(sr).all() and np.isnan(sw).all()
