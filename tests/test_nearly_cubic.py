"""NearlyCubicSpline (SO(3)): against the paper's dense system, the paper's numbers, and the
properties a nearly cubic spline must have."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
from paper_oracle import SO3Oracle
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from fusion import (
    ConjugateIntervalError,
    FarFromGeodesicError,
    Geodesic,
    NearlyCubicSpline,
    PoorApproximationWarning,
)
from fusion._lspline import SERIES_THRESHOLD, NaturalLSpline
from fusion.baselines import CayleyChartSpline
from fusion.paper_examples import (
    EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED,
    EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED,
    EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED,
    EXAMPLE_6_1_OMEGA_PRINTED,
    example_6_1,
)

EPS = np.finfo(float).eps


def near_geodesic(rng, n, omega, offset, spacing="random", duration=2.0):
    """n + 1 samples scattered `offset` rad (rms per axis) around a random geodesic."""
    if spacing == "uniform":
        t = np.linspace(0.0, duration, n + 1)
    else:
        t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 1.0, n))])
        t *= duration / t[-1]
    # keep every interval well inside the conjugacy limit ω·h < 2π (tested separately)
    t *= min(1.0, 0.8 * 2 * np.pi / (omega * np.diff(t).max() + 1e-300))
    axis = rng.normal(size=3)
    geo = Geodesic(
        0.4 * duration, Rotation.random(random_state=rng), omega * axis / np.linalg.norm(axis)
    )
    x = geo(t) * Rotation.from_rotvec(offset * rng.normal(size=(n + 1, 3)))
    return t, x, geo


def body_rate_fd(spline, t, step=1e-5):
    """Body rate from the attitude alone: vee(log(x(t−h)ᵀ x(t+h))) / 2h, error O(h²)."""
    return (spline(t - step).inv() * spline(t + step)).as_rotvec() / (2 * step)


# --- the paper's dense system as oracle --------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 5, 10, 20])
@pytest.mark.parametrize("omega", [1e-9, 0.3, 1.8, 4.0])
@pytest.mark.parametrize("spacing", ["uniform", "random"])
def test_agrees_with_dense_paper_system(n, omega, spacing):
    rng = np.random.default_rng(1000 * n + int(10 * omega) + (spacing == "uniform"))
    t, x, geo = near_geodesic(rng, n, omega, offset=0.08, spacing=spacing)
    spline = NearlyCubicSpline(t, x, geo)
    oracle = SO3Oracle(t, x.as_matrix(), geo.start, geo.rate, geo.t_ref)
    tt = np.linspace(t[0], t[-1], 301)
    # The dense LU solve loses up to cond·eps (relative); the fast tridiagonal solve is
    # well-conditioned. 100·cond·eps leaves room for the oracle's own accumulation.
    tol = max(100 * oracle.condition_number * EPS, 1e-12)
    assert np.abs(spline(tt).as_matrix() - oracle(tt)).max() < tol
    scale = 1 + np.abs(oracle.angular_velocity(tt)).max()
    assert np.abs(spline(tt, 1) - oracle.angular_velocity(tt)).max() < tol * scale * 1e3


@pytest.mark.parametrize("offset", [1e-3, 0.05, 0.15])
def test_energy_agrees_with_dense_paper_system(offset):
    rng = np.random.default_rng(7)
    t, x, geo = near_geodesic(rng, 6, 1.2, offset)
    spline = NearlyCubicSpline(t, x, geo)
    oracle = SO3Oracle(t, x.as_matrix(), geo.start, geo.rate, geo.t_ref)
    # The oracle's acceleration is independent (its own derivative chain); both integrate a
    # smooth integrand with Gauss rules: agreement to 1e-8 relative is the quadrature floor.
    np.testing.assert_allclose(
        spline.energy(per_segment=True), oracle.segment_energy(), rtol=1e-8, atol=1e-14
    )


# --- the paper's figures ---------------------------------------------------------------


def test_example_6_1_table_reproduces_with_omega_1_8():
    ex = example_6_1()
    spline = NearlyCubicSpline(ex.times, ex.rotations, Geodesic(ex.t_ref, ex.start, ex.rate))
    # The printed matrices carry 6 digits; perturbing them in the last digit moves each
    # interval's J by up to ~2e-5 relative, so that is as close as the print allows.
    np.testing.assert_allclose(
        spline.energy(per_segment=True), EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED, rtol=3e-5
    )
    assert spline.energy() == pytest.approx(EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED, rel=3e-5)
    # "neither far from the geodesic nor especially close"
    assert spline.distance_to_geodesic() == pytest.approx(0.106, abs=5e-4)


def test_example_6_1_printed_omega_matches_oracle_not_print():
    ex = example_6_1(EXAMPLE_6_1_OMEGA_PRINTED)
    geo = Geodesic(ex.t_ref, ex.start, ex.rate)
    with pytest.warns(PoorApproximationWarning, match="µ = 2.06 rad"):
        spline = NearlyCubicSpline(ex.times, ex.rotations, geo)
    oracle = SO3Oracle(ex.times, ex.matrices, ex.start, ex.rate, ex.t_ref)
    np.testing.assert_allclose(spline.energy(per_segment=True), oracle.segment_energy(), rtol=1e-8)
    # ω = 0.8 gives a clearly larger J than the print: the print is for ω = 1.8.
    assert spline.energy() > 1.1 * EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED


def test_example_6_1_nearly_cubic_beats_chart_on_intervals_2_to_4():
    ex = example_6_1()
    nearly = NearlyCubicSpline(ex.times, ex.rotations, Geodesic(ex.t_ref, ex.start, ex.rate))
    chart = CayleyChartSpline(ex.times, ex.rotations, base=ex.start).energy(per_segment=True)
    np.testing.assert_allclose(chart, EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED, rtol=3e-5)
    assert (nearly.energy(per_segment=True)[1:] < chart[1:]).all()


# --- properties --------------------------------------------------------------------------


def test_interpolates_and_accepts_matrices():
    rng = np.random.default_rng(3)
    t, x, geo = near_geodesic(rng, 12, 2.0, 0.1)
    a = NearlyCubicSpline(t, x, geo)
    b = NearlyCubicSpline(t, x.as_matrix(), geo)
    assert np.abs(a(t).as_matrix() - x.as_matrix()).max() < 1e-13  # round-off of compositions
    tt = np.linspace(t[0], t[-1], 50)
    assert np.abs(a(tt, 2) - b(tt, 2)).max() < 1e-9  # from_matrix round-off, amplified by d²


def test_c2_across_knots_from_both_sides():
    rng = np.random.default_rng(4)
    t, x, geo = near_geodesic(rng, 8, 1.5, 0.1)
    spline = NearlyCubicSpline(t, x, geo)
    knots = t[1:-1]
    # The offset field V and its first two derivatives are exactly continuous (one formula
    # from each side); compare the pieces left and right of every interior knot.
    z = spline._lspline
    idx = np.arange(1, t.size - 1)
    left, right = z(knots, 3, interval=idx - 1), z(knots, 3, interval=idx)
    for order in range(3):
        scale = np.abs(left[order]).max()
        assert np.abs(left[order] - right[order]).max() < 1e-12 * scale
    assert np.abs(left[3] - right[3]).max() > 1e-3  # third derivative jumps: a real spline
    # And on the curve: ω, ω̇ just left and right of each knot differ by O(step).
    step = 1e-8
    for order in (1, 2):
        jump = np.abs(spline(knots - step, order) - spline(knots + step, order)).max()
        assert jump < 1e-5


def test_natural_end_conditions():
    rng = np.random.default_rng(5)
    t, x, geo = near_geodesic(rng, 6, 1.0, 0.05)
    spline = NearlyCubicSpline(t, x, geo)
    z = spline._lspline(t[[0, -1]], 2)
    lz = z[2] + spline._lspline.a**2 * z[0]
    assert np.abs(lz).max() < 1e-12  # HY(t₀) = HY(t_n) = 0 exactly, in frame coordinates
    # On the curve ∇ₜx′ vanishes at the ends only up to O(µ²): shrink µ by 10 → ≥ 50× smaller.
    ends = []
    for scale in (1.0, 0.1):
        xs = geo(t) * Rotation.from_rotvec(scale * (geo(t).inv() * x).as_rotvec())
        ends.append(np.abs(NearlyCubicSpline(t, xs, geo)(t[[0, -1]], 2)).max())
    assert ends[1] < ends[0] / 50


def test_geodesic_consistency():
    rng = np.random.default_rng(6)
    t, _, geo = near_geodesic(rng, 9, 2.5, 0.0)
    spline = NearlyCubicSpline(t, geo(t), geo)
    tt = np.linspace(t[0], t[-1], 200)
    assert np.abs(spline(tt).as_matrix() - geo(tt).as_matrix()).max() < 1e-12
    assert np.abs(spline(tt, 1) - geo.rate).max() < 1e-12
    assert np.abs(spline(tt, 2)).max() < 1e-12
    assert spline.energy() < 1e-20


def _omega_derivatives(spline, t, step=2e-4):
    """Ω'' and Ω''' (body) by central differences of the closed-form Ω' = ω̇."""
    a = [spline(t + k * step, 2) for k in (-2, -1, 0, 1, 2)]
    d2 = (a[3] - a[1]) / (2 * step)
    d3 = (a[3] - 2 * a[2] + a[1]) / step**2
    return spline(t, 1), d2, d3


def test_nearly_cubic_residual_shrinks_like_mu_squared():
    """Riemannian cubics in bi-invariant SO(3) satisfy Ω‴ = Ω″ × Ω; ours do up to O(µ²)."""
    rng = np.random.default_rng(8)
    t, x, geo = near_geodesic(rng, 5, 1.5, 0.1, spacing="uniform")
    base = (geo(t).inv() * x).as_rotvec()
    # interior points of each interval, away from the knots where Ω‴ jumps
    tt = (t[:-1, None] + np.diff(t)[:, None] * np.array([0.3, 0.5, 0.7])).ravel()
    residual, signal = [], []
    for scale in (1.0, 0.1):
        spline = NearlyCubicSpline(t, geo(t) * Rotation.from_rotvec(scale * base), geo)
        w, d2, d3 = _omega_derivatives(spline, tt)
        residual.append(np.abs(d3 - np.cross(d2, w)).max())
        signal.append(np.abs(d3).max())
    # Ω‴ is O(µ): scaling µ by 0.1 scales it by ~0.1; the residual is O(µ²): by ~0.01.
    assert signal[0] / signal[1] == pytest.approx(10, rel=0.2)
    assert residual[0] / residual[1] > 60


def test_derivatives_against_finite_differences():
    rng = np.random.default_rng(9)
    t, x, geo = near_geodesic(rng, 7, 2.0, 0.2)
    spline = NearlyCubicSpline(t, x, geo)
    tt = t[:-1] + 0.37 * np.diff(t)
    rate = spline(tt, 1)
    # central difference of the attitude: error O(h²)·|ω‴| ≈ 1e-10, round-off ≈ eps/h ≈ 1e-11
    assert np.abs(rate - body_rate_fd(spline, tt)).max() < 1e-7
    step = 1e-5
    acc_fd = (spline(tt + step, 1) - spline(tt - step, 1)) / (2 * step)
    assert np.abs(spline(tt, 2) - acc_fd).max() < 1e-6 * (1 + np.abs(acc_fd).max())
    # world frame: ω_world = x ω_body and d/dt ω_world = x ω̇_body
    xr = spline(tt)
    assert np.abs(spline(tt, 1, frame="world") - xr.apply(rate)).max() < 1e-13
    w_fd = (spline(tt + step, 1, frame="world") - spline(tt - step, 1, frame="world")) / (2 * step)
    assert np.abs(spline(tt, 2, frame="world") - w_fd).max() < 1e-6 * (1 + np.abs(w_fd).max())


def test_energy_against_independent_adaptive_quadrature():
    rng = np.random.default_rng(10)
    t, x, geo = near_geodesic(rng, 4, 1.0, 0.15)
    spline = NearlyCubicSpline(t, x, geo)
    parts = [
        quad(
            lambda s: float(np.sum(spline(np.array([s]), 2) ** 2)), a, b, epsabs=1e-13, epsrel=1e-11
        )[0]
        for a, b in itertools.pairwise(t)
    ]
    np.testing.assert_allclose(spline.energy(per_segment=True), parts, rtol=1e-9)


def test_static_limit_is_the_cayley_chart_spline():
    """ω = 0: γ is constant, so the nearly cubic spline is the chart spline at γ."""
    rng = np.random.default_rng(11)
    t, x, geo = near_geodesic(rng, 8, 0.0, 0.2)
    static = Geodesic(geo.t_ref, geo.start, np.zeros(3))
    spline = NearlyCubicSpline(t, x, static)
    chart = CayleyChartSpline(t, x, base=geo.start)
    tt = np.linspace(t[0], t[-1], 97)
    for order in (1, 2):
        assert np.abs(spline(tt, order) - chart(tt, order)).max() < 1e-9
    # and ω → 0 approaches it continuously (series path, no 0/0)
    tiny = Geodesic(geo.t_ref, geo.start, np.array([1e-10, 0, 0]))
    assert np.abs(NearlyCubicSpline(t, x, tiny)(tt, 2) - spline(tt, 2)).max() < 1e-8


def test_series_and_closed_form_meet_at_threshold():
    t = np.linspace(0.0, 1.0, 9)
    f = np.random.default_rng(12).normal(size=(9, 1))
    h = t[1] - t[0]
    below = NaturalLSpline(t, f, np.array([SERIES_THRESHOLD * (1 - 1e-9) / h]))
    above = NaturalLSpline(t, f, np.array([SERIES_THRESHOLD * (1 + 1e-9) / h]))
    tt = np.linspace(0, 1, 101)
    # a changes by 2e-10 relative; closed form loses ~eps/x² = 2e-14 here.
    for p, q in zip(below(tt, 3), above(tt, 3), strict=True):
        assert np.abs(p - q).max() < 1e-10 * (1 + np.abs(p).max())


def test_conjugacy_limit():
    t = np.array([0.0, 1.0, 2.0, 3.5])
    # samples on the geodesic: only the interval lengths matter here
    x = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 0.999 * 2 * np.pi / 1.5]))
    # a·h = (ω/2)·h must stay below π: ω·1.5 < 2π.
    ok = Geodesic(0.0, Rotation.identity(), np.array([0.0, 0.0, 0.999 * 2 * np.pi / 1.5]))
    NearlyCubicSpline(t, x, ok)
    bad = Geodesic(0.0, Rotation.identity(), np.array([0.0, 0.0, 2 * np.pi / 1.5]))
    x = bad(t)
    msg = "got a·h = 3.14159 on [2.0, 3.5] at index 2: the interval reaches the conjugacy limit"
    with pytest.raises(ConjugateIntervalError, match=re.escape(msg)):
        NearlyCubicSpline(t, x, bad)


def test_geodesic_fit_recovers_geodesic_and_is_least_squares():
    rng = np.random.default_rng(13)
    t, _, geo = near_geodesic(rng, 40, 1.3, 0.0)
    fit = Geodesic.fit(t, geo(t))
    tt = np.linspace(t[0], t[-1], 30)
    assert np.abs(fit(tt).as_matrix() - geo(tt).as_matrix()).max() < 1e-10
    noisy = geo(t) * Rotation.from_rotvec(0.01 * rng.normal(size=(t.size, 3)))
    fit = Geodesic.fit(t, noisy)
    # 41 samples of 0.01 rad noise: the fitted line is off by ~0.01/√41 ≈ 2e-3 rad.
    assert fit.distance(tt, geo(tt)).max() < 6e-3


# --- bad input ---------------------------------------------------------------------------

BAD_INPUT = [
    (
        [0.0, 1.0, 1.0],
        None,
        "Expected `times` to be strictly increasing, got 1.0 after 1.0 at index 2",
    ),
    (
        [0.0, 2.0, 1.0],
        None,
        "Expected `times` to be strictly increasing, got 1.0 after 2.0 at index 2",
    ),
    ([0.0, np.nan, 1.0], None, "Expected `times` to be finite, got nan at index 1"),
    ([0.0], None, "Expected at least 2 samples in `times`, got 1"),
    ([0.0, 1.0], None, "Expected `rotations` to have length 2 (as `times`), got 3"),
    ([0.0, 1.0, 2.0], "skew", "got orthogonality error 0.00995 > 1e-06 at index 1"),
    ([0.0, 1.0, 2.0], "reflect", "got determinant -1 (a reflection) at index 2"),
    ([0.0, 1.0, 2.0], "nan", "Expected `rotations` to be finite, got NaN/inf at index 0"),
]


@pytest.mark.parametrize(("times", "corrupt", "message"), BAD_INPUT)
def test_bad_input_messages(times, corrupt, message):
    mats = Rotation.from_rotvec([[0, 0, 0], [0, 0.1, 0], [0, 0, 0.2]]).as_matrix()
    if corrupt == "skew":
        mats[1, 0, 1] += 0.01
    elif corrupt == "reflect":
        mats[2] = -mats[2]
    elif corrupt == "nan":
        mats[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match=re.escape(message)):
        NearlyCubicSpline(times, mats)


def test_half_turn_from_geodesic_is_an_error():
    t = np.array([0.0, 1.0, 2.0])
    x = Rotation.from_rotvec([[0, 0, 0], [np.pi, 0, 0], [0, 0, 0]])
    geo = Geodesic(0.0, Rotation.identity(), np.zeros(3))
    msg = "less than a half-turn (π) from the geodesic, got 180.0000° at index 1"
    with pytest.raises(FarFromGeodesicError, match=re.escape(msg)):
        NearlyCubicSpline(t, x, geo)


def test_evaluation_outside_knots_is_an_error():
    spline = NearlyCubicSpline([0.0, 1.0], Rotation.from_rotvec([[0, 0, 0], [0, 0, 0.1]]))
    with pytest.raises(
        ValueError, match=re.escape("within the knots [0.0, 1.0], got 1.5 at index 1")
    ):
        spline([0.5, 1.5])
    with pytest.raises(ValueError, match="Expected `order` to be 0, 1 or 2, got 3"):
        spline([0.5], 3)


def test_scalar_times_give_single_results_like_rotation_spline():
    rng = np.random.default_rng(14)
    t, x, geo = near_geodesic(rng, 5, 1.0, 0.05)
    spline = NearlyCubicSpline(t, x, geo)
    assert spline(0.7).single
    assert (spline(0.7).inv() * spline([0.7])[0]).magnitude() < 1e-15
    for order in (1, 2):
        assert spline(0.7, order).shape == (3,)
        np.testing.assert_array_equal(
            spline(0.7, order, frame="world"), spline([0.7], order, frame="world")[0]
        )
