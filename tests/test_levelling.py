"""The accelerometer-levelling fit (`fusion.smoother._levelling`) on data of known truth."""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from fusion.smoother import _levelling as L
from fusion.smoother import _track as T

DEG = math.pi / 180.0
G = 9.80665


def _drive(seed: int, tau_true: float, gain: float, mis=(0.8 * DEG, -0.4 * DEG)):
    """Node-grid truth: speed steps, turns, the levelling filter's tilt error plus m."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 60.0, 0.05)
    # speed 6 → 14 → 9 m/s in logistic steps; yaw rate: turns of ±25°/s and lane changes
    v = 6 + 8 / (1 + np.exp(-(t - 15) / 1.5)) - 5 / (1 + np.exp(-(t - 40) / 2.0))
    yaw_rate = sum(
        a * np.exp(-0.5 * ((t - c) / w) ** 2)
        for a, c, w in ((0.45, 10, 1.5), (-0.4, 25, 2.0), (0.35, 33, 1.2), (-0.3, 50, 1.8))
    )
    yaw = np.cumsum(yaw_rate) * 0.05
    a_lat, a_lon = v * yaw_rate, np.gradient(v, t)
    u = gain * np.column_stack([np.arctan(a_lat / G), -np.arctan(a_lon / G)])
    a = math.exp(-0.05 / tau_true)
    e = lfilter([1 - a], [1, -a], u, axis=0, zi=a * u[:1])[0]
    e = np.vstack([e[:1], e[:-1]])  # e_{k+1} = a e_k + (1 − a) u_k
    truth = e + np.asarray(mis)
    sigma = np.full(t.size, 0.05 * DEG)
    h = truth + rng.normal(0.0, 0.05 * DEG, truth.shape)
    return t, yaw, h, sigma, truth, v / G


def test_the_fit_recovers_a_levelling_error_and_its_time_constant():
    """Tilt offsets from the levelling mechanism (gain 0.5, τ 3 s, misalignment 0.8°/−0.4°,
    5–10° of roll in the turns) with 0.05° white noise: the best-fitting τ of the grid is the
    true one, and the mechanism's prediction is within 0.1° RMS of the truth (measured 0.063°;
    the noise alone is 0.05°, the tilt itself 3° RMS) and the misalignment within 0.1°."""
    t, yaw, h, sigma, truth, _ = _drive(0, 3.0, 0.5)
    fits = [L.fit_levelling(t, yaw, h, sigma, tc, T._solve) for tc in L.LEVELLING_TIME_CONSTANTS]
    best = min(fits, key=lambda f: f.misfit)
    assert best.time_constant == 3.0
    # the cheap screen keeps the true τ among the ones fitted in full
    ranked = L.rank_time_constants(t, yaw, h[:, 0], sigma, np.ones(t.size, bool))
    assert 3.0 in ranked[: L.LEVELLING_TIME_CONSTANT_TRIALS]
    rms = np.sqrt(np.mean((best.predicted - truth) ** 2, axis=0))
    assert np.all(rms < 0.1 * DEG), rms / DEG
    assert np.abs(best.misalignment - [0.8 * DEG, -0.4 * DEG]).max() < 0.1 * DEG
    assert np.all(best.residual_sigma < 0.1 * DEG)


def test_a_tilt_error_that_is_not_levelling_error_keeps_a_covering_sigma():
    """A first-order Gauss–Markov tilt error (σ 2°, 10 s) unrelated to the motion, 5 seeds:
    the mechanism cannot predict it (the fit bends c and ċ to it in part), and the σ it hands
    to the second solve, √(residual² + prediction variance), covers the prediction's error as
    a 1σ should: measured 61–73 % of the nodes within it for roll and 100 % for pitch (its
    acceleration term is the loosest), residual σ 1.4–1.8° for roll. Asserted: ≥ 55 % per
    seed and axis, roll residual ≥ 1°."""
    t, yaw, _, sigma, _, _ = _drive(1, 3.0, 0.0, mis=(0.0, 0.0))
    a = math.exp(-0.05 / 10.0)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        w = rng.normal(0.0, 2 * DEG * math.sqrt(1 - a * a), (t.size, 2))
        gm = lfilter([1.0], [1.0, -a], w, axis=0)
        fit = L.fit_levelling(t, yaw, gm, sigma, 3.0, T._solve)
        total = np.sqrt(fit.residual_sigma**2 + fit.predicted_variance)
        within = (np.abs(fit.predicted - gm) < total).mean(axis=0)
        assert np.all(within >= 0.55), (seed, within)
        assert fit.residual_sigma[0] > 1.0 * DEG


def test_the_strided_fit_predicts_on_every_node():
    """The fit on every 4th node (`fit_levelling_strided`, used for long tracks) predicts on
    all nodes as well as the fit on every node: RMS against the truth 0.051° per axis
    against 0.063° (the noise is 0.05°); asserted < 0.1° and at most 1.2× the full fit's."""
    t, yaw, h, sigma, truth, _ = _drive(0, 3.0, 0.5)
    full = L.fit_levelling(t, yaw, h, sigma, 3.0, T._solve)
    strided = L.fit_levelling_strided(t, yaw, h, sigma, 3.0, T._solve, None, 4)
    assert strided.predicted.shape == full.predicted.shape == truth.shape
    rms = np.sqrt(np.mean((strided.predicted - truth) ** 2, axis=0))
    rms_full = np.sqrt(np.mean((full.predicted - truth) ** 2, axis=0))
    assert np.all(rms < 0.1 * DEG) and np.all(rms < 1.2 * rms_full), (rms / DEG, rms_full / DEG)
    assert strided.predicted_variance.shape == (t.size, 2)


def test_prediction_variance_grows_where_the_data_do_not_inform():
    """Offsets known only on the first half (the second half's σ 5°, as in a long camera
    gap): the prediction's own variance there is larger than where the data are."""
    t, yaw, h, sigma, _, _ = _drive(2, 3.0, 0.5)
    sigma = sigma.copy()
    sigma[t > 30] = 5 * DEG
    fit = L.fit_levelling(t, yaw, h, sigma, 3.0, T._solve, informative=t <= 30)
    inside = fit.predicted_variance[(t > 5) & (t < 28)].mean()
    beyond = fit.predicted_variance[t > 35].mean()
    assert beyond > 2 * inside


def _vehicle(seed: int, n: int = 400):
    """Node attitudes of a vehicle (heading sweeping, roll and pitch ±5°) and an AHRS's own
    Euler errors: heading 3°, roll/pitch swinging to ±10° as in aggressive driving."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 40.0, n)
    yaw = 0.8 * np.sin(0.1 * t) + rng.uniform(-np.pi, np.pi)
    pitch = 5 * DEG * np.sin(0.7 * t + 1.0)
    roll = 5 * DEG * np.sin(0.5 * t)
    quat = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_quat()
    heading = 3 * DEG + 0.5 * DEG * np.sin(0.2 * t)
    tilt = np.column_stack([10 * DEG * np.sin(0.31 * t), 6 * DEG * np.cos(0.23 * t)])
    return quat, heading, tilt


def test_euler_errors_round_trip_through_the_world_frame_offset():
    """`euler_offset` inverts `euler_tilt` to rounding (measured 1e-15 rad; the bound 1e-12
    leaves room for other platforms' trigonometry); and at these sizes the world-frame offset's
    heading-frame tilt differs from the Euler errors by tenths of a degree — the reason the
    fit uses the latter."""
    quat, heading, tilt = _vehicle(0)
    for mount, ref in ((0.0, 0.0), (1.5 * DEG, 0.7)):
        delta = L.euler_offset(quat, heading, tilt, ref, mount)
        h2, t2 = L.euler_tilt(quat, delta, ref, mount)
        np.testing.assert_allclose(h2, heading, atol=1e-12)
        np.testing.assert_allclose(t2, tilt, atol=1e-12)
    delta = L.euler_offset(quat, heading, tilt, 0.0, 1.5 * DEG)
    yaw = T._yaw(quat)
    apart = np.abs(L.heading_frame(yaw, delta[:, :2]) - tilt).max()
    assert apart > 0.2 * DEG, apart / DEG


def test_mount_heading_step_finds_the_mounting_heading():
    """With the tilt errors known, a Gauss–Newton step from 0 finds a 1.5° mounting heading:
    the map is near linear (measured 2e-5° off after one step, 4e-5° after two: the finite
    difference's curvature and the 3° prior, negligible against 400 nodes of 0.05°; bound
    1e-4°)."""
    quat, heading, tilt = _vehicle(1)
    mount = 1.5 * DEG
    delta = L.euler_offset(quat, heading, tilt, 0.2, mount)
    weight = np.full(quat.shape[0], 1.0 / (0.05 * DEG) ** 2)
    m1 = L.mount_heading_step(quat, delta, 0.2, 0.0, tilt, weight)
    m2 = L.mount_heading_step(quat, delta, 0.2, m1, tilt, weight)
    assert abs(m1 - mount) < 1e-4 * DEG, m1 / DEG
    assert abs(m2 - mount) < 1e-4 * DEG, m2 / DEG
    # no weight: the prior alone keeps it at 0
    assert L.mount_heading_step(quat, delta, 0.2, 0.0, tilt, np.zeros(quat.shape[0])) == 0.0


def test_zyx_euler_helpers_match_scipy():
    """`fusion.quaternion.from_euler_zyx` / `euler_zyx` are scipy's ``from_euler("ZYX")`` /
    ``as_euler("ZYX")`` (to rounding: measured ≤ 2e-15; bound 1e-12) away from pitch ±90°
    (pitch drawn within ±85°), and invert each other."""
    from scipy.spatial.transform import Rotation

    from fusion.quaternion import euler_zyx, from_euler_zyx

    rng = np.random.default_rng(3)
    e = np.column_stack(
        [
            rng.uniform(-np.pi, np.pi, 500),
            rng.uniform(-1.48, 1.48, 500),
            rng.uniform(-np.pi, np.pi, 500),
        ]
    )
    q = from_euler_zyx(e[:, 0], e[:, 1], e[:, 2])
    ref = Rotation.from_euler("ZYX", e).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(q * ref, axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(euler_zyx(ref), Rotation.from_quat(ref).as_euler("ZYX"), atol=1e-12)
    np.testing.assert_allclose(euler_zyx(q), e, atol=1e-12)
