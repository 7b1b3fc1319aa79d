"""The levelling fit's compiled path (`fusion.smoother._levelling_kernels`) against its numpy
path (``compiled=False``), the oracle.

The kernels add the same terms in the same order as the numpy expressions (see the kernels'
module docstring). Two things round differently:

- numpy's ``np.arctan`` is SIMD code on AVX-512 machines (SVML), not libm's ``atan`` that the
  kernels call: it differs by 1–2 ulp on ~0.3 % of arguments (measured on 1e6 normal
  samples). With the oracle's arctan swapped for libm's (`LIBM_ATAN`, through
  `_levelling._arctan`) the normal equations, the prediction and whole fits, strided or
  not, are bit-identical here (measured: 0 differences); asserted to `RTOL` = 1e-12 (relative
  to the array's largest entry), the bound the numpy oracle is held to elsewhere
  (``tests/test_kernels.py``), should another numpy or BLAS round a product differently;
- the costs: ``np.sum``'s pairwise summation against the kernel's running sum over the
  nodes, at most (n−1)·ε ≈ 3e-13 relative for the n ≈ 2400 terms here (measured 8e-16):
  `RTOL`. The cost only decides whether a step is accepted: the iteration counts must agree.

Against the stock numpy path (SIMD arctan): entries of the normal equations to `RTOL` (2 ulp
differences); whole fits to `SIMD_FIT_RTOL` = 1e-8 relative to the array's largest entry:
20 Levenberg–Marquardt iterations that have not converged (the k·c valley, see
`fit_levelling`) amplify the arctan's ulps to ≤ 7e-10 in the prediction, its variance, the
states and σ (measured, τ = 8 s on these drives), the same as the numpy path's own change
between the two arctans, i.e. how far its result is defined on a given CPU. A formula error
(a sign, a missed factor, a wrong a at the last step) shows at 1e-3 or worse.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from fusion.smoother import _levelling as L
from fusion.smoother import _levelling_kernels as kernels
from fusion.smoother import _track as T

DEG = math.pi / 180.0
G = 9.80665
RTOL = 1e-12  # see the module docstring
SIMD_FIT_RTOL = 1e-8
#: libm's atan (what the kernels call), elementwise
LIBM_ATAN = np.vectorize(math.atan, otypes=[float])


@pytest.fixture
def libm_arctan(monkeypatch):
    """The numpy path with libm's arctan instead of numpy's SIMD one."""
    monkeypatch.setattr(L, "_arctan", LIBM_ATAN)


def drive(seed: int, duration: float = 60.0, spacing: float = 0.05, tau: float = 3.0, speed=False):
    """Node-grid levelling data: random speed and yaw-rate profiles, the filter's tilt error
    (gain 0.5, misalignment 0.6°/−0.3°) plus a 1° Gauss–Markov part the mechanism cannot
    explain, 0.05°…0.5° white noise; the last interval stretched as `_node_grid` does."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, spacing)
    t[-1] += 0.4 * spacing
    smooth = np.ones(40) / 40
    v = 8 + np.convolve(np.cumsum(rng.normal(0, 0.5, t.size)), smooth, "same")
    yaw_rate = np.convolve(rng.normal(0, 1.5, t.size), smooth, "same")
    yaw = np.cumsum(yaw_rate) * spacing + rng.uniform(-np.pi, np.pi)
    u = 0.5 * np.column_stack([np.arctan(v * yaw_rate / G), -np.arctan(np.gradient(v, t) / G)])
    a = math.exp(-spacing / tau)
    e = lfilter([1 - a], [1, -a], u, axis=0, zi=a * u[:1])[0]
    b = math.exp(-spacing / 10.0)
    gm = lfilter([1.0], [1.0, -b], rng.normal(0, DEG * math.sqrt(1 - b * b), (t.size, 2)), axis=0)
    sigma = rng.uniform(0.05, 0.5, t.size) * DEG
    tilt = e + gm + [0.6 * DEG, -0.3 * DEG] + sigma[:, None] * rng.normal(size=(t.size, 2))
    out = t, np.angle(np.exp(1j * yaw)), tilt, sigma  # yaw wrapped: the fit unwraps it
    if not speed:
        return out
    # wheel speed: 50 Hz, 0.05 m/s white noise, 1 % scale error, a 3 s dropout at 40 % of
    # the drive (nodes without a sample: information 0)
    ts = np.arange(0.0, duration, 0.02)
    vs = 1.01 * np.interp(ts, t, v) + rng.normal(0, 0.05, ts.size)
    keep = np.abs(ts - 0.4 * duration) > 1.5
    return (*out, (ts[keep], vs[keep], 0.05))


def states(seed: int, tilt: np.ndarray) -> np.ndarray:
    """Random states (K, 7) about the fit's start: c from 0 to 3 s, ċ ±0.3, k about 0.5."""
    rng = np.random.default_rng(seed)
    K = tilt.shape[0]
    x = np.zeros((K, 7))
    x[:, :2] = tilt + rng.normal(0, 0.5 * DEG, (K, 2))
    x[:, 2] = rng.uniform(0.0, 3.0, K)
    x[:, 3] = rng.normal(0, 0.3, K)
    x[:, 4:6] = rng.normal(0, 1 * DEG, 2)
    x[:, 6] = rng.normal(0.5, 0.2, K)
    return x


def assert_close(compiled, reference, rtol=RTOL, name=""):
    """Agreement relative to the array's largest entry (entries near zero carry the
    rounding of the large ones they are computed from)."""
    np.testing.assert_allclose(
        compiled, reference, rtol=0, atol=rtol * np.abs(reference).max(), err_msg=name
    )


def normal_equations_case(seed, n_nodes, speed=False):
    t, yaw, tilt, sigma, samples = drive(seed, speed=True)
    if n_nodes is not None:
        t, yaw, tilt, sigma = t[:n_nodes], yaw[:n_nodes], tilt[:n_nodes], sigma[:n_nodes]
    node = L.node_speed(t, *samples) if speed else None
    f = L._Factors.build(t, yaw, tilt, sigma, 2.0, node)
    x = states(seed + 10, tilt)
    return f, x, L._normal_equations(x, f), kernels.normal_equations(x, *f.kernel_args())


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("n_nodes", [2, 3, 50, None])
@pytest.mark.parametrize("speed", [False, True])
def test_normal_equations_and_prediction_match_numpy(seed, n_nodes, speed, libm_arctan):
    """Normal equations (every entry of diag, upper, grad), cost, the nonlinear factors'
    diagonal and the prediction at random states, on grids of 2, 3, 50 nodes and a whole
    60 s drive (1200 nodes), with and without a speed input."""
    f, x, reference, compiled = normal_equations_case(seed, n_nodes, speed)
    assert compiled[4].shape == reference[4].shape
    assert_close(compiled[4], reference[4])
    for c, r in zip(compiled[:3], reference[:3], strict=True):
        assert c.shape == r.shape
        assert_close(c, r)
    assert compiled[3] == pytest.approx(reference[3], rel=RTOL, abs=0)
    assert_close(kernels.predict(x, f.yaw_rate, f.a), L._predict(x, f.yaw_rate, f.a))


@pytest.mark.parametrize("seed", range(3))
def test_normal_equations_match_numpy_with_its_simd_arctan(seed):
    """The stock numpy path: every entry to `RTOL` relative (its arctan's ulps), the same
    structural zeros."""
    f, x, reference, compiled = normal_equations_case(seed, None)
    for c, r in zip(compiled[:3], reference[:3], strict=True):
        np.testing.assert_array_equal(c == 0, r == 0)
        np.testing.assert_allclose(c, r, rtol=RTOL, atol=0)
    assert compiled[3] == pytest.approx(reference[3], rel=RTOL, abs=0)
    np.testing.assert_allclose(
        kernels.predict(x, f.yaw_rate, f.a), L._predict(x, f.yaw_rate, f.a), rtol=RTOL
    )


def test_scaled_solve_is_the_track_solve():
    """The kernel's Jacobi-scaled solve is `_track._solve`'s operations: bit-identical
    solution and covariance blocks, and the same status when a pivot is not SPD."""
    t, yaw, tilt, sigma = drive(4, duration=20.0)
    f = L._Factors.build(t, yaw, tilt, sigma, 3.0)
    diag, upper, grad, *_ = L._normal_equations(states(5, tilt), f)
    for want_cov in (False, True):
        status, x, cov = kernels.scaled_solve(diag, upper, -grad, want_cov)
        ref = T._solve(diag, upper, -grad, want_cov)
        assert status == ref[0] == -1
        np.testing.assert_array_equal(x, ref[1])
        np.testing.assert_array_equal(cov, ref[2])
    bad = diag.copy()  # node 7's (c, ċ) block made indefinite
    bad[7, 2, 3] = bad[7, 3, 2] = 2.0 * math.sqrt(diag[7, 2, 2] * diag[7, 3, 3])
    status = kernels.scaled_solve(bad, upper, -grad, False)[0]
    assert status == T._solve(bad, upper, -grad, False)[0] == 7


def assert_fits_match(compiled: L.LevellingFit, reference: L.LevellingFit, rtol=RTOL):
    assert compiled.iterations == reference.iterations
    assert compiled.time_constant == reference.time_constant
    for name in ("predicted", "predicted_variance", "states", "residual_sigma"):
        c, r = getattr(compiled, name), getattr(reference, name)
        assert c.shape == r.shape, name
        assert_close(c, r, rtol, name)
    assert compiled.misfit == pytest.approx(reference.misfit, rel=rtol, abs=0)


def fit_case(seed, time_constant, informative, duration=30.0, speed=False):
    t, yaw, tilt, sigma, samples = drive(seed, duration=duration, speed=True)
    samples = samples if speed else None
    inf = np.random.default_rng(seed).random(t.size) < 0.7 if informative else None
    compiled = L.fit_levelling(t, yaw, tilt, sigma, time_constant, T._solve, inf, speed=samples)
    reference = L.fit_levelling(
        t, yaw, tilt, sigma, time_constant, T._solve, inf, compiled=False, speed=samples
    )
    assert 1 <= reference.iterations <= L.LEVELLING_ITERATIONS
    return compiled, reference


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("time_constant", [1.0, 3.0, 8.0])
@pytest.mark.parametrize("informative", [False, True])
@pytest.mark.parametrize("duration", [2.5, 30.0])
def test_fit_matches_numpy(seed, time_constant, informative, duration, libm_arctan):
    """A whole fit (up to 20 LM iterations) on 30 s (600 nodes) and on a fixed-lag window's
    2.5 s (50 nodes): prediction, its variance, the states, residual σ, misfit and the
    iteration count; `informative` all or 70 % of the nodes (σ and the misfit from those).
    The short windows stop early on `LEVELLING_TOLERANCE` (15–19 iterations, measured), the
    long fits make all 20."""
    assert_fits_match(*fit_case(seed, time_constant, informative, duration))


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("time_constant", [1.0, 3.0, 8.0])
@pytest.mark.parametrize("duration", [2.5, 30.0])
def test_fit_with_speed_matches_numpy(seed, time_constant, duration, libm_arctan):
    """The same with a speed input (the speed factor, the start from it and the damping of
    the nonlinear curvature), a 3 s speed dropout on the 30 s drives."""
    assert_fits_match(*fit_case(seed, time_constant, True, duration, speed=True))


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("time_constant", [1.0, 8.0])
def test_fit_matches_numpy_with_its_simd_arctan(seed, time_constant):
    """The stock numpy path: to `SIMD_FIT_RTOL` (its arctan's ulps through 20 iterations)."""
    assert_fits_match(*fit_case(seed, time_constant, True), rtol=SIMD_FIT_RTOL)


@pytest.mark.parametrize("seed", range(2))
def test_strided_fit_matches_numpy(seed, libm_arctan):
    """`fit_levelling_strided` on a 75 s drive of 1500 nodes, stride 4 (it strides from
    `LEVELLING_STRIDE_MIN_NODES` × 4 = 1200 nodes): the coarse fit and the prediction
    recomputed on every node."""
    t, yaw, tilt, sigma = drive(seed, duration=75.0)
    assert t.size >= L.LEVELLING_STRIDE_MIN_NODES * 4
    informative = sigma < 0.3 * DEG
    compiled = L.fit_levelling_strided(t, yaw, tilt, sigma, 3.0, T._solve, informative, 4)
    reference = L.fit_levelling_strided(
        t, yaw, tilt, sigma, 3.0, T._solve, informative, 4, compiled=False
    )
    assert compiled.predicted.shape == (t.size, 2)
    assert_fits_match(compiled, reference)


def test_default_solver_is_the_track_solve():
    """``solve=None`` (the numpy path's default) gives the fit `_track._solve` gives."""
    t, yaw, tilt, sigma = drive(7, duration=20.0)
    a = L.fit_levelling(t, yaw, tilt, sigma, 2.0, compiled=False)
    b = L.fit_levelling(t, yaw, tilt, sigma, 2.0, T._solve, compiled=False)
    np.testing.assert_array_equal(a.predicted, b.predicted)
    np.testing.assert_array_equal(a.predicted_variance, b.predicted_variance)
