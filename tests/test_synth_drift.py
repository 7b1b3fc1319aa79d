"""Tests of the drifting-sensor models of `replay.synth`: AHRS drift, camera visibility, suites.

Each error process is checked against its parameters with bounds of several standard
deviations of the estimator (stated next to each check), so a seeded run passes with a wide
margin while a wrong σ, a missing factor, a sign error or a swapped axis fails.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from replay.synth import (
    SUITES,
    AhrsSensor,
    AhrsTruth,
    AttitudeSensor,
    CameraSensor,
    Constant,
    GyroSensor,
    SensorSuite,
    SpeedSensor,
    TanhTrain,
    Trajectory,
    make_drive,
)
from replay.synth._sensors import GRAVITY

DEG = np.pi / 180.0


def _chi2_bound(values: np.ndarray, sigma: float) -> None:
    """Σ v²/σ² over n entries is χ²(n): mean n, std √(2n); accept ±5 std (p ≈ 6e-7)."""
    n = values.size
    stat = float(np.sum((values / sigma) ** 2))
    assert abs(stat - n) < 5 * np.sqrt(2 * n), (stat, n)


def _turning_drive(duration: float = 60.0) -> Trajectory:
    """Constant speed 10 m/s, a steady left turn from 10 s (ψ' = 0.3 rad/s → a_lat = 3 m/s²)
    ending at 40 s, and a speed step (a_lon ≠ 0) around 50 s; no roll or pitch of its own."""
    yaw = _ramp(10.0, 40.0, 0.3)
    speed = Constant(10.0) + TanhTrain([50.0], [1.0], [4.0])
    return Trajectory(yaw, Constant(0.0), Constant(0.0), duration, speed=speed, name="turn")


def _ramp(t0: float, t1: float, rate: float) -> TanhTrain:
    """Yaw turning at `rate` between t0 and t1: a staircase of logistic steps 0.05 s apart,
    rate·0.05 high and 0.05 s wide, so ψ' ≈ rate in between (the overlapping sech² rates
    ripple by ≈ 2π²/sinh(π²) ≈ 0.2 % of rate, by Poisson summation)."""
    centers = np.arange(t0, t1, 0.05) + 0.025
    return TanhTrain(centers, np.full(centers.size, 0.05), np.full(centers.size, rate * 0.05))


# --------------------------------------------------------------------------- trajectory


def test_planar_acceleration_is_speed_rate_and_centripetal():
    drive = make_drive(60.0, seed=3, profile="aggressive")
    t = np.linspace(0.5, 59.5, 3001)
    acc = drive.planar_acceleration(t)
    h = 1e-5
    # Central differences of the speed and yaw signals: O(h²) truncation ≈ 1e-10, rounding
    # eps·|v|/h ≈ 1e-10 m/s².
    v_dot = (drive.speed(t + h) - drive.speed(t - h)) / (2 * h)
    psi_dot = (drive.yaw(t + h) - drive.yaw(t - h)) / (2 * h)
    np.testing.assert_allclose(acc[:, 0], v_dot, rtol=0, atol=1e-6)
    np.testing.assert_allclose(acc[:, 1], drive.speed(t) * psi_dot, rtol=0, atol=1e-6)
    assert np.abs(acc).max(0).min() > 1.0  # the aggressive drive brakes and turns hard
    static = make_drive(10.0, seed=1, profile="static")
    np.testing.assert_array_equal(static.planar_acceleration(t[t < 10]), 0.0)


# --------------------------------------------------------------------------- AHRS


def test_ahrs_without_drift_is_an_attitude_sensor():
    drive = make_drive(20.0, seed=4)
    samples, truth = AhrsSensor().sample(drive, 5)
    assert isinstance(truth, AhrsTruth) and samples.source == "imu"
    # Same Euler angles through the same half-angle formula: equal to rounding (≈ 1e-18 rad).
    assert np.abs(truth.offsets).max() < 1e-14
    np.testing.assert_allclose(truth.errors, truth.noise, atol=1e-12)
    _chi2_bound(truth.errors, AttitudeSensor().noise_std)


def test_ahrs_errors_compose_as_documented():
    drive = make_drive(60.0, seed=6, profile="city")
    sensor = SUITES["drifting_severe"]().sensors[0]
    samples, truth = sensor.sample(drive, 7)
    # Rebuild R_meas = Rz(ψ+δψ) Ry(θ+δθ) Rx(φ+δφ) Exp(m) Exp(n) with scipy from the truth.
    e = drive.euler(truth.true_times)[0]
    angles = e + np.column_stack(
        (truth.heading_error, truth.tilt_error[:, 1], truth.tilt_error[:, 0])
    )
    drifted = Rotation.from_euler("ZYX", angles) * Rotation.from_rotvec(truth.misalignment)
    measured = drifted * Rotation.from_rotvec(truth.noise)
    # scipy's composition vs the sensor's quaternion arithmetic: both exact to rounding.
    assert (measured.inv() * samples.rotations).magnitude().max() < 1e-9
    np.testing.assert_allclose(
        (truth.rotations.inv() * drifted).as_rotvec(), truth.offsets, atol=1e-9
    )
    np.testing.assert_allclose(
        (drifted * truth.rotations.inv()).as_rotvec(), truth.offsets_world, atol=1e-9
    )
    np.testing.assert_array_equal(truth.misalignment, np.array(sensor.mounting_misalignment))
    _chi2_bound((drifted.inv() * samples.rotations).as_rotvec(), sensor.noise_std)


def test_heading_drift_offset_rate_and_random_walk_density():
    drive = make_drive(600.0, seed=8, profile="static")
    sensor = AhrsSensor(
        noise_std=0.0, heading_offset=2 * DEG, heading_drift_rate=0.01 * DEG,
        heading_random_walk=0.05 * DEG,
    )  # fmt: skip
    _, truth = sensor.sample(drive, 9)
    walk, t = truth.heading_random_walk, truth.true_times
    assert walk[0] == 0.0
    # Increments N(0, σ² Δt): χ² bound over N − 1 values.
    _chi2_bound(np.diff(walk), 0.05 * DEG / np.sqrt(sensor.rate))
    deterministic = truth.heading_error - walk
    slope, intercept = np.polyfit(t, deterministic, 1)
    np.testing.assert_allclose(abs(slope), 0.01 * DEG, rtol=1e-9)
    np.testing.assert_allclose(abs(intercept), 2 * DEG, rtol=1e-9)
    # Static, level-ish vehicle: the error is a pure yaw offset, world z of the offset.
    np.testing.assert_allclose(truth.offsets_world[:, 2], truth.heading_error, atol=1e-9)
    assert np.abs(truth.tilt_error).max() == 0.0
    # Signs are drawn: across seeds both signs of the offset and of the rate occur.
    signs = {
        tuple(np.sign(np.polyfit(tr.true_times, tr.heading_error - tr.heading_random_walk, 1)))
        for tr in (
            sensor.sample(make_drive(5.0, seed=1, profile="static"), s)[1] for s in range(12)
        )
    }
    assert len(signs) == 4  # P(a sign pattern missing in 12 draws) < 4·(3/4)¹² ≈ 0.13 → seeded


def test_heading_disturbance_is_gauss_markov_with_the_stated_sigma_and_time():
    drive = make_drive(3000.0, seed=30, profile="static")
    sigma, tau = 1.0 * DEG, 10.0
    sensor = AhrsSensor(
        noise_std=0.0, heading_disturbance_std=sigma, heading_disturbance_time=tau, rate=20.0
    )
    _, truth = sensor.sample(drive, 31)
    g = truth.heading_disturbance
    np.testing.assert_allclose(truth.heading_error, g, atol=1e-15)  # the only heading term
    # A Gauss–Markov sample variance over D = 3000 s has relative std ≈ √(2T/D) ≈ 0.08;
    # accept 5 std.
    assert abs(np.var(g) / sigma**2 - 1.0) < 0.41
    # Lag-τ autocorrelation exp(−1) ≈ 0.368 (std of the estimate ≈ √(2T/D) ≈ 0.08; 5 std).
    lag = int(tau * sensor.rate)
    rho = np.corrcoef(g[:-lag], g[lag:])[0, 1]
    assert abs(rho - np.exp(-1.0)) < 0.4
    # Exactly: the one-step regression coefficient is a = exp(−dt/T) (many samples: the
    # least-squares slope has std √((1 − a²)/n) ≈ 5e-4; 5 std).
    a = np.exp(-1.0 / (sensor.rate * tau))
    slope = np.dot(g[:-1], g[1:]) / np.dot(g[:-1], g[:-1])
    assert abs(slope - a) < 5 * np.sqrt((1 - a * a) / g.size)
    # And the innovations x_i − a x_{i−1} are white with σ √(1 − a²): χ² bound.
    _chi2_bound(g[1:] - a * g[:-1], sigma * np.sqrt(1 - a * a))
    with pytest.raises(ValueError, match=r"Expected `heading_disturbance_time` > 0 \(s\), got 0"):
        AhrsSensor(heading_disturbance_time=0)


def test_tilt_error_follows_the_specific_force_through_the_filter():
    drive = _turning_drive()
    tau, gain = 4.0, 0.5
    sensor = AhrsSensor(noise_std=0.0, tilt_gain=gain, tilt_time_constant=tau)
    _, truth = sensor.sample(drive, 10)
    t = truth.true_times
    acc = drive.planar_acceleration(t)
    expect_drive = gain * np.column_stack(
        (np.arctan(acc[:, 1] / GRAVITY), -np.arctan(acc[:, 0] / GRAVITY))
    )
    np.testing.assert_allclose(truth.tilt_drive, expect_drive, rtol=0, atol=1e-15)
    # Independent oracle: integrate ė = (u(t) − e)/τ with u interpolated linearly between
    # samples (the sensor holds it constant over a 5 ms step: the two differ by ≈ |u̇|·dt/2 ≈
    # 1e-4 rad at the turn entry, settling to 0 on the steady parts).
    sol = solve_ivp(
        lambda s, e: (np.array([np.interp(s, t, expect_drive[:, k]) for k in range(2)]) - e) / tau,
        (t[0], t[-1]), expect_drive[0], t_eval=t, max_step=0.01, rtol=1e-8, atol=1e-10,
    )  # fmt: skip
    np.testing.assert_allclose(truth.tilt_error, sol.y.T, rtol=0, atol=5e-4)
    # Steady turn: after 5τ the roll error is within 1 % of gain·atan(3/g), sign positive
    # (a left turn reads as right-side-down roll, like the lean itself).
    steady = (t > 10 + 5 * tau) & (t < 40)
    np.testing.assert_allclose(
        truth.tilt_error[steady, 0], gain * np.arctan(3.0 / GRAVITY), rtol=0.01
    )
    # The lag: at τ after the turn starts the error is (1 − 1/e) ≈ 63 % of the steady value.
    i = np.searchsorted(t, 10 + tau)
    assert 0.58 < truth.tilt_error[i, 0] / (gain * np.arctan(3.0 / GRAVITY)) < 0.68
    # Accelerating (speed step around 50 s) reads as nose up: negative pitch error.
    assert truth.tilt_error[np.searchsorted(t, 51.0), 1] < -0.01 * gain


def test_tilt_error_correlates_with_lateral_acceleration_on_random_drives():
    sensor = SUITES["drifting_severe"]().sensors[0]
    for profile in ("city", "aggressive"):
        drive = make_drive(120.0, seed=11, profile=profile)
        _, truth = sensor.sample(drive, 12)
        a_lon, a_lat = drive.planar_acceleration(truth.true_times).T
        rho_roll = np.corrcoef(truth.tilt_error[:, 0], a_lat)[0, 1]
        rho_pitch = np.corrcoef(truth.tilt_error[:, 1], -a_lon)[0, 1]
        # The 3 s lag on turns lasting a few seconds lowers the correlation to ≈ 0.6–0.9, but
        # a sign error would make it negative, and with swapped axes each error would follow
        # the other acceleration (which the drive correlates by up to ≈ 0.35: braking into
        # turns) more than its own.
        assert rho_roll > 0.4 and rho_pitch > 0.4, (profile, rho_roll, rho_pitch)
        assert rho_roll > abs(np.corrcoef(truth.tilt_error[:, 0], a_lon)[0, 1])
        assert rho_pitch > abs(np.corrcoef(truth.tilt_error[:, 1], a_lat)[0, 1])
        assert np.abs(truth.tilt_error[:, 0]).max() > 2 * DEG  # "several degrees in turns"


def test_ahrs_is_deterministic_and_rejects_bad_parameters():
    drive = make_drive(20.0, seed=13)
    sensor = SUITES["drifting_mild"]().sensors[0]
    a, b, c = (sensor.sample(drive, s)[1] for s in (1, 1, 2))
    np.testing.assert_array_equal(a.errors, b.errors)
    assert not np.array_equal(a.heading_random_walk, c.heading_random_walk)
    with pytest.raises(
        ValueError, match=r"Expected `heading_random_walk` to be finite and ≥ 0, got -1.0"
    ):
        AhrsSensor(heading_random_walk=-1.0)
    with pytest.raises(ValueError, match=r"`tilt_time_constant`.*got nan"):
        AhrsSensor(tilt_time_constant=float("nan"))
    with pytest.raises(ValueError, match=r"`mounting_misalignment` to be a finite 3-vector"):
        AhrsSensor(mounting_misalignment=(1.0, 2.0))


# --------------------------------------------------------------------------- camera


def test_camera_visibility_fraction_and_segment_lengths():
    drive = make_drive(3000.0, seed=14, profile="highway")
    sensor = CameraSensor(mean_visible=6.0, mean_hidden=4.0, flip_probability=0.0)
    samples, truth = sensor.sample(drive, 15)
    hidden = truth.hidden
    # Hidden segments ~ Gamma(4, 1 s): mean 4 s, std 2 s; ≈ 300 of them → the mean is within
    # 5·2/√300 ≈ 0.58 s of 4 s.
    lengths = hidden[:, 1] - hidden[:, 0]
    assert abs(lengths[:-1].mean() - 4.0) < 5 * 2.0 / np.sqrt(lengths.size)
    assert abs(lengths[:-1].std() - 2.0) < 0.4  # std of a sample std ≈ 2·√(1.5/300)·… ≈ 0.1
    visible = hidden[1:, 0] - hidden[:-1, 1]
    assert abs(visible.mean() - 6.0) < 5 * 3.0 / np.sqrt(visible.size)
    # Long-run fraction 60 %: a renewal-reward estimate with ≈ 300 cycles of std ≈ 3.6 s
    # (√(3² + 2²)) per 10 s cycle → the fraction's std ≈ 0.6·3.6/(10 √300) ≈ 0.013; 5 std.
    frac = len(truth) / (drive.duration * sensor.rate)
    assert abs(frac - 0.6) < 0.065
    # Exactly the samples outside hidden segments remain, with the noise of a seeing camera.
    _, full = replace(sensor, mean_hidden=0.0, mean_visible=np.inf).sample(drive, 15)
    inside = np.zeros(len(full), bool)
    for lo, hi in hidden:
        inside |= (full.true_times >= lo) & (full.true_times < hi)
    np.testing.assert_array_equal(truth.true_times, full.true_times[~inside])
    np.testing.assert_array_equal(truth.noise, full.noise[~inside])
    assert np.diff(samples.times).max() > 2.0  # real gaps of seconds


def test_camera_flip_rate_with_visibility():
    drive = make_drive(1200.0, seed=16, profile="city")
    _, truth = CameraSensor(mean_visible=6.0, mean_hidden=4.0).sample(drive, 17)
    n = len(truth)
    # Binomial(n ≈ 21600, 0.02): std √(p(1−p)/n) ≈ 1e-3; allow 5 std.
    assert abs(truth.flipped.mean() - 0.02) < 5 * np.sqrt(0.02 * 0.98 / n)


def test_camera_visibility_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"Expected `mean_visible` > 0 \(s\), got 0.0"):
        CameraSensor(mean_visible=0.0, mean_hidden=1.0)
    with pytest.raises(ValueError, match="Expected a finite `mean_visible` with `mean_hidden` > 0"):
        CameraSensor(mean_hidden=1.0)
    with pytest.raises(ValueError, match=r"Expected `visibility_shape` > 0, got -1"):
        CameraSensor(mean_visible=1.0, mean_hidden=1.0, visibility_shape=-1)


# --------------------------------------------------------------------------- suites


def test_suite_registry_and_drifting_suites():
    assert list(SUITES) == ["standard", "fast_imu", "drifting_mild", "drifting_severe"]
    assert SUITES["standard"]() == SensorSuite.standard()
    drive = make_drive(60.0, seed=18, profile="city")
    for name in ("drifting_mild", "drifting_severe"):
        suite = SUITES[name]()
        imu, gyro, cam, speed = suite.sensors
        assert isinstance(imu, AhrsSensor) and isinstance(gyro, GyroSensor)
        assert isinstance(speed, SpeedSensor) and (speed.rate, speed.noise_std) == (50.0, 0.05)
        assert (imu.rate, imu.noise_std, gyro.rate, gyro.noise_std) == (
            200.0,
            0.1 * DEG,
            200.0,
            0.01,
        )
        assert (cam.rate, cam.noise_std, cam.flip_probability) == (30.0, 1.0 * DEG, 0.02)
        assert cam.mean_visible / (cam.mean_visible + cam.mean_hidden) == pytest.approx(0.6)
        rec = suite.sample(drive, 19)
        assert sorted(rec.samples) == ["camera", "gyro", "imu", "speed"]
        # Truth of the slow states is there for the smoother's estimates to be checked.
        assert rec.truths["imu"].offsets.shape == (len(rec.samples["imu"]), 3)
        assert np.ptp(rec.truths["gyro"].bias, axis=0).min() > 0  # the bias wanders
        # Deterministic per seed.
        again = suite.sample(drive, 19)
        np.testing.assert_array_equal(rec.samples["camera"].times, again.samples["camera"].times)
    mild, severe = (SUITES[n]().sensors[0] for n in ("drifting_mild", "drifting_severe"))
    assert severe.heading_drift_rate > mild.heading_drift_rate and severe.tilt_gain > mild.tilt_gain


def test_standard_suite_unchanged_by_the_drift_models():
    """The new streams are spawned after the old ones: a standard camera / IMU draws the same
    numbers as before, and a camera with visibility differs from it only by the hidden samples."""
    drive = make_drive(30.0, seed=20)
    rec = SensorSuite.standard().sample(drive, 21)
    imu = rec.truths["imu"]
    assert type(imu).__name__ == "OrientationTruth" and imu.hidden.shape == (0, 2)
    cam = SensorSuite.standard().sensors[2]
    child = np.random.SeedSequence(21).spawn(3)[2]
    _, plain = cam.sample(drive, np.random.default_rng(child))
    np.testing.assert_array_equal(plain.noise, rec.truths["camera"].noise)


def test_smoother_settings_are_the_datasheet_figures():
    """`SensorSuite.smoother_settings`: the white σ's as given, the AHRS heading error as the
    random walk of equal variance over `HEADING_MATCH_INTERVAL` (10 s), the gyro's bias walk
    and the wheel speed's σ; the clean suite has no drift model."""
    import math

    from fusion import AttitudeSmoother
    from replay.synth import SUITES

    deg = math.pi / 180
    severe = SUITES["drifting_severe"]().smoother_settings()
    # (1.5°/min · 10 s)² + (0.6°/√min)² · 10 s + 2 (0.5°)² (1 − e^(−10/20)) over 10/60 min
    var = (1.5 / 6) ** 2 + 0.6**2 / 6 + 2 * 0.25 * (1 - math.exp(-0.5))
    drift = severe["sources"]["imu"].drift
    assert drift.heading_random_walk_deg_per_sqrt_min == pytest.approx(
        math.sqrt(var * 6), rel=1e-12
    )
    assert severe["sources"]["imu"].sigma == severe["orientation_noise"]["imu"] == 0.1 * deg
    assert severe["orientation_noise"]["camera"] == deg
    assert (severe["gyro_noise"], severe["gyro_bias_random_walk"]) == (0.01, 3e-4)
    assert severe["speed_noise"] == 0.05
    mild = SUITES["drifting_mild"]().smoother_settings()
    walk = mild["sources"]["imu"].drift.heading_random_walk_deg_per_sqrt_min
    assert walk == pytest.approx(math.sqrt(((0.5 / 6) ** 2 + 0.2**2 / 6) * 6), rel=1e-12)
    standard = SUITES["standard"]().smoother_settings()
    assert set(standard) == {"orientation_noise", "gyro_noise"}
    for settings in (severe, mild, standard):
        AttitudeSmoother(**settings)  # valid settings
