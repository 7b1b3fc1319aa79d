"""Compiled kernels (`fusion._kernels`) against the numpy implementation they replace.

Tolerance: kernel and numpy evaluate the same formulas in double precision; they differ only
in the order of operations — sin x(1 − v) by the difference formula (absolute error
~1e-16), the normal-plane angle θ = θ_i + x v instead of a (t − t_ref) (~ulp(θ) ≲ 2e-15 for
|θ| ≤ 10 rad), Taylor series truncated per interval instead of per call (≤ 1e-17), Thomas
elimination instead of LAPACK's banded Cholesky (the systems are diagonally dominant:
condition ≤ 3, so ~1e-15 relative). That is a few 1e-15 relative; 1e-12 relative to the
largest entry leaves a margin of 100× and still catches any formula error (which shows at
1e-3 or worse).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import Geodesic, NearlyCubicSpline, _kernels
from fusion._geodesic import JACOBIAN_SERIES_THRESHOLD, _normal_sums
from fusion._lspline import _ALPHA, _BETA, SERIES_THRESHOLD, NaturalLSpline
from fusion._quat import qconj, qlog, qmul
from fusion._spline import offset_coordinates_numpy

RTOL = 1e-12  # see the module docstring


def assert_close(kernel: np.ndarray, numpy: np.ndarray) -> None:
    scale = max(1.0, float(np.abs(numpy).max()))
    np.testing.assert_allclose(kernel, numpy, rtol=0, atol=RTOL * scale)


def random_spline(seed: int, n: int, omega: float, offset: float, spacing: str):
    rng = np.random.default_rng(seed)
    if spacing == "uniform":
        t = np.linspace(0.0, 2.0, n + 1)
    elif spacing == "mixed":  # alternating short and long intervals: x = a·h either side of 0.1
        t = np.concatenate([[0.0], np.cumsum(np.resize([0.02, 0.3], n))])
    else:
        t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 1.0, n))])
        t *= 2.0 / t[-1]
    axis = rng.normal(size=3)
    geo = Geodesic(0.7, Rotation.random(random_state=rng), omega * axis / np.linalg.norm(axis))
    x = geo(t) * Rotation.from_rotvec(offset * rng.normal(size=(n + 1, 3)))
    # ω = 0: linearise about the static geodesic itself (a fitted one would have ω ≠ 0), so
    # the kernel's a = 0 (all-cubic) path runs
    return NearlyCubicSpline(t, x, geo if omega == 0 else None)


def eval_times(spline: NearlyCubicSpline, rng: np.random.Generator) -> np.ndarray:
    """Random times (unsorted, so the interval search is exercised), every knot and the ends."""
    t0, t1 = spline.times[0], spline.times[-1]
    return np.concatenate([rng.uniform(t0, t1, 400), spline.times, [t0, t1]])


CASES = [
    # (n, ω, offset, spacing): series everywhere (ω·h/2 ≪ 0.1), both branches, closed form,
    # ω → 0 and ω = 0 exactly (the cubic path), one and two intervals
    (20, 1.0, 0.05, "random"),
    (7, 6.0, 0.1, "random"),
    (4, 9.0, 0.1, "uniform"),
    (30, 1e-9, 0.02, "uniform"),
    (12, 0.0, 0.05, "random"),
    (10, 2.0, 0.05, "mixed"),
    (1, 2.0, 0.05, "uniform"),
    (2, 3.0, 0.05, "random"),
]


@pytest.mark.parametrize(("n", "omega", "offset", "spacing"), CASES)
@pytest.mark.parametrize("frame", ["body", "world"])
def test_evaluation_kernel_equals_numpy(n, omega, offset, spacing, frame):
    spline = random_spline(n, n, omega, offset, spacing)
    t = eval_times(spline, np.random.default_rng(n))
    for order in (0, 1, 2):
        ours = spline(t, order, frame)
        reference = spline._evaluate_numpy(t, order, frame)
        if order == 0:
            # both are unit quaternions built by the same products: same sign, compare as is
            assert_close(
                ours.as_quat(canonical=False),
                reference / np.linalg.norm(reference, axis=1)[:, None],
            )
        else:
            assert_close(ours, reference)


def test_static_case_runs_the_cubic_path():
    assert random_spline(12, 12, 0.0, 0.05, "random")._a == 0.0


def test_mixed_case_reaches_both_branches_of_the_basis():
    spline = random_spline(10, 10, 2.0, 0.05, "mixed")
    x = spline._a * np.diff(spline.times)
    assert (x >= SERIES_THRESHOLD).any() and (x < SERIES_THRESHOLD).any()


def test_closed_form_branch_is_used_and_matches():
    spline = random_spline(3, 4, 9.0, 0.1, "uniform")
    assert (spline._a * np.diff(spline.times) >= SERIES_THRESHOLD).all()
    t = eval_times(spline, np.random.default_rng(0))
    for order in (1, 2):
        assert_close(spline(t, order), spline._evaluate_numpy(t, order))


def test_evaluation_at_knots_from_sorted_and_reversed_times():
    spline = random_spline(5, 25, 1.5, 0.05, "random")
    for t in (spline.times, spline.times[::-1].copy()):
        for order in (0, 1, 2):
            ours = spline(t, order)
            ours = ours.as_quat(canonical=False) if order == 0 else ours
            reference = spline._evaluate_numpy(t, order)
            if order == 0:
                reference = reference / np.linalg.norm(reference, axis=1)[:, None]
            assert_close(ours, reference)


@pytest.mark.parametrize("a", [0.0, 1e-7, 0.03, 0.5, 1.4])
@pytest.mark.parametrize("layout", ["one a", "nearly cubic"])
def test_lspline_moments_kernel_equals_lapack(a, layout):
    rng = np.random.default_rng(7)
    knots = np.cumsum(rng.uniform(0.2, 2.0, 40))  # a·h from 0 up to 2.8 < π
    # "nearly cubic": columns (0, a, a), solved by the fused two-system sweep
    a_cols = np.array([a, a]) if layout == "one a" else np.array([0.0, a, a])
    values = rng.normal(size=(40, a_cols.size))
    compiled = NaturalLSpline(knots, values, a_cols, compiled=True)
    reference = NaturalLSpline(knots, values, a_cols, compiled=False)
    assert_close(compiled.m, reference.m)


@pytest.mark.parametrize("n", [2, 3])
def test_lspline_moments_kernels_on_the_smallest_systems(n):
    knots = np.linspace(0.0, 1.0, n + 1)
    values = np.random.default_rng(n).normal(size=(n + 1, 3))
    for a_cols in ([0.0, 0.7, 0.7], [0.7, 0.7, 0.7]):
        compiled = NaturalLSpline(knots, values, np.array(a_cols), compiled=True)
        reference = NaturalLSpline(knots, values, np.array(a_cols), compiled=False)
        assert_close(compiled.m, reference.m)


def test_offset_coordinates_kernel_equals_numpy():
    spline = random_spline(11, 50, 2.0, 0.1, "random")
    geo = spline.geodesic
    quat = np.ascontiguousarray(spline.rotations.as_quat())
    tan_half, z, bad, _ = _kernels.offset_coordinates(
        spline.times, quat, geo.t_ref, geo._start_quat, geo.rate, geo.frame, 1e-6
    )
    ref_offsets, ref_z = offset_coordinates_numpy(geo, spline.times, quat)
    assert bad == -1
    assert_close(2 * np.arctan(tan_half), ref_offsets)
    assert_close(spline.offsets, ref_offsets)
    assert_close(z, ref_z)


def test_gauss_newton_sums_kernel_equals_numpy():
    rng = np.random.default_rng(3)
    s = np.sort(rng.uniform(-20.0, 20.0, 500))
    s[10] = 0.0  # θ = 0 exactly, and many θ in the series range below
    s[11:20] = rng.uniform(-1e-3, 1e-3, 9)
    rate = np.array([0.3, -0.2, 0.9])
    quat = Rotation.random(500, random_state=rng).as_quat()
    centre = Rotation.random(random_state=rng).as_quat()
    scalars, vectors = _kernels.geodesic_normal_sums(
        s, quat, centre, rate, JACOBIAN_SERIES_THRESHOLD
    )
    ref_scalars, ref_vectors = _normal_sums(s, quat, centre, rate)
    assert_close(scalars, ref_scalars)
    assert_close(vectors, ref_vectors)


def test_accumulated_rate_kernel_equals_numpy():
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.01, 0.05, 300))
    x = Rotation.from_rotvec(np.outer(t, [0.4, 1.5, -2.0])) * Rotation.from_rotvec(
        0.01 * rng.normal(size=(300, 3))
    )
    quat = np.ascontiguousarray(x.as_quat())
    steps = qlog(qmul(qconj(quat[:-1]), quat[1:]))
    accumulated = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    tc = t - t.mean()
    reference = tc @ accumulated / (tc @ tc)
    assert_close(_kernels.accumulated_rate(t, quat), reference)


def test_kernels_are_cached():
    # cache=True on every kernel: the CLI does not recompile on every run
    for name in _kernels.__all__:
        kernel = getattr(_kernels, name)
        assert kernel._cache.__class__.__name__ != "NullCache", name


@pytest.mark.parametrize(("n", "omega", "offset", "spacing"), CASES)
def test_fused_fit_kernel_equals_numpy_offsets_and_lapack(n, omega, offset, spacing):
    spline = random_spline(n, n, omega, offset, spacing)
    quat = np.ascontiguousarray(spline.rotations.as_quat())
    ref_offsets, ref_f = offset_coordinates_numpy(spline.geodesic, spline.times, quat)
    reference = NaturalLSpline(spline.times, ref_f, spline._lspline.a, compiled=False)
    assert_close(spline.offsets, ref_offsets)
    assert_close(spline._lspline.values, ref_f)
    assert_close(spline._lspline.m, reference.m)


def test_fused_fit_kernel_reports_the_first_half_turn():
    t = np.linspace(0.0, 1.0, 6)
    x = Rotation.from_rotvec(np.zeros((6, 3)))
    flipped = x.as_quat()
    flipped[[3, 5]] = [1.0, 0.0, 0.0, 0.0]  # half-turns about x at indices 3 and 5
    geo = Geodesic(0.5, Rotation.identity(), np.zeros(3))
    tan_half, _, _, bad, angle = _kernels.nearly_cubic_fit(
        t, flipped, geo.t_ref, geo._start_quat, geo.rate, geo.frame, 1e-6, 0.0,
        _ALPHA, _BETA, SERIES_THRESHOLD,
    )  # fmt: skip
    assert (bad, angle) == (3, np.pi)
    assert np.isinf(tan_half[3])
