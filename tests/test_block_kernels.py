"""The block solve's compiled path (`fusion.smoother._block_kernels`) against its numpy path.

`fit_blocks(..., compiled=True)` (the default) runs the per-sample passes in numba kernels;
``compiled=False`` runs the numpy implementation they replace, the oracle here. Both solve the
same equations with the same LAPACK calls; they differ only in the order of floating-point
operations (a gram summed per sample instead of through interval moments, fused quaternion
products, sin(x)/x instead of numpy's sinc, ...): ~1e-16 relative per entry of the normal
equations. Carried through a banded Cholesky of condition ≲ 1e4 for snap (the penalty against
the data; measured with `numpy.linalg.cond` on these blocks) that is ≲ 1e-12 relative in the
solution; the default with a gyro, pop (Σ|Δ⁶c|²/h¹¹), is conditioned worse, and the two paths
then differ by up to 1.8e-11 (measured, Cauchy IRLS and a gyro gap):

- coefficients, bias: `RTOL` = 1e-10 relative to the largest entry of the block; µ and the
  geodesics (no penalty in them): `GEODESIC_RTOL` = 1e-12;
- λ of the evidence search: its parabola vertex is a ratio of differences of −2 log p (values
  of order 1e3–1e5 whose rounding is ~1e-16 · 1e5): measured ≤ 2e-12 relative in λ;
  `LAM_RTOL` = 1e-9. The coefficients are sensitive to λ at that level: perturbing λ by
  7.5e-14 relative moves the numpy path's own coefficients by 1e-10 relative on these blocks
  (measured: a sensitivity of ~1e3), and the compiled path differs by ≤ 3.5e-10 with snap and
  ≤ 5e-8 with pop (measured): `LAM_COEF_RTOL` = `LAM_RTOL` × 1e3 = 1e-6;
- posterior σ at the knots: the numpy path's Jacobian is forward differences of step
  `SIGMA_JACOBIAN_STEP` = 1e-7, the compiled path's the closed form (`_frame_jacobian`); they
  differ by the differences' truncation, O(step · second derivative / first) ~1e-8 relative,
  plus their rounding (~1e-16 amplified by 1/step, 1e-9) (measured ≤ 4.3e-8 relative in σ):
  `SIGMA_RTOL` = 1e-7.

Any formula error (a wrong sign, a basis row off by one, a missed weight) shows at 1e-4 or
worse, far above these bounds. Flags (outlier, gated) and iteration counts must agree exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.smoother import _block_kernels
from fusion.smoother._block import (
    LAMBDA_GRID_HALF,
    LAMBDA_GRID_STEP,
    SIGMA_JACOBIAN_STEP,
    BlockSpec,
    SampleBuffers,
    SolverSettings,
    _basis,
    _difference_band,
    _Layout,
    fit_blocks,
)

DEG = np.pi / 180
GYRO_SIGMA = 0.01
SIGMA = np.array([0.2 * DEG, 1.0 * DEG])  # imu, camera

RTOL = 1e-10  # see the module docstring
GEODESIC_RTOL = 1e-12
LAM_RTOL = 1e-9
LAM_COEF_RTOL = 1e-6
SIGMA_RTOL = 1e-7
assert SIGMA_JACOBIAN_STEP == 1e-7  # the step SIGMA_RTOL is derived from


def truth(t):
    e = np.column_stack(
        [0.4 * np.sin(0.9 * t) + 0.3 * t, 0.08 * np.sin(1.7 * t + 1), 0.06 * np.cos(1.3 * t)]
    )
    return Rotation.from_euler("ZYX", e)


def body_rate(t, dt=1e-6):
    return (truth(t - dt).inv() * truth(t + dt)).as_rotvec() / (2 * dt)


def buffers(seed, t1=6.0, flips=0, outliers=0, gyro_gap=None):
    """Attitude 60 Hz (every third sample a camera's), gyro 150 Hz with a bias; `flips`
    half-turn samples (gated), `outliers` 10σ camera samples (IRLS), gyro missing in
    `gyro_gap` (lo, hi)."""
    rng = np.random.default_rng(seed)
    to = np.arange(0.0, t1 + 1e-9, 1 / 60)
    src = (np.arange(to.size) % 3 == 0).astype(np.int64)
    noise = rng.normal(0, 1, (to.size, 3)) * SIGMA[src][:, None]
    cam = np.flatnonzero(src == 1)
    bad = rng.choice(cam, flips + outliers, replace=False)
    noise[bad[:outliers]] *= 10.0
    x = truth(to) * Rotation.from_rotvec(noise)
    q = x.as_quat()
    flipped = x[bad[outliers:]] * Rotation.from_rotvec([np.pi, 0, 0])
    q[bad[outliers:]] = flipped.as_quat()
    tg = np.arange(0.0, t1 + 1e-9, 1 / 150)
    if gyro_gap is not None:
        tg = tg[(tg < gyro_gap[0]) | (tg > gyro_gap[1])]
    wg = body_rate(tg) + np.array([0.01, -0.02, 0.015]) + rng.normal(0, GYRO_SIGMA, (tg.size, 3))
    return SampleBuffers(to, q, SIGMA[src], np.arange(to.size), src, tg, wg.reshape(-1, 3))


def specs_for(buf, edges):
    out = []
    for start, end in edges:
        i0, i1 = np.searchsorted(buf.t, start, "left"), np.searchsorted(buf.t, end, "right")
        g0 = np.searchsorted(buf.gyro_t, start, "left")
        g1 = np.searchsorted(buf.gyro_t, end, "right")
        out.append(BlockSpec(start, end, int(i0), int(i1), int(g0), int(g1)))
    return out


#: Overlapping blocks of the chunk (window 2 s, overlap 0.5 s, last one shorter).
EDGES = [(0.0, 2.0), (1.5, 3.5), (3.0, 5.0), (4.5, 6.0)]


def settings(penalty="auto", robust="huber", select=False, bias=True, lam=1e-3):
    return SolverSettings(
        0.05, dict(acceleration=200.0, jerk=2.0, snap=lam, crackle=lam, pop=lam), penalty,
        GYRO_SIGMA, robust, 2.5,
        bias, select,
    )  # fmt: skip


def assert_close(a, b, rtol):
    scale = max(float(np.abs(b).max(initial=0.0)), 1e-300)
    np.testing.assert_allclose(a, b, rtol=0, atol=rtol * scale)


def compare(buf, specs, cfg, coef_rtol=RTOL):
    fast = fit_blocks(buf, specs, cfg, compiled=True)
    ref = fit_blocks(buf, specs, cfg, compiled=False)
    assert len(fast) == len(ref)
    for f, r in zip(fast, ref, strict=True):
        assert f.iterations == r.iterations
        np.testing.assert_array_equal(f.outlier, r.outlier)
        np.testing.assert_array_equal(f.gated, r.gated)
        assert f.bias_estimated == r.bias_estimated
        np.testing.assert_allclose(f.lam, r.lam, rtol=LAM_RTOL if cfg.select_lambda else RTOL)
        assert_close(f.coef, r.coef, coef_rtol)
        assert_close(f.bias, r.bias, coef_rtol)
        np.testing.assert_allclose(f.mu, r.mu, rtol=GEODESIC_RTOL)
        assert_close(f.geodesic.rate, r.geodesic.rate, GEODESIC_RTOL)
        assert_close(f.geodesic.start.as_quat(), r.geodesic.start.as_quat(), GEODESIC_RTOL)
        assert_close(f.knot_sigma, r.knot_sigma, SIGMA_RTOL)
    return fast, ref


@pytest.mark.parametrize("penalty", ["auto", "pop", "crackle", "snap", "jerk", "acceleration"])
def test_compiled_equals_numpy_fixed_lambda(penalty):
    buf = buffers(0)
    compare(buf, specs_for(buf, EDGES), settings(penalty))


@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_compiled_equals_numpy_with_outliers_and_irls(robust):
    buf = buffers(1, flips=3, outliers=6)
    fast, _ = compare(buf, specs_for(buf, EDGES), settings(robust=robust))
    # the case is what it claims: gated flips, IRLS iterations beyond the first
    assert sum(int(f.gated.sum()) for f in fast) >= 3
    assert max(f.iterations for f in fast) > 1


def test_compiled_equals_numpy_with_gyro_gap_and_no_gyro_block():
    # a hole in the gyro inside block 1, and no gyro at all in the last block
    buf = buffers(2, gyro_gap=(2.2, 2.9))
    keep = buf.gyro_t < 4.45
    buf.gyro_t, buf.gyro_w = buf.gyro_t[keep], buf.gyro_w[keep]
    fast, _ = compare(buf, specs_for(buf, EDGES), settings())
    assert fast[-1].n_gyro == 0 and not fast[-1].bias_estimated


def test_compiled_equals_numpy_without_bias_and_without_robust_loss():
    buf = buffers(3)
    compare(buf, specs_for(buf, EDGES), settings(robust=None, bias=False))


def test_compiled_equals_numpy_lambda_search():
    buf = buffers(4, flips=1, outliers=3)
    fast, _ = compare(buf, specs_for(buf, EDGES), settings(select=True, lam=1.0), LAM_COEF_RTOL)
    lams = [f.lam for f in fast]
    # chosen per block inside the grid around the centre 1, not at an edge
    half = 10.0 ** (LAMBDA_GRID_HALF * LAMBDA_GRID_STEP)
    assert len(set(lams)) == len(lams) and all(1.01 / half < lam < 0.99 * half for lam in lams)


def test_basis_kernel_is_bit_identical_to_numpy():
    # the same operations in the same order: equal bits, ends of the interval included
    u = np.concatenate([[0.0, 1.0, 0.5, 1e-300, 1.0 - 1e-16], np.random.default_rng(0).random(999)])
    for fast, ref in zip(_basis(u, compiled=True), _basis(u, compiled=False), strict=True):
        np.testing.assert_array_equal(fast, ref)


def test_first_minimum_is_lexsorts_first_per_block():
    # ties (small integer keys) and blocks without live samples (all keys inf) included
    rng = np.random.default_rng(1)
    for _ in range(50):
        n = int(rng.integers(1, 8))
        blk = np.sort(np.concatenate([np.arange(n), rng.integers(0, n, 200)]))
        key = np.where(rng.random(blk.size) < 0.3, np.inf, rng.integers(0, 4, blk.size) * 1.0)
        key[blk == 0] = np.inf
        order = np.lexsort((key, blk))
        out = np.empty(n, dtype=np.intp)
        _block_kernels.first_minimum(blk, key, n, out)
        np.testing.assert_array_equal(out, order[np.searchsorted(blk[order], np.arange(n))])


def test_difference_band_kernel_is_bit_identical_to_bincount():
    # blocks of several orders (pop, crackle, snap, none) and lengths in one chunk
    n_int = np.array([40, 3, 25, 7, 12])
    order = np.array([6, 6, 5, 0, 4])
    h = np.array([0.05, 0.04, 0.05, 0.03, 0.045])
    lay = _Layout(n_int)
    fast = _difference_band(lay, h, order, compiled=True)
    np.testing.assert_array_equal(fast, _difference_band(lay, h, order, compiled=False))
    assert np.count_nonzero(fast) > 0


def test_block_kernels_are_cached():
    # cache=True on every kernel: a fresh process loads machine code instead of compiling
    for name in _block_kernels.__all__:
        kernel = getattr(_block_kernels, name)
        assert kernel._cache.__class__.__name__ != "NullCache", name
