"""SphereNearlyCubicSpline (Sᵐ): the paper's Example 1.1, the dense (5.1)–(5.7), properties."""

from __future__ import annotations

import re

import numpy as np
import pytest
from paper_oracle import SphereOracle

from fusion import FarFromGeodesicError, SphereGeodesic, SphereNearlyCubicSpline
from fusion.paper_examples import EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED, example_1_1

EPS = np.finfo(float).eps


def near_great_circle(rng, n, m, omega, offset):
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 1.0, n))])
    t *= min(2.0, 0.8 * np.pi / omega / np.diff(t).max() * t[-1]) / t[-1]
    basis = np.linalg.qr(rng.normal(size=(m + 1, m + 1)))[0]
    geo = SphereGeodesic(0.3, basis[:, 0], omega * basis[:, 1])
    x = geo(t) + offset * rng.normal(size=(n + 1, m + 1))
    return t, x / np.linalg.norm(x, axis=1, keepdims=True), geo


def test_example_1_1_energy_to_printed_digits():
    ex = example_1_1()
    geo = SphereGeodesic(ex.t_ref, ex.start_point, ex.start_velocity)
    spline = SphereNearlyCubicSpline(ex.times, ex.points, geo)
    # printed to 6 significant digits: half a unit in the last place
    assert abs(spline.energy() - EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED) < 5e-7
    assert np.abs(spline(ex.times) - ex.points).max() < 1e-15 * 10


@pytest.mark.parametrize("m", [2, 3, 5])
@pytest.mark.parametrize("n", [1, 2, 4, 9])
@pytest.mark.parametrize("omega", [0.4, 1.0, 2.5])
def test_agrees_with_dense_paper_system(m, n, omega):
    rng = np.random.default_rng(100 * m + 10 * n + int(omega * 10))
    t, x, geo = near_great_circle(rng, n, m, omega, 0.05)
    spline = SphereNearlyCubicSpline(t, x, geo)
    oracle = SphereOracle(t, x, geo.start, geo.velocity, geo.t_ref)
    tt = np.linspace(t[0], t[-1], 211)
    # dense LU error ≈ cond·eps; 100× for accumulation in the oracle's assembly
    tol = max(100 * oracle.condition_number * EPS, 1e-12)
    assert np.abs(spline(tt) - oracle(tt)).max() < tol
    np.testing.assert_allclose(spline.energy(per_segment=True), oracle.segment_energy(), rtol=1e-7)


def test_geodesic_consistency_and_static_velocity():
    rng = np.random.default_rng(2)
    t, _, geo = near_great_circle(rng, 6, 3, 1.3, 0.0)
    spline = SphereNearlyCubicSpline(t, geo(t), geo)
    tt = np.linspace(t[0], t[-1], 100)
    assert np.abs(spline(tt) - geo(tt)).max() < 1e-13
    assert np.abs(spline(tt, 1) - geo(tt, 1)).max() < 1e-12
    assert np.abs(spline(tt, 2)).max() < 1e-12


def test_derivatives_and_continuity():
    rng = np.random.default_rng(3)
    t, x, geo = near_great_circle(rng, 7, 2, 1.0, 0.1)
    spline = SphereNearlyCubicSpline(t, x, geo)
    tt = t[:-1] + 0.41 * np.diff(t)
    h = 1e-5
    # central differences: O(h²) truncation ≈ 1e-10, round-off eps/h ≈ 2e-11
    v_fd = (spline(tt + h) - spline(tt - h)) / (2 * h)
    assert np.abs(spline(tt, 1) - v_fd).max() < 1e-7
    a_fd = (spline(tt + h, 1) - spline(tt - h, 1)) / (2 * h)
    x0 = spline(tt)
    tangential = a_fd - np.einsum("ij,ij->i", a_fd, x0)[:, None] * x0
    assert np.abs(spline(tt, 2) - tangential).max() < 1e-6
    step = 1e-8
    for order in (1, 2):
        assert np.abs(spline(t[1:-1] - step, order) - spline(t[1:-1] + step, order)).max() < 1e-5


def test_fit_recovers_great_circle():
    rng = np.random.default_rng(4)
    t, _, geo = near_great_circle(rng, 20, 2, 0.9, 0.0)
    fit = SphereGeodesic.fit(t, geo(t))
    tt = np.linspace(t[0], t[-1], 17)
    assert np.abs(fit(tt) - geo(tt)).max() < 1e-10


def test_bad_input():
    t = np.array([0.0, 1.0, 2.0])
    x = np.eye(3)
    with pytest.raises(ValueError, match=re.escape("got norm 1.1 at index 1")):
        SphereNearlyCubicSpline(t, x * [[1], [1.1], [1]])
    geo = SphereGeodesic(0.0, np.array([1.0, 0, 0]), np.array([0, 0.1, 0]))
    with pytest.raises(
        FarFromGeodesicError,
        match=re.escape("quarter-turn from the geodesic, got 90.0000° at index 2"),
    ):
        SphereNearlyCubicSpline(t, x, geo)
    with pytest.raises(ValueError, match=re.escape("Expected `points` to have shape (3, m + 1)")):
        SphereNearlyCubicSpline(t, x[:, :2])


def test_scalar_time_gives_one_point():
    rng = np.random.default_rng(5)
    t, x, geo = near_great_circle(rng, 4, 2, 1.0, 0.05)
    spline = SphereNearlyCubicSpline(t, x, geo)
    for order in (0, 1, 2):
        np.testing.assert_array_equal(spline(0.5, order), spline([0.5], order)[0])
