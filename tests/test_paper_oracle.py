"""The dense oracle (tests/paper_oracle.py) against the paper's printed numbers and itself.

Examples 1.1 (S²) and 6.1 (SO(3)) of Noakes, *Approximating near-geodesic natural cubic
splines*: coefficient vectors, energies, chart-based tables, and the structural properties
(interpolation, C², natural end conditions, γ-consistency, invariance) of the oracle's
solutions. Analytic derivatives are cross-checked against finite differences.
"""

from __future__ import annotations

import numpy as np
import pytest
from paper_oracle import (
    CayleyChartSpline,
    NormalisedEuclideanSpline,
    SO3Oracle,
    SphereOracle,
    StereographicChartSpline,
    _b_tilde,
    _c_matrix,
    _lemma_6_1_rotation,
    cayley,
    cayley_inverse,
)
from scipy.spatial.transform import Rotation

from fusion.paper_examples import (
    EXAMPLE_1_1_J_CHART_PRINTED,
    EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED,
    EXAMPLE_1_1_J_NORMALISED_PRINTED,
    EXAMPLE_1_1_Y1_PRINTED,
    EXAMPLE_1_1_Y2_PRINTED,
    EXAMPLE_6_1_J_CHART_PRINTED,
    EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED,
    EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED,
    EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED,
    EXAMPLE_6_1_OMEGA_PRINTED,
    example_1_1,
    example_6_1,
    nearest_rotation_matrix,
)

#: Half a unit in the 6th significant digit: the paper prints 6 significant digits.
PRINTED_SIGNIFICANT_DIGITS = 6

#: Relative agreement of the Example 6.1 J tables with the printed ones. The paper's data
#: (matrices and times) carry 6 digits; test_example_6_1_rounding_scale shows rounding them
#: moves the J's by ~1e-5 relative, so the printed table can be reproduced only to that scale.
EXAMPLE_6_1_RELATIVE_TOLERANCE = 2.5e-5

#: Rounding of the printed data: half a unit in the 6th digit of entries ≤ 1 and of times < 1.
DATA_HALF_UNIT = 5e-7

#: Finite differences: step and tolerance. Central differences have error h²|x'''|/6 ≈ 1e-8
#: for our curves; rounding adds eps/h ≈ 1e-11 (first) and eps/h² ≈ 1e-7·|x| (second).
FD_STEP = 1e-4
FD_TOLERANCE = 1e-6


def half_unit(printed: np.ndarray) -> np.ndarray:
    """Half a unit in the last of 6 significant digits of each printed value (0 for zeros)."""
    p = np.abs(np.asarray(printed, dtype=float))
    out = np.zeros_like(p)
    nz = p > 0
    out[nz] = 0.5 * 10.0 ** (np.floor(np.log10(p[nz])) - (PRINTED_SIGNIFICANT_DIGITS - 1))
    return out


@pytest.fixture(scope="module")
def ex11():
    return example_1_1()


@pytest.fixture(scope="module")
def sphere11(ex11):
    return SphereOracle(ex11.times, ex11.points, ex11.start_point, ex11.start_velocity)


@pytest.fixture(scope="module")
def ex61():
    return example_6_1()


@pytest.fixture(scope="module")
def so3_61(ex61):
    return SO3Oracle(ex61.times, ex61.matrices, ex61.start, ex61.rate, ex61.t_ref)


# ------------------------------------------------------------------------------------------
# The data module
# ------------------------------------------------------------------------------------------


def test_example_data_consistent(ex11, ex61):
    # Projected matrices are rotations and differ from the printed ones only by the printing
    # (6 digits: entries off by ≤ 5e-7 each, so the projection moves them by ≲ 1e-6).
    m = ex61.matrices
    np.testing.assert_allclose(
        m @ np.swapaxes(m, 1, 2), np.broadcast_to(np.eye(3), m.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-14)
    assert np.abs(m - ex61.matrices_printed).max() < 2 * DATA_HALF_UNIT
    np.testing.assert_allclose(ex61.rotations.as_matrix(), m, atol=1e-14)
    # Idempotent: a rotation is its own nearest rotation.
    np.testing.assert_allclose(nearest_rotation_matrix(m), m, atol=1e-14)
    # Printed totals are the sums of the printed tables (to the last printed digit).
    assert abs(EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED.sum() - 8.49251) < 1e-5
    assert abs(EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED.sum() - 343.664) < 1e-3
    # Example 1.1: x0, x2 lie on γ; x1 is a unit vector to its printed digits.
    np.testing.assert_allclose(ex11.geodesic(ex11.times[[0, 2]]), ex11.points[[0, 2]], atol=1e-15)
    assert abs(np.linalg.norm(ex11.points_printed[1]) - 1) < 3 * DATA_HALF_UNIT
    np.testing.assert_allclose(
        ex61.geodesic(ex61.times).as_matrix()[2],
        Rotation.from_rotvec([1.8 * ex61.times[2], 0, 0]).as_matrix(),
    )


# ------------------------------------------------------------------------------------------
# Example 1.1 (S²)
# ------------------------------------------------------------------------------------------

#: Indices of the coefficients of the tangential basis fields B_1 … B_4 (f(t) γ'(t)).
TANGENTIAL = np.r_[0:4]


def test_example_1_1_normal_coefficients_to_printed_digits(sphere11):
    # The normal components (B_5 … B_8) of y¹, y² reproduce every printed digit directly.
    printed = np.stack([EXAMPLE_1_1_Y1_PRINTED, EXAMPLE_1_1_Y2_PRINTED])
    normal = np.r_[4:8]
    err = np.abs(sphere11.y[:, normal] - printed[:, normal])
    assert np.all(err <= half_unit(printed[:, normal]) + 1e-15), err


def test_example_1_1_tangential_coefficients_within_data_rounding(ex11, sphere11):
    # The tangential coefficients solve a scalar cubic spline whose only nonzero datum is
    # f = ⟨γ'(t1), x1⟩/⟨γ(t1), x1⟩ ≈ −0.00698, a cancellation: x1's printed rounding
    # (≤ 5e-7 per entry) changes f by up to ~1e-4 relative. All tangential y's are
    # proportional to f, so the printed digits pin down one scale factor c (y_printed ≈ c·y).
    # The test: some c is consistent with every printed tangential digit, and the implied f
    # is within the rounding of x1.
    printed = np.stack([EXAMPLE_1_1_Y1_PRINTED, EXAMPLE_1_1_Y2_PRINTED])[:, TANGENTIAL].ravel()
    ours = sphere11.y[:, TANGENTIAL].ravel()
    h = half_unit(printed)
    nz = printed != 0
    # Zero printed entries are exact zeros of the system (x0 = γ(0) and HY(0) = 0 give
    # y¹_1 = y¹_3 = 0).
    assert np.all(np.abs(ours[~nz]) < 1e-15)
    lo = np.max(np.minimum((printed[nz] - h[nz]) / ours[nz], (printed[nz] + h[nz]) / ours[nz]))
    hi = np.min(np.maximum((printed[nz] - h[nz]) / ours[nz], (printed[nz] + h[nz]) / ours[nz]))
    assert lo <= hi, (lo, hi)
    c = 0.5 * (lo + hi)
    g, g1 = ex11.geodesic(ex11.times[1:2])[0], np.array([-0.5, np.sqrt(3) / 2, 0.0])
    x1 = ex11.points_printed[1]
    f = np.dot(g1, x1) / np.dot(g, x1)
    # |∂f/∂x1| ≤ (|γ'| + |f||γ|)·|δx1| / ⟨γ, x1⟩ with |δx1|₁ ≤ 3 half-units (L1 bound).
    df_max = (1 + abs(f)) * np.sqrt(3) * DATA_HALF_UNIT / np.dot(g, x1)
    assert abs((c - 1) * f) <= df_max, ((c - 1) * f, df_max)


def test_example_1_1_energy_to_printed_digits(sphere11):
    # 0.1097624 (fits the printed 0.109762 to half a unit in the last digit).
    assert abs(sphere11.energy - EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED) <= half_unit(
        EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED
    )


def test_example_1_1_chart_energy_to_printed_digits(ex11):
    chart = StereographicChartSpline(ex11.times, ex11.points)
    assert abs(chart.segment_energy().sum() - EXAMPLE_1_1_J_CHART_PRINTED) <= half_unit(
        EXAMPLE_1_1_J_CHART_PRINTED
    )
    np.testing.assert_allclose(chart(ex11.times), ex11.points, atol=1e-14)


def test_example_1_1_normalised_energy_not_the_printed_one(ex11):
    # The paper prints J(x_norm) = 0.644315; the natural Euclidean spline through the three
    # points, normalised, with J = ∫ |x'' − ⟨x'', x⟩x|² dt, gives 0.630121 here. The value is
    # checked independently of the analytic derivatives by central second differences of
    # x(t) and composite Simpson quadrature (error ~1e-8, far below the 2% gap).
    norm = NormalisedEuclideanSpline(ex11.times, ex11.points)
    j = norm.segment_energy().sum()
    total = 0.0
    for i in range(2):
        a, b = ex11.times[i], ex11.times[i + 1]
        t = np.linspace(a, b, 2001)
        h = 1e-4
        x = norm(t, piece=i)
        x2 = (norm(t + h, piece=i) - 2 * x + norm(t - h, piece=i)) / h**2
        acc = x2 - np.einsum("ij,ij->i", x2, x)[:, None] * x
        f = (acc**2).sum(1)
        total += (t[1] - t[0]) / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())
    assert abs(j - total) < 1e-6, (j, total)
    # Rounded to the paper's 6 digits; the data's rounding moves it by < 1e-6.
    assert abs(j - 0.630121) < 1e-6, j
    assert abs(j - EXAMPLE_1_1_J_NORMALISED_PRINTED) > 0.01


def test_example_1_1_xi_choice_irrelevant(ex11, sphere11):
    # The paper's ξ_i (last two coordinates) and our orthonormal tangent coordinates give
    # the same y: they are different bases for the same equations. Tolerance: cond ≈ 1e2.
    paper_xi = SphereOracle(
        ex11.times, ex11.points_printed, ex11.start_point, ex11.start_velocity, xi="last"
    )
    np.testing.assert_allclose(paper_xi.y, sphere11.y, atol=1e-13)


# ------------------------------------------------------------------------------------------
# Sphere oracle: structure
# ------------------------------------------------------------------------------------------


def _random_sphere_data(rng, m, n, scale):
    t = np.cumsum(rng.uniform(0.3, 0.6, n + 1))
    t -= t[0]
    g = np.zeros((n + 1, m + 1))
    g[:, 0], g[:, 1] = np.cos(t), np.sin(t)
    x = g + scale * rng.normal(size=g.shape)
    return t, x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize("m", [2, 3])
def test_sphere_interpolates_c2_natural(m):
    rng = np.random.default_rng(11 + m)
    t, x = _random_sphere_data(rng, m, 6, 0.1)
    e1, e2 = np.eye(m + 1)[0], np.eye(m + 1)[1]
    o = SphereOracle(t, x, e1, e2)
    # Interpolation: from the solve, error ~ cond·eps (cond reported below 1e6 here).
    assert o.condition_number < 1e6
    np.testing.assert_allclose(o(t), x, atol=1e-11)
    # C²: value, first and second derivative agree from both sides of each interior knot.
    for i in range(1, o.n):
        left, right = o.derivatives(t[i : i + 1], i - 1), o.derivatives(t[i : i + 1], i)
        for a, b in zip(left, right, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-10)
    # Natural ends of the bi-Jacobi field, (5.4)/(5.5): HỸ(t0) = HỸ(tn) = 0.
    np.testing.assert_allclose(o.jacobi_operator(t[[0, -1]]), 0, atol=1e-11)


def test_sphere_nearly_cubic_scaling():
    # Lemma 4.2: the covariant acceleration of x at the ends is O(µ²) (the field's HY
    # vanishes there, the curve's does not exactly). Shrinking the offsets by 10 must shrink
    # it by ~100 (we require > 50: the O(µ³) terms make it not exactly 100).
    rng = np.random.default_rng(5)
    t, x = _random_sphere_data(rng, 2, 5, 0.1)
    g = np.c_[np.cos(t), np.sin(t), np.zeros_like(t)]
    e1, e2 = np.eye(3)[0], np.eye(3)[1]
    acc = []
    for k in (1.0, 0.1):
        xk = g + k * (x / np.einsum("ij,ij->i", x, g)[:, None] - g)  # scale F(t_i, x_i)
        o = SphereOracle(t, xk, e1, e2)
        acc.append(np.linalg.norm(o.covariant_acceleration(t[[0, -1]]), axis=1))
    ratio = acc[0] / acc[1]
    assert np.all(ratio > 50), ratio


def test_sphere_geodesic_consistent():
    # γ-consistency (Theorem 4.4): data on γ give y = 0 and x = γ.
    t = np.array([0.0, 0.4, 1.1, 1.5])
    g = np.c_[np.cos(t), np.sin(t), np.zeros((4, 2))]
    o = SphereOracle(t, g, np.eye(4)[0], np.eye(4)[1])
    np.testing.assert_allclose(o.y, 0, atol=1e-15)
    tt = np.linspace(0, 1.5, 7)
    np.testing.assert_allclose(o(tt), o.geodesic(tt), atol=1e-15)
    assert o.energy < 1e-28


def test_sphere_general_geodesic_equivariant(ex11, sphere11):
    # Rotating Example 1.1 by a random orthogonal map, embedding it in S³ and shifting time
    # must rotate the curve and keep J: this exercises the reduction to the paper's
    # γ = (cos ωt, sin ωt, 0, …). Tolerance: both systems have cond ≈ 1e2.
    rng = np.random.default_rng(7)
    u, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    shift, omega = 3.0, 1.0
    emb = np.c_[ex11.points, np.zeros(3)] @ u.T
    o = SphereOracle(ex11.times + shift, emb, u[:, 0], omega * u[:, 1], t_ref=shift)
    tt = np.linspace(0, ex11.times[-1], 9)
    np.testing.assert_allclose(o(tt + shift), np.c_[sphere11(tt), np.zeros(9)] @ u.T, atol=1e-13)
    np.testing.assert_allclose(o.segment_energy(), sphere11.segment_energy(), rtol=1e-11)


def test_sphere_derivatives_match_finite_differences(sphere11):
    t = np.linspace(0.05, 0.5, 5)  # inside piece 0 and away from the knot
    x, x1, x2 = sphere11.derivatives(t, 0)
    h = FD_STEP
    xp, xm = sphere11(t + h, 0), sphere11(t - h, 0)
    np.testing.assert_allclose((xp - xm) / (2 * h), x1, atol=FD_TOLERANCE)
    np.testing.assert_allclose((xp - 2 * x + xm) / h**2, x2, atol=FD_TOLERANCE * 10)


def test_quadrature_converged(sphere11, so3_61, ex61):
    # 24 and 48 Gauss nodes agree: the integrands are analytic on each interval.
    np.testing.assert_allclose(sphere11.segment_energy(24), sphere11.segment_energy(48), rtol=1e-12)
    np.testing.assert_allclose(so3_61.segment_energy(24), so3_61.segment_energy(48), rtol=1e-12)
    # The chart spline's detour on [t3, t4] passes near a half-turn (|v| reaches 7.6), where
    # the integrand is sharply peaked: 24 nodes are off by 2e-5 there, 48 and 96 agree to
    # 1e-12. So compare 48 with 96 for it.
    chart = CayleyChartSpline(ex61.times, ex61.matrices)
    np.testing.assert_allclose(chart.segment_energy(48), chart.segment_energy(96), rtol=1e-11)


# ------------------------------------------------------------------------------------------
# Example 6.1 (SO(3))
# ------------------------------------------------------------------------------------------


def test_example_6_1_nearly_cubic_table(so3_61):
    # ω = 1.8 (the printed 0.8 is a typo): 2.67332, 2.63957, 2.63603, 0.543595; 8.49251.
    np.testing.assert_allclose(
        so3_61.segment_energy(),
        EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED,
        rtol=EXAMPLE_6_1_RELATIVE_TOLERANCE,
    )
    np.testing.assert_allclose(
        so3_61.energy, EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED, rtol=EXAMPLE_6_1_RELATIVE_TOLERANCE
    )
    # "neither far from the geodesic nor especially close": 0.106 rad.
    assert abs(so3_61.mu - 0.106) < 5e-4


def test_example_6_1_chart_table(ex61):
    chart = CayleyChartSpline(ex61.times, ex61.matrices)
    np.testing.assert_allclose(
        chart.segment_energy(),
        EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED,
        rtol=EXAMPLE_6_1_RELATIVE_TOLERANCE,
    )
    np.testing.assert_allclose(
        chart.segment_energy().sum(),
        EXAMPLE_6_1_J_CHART_PRINTED,
        rtol=EXAMPLE_6_1_RELATIVE_TOLERANCE,
    )
    np.testing.assert_allclose(chart(ex61.times), ex61.matrices, atol=1e-13)


def test_example_6_1_rounding_scale(ex61, so3_61):
    # Why EXAMPLE_6_1_RELATIVE_TOLERANCE: re-round the data at its printed precision (uniform
    # perturbations of half a unit in every matrix entry and in t1 … t3, then project) and
    # watch the J's move. The largest relative move over 12 seeded draws must be of the
    # same order as the tolerance (between a fifth of it and 4×): the printed table cannot be
    # reproduced more closely than that, and the oracle is not oversensitive.
    rng = np.random.default_rng(61)
    base = so3_61.segment_energy()
    moves = []
    for _ in range(12):
        m = nearest_rotation_matrix(
            ex61.matrices_printed + half_unit(ex61.matrices_printed) * rng.uniform(-1, 1, (5, 3, 3))
        )
        t = ex61.times + DATA_HALF_UNIT * np.r_[0, rng.uniform(-1, 1, 3), 0]
        moves.append(SO3Oracle(t, m, ex61.start, ex61.rate).segment_energy() / base - 1)
    worst = np.abs(moves).max()
    assert EXAMPLE_6_1_RELATIVE_TOLERANCE / 5 < worst < 4 * EXAMPLE_6_1_RELATIVE_TOLERANCE, worst


def test_example_6_1_printed_omega(ex61):
    # ω = 0.8 as printed: the data lie 2.06 rad from γ, far outside the near-geodesic regime,
    # and J is clearly larger than the printed 8.49251 (9.577 here). The oracle still
    # interpolates (µ < π keeps the Cayley inverse defined).
    d = example_6_1(EXAMPLE_6_1_OMEGA_PRINTED)
    o = SO3Oracle(d.times, d.matrices, d.start, d.rate)
    assert abs(o.mu - 2.06) < 5e-3
    assert o.energy > EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED * 1.1
    np.testing.assert_allclose(o(d.times), d.matrices, atol=1e-12)


# ------------------------------------------------------------------------------------------
# SO(3) oracle: structure
# ------------------------------------------------------------------------------------------


def test_lemma_6_1_c_matrix():
    # (6.3): the 3×12 matrix of C(t) is Lemma 6.1's rotation times B̃(t).
    s = np.linspace(-1.0, 2.0, 7)
    for w in (0.3, 1.8):
        np.testing.assert_allclose(
            _c_matrix(w, s, 0), _lemma_6_1_rotation(w, s) @ _b_tilde(w, s, 0), atol=1e-14
        )


def test_so3_interpolates_c2_natural(so3_61, ex61):
    o = so3_61
    # Interpolation to cond·eps (cond ≈ 1e4 here).
    np.testing.assert_allclose(o(ex61.times), ex61.matrices, atol=1e-12)
    for i in range(1, o.n):
        left = o.derivatives(ex61.times[i : i + 1], i - 1)
        right = o.derivatives(ex61.times[i : i + 1], i)
        for a, b in zip(left, right, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-11)
    # Natural end conditions (6.1) in parallel coordinates: z'' + ω²/4 D z = 0.
    d = np.diag([0.0, 1.0, 1.0])
    for t, piece in ((ex61.times[:1], 0), (ex61.times[-1:], o.n - 1)):
        hz = o.parallel_coordinates(t, piece, 2) + o.omega**2 / 4 * (
            o.parallel_coordinates(t, piece, 0) @ d
        )
        np.testing.assert_allclose(hz, 0, atol=1e-11)


def test_so3_nearly_cubic_scaling(ex61):
    # Ends: |ω̇_body| = O(µ²) (Lemma 4.2). Scale the data's Cayley offsets from γ by 1/10:
    # the end accelerations must drop by ~100 (> 50 allows for the O(µ³) terms).
    g = ex61.geodesic(ex61.times).as_matrix()
    off = cayley_inverse(np.swapaxes(g, 1, 2) @ ex61.matrices)
    acc = []
    for k in (1.0, 0.1):
        o = SO3Oracle(ex61.times, g @ cayley(k * off), ex61.start, ex61.rate)
        acc.append(np.linalg.norm(o.angular_acceleration(ex61.times[[0, -1]]), axis=1))
    ratio = acc[0] / acc[1]
    assert np.all(ratio > 50), ratio


def test_so3_rates_match_finite_differences(so3_61):
    # Body angular velocity from rotations at t ± h: x(t−h)ᵀ x(t+h) = exp(2h·hat(ω) + O(h³));
    # angular acceleration from central differences of the analytic angular velocity.
    o, h = so3_61, FD_STEP
    t = np.linspace(0.5, 0.85, 4)  # inside piece 2
    xp, xm = Rotation.from_matrix(o(t + h, 2)), Rotation.from_matrix(o(t - h, 2))
    w_fd = (xm.inv() * xp).as_rotvec() / (2 * h)
    np.testing.assert_allclose(o.angular_velocity(t, 2), w_fd, atol=FD_TOLERANCE)
    dw_fd = (o.angular_velocity(t + h, 2) - o.angular_velocity(t - h, 2)) / (2 * h)
    np.testing.assert_allclose(o.angular_acceleration(t, 2), dw_fd, atol=FD_TOLERANCE * 10)


def test_so3_general_geodesic_equivariant(so3_61, ex61):
    # Bi-invariance: x ↦ L x Rᵀ maps γ = start·exp(s hat(rate)) to
    # (L start Rᵀ)·exp(s hat(R rate)). With a time shift, the oracle must return L x(t) Rᵀ,
    # body rates R ω and the same J: exercises the reduction (start⁻¹, time shift, axis
    # conjugation to e1 with a non-identity P). Tolerance: cond ≈ 1e4–1e6 times eps.
    rng = np.random.default_rng(3)
    left, right = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
    lm, rm = left.as_matrix(), right.as_matrix()
    shift = 0.7
    o = SO3Oracle(
        ex61.times + shift,
        lm @ ex61.matrices @ rm.T,
        left * ex61.start * right.inv(),
        rm @ ex61.rate,
        t_ref=shift,
    )
    assert not np.allclose(o.axis_frame, np.eye(3))
    t = np.linspace(0, 2, 11)
    np.testing.assert_allclose(o(t + shift), lm @ so3_61(t) @ rm.T, atol=1e-11)
    np.testing.assert_allclose(
        o.angular_velocity(t + shift), so3_61.angular_velocity(t) @ rm.T, atol=1e-10
    )
    np.testing.assert_allclose(o.segment_energy(), so3_61.segment_energy(), rtol=1e-10)


def test_so3_geodesic_consistent_and_static_limit():
    rng = np.random.default_rng(9)
    t = np.cumsum(rng.uniform(0.2, 0.5, 6))
    start, rate = Rotation.random(random_state=rng), np.array([0.3, -0.5, 0.8])
    g = (start * Rotation.from_rotvec((t - 1.0)[:, None] * rate)).as_matrix()
    o = SO3Oracle(t, g, start, rate, t_ref=1.0)
    np.testing.assert_allclose(o.y, 0, atol=1e-13)
    assert o.energy < 1e-24
    # ω → 0: the paper's basis degenerates (columns 3 and 6 coincide up to sign at ω = 0)
    # and its condition number grows like ω⁻³; the all-cubic static basis continues it.
    # At ω = 1e-3 the two interpolants differ by O(ω·µ) ≲ 1e-4, not more.
    x = Rotation.from_rotvec(rng.normal(0, 0.1, (6, 3))).as_matrix()
    static = SO3Oracle(t, x, Rotation.identity(), np.zeros(3), t_ref=t[0])
    slow = SO3Oracle(t, x, Rotation.identity(), np.array([0.0, 1e-3, 0.0]), t_ref=t[0])
    tt = np.linspace(t[0], t[-1], 25)
    assert np.abs(static(tt) - slow(tt)).max() < 1e-4
    np.testing.assert_allclose(static(t), x, atol=1e-12)


def test_errors():
    t = np.array([0.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        SO3Oracle(t, np.broadcast_to(np.eye(3), (3, 3, 3)), Rotation.identity(), np.ones(3))
    half_turn = Rotation.from_rotvec([0, np.pi, 0]).as_matrix()
    with pytest.raises(ValueError, match="half-turn"):
        SO3Oracle(
            np.arange(2.0),
            np.stack([np.eye(3), half_turn]),
            Rotation.identity(),
            np.array([1.0, 0, 0]),
        )
    with pytest.raises(ValueError, match="within π/2"):
        SphereOracle(
            np.arange(2.0), np.array([[1.0, 0, 0], [0, 0, 1.0]]), np.eye(3)[0], np.eye(3)[1]
        )
