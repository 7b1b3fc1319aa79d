"""Tests of `fusion.baselines`: the paper's comparison interpolants.

Closed-form derivatives are checked against central finite differences, energies against an
independent composite Simpson rule, and the paper's printed figures (Examples 1.1 and 6.1)
are reproduced. Randomness is seeded.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.spatial.transform import Rotation, RotationSpline

from fusion import paper_examples as pe
from fusion.baselines import (
    CayleyChartSpline,
    NormalisedEuclideanSplineS2,
    RotationSplineBaseline,
    StereographicSplineS2,
)

# --------------------------------------------------------------------------- paper data
# The paper's printed constants, from their one home (fusion.paper_examples).
EX61_TIMES = pe.EXAMPLE_6_1_TIMES
EX61_MATRICES = pe.EXAMPLE_6_1_MATRICES_PRINTED
#: The paper's chart-based table J(x_ch|I) for I = [t0,t1], ..., [t3,t4], and its total.
EX61_CHART_ENERGY = pe.EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED
EX61_CHART_TOTAL = pe.EXAMPLE_6_1_J_CHART_PRINTED

#: Example 1.1: γ(t) = (cos t, sin t, 0), t = 0, π/6, 2π/3.
EX11_TIMES = pe.EXAMPLE_1_1_TIMES
EX11_POINTS = pe.EXAMPLE_1_1_POINTS_PRINTED
EX11_J_CHART = pe.EXAMPLE_1_1_J_CHART_PRINTED
#: Printed J(x_norm); it does not reproduce from the paper's own description (see below).
EX11_J_NORM_PRINTED = pe.EXAMPLE_1_1_J_NORMALISED_PRINTED


def nearest_rotation(m: np.ndarray) -> np.ndarray:
    """Project (N, 3, 3) matrices onto SO(3) (nearest in Frobenius norm, by SVD)."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, -1] *= d[..., None]
    return u @ vt


def vee(a: np.ndarray) -> np.ndarray:
    return np.stack([a[..., 2, 1], a[..., 0, 2], a[..., 1, 0]], axis=-1)


def cayley_inv_matrix(q: np.ndarray) -> np.ndarray:
    """Independent ψ⁻¹: vee(−2 (I+Q)⁻¹(I−Q)) by a linear solve (the module uses quaternions)."""
    eye = np.eye(3)
    return vee(-2.0 * np.linalg.solve(eye + q, eye - q))


# --------------------------------------------------------------------------- random data


@pytest.fixture
def so3_data() -> tuple[np.ndarray, Rotation]:
    """8 samples near a geodesic, within ~2 rad of the first and of the identity (both used as
    chart bases; far from a half-turn, where the chart and its derivatives blow up)."""
    rng = np.random.default_rng(20240611)
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 0.6, 7))])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rotvec = 0.5 * times[:, None] * axis + 0.2 * rng.normal(size=(8, 3))
    return times, Rotation.from_rotvec(rotvec) * Rotation.from_rotvec(0.3 * rng.normal(size=3))


@pytest.fixture
def s2_data() -> tuple[np.ndarray, np.ndarray]:
    """7 points near the equator over 2 rad: away from the pole and from antipodal pairs."""
    rng = np.random.default_rng(7)
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 0.5, 6))])
    s = times * 2.0 / times[-1] + 0.1 * rng.normal(size=7)
    p = np.stack([np.cos(s), np.sin(s), 0.3 * rng.normal(size=7)], axis=1)
    return times, p / np.linalg.norm(p, axis=1, keepdims=True)


def interior_times(knots: np.ndarray, per_interval: int = 5, margin: float = 2e-3) -> np.ndarray:
    """Points inside every interval, at least `margin` from the knots.

    Central differences straddling a knot would see the jump of the third chart derivative;
    the margin keeps every stencil inside one cubic piece.
    """
    u = np.linspace(0.0, 1.0, per_interval + 2)[1:-1]
    lo, hi = knots[:-1, None] + margin, knots[1:, None] - margin
    return (lo + (hi - lo) * u).ravel()


def so3_builders(times, rots):
    return {
        "cayley-first": lambda frame: CayleyChartSpline(times, rots, frame=frame),
        "cayley-identity": lambda frame: CayleyChartSpline(
            times, rots, base=Rotation.identity(), frame=frame
        ),
        "scipy": lambda frame: RotationSplineBaseline(times, rots, frame=frame),
    }


S2_CLASSES = [StereographicSplineS2, NormalisedEuclideanSplineS2]


# --------------------------------------------------------------------------- frame convention


def test_scipy_rotation_spline_rates_are_body_frame(so3_data):
    """The convention the module docstring states: scipy's rate is vee(Rᵀ R'), not vee(R' Rᵀ)."""
    times, rots = so3_data
    spline = RotationSpline(times, rots)
    t = interior_times(times)
    h = 1e-6
    dm = (spline(t + h).as_matrix() - spline(t - h).as_matrix()) / (2 * h)
    m = spline(t).as_matrix()
    body = vee(np.swapaxes(m, 1, 2) @ dm)
    world = vee(dm @ np.swapaxes(m, 1, 2))
    rate = spline(t, 1)
    # Central difference, h = 1e-6: truncation h²|R'''| ~ 1e-11, rounding 1e-16/h ~ 1e-10.
    np.testing.assert_allclose(body, rate, atol=1e-8)
    # The world-frame rate differs at O(|ω|) (rotations are far from identity here).
    assert np.abs(world - rate).max() > 0.1
    # Order 2 is the time derivative of the body rate (h = 1e-4: truncation ~1e-8 |ω'''|).
    h = 1e-4
    np.testing.assert_allclose((spline(t + h, 1) - spline(t - h, 1)) / (2 * h), spline(t, 2),
                               atol=1e-6)  # fmt: skip


# --------------------------------------------------------------------------- SO(3) derivatives


@pytest.mark.parametrize("kind", ["cayley-first", "cayley-identity", "scipy"])
@pytest.mark.parametrize("frame", ["body", "world"])
def test_so3_derivatives_match_finite_differences(so3_data, kind, frame):
    times, rots = so3_data
    spline = so3_builders(times, rots)[kind](frame)
    t = interior_times(times)
    m = spline(t).as_matrix()
    h = 1e-6
    dm = (spline(t + h).as_matrix() - spline(t - h).as_matrix()) / (2 * h)
    fd_rate = vee(np.swapaxes(m, 1, 2) @ dm) if frame == "body" else vee(dm @ np.swapaxes(m, 1, 2))
    rate = spline(t, 1)
    # h = 1e-6: truncation ~h²|x'''| ≲ 1e-10, rounding ~1e-16/h = 1e-10; rates are O(1).
    np.testing.assert_allclose(rate, fd_rate, atol=1e-8)
    h = 1e-4
    fd_acc = (spline(t + h, 1) - spline(t - h, 1)) / (2 * h)
    # h = 1e-4 on the closed-form rate: truncation h²|ω'''|/6 ~ 1e-8·O(10), rounding 1e-12.
    np.testing.assert_allclose(spline(t, 2), fd_acc, atol=1e-6)


def test_cayley_world_and_body_agree_in_norm(so3_data):
    """ω_world = x ω_body and dω_world/dt = x dω_body/dt: norms (so energies) agree."""
    times, rots = so3_data
    t = interior_times(times)
    body = CayleyChartSpline(times, rots)
    world = CayleyChartSpline(times, rots, frame="world")
    x = body(t)
    # Pure rounding: one rotation applied to O(1)-O(10) vectors.
    np.testing.assert_allclose(world(t, 1), x.apply(body(t, 1)), atol=1e-12)
    np.testing.assert_allclose(world(t, 2), x.apply(body(t, 2)), atol=1e-11)
    assert world.energy() == pytest.approx(body.energy(), rel=1e-14)


def test_rotation_spline_baseline_is_scipy(so3_data):
    times, rots = so3_data
    t = np.linspace(times[0], times[-1], 101)
    ours, ref = RotationSplineBaseline(times, rots), RotationSpline(times, rots)
    assert np.allclose((ours(t) * ref(t).inv()).magnitude(), 0.0, atol=1e-15)
    np.testing.assert_array_equal(ours(t, 1), ref(t, 1))
    np.testing.assert_array_equal(ours(t, 2), ref(t, 2))


# --------------------------------------------------------------------------- S² derivatives


@pytest.mark.parametrize("cls", S2_CLASSES)
def test_s2_derivatives_match_finite_differences(s2_data, cls):
    times, points = s2_data
    spline = cls(times, points)
    t = interior_times(times)
    x = spline(t)
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-14)  # rounding only
    h = 1e-6
    fd_vel = (spline(t + h) - spline(t - h)) / (2 * h)
    # truncation h²|x'''|/6 ~ 1e-12·O(10), rounding 1e-16/h = 1e-10.
    np.testing.assert_allclose(spline(t, 1), fd_vel, atol=1e-8)
    # Velocity is tangent to the sphere.
    np.testing.assert_allclose(np.einsum("ij,ij->i", x, spline(t, 1)), 0.0, atol=1e-12)
    h = 1e-4
    fd_acc = (spline(t + h) - 2 * x + spline(t - h)) / h**2
    fd_cov = fd_acc - np.einsum("ij,ij->i", fd_acc, x)[:, None] * x
    # truncation h²|x''''|/12 ~ 1e-9·O(10), rounding 4e-16/h² = 4e-8.
    np.testing.assert_allclose(spline(t, 2), fd_cov, atol=1e-6)


# --------------------------------------------------------------------------- interpolation


@pytest.mark.parametrize("kind", ["cayley-first", "cayley-identity", "scipy"])
def test_so3_interpolates_at_knots(so3_data, kind):
    times, rots = so3_data
    spline = so3_builders(times, rots)[kind]("body")
    # Rounding of ψ⁻¹ then ψ (or scipy's rotvec round trip) on O(1) chart vectors.
    assert (spline(times) * rots.inv()).magnitude().max() < 1e-12


@pytest.mark.parametrize("cls", S2_CLASSES)
def test_s2_interpolates_at_knots(s2_data, cls):
    times, points = s2_data
    # Rounding of the chart round trip / normalisation of already unit vectors.
    np.testing.assert_allclose(cls(times, points)(times), points, atol=1e-14)


def test_scalar_time_gives_single_result(so3_data, s2_data):
    times, rots = so3_data
    c = CayleyChartSpline(times, rots)
    assert c(times[3]).single
    assert c(times[3], 1).shape == (3,)
    assert RotationSplineBaseline(times, rots)(0.5 * (times[0] + times[1]), 2).shape == (3,)
    times, points = s2_data
    assert StereographicSplineS2(times, points)(times[2], 2).shape == (3,)


# --------------------------------------------------------------------------- natural ends


def _second_derivative_at(t: np.ndarray, values: np.ndarray, at: float) -> np.ndarray:
    """Fit a cubic exactly through 4 samples of one piece and differentiate twice at `at`."""
    coef = np.polyfit(t - at, values, 3)  # (4, d), highest power first
    return 2.0 * coef[1]


@pytest.mark.parametrize("base", [None, Rotation.identity()])
def test_cayley_chart_curve_is_natural_cubic(so3_data, base):
    """Recover the chart curve from the output rotations with an independent ψ⁻¹:
    it is a cubic on each end interval with zero second derivative at the ends."""
    times, rots = so3_data
    spline = CayleyChartSpline(times, rots, base=base)
    b = rots[0] if base is None else base
    for lo, hi, end in ((times[0], times[1], times[0]), (times[-2], times[-1], times[-1])):
        t = np.linspace(lo, hi, 4)
        v = cayley_inv_matrix((b.inv() * spline(t)).as_matrix())
        # O(1) chart values, piece length ~0.4: the exact cubic fit leaves ~1e-13 rounding,
        # amplified by 2/(Δt)² ~ 20 in the second derivative.
        np.testing.assert_allclose(_second_derivative_at(t, v, end), 0.0, atol=1e-10)
    # Away from the ends the second derivative is not zero (the test would catch a cubic
    # with wrong end conditions only if the data bend the chart curve).
    t = np.linspace(times[2], times[3], 4)
    v = cayley_inv_matrix((b.inv() * spline(t)).as_matrix())
    assert np.abs(_second_derivative_at(t, v, times[2])).max() > 1e-2


def test_stereographic_chart_curve_is_natural_cubic(s2_data):
    times, points = s2_data
    spline = StereographicSplineS2(times, points)
    for lo, hi, end in ((times[0], times[1], times[0]), (times[-2], times[-1], times[-1])):
        t = np.linspace(lo, hi, 4)
        x = spline(t)
        u = x[:, :2] / (1.0 - x[:, 2:3])
        np.testing.assert_allclose(_second_derivative_at(t, u, end), 0.0, atol=1e-10)


def test_cayley_default_base_is_first_sample(so3_data):
    times, rots = so3_data
    spline = CayleyChartSpline(times, rots)
    assert (spline.base * rots[0].inv()).magnitude() < 1e-15
    np.testing.assert_allclose(spline.chart_points[0], 0.0, atol=1e-15)


# --------------------------------------------------------------------------- energy


def simpson_energy(spline, knots: np.ndarray, points: int = 2049) -> np.ndarray:
    """Independent quadrature: composite Simpson of |order-2 output|² on each interval."""
    u = np.linspace(0.0, 1.0, points)
    t = knots[:-1, None] + (knots[1:] - knots[:-1])[:, None] * u
    # Evaluate strictly inside, so a piecewise evaluator uses that interval's piece at its ends.
    t[:, 0] += 1e-13
    t[:, -1] -= 1e-13
    acc = spline(t.ravel(), 2).reshape((*t.shape, 3))
    return simpson(np.einsum("ijk,ijk->ij", acc, acc), x=t, axis=1)


@pytest.mark.parametrize("kind", ["cayley-first", "cayley-identity", "scipy"])
def test_so3_energy_matches_independent_quadrature(so3_data, kind):
    times, rots = so3_data
    spline = so3_builders(times, rots)[kind]("body")
    ref = simpson_energy(spline, times)
    # Simpson with 2048 panels per interval: error ~ (h/2048)⁴ |f''''| ≲ 1e-12 relative here.
    np.testing.assert_allclose(spline.energy(per_segment=True), ref, rtol=1e-9)
    assert spline.energy() == pytest.approx(ref.sum(), rel=1e-9)


@pytest.mark.parametrize("cls", S2_CLASSES)
def test_s2_energy_matches_independent_quadrature(s2_data, cls):
    times, points = s2_data
    spline = cls(times, points)
    np.testing.assert_allclose(spline.energy(per_segment=True), simpson_energy(spline, times),
                               rtol=1e-9)  # fmt: skip  # as for SO(3) above


def test_energy_of_geodesic_data_is_zero_without_endless_refinement(caplog):
    """Uniform rotation samples: scipy's spline reproduces the geodesic, so J is rounding
    noise; the adaptive quadrature must accept it (absolute floor) instead of halving 10
    times on every interval and warning."""
    t = np.linspace(0.0, 10.0, 201)
    rots = Rotation.from_rotvec(0.7 * t[:, None] * np.array([0.3, 0.4, 0.866]))
    with caplog.at_level("WARNING", logger="fusion.baselines"):
        j = RotationSplineBaseline(t, rots).energy()
    # Accelerations are ~1e-13 (cancellation of O(|ω|²) terms), so J ~ 1e-24.
    assert j < 1e-20
    assert not caplog.records


# --------------------------------------------------------------------------- paper figures


def example61_rotations() -> Rotation:
    return Rotation.from_matrix(nearest_rotation(EX61_MATRICES))


def test_example_6_1_chart_table():
    """The paper's chart-based table, data projected onto SO(3), chart at the identity."""
    spline = CayleyChartSpline(EX61_TIMES, example61_rotations(), base=Rotation.identity())
    per = spline.energy(per_segment=True)
    # The printed matrices carry 6 digits; perturbing them at that level moves J(x_ch|I₁) by
    # up to ~1e-5 relative (measured), and we get 2.051197 vs the printed 2.05117.
    np.testing.assert_allclose(per, EX61_CHART_ENERGY, rtol=3e-5)
    assert per.sum() == pytest.approx(EX61_CHART_TOTAL, rel=3e-5)
    # The detour interval's integrand is sharply peaked (the chart nears a half-turn); the
    # energy must still agree with a dense independent quadrature (a single 16-node Gauss
    # rule is 0.18 % off there).
    np.testing.assert_allclose(per, simpson_energy(spline, EX61_TIMES, 8193), rtol=1e-9)


def test_example_1_1_stereographic():
    j = StereographicSplineS2(EX11_TIMES, EX11_POINTS).energy()
    # Printed to 6 significant digits: half a unit in the last place is 1.3e-6 relative.
    assert j == pytest.approx(EX11_J_CHART, rel=2e-6)


def independent_normalised_energy(times: np.ndarray, points: np.ndarray) -> float:
    """From scratch: 3-point natural cubic spline by hand, normalised, differentiated by
    central differences, tangential part integrated with Simpson."""
    p = points / np.linalg.norm(points, axis=1, keepdims=True)
    h = np.diff(times)
    # Natural spline, one interior moment: 2(h₀+h₁) M₁ = 6 (Δ₁/h₁ − Δ₀/h₀), M₀ = M₂ = 0.
    m = np.zeros((3, 3))
    m[1] = 6 * ((p[2] - p[1]) / h[1] - (p[1] - p[0]) / h[0]) / (2 * (h[0] + h[1]))

    def y(t: np.ndarray, i: int) -> np.ndarray:
        a, b = times[i], times[i + 1]
        u, w = (b - t)[:, None], (t - a)[:, None]
        hi = h[i]
        return (
            (m[i] * u**3 + m[i + 1] * w**3) / (6 * hi)
            + (p[i] / hi - m[i] * hi / 6) * u
            + (p[i + 1] / hi - m[i + 1] * hi / 6) * w
        )

    total = 0.0
    step = 1e-4
    for i in range(2):
        t = np.linspace(times[i] + step, times[i + 1] - step, 4001)

        def x(s: np.ndarray, i: int = i) -> np.ndarray:
            v = y(s, i)
            return v / np.linalg.norm(v, axis=1, keepdims=True)

        xt = x(t)
        acc = (x(t + step) - 2 * xt + x(t - step)) / step**2
        cov = acc - np.einsum("ij,ij->i", acc, xt)[:, None] * xt
        total += simpson(np.einsum("ij,ij->i", cov, cov), x=t)
        # The two end strips of width `step` skipped above: |cov|² ~ O(1) there, so leaving
        # them out costs ~2e-4 · O(1); add them by the trapezoid rule on the endpoints' values.
        for s0, s1 in ((times[i], times[i] + step), (times[i + 1] - step, times[i + 1])):
            s = np.array([s0, s1])
            xs = x(s)
            a2 = (x(s + step) - 2 * xs + x(s - step)) / step**2
            c2 = a2 - np.einsum("ij,ij->i", a2, xs)[:, None] * xs
            total += 0.5 * step * np.einsum("ij,ij->i", c2, c2).sum()
    return total


def test_example_1_1_normalised_euclidean():
    """J(x_norm) as the paper describes it: natural Euclidean cubic spline in E³ through
    γ(0), x₁, γ(2π/3), normalised, tangential acceleration. We get 0.630121, not the printed
    0.644315: other readings (full |x''|², not-a-knot or clamped ends, ∫|y''|²) give 3.09,
    0.592, 9.24, 1.46, none of them 0.644315 either."""
    j = NormalisedEuclideanSplineS2(EX11_TIMES, EX11_POINTS).energy()
    ref = independent_normalised_energy(EX11_TIMES, EX11_POINTS)
    # Central second differences (h = 1e-4): truncation ~1e-9 relative, rounding ~4e-8
    # per value averaging out in the integral; 1e-6 leaves room for both.
    assert j == pytest.approx(ref, rel=1e-6)
    assert j == pytest.approx(0.630121, abs=1e-6)
    # The printed figure is 2.2 % away: clearly not a rounding difference.
    assert abs(j - EX11_J_NORM_PRINTED) / EX11_J_NORM_PRINTED > 0.02


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("times", "match"),
    [
        ([0.0, 1.0, 1.0, 2.0], r"`times` to be strictly increasing, got 1.0 after 1.0 at index 2"),
        ([0.0, 2.0, 1.0, 3.0], r"`times` to be strictly increasing"),
        ([0.0, np.nan, 1.0, 2.0], r"`times` to be finite, got nan at index 1"),
        ([[0.0, 1.0, 2.0, 3.0]], r"`times` to have shape \(N,\)"),
    ],
)
def test_bad_times(so3_data, s2_data, times, match):
    rots = so3_data[1][:4]
    points = s2_data[1][:4]
    for build in (
        lambda: CayleyChartSpline(times, rots),
        lambda: RotationSplineBaseline(times, rots),
        lambda: StereographicSplineS2(times, points),
        lambda: NormalisedEuclideanSplineS2(times, points),
    ):
        with pytest.raises(ValueError, match=match):
            build()


def test_too_few_samples_and_length_mismatch(so3_data, s2_data):
    times, rots = so3_data
    _, points = s2_data
    with pytest.raises(ValueError, match=r"Expected at least 2 samples in `times`, got 1"):
        CayleyChartSpline(times[:1], rots[:1])
    with pytest.raises(ValueError, match=r"`rotations` to have length 8 \(as `times`\), got 7"):
        CayleyChartSpline(times, rots[:7])
    with pytest.raises(ValueError, match=r"`rotations` to have length 8"):
        RotationSplineBaseline(times, rots[:7])
    with pytest.raises(ValueError, match=r"`rotations` to be a sequence"):
        CayleyChartSpline(times[:2], rots[0])
    with pytest.raises(TypeError, match=r"`rotations` to be a scipy Rotation"):
        CayleyChartSpline(times, rots.as_matrix())
    with pytest.raises(ValueError, match=r"`points` to have length 8 \(as `times`\), got 7"):
        StereographicSplineS2(times, points)
    with pytest.raises(ValueError, match=r"`points` to have shape \(N, 3\)"):
        NormalisedEuclideanSplineS2(times[:7], points[:, :2])
    with pytest.raises(ValueError, match=r"`base` to be a single scipy Rotation"):
        CayleyChartSpline(times, rots, base=rots[:2])


@pytest.mark.parametrize("cls", S2_CLASSES)
def test_bad_points(s2_data, cls):
    times, points = s2_data
    p = points.copy()
    p[3] *= 1.001
    with pytest.raises(ValueError, match=r"`points` to be unit vectors .* at index 3"):
        cls(times, p)
    p = points.copy()
    p[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"`points` to be finite, got .* at index 2"):
        cls(times, p)


def test_stereographic_rejects_pole(s2_data):
    times, points = s2_data
    p = points.copy()
    p[4] = [0.0, 0.0, 1.0]
    with pytest.raises(ValueError, match=r"`points` away from the projection pole .* index 4"):
        StereographicSplineS2(times, p)


def test_cayley_rejects_half_turn(so3_data):
    times, rots = so3_data
    r = Rotation.concatenate(
        [rots[:5], rots[0] * Rotation.from_rotvec([0.0, np.pi, 0.0]), rots[6:]]
    )
    with pytest.raises(
        ValueError,
        match=r"less than a half-turn \(π\) from the Cayley base, got 180\.0+° at index 5",
    ):
        CayleyChartSpline(times, r)


def test_bad_evaluation_arguments(so3_data, s2_data):
    times, rots = so3_data
    c = CayleyChartSpline(times, rots)
    with pytest.raises(ValueError, match=r"`order` to be 0, 1 or 2, got 3"):
        c(times, 3)
    with pytest.raises(ValueError, match=r"`times` within .*no extrapolation.* index 1"):
        c([times[0], times[-1] + 1e-9])
    with pytest.raises(ValueError, match=r"`times` to be finite"):
        RotationSplineBaseline(times, rots)([np.nan])
    with pytest.raises(ValueError, match=r"`frame` to be 'body' or 'world', got 'space'"):
        CayleyChartSpline(times, rots, frame="space")
    times, points = s2_data
    with pytest.raises(ValueError, match=r"`times` within"):
        NormalisedEuclideanSplineS2(times, points)(times[0] - 1.0)
