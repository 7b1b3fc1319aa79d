"""Issue 10 item 1: multi-turn data. `Geodesic.fit` unwraps, so a nearly cubic spline through
constant-rate data is exact whatever the total angle (µ is the distance to the geodesic, not
the angle turned), and near-geodesic data that turn many times stay in the nearly cubic
regime. scipy's `RotationSpline` is the independent reference."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, RotationSpline

from fusion import Geodesic, NearlyCubicSpline


def rate_tolerance(t: np.ndarray, omega: float) -> float:
    """Rounding floor of a rate fitted to constant-rate data, from the data's own rounding.

    The samples and γ(t) = C·exp(s r) are each rounded to ~1 ulp of the phase ω|s|/2 they
    carry (about 1.8e-15 at 12.5 rad), so the offsets V_i are that noisy, and a spline's
    derivative turns a jitter ε between neighbours h apart into ε/h. Four such ulps over the
    shortest interval, plus 1e-13 for the O(1) rounding of the rate itself.
    """
    phase = 0.5 * omega * float(np.ptp(t))
    return 4 * float(np.spacing(phase)) / float(np.diff(t).min()) + 1e-13


def constant_rate(n: int, duration: float, omega: float) -> tuple[np.ndarray, Rotation]:
    t = np.linspace(0.0, duration, n)
    return t, Rotation.from_rotvec(np.outer(t, [0.0, 0.0, omega]))


def test_issue_example_ten_turns_at_one_rad_per_second_is_exact():
    t, x = constant_rate(101, 10.0, 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no PoorApproximationWarning: µ ≈ 0
        spline = NearlyCubicSpline(t, x)
    # 1e-12: the issue's requirement; the rounding floor here is ~1e-13 (`rate_tolerance`)
    assert np.abs(spline(t, 1) - [0.0, 0.0, 1.0]).max() < 1e-12
    assert spline.distance_to_geodesic() < 1e-14  # a few ulps: the data are on γ
    tt = np.linspace(0.0, 10.0, 1001)
    assert np.abs(spline(tt, 2)).max() < 1e-11  # zero acceleration, ~1e-13/h rounding
    reference = RotationSpline(t, x)
    assert np.abs(reference(t, 1) - [0.0, 0.0, 1.0]).max() < 1e-12  # scipy is exact too
    # attitudes agree with scipy's between the knots (both are the geodesic), to rounding
    assert (spline(tt).inv() * reference(tt)).magnitude().max() < 1e-12


@pytest.mark.parametrize(
    ("n", "duration", "omega"), [(100_000, 100.0, 0.5), (1_000_000, 100.0, 0.5)]
)
def test_long_constant_rate_data_is_exact(n, duration, omega):
    t, x = constant_rate(n, duration, omega)
    geo = Geodesic.fit(t, x)
    np.testing.assert_allclose(geo.rate, [0.0, 0.0, omega], rtol=0, atol=1e-13)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        spline = NearlyCubicSpline(t, x, geo)
    assert spline.distance_to_geodesic() < 1e-13  # µ ≈ 0 although the data turn 8 times
    error = np.abs(spline(t, 1) - [0.0, 0.0, omega]).max()
    assert error < rate_tolerance(t, omega)
    if n <= 100_000:  # scipy's RotationSpline is the reference (slow beyond)
        scipy_error = np.abs(RotationSpline(t, x)(t, 1) - [0.0, 0.0, omega]).max()
        assert error < max(10 * scipy_error, rate_tolerance(t, omega))


def near_geodesic_turns(seed: int, turns: float, n: int, wobble: float):
    """n samples turning `turns` times about a random axis, with a smooth `wobble` (rad)."""
    rng = np.random.default_rng(seed)
    duration = 60.0
    omega = 2 * np.pi * turns / duration
    axis = rng.normal(size=3)
    rate = omega * axis / np.linalg.norm(axis)
    t = np.sort(rng.uniform(0.0, duration, n))
    truth = Geodesic(duration / 2, Rotation.random(random_state=rng), rate)
    offset = wobble * np.sin(np.outer(t, rng.uniform(0.2, 0.5, 3)) + rng.uniform(0, 6, 3))
    return t, truth(t) * Rotation.from_rotvec(offset), truth


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_many_turns_near_a_geodesic_stay_in_the_nearly_cubic_regime(seed):
    t, x, truth = near_geodesic_turns(seed, turns=20.0, n=3000, wobble=0.02)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        spline = NearlyCubicSpline(t, x)
    # the wobble is at most 0.02·√3 rad per sample; the fit sits within it
    assert spline.distance_to_geodesic() < 0.05
    # the fitted geodesic follows the true one all the way round, within the wobble (a rate
    # error across the axis only tilts it, so the curves, not the rates, are compared) ...
    tt = np.linspace(t[0], t[-1], 5000)
    assert (spline.geodesic(tt).inv() * truth(tt)).magnitude().max() < 0.05
    # ... and its speed within the least-squares slope of a bounded wobble, 3·|wobble|/T
    assert abs(spline.geodesic.omega - truth.omega) < 3 * 0.02 * np.sqrt(3) / 60
    # interpolation at the knots to rounding (µ²-level effects do not enter the data fit)
    assert (spline(t).inv() * x).magnitude().max() < 1e-10
    # body rates agree with scipy's C² rotation spline through the same samples
    assert np.abs(spline(tt, 1) - RotationSpline(t, x)(tt, 1)).max() < 1e-3


def test_fit_is_a_least_squares_stationary_point_on_multi_turn_data():
    t, x, _ = near_geodesic_turns(3, turns=10.0, n=2000, wobble=0.05)
    geo = Geodesic.fit(t, x)

    def cost(g: Geodesic) -> float:
        return float(np.sum(g.distance(t, x) ** 2))

    best = cost(geo)
    rng = np.random.default_rng(4)
    for _ in range(10):  # every perturbed geodesic is worse (first-order optimality)
        dc, dr = 1e-3 * rng.normal(size=3), 1e-4 * rng.normal(size=3)
        other = Geodesic(geo.t_ref, geo.start * Rotation.from_rotvec(dc), geo.rate + dr)
        assert cost(other) > best


def test_half_turn_between_two_samples_is_a_geodesic_without_warnings():
    t = np.array([0.0, 1.0])
    x = Rotation.from_rotvec([[0.0, 0.0, 0.0], [0.0, np.pi, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no divide-by-zero in the logs
        spline = NearlyCubicSpline(t, x)
        rate = spline(np.array([0.5]), 1)[0]
    # a half-turn has two shortest ways round; either is a geodesic of speed π
    assert abs(np.linalg.norm(rate) - np.pi) < 1e-12
    np.testing.assert_allclose(np.abs(rate), [0.0, np.pi, 0.0], atol=1e-12)
