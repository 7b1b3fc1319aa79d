"""The block solve's factorisation, λ search and posterior kernels against their oracles.

`tests/test_block_kernels.py` checks whole chunks (compiled against numpy path); this file
checks the pieces on their own, where the oracle is exact or a textbook routine:

- `_block_kernels.factor_solve` against `scipy.linalg.cholesky_banded` / `cho_solve_banded`
  on stacked copies of block-diagonal band matrices. The kernel runs LAPACK's own algorithms
  (dpbtf2, dpbtrs) operation for operation; on this machine its results are bit-identical
  (OpenBLAS with fused multiply-adds), but whether the BLAS fuses is the BLAS's choice, so the
  test allows rounding: `FACTOR_RTOL` = 1e-13 relative on matrices of condition ≲ 1e2 (a few
  hundred operations per entry at 1.1e-16 each, amplified by the condition). Skipping blocks,
  and which other blocks share the chunk, must not change a block's numbers at all (the
  entries coupling blocks are zero): asserted bit for bit.
- `_block._grid_search` (the λ search by descent) against the full grid on unimodal sequences:
  the same minimum, the neighbours' values known, 3 evaluations plus one per step from the
  centre.
- `_block_kernels.knot_sigma` against `_block._knot_covariance` + `_block._knot_sigma_chunk`
  (the same closed forms in numpy): `SIGMA_RTOL` = 1e-12 relative (a few hundred products
  per σ, each rounded at 1.1e-16).
- `Geodesic._many` against the per-block constructor, `_interval_grams` compiled against
  its bincounts (bit-identical: the same products summed in the same order).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import cho_solve_banded, cholesky_banded
from scipy.spatial.transform import Rotation

from fusion import Geodesic
from fusion.smoother import _block_kernels as kernels
from fusion.smoother._block import (
    _B_POLY,
    _D_POLY,
    BANDWIDTH_1,
    BANDWIDTH_23,
    _grid_search,
    _interval_grams,
    _knot_covariance,
    _knot_sigma_chunk,
    _Layout,
)
from fusion.smoother._posterior import selected_inverse

FACTOR_RTOL = 1e-13  # see the module docstring
SIGMA_RTOL = 1e-12


def band_system(rng, p, sizes, scale=1.0):
    """Block-diagonal SPD band (p + 1, n) in upper storage (diagonally dominant: condition
    ≲ 1e2), blocks of `sizes` columns, and the block id of each column."""
    n = int(sum(sizes))
    blk = np.repeat(np.arange(len(sizes)), sizes)
    ab = np.zeros((p + 1, n))
    for d in range(1, p + 1):  # A[j − d, j], zero where j − d is in another block
        j = np.arange(d, n)
        same = blk[j - d] == blk[j]
        ab[p - d, d:] = np.where(same, rng.uniform(-1, 1, j.size), 0.0) * scale
    ab[p] = (2.0 * p + 1.0 + rng.uniform(0, 1, n)) * scale
    return ab, blk


def dense(ab):
    p, n = ab.shape[0] - 1, ab.shape[1]
    a = np.zeros((n, n))
    for d in range(p + 1):
        j = np.arange(p - d, n)
        a[j - (p - d), j] = ab[d, p - d :]
    return np.triu(a) + np.triu(a, 1).T


@pytest.mark.parametrize("p", [BANDWIDTH_1, BANDWIDTH_23])
def test_factor_solve_equals_lapack_per_copy(p):
    rng = np.random.default_rng(p)
    sizes = [40, 55, 31]
    data, blk = band_system(rng, p, sizes)
    pen, _ = band_system(rng, p, sizes, scale=0.3)
    lam = rng.uniform(0.1, 3.0, (4, len(sizes)))
    ridge = rng.uniform(0.0, 1e-3, lam.shape)
    rhs = rng.normal(size=(data.shape[1], 3))
    skip = np.zeros(lam.shape, dtype=bool)
    status, logdet, x, u = kernels.factor_solve(data, pen, lam, ridge, blk, rhs, skip)
    assert status == -1
    for s in range(lam.shape[0]):
        a = data + pen * lam[s, blk]
        a[p] = a[p] + ridge[s, blk]
        chol = cholesky_banded(a, lower=False, check_finite=False)
        ref = cho_solve_banded((chol, False), rhs, check_finite=False)
        np.testing.assert_allclose(x[s], ref, rtol=0, atol=FACTOR_RTOL * np.abs(ref).max())
        if s == lam.shape[0] - 1:
            np.testing.assert_allclose(u, chol, rtol=0, atol=FACTOR_RTOL * np.abs(chol).max())
        full = dense(a)
        for b in range(len(sizes)):
            sl = blk == b
            sign, ld = np.linalg.slogdet(full[np.ix_(sl, sl)])
            assert sign == 1.0
            np.testing.assert_allclose(logdet[s, b], ld, rtol=FACTOR_RTOL * 10)


def test_factor_solve_blocks_do_not_see_their_neighbours_or_skipped_blocks():
    """Bit for bit: a block's numbers alone, with neighbours, and with neighbours skipped."""
    rng = np.random.default_rng(7)
    p = BANDWIDTH_23
    sizes = [30, 44, 26]
    data, blk = band_system(rng, p, sizes)
    pen, _ = band_system(rng, p, sizes, scale=0.5)
    lam = rng.uniform(0.5, 2.0, (2, 3))
    ridge = np.zeros(lam.shape)
    rhs = rng.normal(size=(data.shape[1], 2))
    _, ld_all, x_all, _ = kernels.factor_solve(
        data, pen, lam, ridge, blk, rhs, np.zeros(lam.shape, bool)
    )
    skip = np.array([[True, False, True], [False, False, True]])
    _, ld_skip, x_skip, _ = kernels.factor_solve(data, pen, lam, ridge, blk, rhs, skip)
    mid = blk == 1
    np.testing.assert_array_equal(x_skip[:, mid], x_all[:, mid])
    np.testing.assert_array_equal(ld_skip[:, 1], ld_all[:, 1])
    np.testing.assert_array_equal(ld_skip[1, 0], ld_all[1, 0])
    # the middle block as a chunk of its own
    cols = np.flatnonzero(mid)
    alone = kernels.factor_solve(
        np.ascontiguousarray(data[:, cols]), np.ascontiguousarray(pen[:, cols]),
        lam[:, 1:2], ridge[:, 1:2], np.zeros(cols.size, np.int64),
        np.ascontiguousarray(rhs[cols]), np.zeros((2, 1), bool),
    )  # fmt: skip
    np.testing.assert_array_equal(alone[2], x_all[:, mid])
    np.testing.assert_array_equal(alone[1][:, 0], ld_all[:, 1])


def test_factor_solve_reports_a_matrix_that_is_not_positive_definite():
    rng = np.random.default_rng(3)
    data, blk = band_system(rng, 6, [20, 20])
    data[6, 25] = -1.0
    status = kernels.factor_solve(
        data, np.zeros_like(data), np.ones((1, 2)), np.zeros((1, 2)), blk,
        np.ones((40, 1)), np.zeros((1, 2), bool),
    )[0]  # fmt: skip
    assert status == 25


def unimodal(rng, n_grid, n_blocks):
    """Values (n_grid, n_blocks): strictly decreasing then increasing (or monotone)."""
    out = np.empty((n_grid, n_blocks))
    for b in range(n_blocks):
        m = rng.integers(0, n_grid)
        steps = rng.uniform(0.1, 5.0, n_grid)
        x = np.abs(np.arange(n_grid) - m)
        out[:, b] = np.array([steps[: k + 1].sum() for k in x]) + (b % 3) * 100.0
    return out


@pytest.mark.parametrize("n_grid", [3, 9, 12])
def test_grid_search_finds_the_full_grids_minimum_and_its_neighbours(n_grid):
    rng = np.random.default_rng(n_grid)
    n_blocks = 400
    f = unimodal(rng, n_grid, n_blocks)
    sel = rng.uniform(size=n_blocks) < 0.9
    calls = []

    def evaluate(k, skip):
        calls.append((~skip).sum(axis=1))
        return f[k, np.arange(n_blocks)]

    best, seen = _grid_search(evaluate, n_grid, sel)
    ref = np.argmin(f, axis=0)
    np.testing.assert_array_equal(best[sel], ref[sel])
    cols = np.flatnonzero(sel)
    k = np.clip(best[cols], 1, n_grid - 2)
    for d in (-1, 0, 1):  # the parabola's points are exact
        np.testing.assert_array_equal(seen[k + d, cols], f[k + d, cols])
    np.testing.assert_array_equal(calls[0], sel.sum())  # 3 points, searched blocks only
    # descent from the centre: 3 points, one more per grid step the minimum lies beyond it
    # (to see that it is one), none past the grid's end
    c = n_grid // 2
    evaluated = np.isfinite(seen[:, cols]).sum(axis=0)
    assert (evaluated >= 3).all()
    assert (evaluated <= 3 + np.abs(ref[cols] - c)).all()
    assert len(calls) <= 1 + np.abs(ref[cols] - c).max()


def test_knot_sigma_kernel_equals_the_numpy_closed_form():
    rng = np.random.default_rng(5)
    n_int = np.array([12, 9, 15])
    lay = _Layout(n_int)
    k = lay.n_coef_total
    a1, _ = band_system(rng, BANDWIDTH_1, [int(c) for c in n_int + 3])
    a23, _ = band_system(rng, BANDWIDTH_23, [int(2 * c) for c in n_int + 3])
    chol_1 = cholesky_banded(a1, lower=False)
    chol_23 = cholesky_banded(a23, lower=False)
    h = np.array([0.05, 0.04, 0.025])
    start = np.array([0.0, 0.45, 0.8])
    t_ref = start + 0.5 * h * n_int
    omega = np.array([0.3, 0.0, 1.2])
    frames = Rotation.random(3, random_state=1).as_matrix()
    coef = rng.normal(scale=0.05, size=(k, 3))
    schur = np.array([np.eye(3) * 4.0 + 0.3 * np.outer(v, v) for v in rng.normal(size=(3, 3))])
    ainv_1 = rng.normal(scale=0.1, size=k)
    ainv_23 = rng.normal(scale=0.1, size=(2 * k, 2))
    for with_schur in (False, True):
        factors = dict(chol_1=chol_1, chol_23=chol_23, schur=schur if with_schur else None)
        factors.update(ainv_1=ainv_1, ainv_23=ainv_23)
        cov = _knot_covariance(factors, lay, n_int, h)
        ref = _knot_sigma_chunk(coef, lay, start, h, cov, frames, t_ref, omega)
        out = kernels.knot_sigma(
            selected_inverse(chol_1), selected_inverse(chol_23), n_int, lay.cstart, h, start,
            t_ref, omega, frames, coef, with_schur, schur, ainv_1, ainv_23,
        )  # fmt: skip
        np.testing.assert_allclose(out, ref, rtol=SIGMA_RTOL, atol=0)


def test_geodesic_many_equals_the_constructor():
    rng = np.random.default_rng(2)
    t_ref = rng.uniform(0, 10, 5)
    quat = Rotation.random(5, random_state=3).as_quat()
    rate = rng.normal(size=(5, 3))
    rate[2] = 0.0  # ω = 0: e₁ as the axis, as the constructor
    many = Geodesic._many(t_ref, quat, rate)
    for b, g in enumerate(many):
        ref = Geodesic(t_ref[b], Rotation.from_quat(quat[b]), rate[b])
        assert g.t_ref == ref.t_ref and g.omega == pytest.approx(ref.omega, rel=1e-15)
        np.testing.assert_array_equal(g.rate, ref.rate)
        np.testing.assert_array_equal(g._start_quat, ref._start_quat)
        np.testing.assert_allclose(g.start.as_quat(), ref.start.as_quat(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(g.frame, ref.frame, rtol=0, atol=1e-15)
        t = np.linspace(-1, 1, 7) + t_ref[b]
        np.testing.assert_allclose(g.quat(t), ref.quat(t), rtol=0, atol=1e-15)


def test_interval_moments_kernel_is_bit_identical_to_the_bincounts():
    rng = np.random.default_rng(4)
    gi = np.sort(rng.integers(0, 50, 3000))
    u = rng.uniform(size=gi.size)
    w = rng.uniform(0.5, 2.0, gi.size)
    pairs = [(_D_POLY, _D_POLY), (_B_POLY, _B_POLY), (_B_POLY, _D_POLY)]
    fast = _interval_grams(gi, 50, u, w, pairs, compiled=True)
    ref = _interval_grams(gi, 50, u, w, pairs, compiled=False)
    for a, b in zip(fast, ref, strict=True):
        np.testing.assert_array_equal(a, b)


def test_bias_border_kernel_is_bit_identical_to_the_bincount():
    """`fit_blocks`'s numpy expressions for the border, against the kernel (same order)."""
    rng = np.random.default_rng(8)
    g, n = 500, 3 * 40
    d_g, b_g = rng.normal(size=(g, 4)), rng.uniform(size=(g, 4))
    ag, wg = rng.uniform(0, 0.5, g), np.full(g, 1e4)
    theta = rng.uniform(-1, 1, g)
    cs, sn = np.cos(theta), np.sin(theta)
    cb = np.sort(rng.integers(0, 36, g))
    wc, wsn = wg * cs, wg * sn
    ab_ = ag[:, None] * b_g
    pp = d_g * wc[:, None] + ab_ * wsn[:, None]
    qq = ab_ * wc[:, None] - d_g * wsn[:, None]
    rows = 3 * (cb[:, None] + np.arange(4))
    parts = ((0, 0, d_g * wg[:, None]), (1, 1, pp), (1, 2, qq), (2, 1, -qq), (2, 2, pp))
    bidx = np.concatenate([((rows + c) * 3 + k).ravel() for c, k, _ in parts])
    bval = np.concatenate([v.ravel() for _, _, v in parts])
    ref = np.bincount(bidx, bval, minlength=3 * n).reshape(n, 3)
    np.testing.assert_array_equal(kernels.bias_border(d_g, b_g, ag, wg, cs, sn, cb, n), ref)


def test_gated_residual_kernel_equals_the_numpy_general_path():
    """`fit_blocks`'s numpy path for gated samples (x = γ'·cay(R₁z) against the sample in the
    block frame), its expressions copied here, against the kernel: 1e-12 relative (a few
    quaternion products, each rounded at 1e-16; the angles are well conditioned)."""
    from fusion._quat import qangle, qconj, qmul
    from fusion._spline import curve_from_offset
    from fusion.smoother._block import _basis, _EntryGeodesic, _gather_z

    rng = np.random.default_rng(9)
    nb, n, k = 3, 60, 40
    t_ref = np.array([1.0, 2.5, 4.0])
    omega = np.array([0.4, 0.0, 1.1])
    p_quat = Rotation.random(nb, random_state=4).as_quat()
    c_conj = Rotation.random(nb, random_state=5).as_quat()
    blk = np.sort(rng.integers(0, nb, n))
    t = t_ref[blk] + rng.uniform(-1, 1, n)
    quat = Rotation.random(n, random_state=6).as_quat()  # far from γ, as gated samples are
    sigma = rng.uniform(0.003, 0.02, n)
    coef = rng.normal(scale=0.1, size=(k, 3))
    cb = rng.integers(0, k - 4, n)
    b_o = _basis(rng.uniform(size=n))[0]
    far = np.flatnonzero(rng.uniform(size=n) < 0.5)
    out = np.full(n, np.nan)
    kernels.gated_residual(coef, far, cb, b_o, t, quat, blk, t_ref, omega, p_quat, c_conj,
                           sigma, out)  # fmt: skip
    half = 0.5 * (t[far] - t_ref[blk[far]]) * omega[blk[far]]
    turn = np.column_stack([np.sin(half), np.zeros((far.size, 2)), np.cos(half)])
    geo = _EntryGeodesic(t_ref[blk[far]], omega[blk[far]], qmul(c_conj[blk[far]], turn))
    zf = _gather_z(coef, cb[far], b_o[far])
    q = curve_from_offset(geo, t[far], zf)[0]
    pq = p_quat[blk[far]]
    ref = qangle(qmul(qconj(q), qmul(qmul(qconj(pq), quat[far]), pq))) / sigma[far]
    np.testing.assert_allclose(out[far], ref, rtol=1e-12)
    assert np.isnan(np.delete(out, far)).all()  # only the entries asked for


def test_interval_bands_kernel_is_bit_identical_to_layout_add_and_split():
    rng = np.random.default_rng(10)
    lay = _Layout(np.array([7, 12, 5]))
    comps = [(0, 0), (1, 1), (2, 2), (1, 2), (2, 1)]
    grams = rng.normal(size=(len(comps), lay.n_int_total, 16))
    ref_1, ref_23 = lay.split(lay.add([(g, *c) for g, c in zip(grams, comps, strict=True)]))
    band_1 = np.zeros_like(ref_1)
    band_23 = np.zeros_like(ref_23)
    kernels.interval_bands(
        band_1, band_23, BANDWIDTH_1, BANDWIDTH_23, lay.int_base, grams, np.array(comps)
    )
    np.testing.assert_array_equal(band_1, ref_1)
    np.testing.assert_array_equal(band_23, ref_23)


def test_orientation_bands_kernel_equals_the_numpy_grams():
    """The numpy path's orientation terms (interval gram through bincount moments, then
    `_Layout.add` + `split`; the rhs by bincount) against the kernel: 1e-13 relative (the
    moments are the same sums; the gram's 7-term products are rounded in another order)."""
    from fusion.smoother._block import _basis, _interval_gram, _product_poly

    rng = np.random.default_rng(11)
    lay = _Layout(np.array([20, 31, 12]))
    n = 2500
    gi = np.sort(rng.integers(0, lay.n_int_total, n))
    u = rng.uniform(size=n)
    w = rng.uniform(0.0, 3.0, n) * (rng.uniform(size=n) > 0.05)  # some weights 0 (gated)
    f = rng.normal(scale=0.02, size=(n, 3))
    b_o = _basis(u)[0]
    cb = lay.int_base[gi]
    goo = _interval_gram(gi, lay.n_int_total, u, w, _B_POLY, _B_POLY)
    ref_1, ref_23 = lay.split(lay.add([(goo, 0, 0), (goo, 1, 1), (goo, 2, 2)]))
    rhs_idx = (3 * (cb[:, None] + np.arange(4))[:, :, None] + np.arange(3)).ravel()
    bf = (b_o[:, :, None] * f[:, None, :]).reshape(-1, 12)
    ref_rhs = np.bincount(rhs_idx, (w[:, None] * bf).ravel(), minlength=lay.n)
    band_1, band_23, rhs = np.zeros_like(ref_1), np.zeros_like(ref_23), np.zeros(lay.n)
    conv = _product_poly(_B_POLY.tobytes(), _B_POLY.tobytes(), 4, 4)
    kernels.orientation_bands(
        band_1, band_23, rhs, BANDWIDTH_1, BANDWIDTH_23, cb, gi, lay.int_base, u, b_o, w, f, conv
    )
    for a, b in ((band_1, ref_1), (band_23, ref_23), (rhs, ref_rhs)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * np.abs(b).max())


def test_chart_distance_is_the_angle_to_the_geodesic():
    """`chart_and_distance`'s tan(d/2) against the numpy path's distance (`qangle` of
    γ(t)⁻¹ x, `fit_blocks(compiled=False)`): 2·atan(tan(d/2)) = d to 1e-14 rad (a dozen
    rounded products per sample); a half turn (r_w = 0 in exact arithmetic) and samples on
    both sides of the gate included."""
    from fusion._quat import qangle, qconj, qexp, qmul
    from fusion.smoother._block import _block_frames

    rng = np.random.default_rng(7)
    nb, per = 4, 60
    blk = np.repeat(np.arange(nb), per)
    t = np.tile(np.linspace(0.0, 2.0, per), nb) + np.repeat(np.arange(nb) * 1.5, per)
    t_ref = np.arange(nb) * 1.5 + 1.0
    centre = Rotation.random(nb, random_state=3).as_quat()
    rate = rng.normal(scale=0.5, size=(nb, 3))
    rate[1] = 0.0  # a block at rest (ω = 0: the frame's axis is e₁)
    geo = qmul(centre[blk], qexp((t - t_ref[blk])[:, None] * rate[blk]))
    noise = rng.normal(scale=0.2, size=(t.size, 3))  # up to ~0.6 rad: both sides of 0.3
    quat = qmul(geo, qexp(noise))
    quat[5] = qmul(geo[5], np.array([1.0, 0.0, 0.0, 0.0]))  # a half turn
    _, _, p_quat, omega, c_conj = _block_frames(t_ref, centre, rate)
    f, tan_half = np.empty((t.size, 3)), np.empty(t.size)
    kernels.chart_and_distance(
        t, quat, blk, t_ref, omega, p_quat, c_conj, np.arange(t.size), f, tan_half
    )
    ref = qangle(qmul(qconj(geo), quat))
    np.testing.assert_allclose(2.0 * np.arctan(tan_half), ref, rtol=0, atol=1e-14)
    assert (ref > 0.3).any() and (ref < 0.3).any()
    assert tan_half[5] > 1e12  # ∞ or its rounding
    # the chart coordinates are the Cayley map's: |f| = 2 tan(d/2)
    ok = tan_half < 1e6
    np.testing.assert_allclose(np.linalg.norm(f[ok], axis=1), 2.0 * tan_half[ok], rtol=1e-12)


def test_block_frames_kernel_equals_the_numpy_passes():
    """`kernels.block_frames` against `_block_frames(compiled=False)` (parallel_frames,
    scipy's from_matrix, qmul): frames, quaternions and ω bit-identical (the same formulas
    in the same order, scipy's choice of formula on ties included: rates along the axes
    and ω = 0); c' to 1e-15 (two quaternion products, associated in another order)."""
    from fusion.smoother._block import _block_frames

    rng = np.random.default_rng(11)
    nb = 500
    centre = Rotation.random(nb, random_state=2).as_quat()
    rate = rng.normal(size=(nb, 3))
    rate[:3] = 0.0
    rate[3:8] = [[1, 0, 0], [0, -1, 0], [0, 0, 2], [1, 1, 0], [0, 1, 1]]
    t_ref = np.arange(nb, dtype=float)
    ref = _block_frames(t_ref, centre, rate, compiled=False)
    out = _block_frames(t_ref, centre, rate, compiled=True)
    for a, b in zip(ref[1:4], out[1:4], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(out[4], ref[4], rtol=0, atol=1e-15)
    for g, h in zip(ref[0], out[0], strict=True):
        np.testing.assert_array_equal(g.frame, h.frame)
        assert g.omega == h.omega and g.t_ref == h.t_ref


def test_gyro_groups_keep_every_sample_and_never_straddle_a_gap():
    """`_gyro_groups`: a 1 kHz block (with a 20 ms dropout) becomes 5-sample means, the
    group before the dropout short; a 200 Hz block is left as it is; a block overlapping
    the first (as blocks of a chunk do) gets its own groups; every sample's weight and
    value is in exactly one group of each block (Σ weights and Σ weight·mean per block
    equal the samples' to rounding)."""
    from types import SimpleNamespace

    from fusion.smoother._block import _gyro_groups
    from fusion.smoother._inputs import GYRO_GROUP_SPACING, gyro_groups

    rng = np.random.default_rng(4)
    t0 = np.arange(0.0, 1.0, 0.001)
    t0 = t0[(t0 < 0.4032) | (t0 > 0.4232)]  # a 20 ms dropout after a partial group
    t1 = 1.0 + np.arange(0.0, 1.0, 0.005)  # 200 Hz: not grouped
    t2 = 2.0 + np.arange(0.0, 1.0, 0.001) + rng.uniform(-1e-4, 1e-4, 1000)  # jittered
    t = np.concatenate([t0, t1, t2])
    w = rng.normal(size=(t.size, 3))
    n0, n1 = t0.size, t1.size
    g0 = np.array([0, n0, n0 + n1, n0 - 300])  # the last: t0's last 300 samples again
    g1 = np.array([n0, n0 + n1, t.size, n0])
    buf = SimpleNamespace(gyro_t=t, gyro_w=w)
    sigma = 0.01
    tg, wg_mean, bg, weight = _gyro_groups(buf, g0, g1, sigma)
    # the compiled pass against numpy's bincount over the same groups, stream by stream
    first, t_mean, w_mean, size, stream = gyro_groups(t, w, g0, g1)
    np.testing.assert_array_equal(stream, bg)
    for b in range(4):
        idx = np.arange(g0[b], g1[b])
        gid = np.cumsum(np.isin(idx, first[stream == b])) - 1
        sel = stream == b
        np.testing.assert_array_equal(size[sel], np.bincount(gid))
        np.testing.assert_allclose(t_mean[sel], np.bincount(gid, t[idx]) / size[sel], rtol=1e-15)
        for c in range(3):
            np.testing.assert_allclose(
                w_mean[sel, c], np.bincount(gid, w[idx, c]) / size[sel], rtol=1e-13, atol=1e-15
            )
        np.testing.assert_allclose(weight[sel].sum() * sigma**2, idx.size, rtol=1e-12)
        np.testing.assert_allclose(
            (weight[sel, None] * wg_mean[sel]).sum(axis=0) * sigma**2,
            w[idx].sum(axis=0),
            rtol=1e-12,
        )
    np.testing.assert_array_equal(tg[bg == 1], t1)  # unchanged
    assert (weight[bg == 1] == 1.0 / sigma**2).all()
    count = np.rint(weight * sigma**2).astype(int)
    assert (count[bg == 0] <= round(GYRO_GROUP_SPACING / 0.001)).all()
    assert np.count_nonzero(count[bg == 0] < 5) == 2  # before the dropout and at the end
    gap_lo, gap_hi = t0[t0 < 0.41].max(), t0[t0 > 0.41].min()
    assert not ((tg > gap_lo) & (tg < gap_hi)).any()  # no group mean inside the dropout
    for b in (0, 2, 3):
        assert np.all(np.diff(tg[bg == b]) > 0)


@pytest.mark.parametrize("compiled", [True, False])
def test_difference_split_equals_the_chunks_own_band(compiled):
    """The chunk's difference penalty from its blocks' cached patterns at h = 1, side by
    side and scaled (`_difference_split`), against `_difference_band` of the whole chunk
    at its knot spacings, split: equal to 1e-15 relative (one rounding of the scale per
    entry instead of one per summed stencil product)."""
    from fusion.smoother._block import _difference_band, _difference_split, _layout

    n_int = np.array([40, 41, 40, 39, 7], dtype=np.intp)
    h = np.array([0.05, 0.049, 0.0501, 0.0512, 0.03])
    order = np.array([6, 6, 5, 4, 6], dtype=np.intp)
    lay = _layout(n_int.tobytes())
    ref = lay.split(_difference_band(lay, h, order, compiled))
    out = _difference_split(lay, n_int, h, order, compiled)
    for a, b in zip(ref, out, strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-15 * np.abs(a).max())
