"""The track solve's compiled kernels (`fusion.smoother._track_kernels`) against the numpy
expressions they replace (kept here as the oracles).

Most kernels run the numpy expressions' operations in the same order (element-wise
products, sequential sums, IEEE square roots and divisions: numba adds no fused
multiply-adds by default), so they are asserted bit for bit. `predicted_variance` replaces
an ``einsum`` whose summation order is numpy's own choice: equal to rounding, 1e-12
relative to the sum of the magnitudes of the summed terms (≤ 12 additions at 1.1e-16 each).
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit
from scipy.spatial.transform import Rotation
from track_oracle import make_drive

from fusion.smoother import _track as T
from fusion.smoother import _track_kernels as K
from fusion.smoother._inputs import gyro_groups

SOURCES = [T.DEFAULT_SOURCE_MODELS["camera"], T.DEFAULT_SOURCE_MODELS["imu"]]


def numpy_solve(diag, upper, rhs, want_cov):
    """`_track._solve` before `solve_scaled`: the Jacobi scaling in numpy."""
    scale = 1.0 / np.sqrt(np.diagonal(diag, axis1=1, axis2=2))
    d_s = diag * scale[:, :, None] * scale[:, None, :]
    u_s = upper * scale[:-1, :, None] * scale[1:, None, :]
    status, x, cov, cov_next, pivot, pivot_rhs = K.solve_block_tridiagonal(
        d_s, u_s, rhs * scale, want_cov
    )
    last = scale[-1]
    x = x * scale
    cov = cov * scale[:, :, None] * scale[:, None, :]
    cov_next = cov_next * scale[:-1, :, None] * scale[1:, None, :]
    return status, x, cov, cov_next, pivot / np.outer(last, last), pivot_rhs / last


def numpy_parts(problem, state, cov, cov_next):
    """`_Problem.normalised_squared`'s variance parts before `predicted_variance`."""
    m = problem.tau.size - 1
    parts = np.zeros((3, m, len(problem.sources), 3))
    for src in problem.present:
        emat, cols = problem._local_jacobian(state, src)
        for p, c in enumerate((cov[:-1], cov[1:], cov_next)):
            c = c[:, cols[:, None], cols[None, :]]
            parts[p, :, src] = np.einsum("kai,kai->ka", emat @ c, emat)
    return parts


def numpy_segments(tau, g, w, sigma):
    """`_track._gyro_segments` before `gyro_segments` / `segment_noise` (fast gyros' groups
    by the rule under test in `test_block_solve_kernels`, `gyro_groups`)."""
    scale = np.ones(g.size)
    groups = gyro_groups(g, w, np.zeros(1, dtype=np.intp), np.array([g.size]))
    if groups is not None:
        first, _, w, size, _ = groups
        g, scale = g[first], 1.0 / size
    inside = g[(g > tau[0]) & (g < tau[-1])]
    bp = np.union1d(tau, inside)
    start, length = bp[:-1], np.diff(bp)
    j = np.clip(np.searchsorted(g, start, side="right") - 1, 0, g.size - 1)
    hold = np.diff(g)
    typical = float(np.median(hold)) if hold.size else float(length.max())
    hold = np.append(hold, typical)[j]
    interval = np.clip(np.searchsorted(tau, start, side="right") - 1, 0, tau.size - 2)
    weight = length * hold if groups is None else length * hold * scale[j]
    noise_var = sigma**2 * np.bincount(interval, weight, minlength=tau.size - 1)
    return start, length, w[j], interval, noise_var


def problem_at_random_state(seed, spacing=0.1):
    drive = make_drive(seed, 4.0, gyro_rate=333, imu_rate=200, cam_rate=30)
    t, q, s = drive.merged()
    problem, state = T.solve_track(
        drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES,
        node_spacing=spacing, _build_only=True,
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    state.offset[0] = rng.normal(0, 0.05, state.offset[0].shape)
    state.bias = rng.normal(0, 0.01, state.bias.shape)
    weight = rng.uniform(0.2, 1.0, t.size)
    dR, _, r, e = T._residuals(problem, state)
    diag, upper, grad = problem.assemble(state, dR, r, e, weight)
    return problem, state, diag, upper, grad


@pytest.mark.parametrize("want_cov", [True, False])
def test_solve_scaled_equals_the_numpy_scaling(want_cov):
    _, _, diag, upper, grad = problem_at_random_state(0)
    got = K.solve_scaled(diag, upper, -grad, want_cov)
    expect = numpy_solve(diag, upper, -grad, want_cov)
    assert got[0] == expect[0] == -1
    for a, b in zip(got[1:], expect[1:], strict=True):
        np.testing.assert_array_equal(a, b)
    # a pivot that is not positive definite (a correlation beyond 1): the same status
    c = 2.0 * np.sqrt(diag[7, 0, 0] * diag[7, 1, 1])
    diag[7, 0, 1] = diag[7, 1, 0] = c
    got, expect = K.solve_scaled(diag, upper, -grad, True), numpy_solve(diag, upper, -grad, True)
    assert got[0] == expect[0] >= 0


@pytest.mark.parametrize("seed", [0, 1])
def test_predicted_variance_equals_the_einsum(seed):
    problem, state, diag, upper, grad = problem_at_random_state(seed)
    _, _, cov, cov_next, _, _ = K.solve_scaled(diag, upper, -grad, True)
    got = K.predicted_variance(cov, cov_next, problem._drift_columns(), problem._present_mask())
    expect = numpy_parts(problem, state, cov, cov_next)
    # magnitude of the summed terms: the diagonal of E |Σ| Eᵀ
    size = np.zeros_like(expect)
    for src in problem.present:
        emat, cols = problem._local_jacobian(state, src)
        for p, c in enumerate((cov[:-1], cov[1:], cov_next)):
            c = np.abs(c[:, cols[:, None], cols[None, :]])
            size[p, :, src] = np.einsum("kai,kai->ka", emat @ c, emat)
    assert np.all(np.abs(got - expect) <= 1e-12 * size)
    # the absolute source's three-term sums are in numpy's order: equal to the bit here
    np.testing.assert_array_equal(got[:, :, 0], expect[:, :, 0])
    assert np.all(got[:, :, 1] != 0) and np.all(got[:, :, 0, :] != 0)


@pytest.mark.parametrize("case", ["drive", "coincident", "one_sample", "short_gyro", "1kHz"])
def test_gyro_segments_equal_the_numpy_merge(case):
    rng = np.random.default_rng(5)
    tau = T._node_grid(1.0, 3.0, 0.05)
    if case == "drive":  # irregular gyro beyond both ends
        g = np.sort(rng.uniform(0.9, 3.1, 300))
    elif case == "1kHz":  # grouped into 5 ms means, a dropout inside
        g = np.arange(0.9, 3.1, 0.001) + rng.uniform(-1e-4, 1e-4, 2200)
        g = g[(g < 2.0) | (g > 2.03)]
    elif case == "coincident":  # gyro samples exactly at node times and at the ends
        g = np.unique(np.concatenate([tau[::3], rng.uniform(0.95, 3.05, 200)]))
    elif case == "one_sample":
        g = np.array([0.99])
    else:  # the last gyro sample inside the track: its hold is the typical one
        g = np.sort(rng.uniform(0.97, 2.9, 300))
    w = rng.normal(size=(g.size, 3))
    gy = T._gyro_segments(tau, g, w, 0.01)
    start, length, rate, interval, noise_var = numpy_segments(tau, g, w, 0.01)
    np.testing.assert_array_equal(gy.start, start)
    np.testing.assert_array_equal(gy.length, length)
    np.testing.assert_array_equal(gy.rate, rate)
    np.testing.assert_array_equal(gy.interval, interval)
    np.testing.assert_array_equal(gy.noise_var, noise_var)
    assert gy.interval.dtype == np.int32
    grouped = gyro_groups(g, w, np.zeros(1, dtype=np.intp), np.array([g.size])) is not None
    assert grouped == (case == "1kHz")


def test_locate_samples_and_norms_equal_the_numpy_expressions():
    drive = make_drive(2, 4.0, gyro_rate=333, imu_rate=200, cam_rate=30)
    t, q, s = drive.merged()
    problem, _ = T.solve_track(
        drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES, _build_only=True
    )
    gy, tau, o = problem.gyro, problem.tau, problem.orient
    seg = np.clip(np.searchsorted(gy.start, t, side="right") - 1, 0, gy.start.size - 1)
    k = gy.interval[seg]
    frac = (t - tau[k]) / (tau[k + 1] - tau[k])
    var = gy.noise_var[k]
    var *= frac
    var *= 1.0 - frac
    var += np.square([m.sigma for m in SOURCES])[s]
    np.testing.assert_array_equal(o.segment, seg)
    np.testing.assert_array_equal(o.interval, k)
    np.testing.assert_array_equal(o.frac, frac)
    np.testing.assert_array_equal(o.into, t - gy.start[seg])
    np.testing.assert_array_equal(o.var, var)
    rng = np.random.default_rng(3)
    for scale in (1.0, 1e-4, 1e4):
        x = rng.normal(size=(5000, 4)) * scale
        np.testing.assert_array_equal(K.quat_norms(x), np.linalg.norm(x, axis=1))


@pytest.mark.parametrize("sizes", [(20001, 9000, 77), (20000, 8192, 3)])
def test_source_medians_equal_numpy_median(sizes):
    """The band selection's medians are `np.median`'s, for odd and even counts, a guess from
    the subsample, a good previous guess, a far one (the band misses: np.median) and NaN."""
    rng = np.random.default_rng(sum(sizes))
    src = rng.permutation(np.repeat(np.arange(3), sizes)).astype(np.int32)
    d2 = rng.chisquare(3, src.size) * np.array([1.0, 4.0, 0.5])[src]

    from types import SimpleNamespace

    # what `_source_medians` reads of a `_Problem`
    problem = SimpleNamespace(
        sources=[None] * 3,
        present=[0, 1, 2],
        orient=SimpleNamespace(source=src),
        median_guess={},
        source_counts=np.bincount(src, minlength=3),
    )
    for guess in ({}, None, {0: 100.0, 1: 0.0}):  # none, the previous result, far off
        if guess is not None:
            problem.median_guess = guess
        got = T._source_medians(problem, d2)
        expect = {s: float(np.median(d2[src == s])) for s in range(3)}
        assert got == expect
    d2[np.flatnonzero(src == 1)[5]] = np.nan
    got = T._source_medians(problem, d2)
    assert np.isnan(got[1]) and got[0] == float(np.median(d2[src == 0]))


@njit
def residuals_from_products(before, problem_args):
    """The residuals from the stored (S, 4) partial products of `preintegrate` (what the
    solve did before it rebuilt them while walking the segments), with the same per-sample
    function `_residual`."""
    (node_q, rates, held, start, seg_interval, bias_int, gyro_res, offset, heading_ref,
     meas, t, seg, tau, drift_of, source) = problem_args  # fmt: skip
    e = np.empty((meas.shape[0], 3))
    for i in range(meas.shape[0]):
        s, k, w, h = K._located(i, t, seg, start, seg_interval, tau)
        g = held[s]
        e[i, 0], e[i, 1], e[i, 2] = K._residual(
            before[s, 0], before[s, 1], before[s, 2], before[s, 3], rates[g, 0], rates[g, 1],
            rates[g, 2], k, h, w, i, node_q, bias_int, gyro_res, offset, heading_ref, meas,
            drift_of[source[i]],
        )  # fmt: skip
    return e


@pytest.mark.parametrize("seed", [0, 3])
def test_residuals_rebuild_the_partial_products_exactly(seed):
    """`interval_products` and the residual kernels' segment walk reproduce `preintegrate`'s
    ΔR and partial products bit for bit (the same operations in the same order), so the
    residuals and their d² equal those from the stored (S, 4) products exactly."""
    problem, state, diag, upper, grad = problem_at_random_state(seed, spacing=0.05)
    state.heading_ref[0] = 0.4  # the heading-reference branch too
    before, dR_stored, bias_int = T._preintegrate(problem.gyro, state, problem.tau.size)
    dR, bias_walk = T._interval_products(problem.gyro, state, problem.tau.size)
    np.testing.assert_array_equal(dR, dR_stored)
    np.testing.assert_array_equal(bias_walk, bias_int)
    _, _, cov, cov_next, _, _ = K.solve_scaled(diag, upper, -grad, True)
    parts = problem.predicted_variance(cov, cov_next)
    r, e, d2 = problem.reference(state, dR, bias_int, parts)
    gy, o = problem.gyro, problem.orient
    args = (
        state.quat, gy.rates, gy.held, gy.start, gy.interval, bias_int, r, state.offset,
        state.heading_ref, o.quat, o.t, o.segment, problem.tau, o.drift_of, o.source,
    )  # fmt: skip
    np.testing.assert_array_equal(e, residuals_from_products(before, args))
    np.testing.assert_array_equal(problem.reference(state, dR, bias_int)[1], e)
    np.testing.assert_array_equal(d2, problem.normalised_squared(state, e, cov, cov_next))
    # and d² from the located arrays, as the kernel before computed it
    var, w, k = o.var, o.frac, o.interval
    u = (1.0 - w)[:, None]
    pa, pb, pc = (p[k, o.source] for p in parts)
    expect = np.zeros_like(d2)
    for a in range(3):
        den = var + u[:, 0] ** 2 * pa[:, a] + w**2 * pb[:, a] + 2.0 * u[:, 0] * w * pc[:, a]
        expect += e[:, a] * e[:, a] / den
    np.testing.assert_allclose(d2, expect, rtol=1e-14)  # numpy's order of the sum over a


def test_interval_jacobians_equal_the_numpy_expressions():
    """`interval_jacobians` against `_quat_matrix(q[1:])ᵀ` and `−Δ J_r(qlog(ΔR))` (the
    expressions `_Problem.assemble` used): equal to 1e-15 (a few dozen rounded operations per
    entry, associated differently in the matrix square); angles on both sides of the
    series switch, a negative scalar part and the identity included."""
    from fusion._quat import QLOG_SMALL, qexp, qlog

    rng = np.random.default_rng(9)
    k = 400
    quat = Rotation.random(k, random_state=4).as_quat()
    angles = np.concatenate([[0.0, 1e-13, 5e-5, 2e-4], rng.uniform(0, 0.3, k - 5)])
    axes = rng.normal(size=(k - 1, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    dR = qexp(angles[:, None] * axes)
    dR[7] *= -1.0  # the same rotation, scalar part < 0
    dt = rng.uniform(0.02, 0.06, k - 1)
    mt, jb = K.interval_jacobians(quat, dR, dt, QLOG_SMALL, T.RIGHT_JACOBIAN_SERIES)
    np.testing.assert_allclose(mt, T._quat_matrix(quat[1:]).transpose(0, 2, 1), rtol=0, atol=1e-15)
    expect = -dt[:, None, None] * T.right_jacobian(qlog(dR))
    np.testing.assert_allclose(jb, expect, rtol=0, atol=1e-15)
