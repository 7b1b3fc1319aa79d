"""Tests of `replay.synth`: exact truth kinematics, drive scenarios, sensor models, truth CSV.

Kinematics are checked against scipy `Rotation` and central finite differences (which the
library never uses). Noise statistics are checked with bounds of several standard deviations
of the estimator, stated next to each test, so a seeded run passes with a huge margin while a
wrong σ, a missing factor or a sign error fails.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from fusion import OrientationSamples, RateSamples
from ingest import schema
from replay.synth import (
    PROFILES,
    TRUTH_COLUMNS,
    AttitudeSensor,
    CameraSensor,
    Constant,
    GyroSensor,
    SensorSuite,
    Sinusoid,
    TanhTrain,
    Trajectory,
    make_drive,
    read_truth_csv,
    truth_table,
    write_truth_csv,
)
from replay.synth import _quat as quat

FILES = Path(__file__).parent / "files" / "synth"
DEG = np.pi / 180.0
MOVING = ("city", "highway", "aggressive")
# Finite-difference step: truncation error is h²/6 · |third derivative| ≲ 1e-10 · 3e3 (road
# noise at 4 Hz has |α̈| ≲ A (2π f)⁴ ≈ 3e3 rad/s⁴) ≈ 3e-7; rounding is ≈ eps·|R|/h ≈ 2e-11.
H = 1e-5
FD_TOL = 1e-6


def _times(drive: Trajectory, n: int = 4001) -> np.ndarray:
    return np.linspace(2 * H, drive.duration - 2 * H, n)


def _angle(a: Rotation, b: Rotation) -> np.ndarray:
    return (a.inv() * b).magnitude()


# --------------------------------------------------------------------------- signals


def _example_signal():
    return (
        Constant(0.3)
        + TanhTrain([2.0, 5.0], [0.5, 1.0], [1.0, -0.5], [3.0], [0.7], [0.2])
        + Sinusoid([0.1, 0.02], [0.3, 2.0], [0.1, 1.0])
    )


def test_signal_derivatives_match_finite_differences():
    sig = _example_signal()
    sig = sig * (Constant(2.0) + Sinusoid([0.5], [0.1], [0.0]))  # exercise the Leibniz rule
    t = np.linspace(0.0, 10.0, 2001)
    d = sig.derivatives(t, 3)
    for k in range(3):
        up, dn = sig.derivatives(t + H, k)[k], sig.derivatives(t - H, k)[k]
        # Central difference of derivative k estimates derivative k+1 to O(h²) ≈ 1e-10·|f⁽ᵏ⁺³⁾|
        # (|f⁽⁵⁾| ≲ 1e3 for τ = 0.5 s steps) plus rounding eps·|f⁽ᵏ⁾|/h ≈ 1e-10.
        np.testing.assert_allclose((up - dn) / (2 * H), d[k + 1], atol=1e-6)
    np.testing.assert_allclose(sig.derivative(2).derivatives(t, 1), d[2:4], rtol=0, atol=0)


def test_tanh_train_window_is_exact_and_order_free():
    centers, widths, amps = np.array([1.0, 30.0]), np.array([0.3, 2.0]), np.array([0.8, -1.1])
    sig = TanhTrain(centers, widths, amps, [10.0], [1.5], [0.4])
    t = np.linspace(-20.0, 120.0, 14001)
    u = (t[:, None] - centers) / widths
    direct = (amps * 0.5 * (1 + np.tanh(u))).sum(1) + 0.4 / np.cosh((t - 10.0) / 1.5) ** 2
    # Beyond |u| = 19 tanh rounds to ±1, so windowing changes values by < 1 ulp-ish: 1e-15.
    np.testing.assert_allclose(sig(t), direct, rtol=0, atol=1e-15)
    perm = np.random.default_rng(0).permutation(t.size)
    np.testing.assert_array_equal(sig.derivatives(t[perm], 3), sig.derivatives(t, 3)[:, perm])


# --------------------------------------------------------------------------- truth


@pytest.mark.parametrize("profile", MOVING)
def test_attitude_is_zyx_euler_of_the_angles(profile):
    drive = make_drive(60.0, seed=3, profile=profile)
    t = _times(drive)
    e = drive.euler(t)[0]
    ref = Rotation.from_euler("ZYX", e)  # intrinsic Rz(yaw) Ry(pitch) Rx(roll)
    # Closed-form half-angle quaternion vs scipy: both exact to rounding (≈ 1e-15 rad).
    assert _angle(ref, drive.attitude(t)).max() < 1e-12
    truth = drive.evaluate(t)
    assert _angle(ref, truth.rotations).max() < 1e-12
    np.testing.assert_allclose(truth.angular_velocity, drive.angular_velocity(t), atol=1e-15)


@pytest.mark.parametrize("profile", MOVING)
def test_angular_velocity_matches_finite_differences(profile):
    drive = make_drive(60.0, seed=4, profile=profile)
    t = _times(drive)
    r_up, r_dn = drive.attitude(t + H), drive.attitude(t - H)
    w_body = (r_dn.inv() * r_up).as_rotvec() / (2 * H)  # R(t+h) ≈ R(t−h) Exp(2h ω_b)
    w_world = (r_up * r_dn.inv()).as_rotvec() / (2 * H)  # R(t+h) ≈ Exp(2h ω_w) R(t−h)
    np.testing.assert_allclose(drive.angular_velocity(t, "body"), w_body, rtol=0, atol=FD_TOL)
    np.testing.assert_allclose(drive.angular_velocity(t, "world"), w_world, rtol=0, atol=FD_TOL)
    assert np.abs(w_body).max() > 0.02  # a real drive turns: the check is not vacuous


def test_body_rate_convention_r_dot_equals_r_hat_omega():
    drive = make_drive(30.0, seed=5, profile="aggressive")
    t = _times(drive, 501)
    r_dot = (drive.attitude(t + H).as_matrix() - drive.attitude(t - H).as_matrix()) / (2 * H)
    wx, wy, wz = drive.angular_velocity(t, "body").T
    zero = np.zeros_like(wx)
    hat = np.stack(
        [
            np.stack([zero, -wz, wy], -1),
            np.stack([wz, zero, -wx], -1),
            np.stack([-wy, wx, zero], -1),
        ],
        axis=1,
    )
    # R' = R hat(ω_b): matrix central difference, same error budget as above.
    np.testing.assert_allclose(r_dot, drive.attitude(t).as_matrix() @ hat, rtol=0, atol=FD_TOL)


@pytest.mark.parametrize("profile", MOVING)
def test_angular_acceleration_matches_finite_differences(profile):
    drive = make_drive(60.0, seed=6, profile=profile)
    t = _times(drive)
    for frame in ("body", "world"):
        fd = (drive.angular_velocity(t + H, frame) - drive.angular_velocity(t - H, frame)) / (2 * H)
        alpha = drive.angular_acceleration(t, frame)
        np.testing.assert_allclose(alpha, fd, rtol=0, atol=FD_TOL)
    assert np.abs(alpha).max() > 0.05


def test_frames_are_related_by_the_attitude():
    drive = make_drive(60.0, seed=7, profile="aggressive")
    t = _times(drive)
    r = drive.attitude(t)
    # ω_w = R ω_b and α_w = R α_b exactly (independent closed forms): rounding only.
    np.testing.assert_allclose(
        r.apply(drive.angular_velocity(t)), drive.angular_velocity(t, "world"), atol=1e-13
    )
    np.testing.assert_allclose(
        r.apply(drive.angular_acceleration(t)), drive.angular_acceleration(t, "world"), atol=1e-13
    )


def test_static_profile_has_zero_rates():
    drive = make_drive(30.0, seed=8, profile="static")
    t = np.linspace(0.0, 30.0, 1001)
    np.testing.assert_array_equal(drive.angular_velocity(t), 0.0)
    np.testing.assert_array_equal(drive.angular_acceleration(t, "world"), 0.0)
    assert _angle(drive.attitude(t[:1]), drive.attitude(t)).max() < 1e-15
    tilt = np.abs(drive.euler(t[:1])[0, 0, 1:])
    assert np.all(tilt <= PROFILES["static"].static_tilt)


def test_drives_are_near_geodesic_locally_but_not_globally():
    drive = make_drive(300.0, seed=9, profile="city")
    span = 1.0
    t0 = np.arange(0.0, 300.0 - span, 0.5)
    mid = t0 + span / 2
    start, end = drive.attitude(t0), drive.attitude(t0 + span)
    # Geodesic midpoint of R(t0), R(t0+T): R(t0) Exp(½ log(R(t0)⁻¹ R(t0+T))).
    geo_mid = start * Rotation.from_rotvec(0.5 * (start.inv() * end).as_rotvec())
    dev = _angle(geo_mid, drive.attitude(mid))
    # A curve with |φ''| ≤ A deviates from its chord midpoint by ≤ A T²/8; in log coordinates
    # φ'' = α + O(|ω|² T), so bound by the window's max |α| (sampled every 0.05 s).
    fine = np.arange(0.0, 300.0 + 1e-9, 0.05)
    alpha = np.linalg.norm(drive.angular_acceleration(fine), axis=1)
    win = np.lib.stride_tricks.sliding_window_view(alpha, 21)[::10][: t0.size]
    assert np.all(dev <= win.max(1) * span**2 / 8)
    assert np.median(dev) < 0.5 * DEG  # mostly straight-ish road between events
    whole = Slerp([0.0, 300.0], drive.attitude(np.array([0.0, 300.0])))(mid)
    assert _angle(whole, drive.attitude(mid)).max() > 45 * DEG  # turns: far from one geodesic


def test_city_drive_is_vehicle_like():
    drive = make_drive(600.0, seed=10, profile="city")
    t = np.linspace(0.0, 600.0, 60001)
    e = drive.euler(t, 1)
    v = drive.speed(t)
    prof = PROFILES["city"]
    assert prof.speed_range[0] <= v.min() and v.max() <= prof.speed_range[1]
    # Roll is the lean k·v·ψ' (≤ k·(a_lat limit + overlap)) plus < 0.5° noise: a few degrees.
    assert np.abs(e[0, :, 2]).max() < 5 * DEG
    assert np.abs(e[0, :, 1]).max() < 8 * DEG  # grade ≤ 4°, undulation, dive, noise
    assert np.abs(e[1, :, 0]).max() < 1.5  # yaw rate of a car, rad/s
    yaw_travel = np.abs(np.diff(e[0, :, 0])).sum()
    assert yaw_travel > 360 * DEG  # ten minutes in town turns a lot


def test_make_drive_is_deterministic():
    t = np.linspace(0.0, 60.0, 601)
    a, b = make_drive(60.0, seed=11), make_drive(60.0, seed=11)
    np.testing.assert_array_equal(a.euler(t, 2), b.euler(t, 2))
    c = make_drive(60.0, seed=12)
    assert np.abs(a.euler(t)[0] - c.euler(t)[0]).max() > 1e-3


def test_invalid_arguments_name_the_argument():
    drive = make_drive(10.0, seed=0)
    with pytest.raises(ValueError, match="`t` within"):
        drive.attitude([0.0, 10.5])
    with pytest.raises(ValueError, match="`frame`"):
        drive.angular_velocity([1.0], frame="earth")
    with pytest.raises(ValueError, match="`profile`"):
        make_drive(10.0, profile="rally")
    with pytest.raises(ValueError, match="`duration`"):
        make_drive(-1.0)
    with pytest.raises(ValueError, match="`step_widths`"):
        TanhTrain([0.0], [0.0], [1.0])
    with pytest.raises(ValueError, match="`rate`"):
        AttitudeSensor(rate=0.0)
    with pytest.raises(ValueError, match="`flip_probability`"):
        CameraSensor(flip_probability=1.5)


# --------------------------------------------------------------------------- sensors


def _chi2_bound(values: np.ndarray, sigma: float) -> None:
    """Σ v²/σ² over n entries is χ²(n): mean n, std √(2n); accept ±5 std (p ≈ 6e-7)."""
    n = values.size
    stat = float(np.sum((values / sigma) ** 2))
    assert abs(stat - n) < 5 * np.sqrt(2 * n), (stat, n)


def test_imu_noise_statistics_and_truth_record():
    drive = make_drive(60.0, seed=20, profile="city")
    sensor = AttitudeSensor()  # 200 Hz, σ = 0.2° per axis
    samples, truth = sensor.sample(drive, 21)
    assert isinstance(samples, OrientationSamples) and samples.source == "imu"
    assert len(samples) == len(truth) == 12000
    # Truth attitude is the trajectory's; errors are what scipy measures between them.
    assert _angle(truth.rotations, drive.attitude(truth.true_times)).max() < 1e-12
    measured_err = (truth.rotations.inv() * samples.rotations).as_rotvec()
    np.testing.assert_allclose(measured_err, truth.errors, atol=1e-12)
    # No quantisation or flips: the error is the drawn noise.
    np.testing.assert_allclose(truth.errors, truth.noise, atol=1e-12)
    _chi2_bound(measured_err, sensor.noise_std)
    # Per-axis mean ≈ 0 within 5 σ/√N and axes uncorrelated (|ρ| < 5/√N ≈ 0.046).
    assert np.all(np.abs(measured_err.mean(0)) < 5 * sensor.noise_std / np.sqrt(len(truth)))
    corr = np.corrcoef(measured_err.T)
    assert np.abs(corr - np.eye(3)).max() < 5 / np.sqrt(len(truth))
    np.testing.assert_array_equal(samples.times, truth.true_times)  # no latency/jitter
    assert not truth.flipped.any()


def test_imu_quantisation_is_bounded_by_the_resolution():
    drive = make_drive(20.0, seed=22)
    res = 1e-3
    base, t0 = AttitudeSensor().sample(drive, 23)
    quant, t1 = AttitudeSensor(quantization=res).sample(drive, 23)
    np.testing.assert_array_equal(t0.noise, t1.noise)  # same streams: only rounding differs
    q = quat.canonical(quant.rotations.as_quat())
    step = _angle(base.rotations, quant.rotations)
    # Rounding moves each of 4 components by ≤ res/2 → |Δq| ≤ res, angle ≤ 2|Δq| (+ renorm).
    assert step.max() <= 2.02 * res
    assert step.mean() > 0.1 * res  # and it did round
    # Re-derive the transmitted value: w ≥ 0, components rounded to multiples of res, then
    # normalised (scipy). Exact up to scipy's own renormalisation, ≈ 1e-16.
    sent = np.round(quat.canonical(base.rotations.as_quat()) / res) * res
    sent /= np.linalg.norm(sent, axis=1, keepdims=True)
    np.testing.assert_allclose(q, sent, rtol=0, atol=1e-12)


def test_gyro_bias_noise_and_quantisation():
    drive = make_drive(60.0, seed=30, profile="city")
    sensor = GyroSensor()  # 200 Hz, σ = 0.01 rad/s, bias 0.005 rad/s per axis
    samples, truth = sensor.sample(drive, 31)
    assert isinstance(samples, RateSamples) and samples.source == "gyro"
    true_w = drive.angular_velocity(truth.true_times, "body")
    np.testing.assert_array_equal(true_w, truth.rates)
    diff = samples.rates - true_w
    n = len(truth)
    # mean(gyro − truth) estimates the constant bias with std σ/√N ≈ 9e-5; allow 5 std.
    est = diff.mean(0)
    assert np.all(np.abs(est - truth.bias[0]) < 5 * sensor.noise_std / np.sqrt(n))
    np.testing.assert_allclose(np.abs(truth.bias[0]), 0.005, rtol=1e-15)  # |b| per axis
    np.testing.assert_array_equal(truth.bias, np.broadcast_to(truth.bias[0], truth.bias.shape))
    _chi2_bound(diff - truth.bias, sensor.noise_std)

    res = 1e-3
    qs, _ = replace(sensor, quantization=res).sample(drive, 31)
    k = qs.rates / res
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)  # multiples of the LSB
    assert np.abs(qs.rates - samples.rates).max() <= 0.5 * res * (1 + 1e-9)


def test_gyro_bias_random_walk_has_the_stated_density():
    drive = make_drive(100.0, seed=32, profile="static")
    sensor = GyroSensor(bias_random_walk=1e-3, noise_std=0.0)
    samples, truth = sensor.sample(drive, 33)
    steps = np.diff(truth.bias, axis=0)
    # Increments are N(0, σ_b² Δt): χ² bound on 3(N−1) values.
    _chi2_bound(steps, 1e-3 / np.sqrt(sensor.rate))
    np.testing.assert_allclose(samples.rates, truth.bias, atol=1e-18)  # static, no noise


def test_camera_flip_fraction_and_geometry():
    drive = make_drive(600.0, seed=40, profile="highway")
    sensor = CameraSensor()  # 30 Hz, σ = 1°, 2 % flips of 20°–60°
    samples, truth = sensor.sample(drive, 41)
    n = len(truth)
    assert n == 18000
    frac = truth.flipped.mean()
    # Binomial(N, 0.02): std √(p(1−p)/N) ≈ 1.04e-3; allow 5 std.
    assert abs(frac - 0.02) < 5 * np.sqrt(0.02 * 0.98 / n)
    flip_angle = np.linalg.norm(truth.flip_rotvecs[truth.flipped], axis=1)
    assert flip_angle.min() >= 20 * DEG and flip_angle.max() <= 60 * DEG
    # Axis in the image plane: perpendicular to the optical axis (vehicle x).
    assert np.abs(truth.flip_rotvecs[:, 0]).max() < 1e-15
    err = _angle(truth.rotations, samples.rotations)
    # Clean samples: angle = σ·chi(3); P(chi(3) > 6) ≈ 1e-7, so none beyond 6σ = 6°.
    assert err[~truth.flipped].max() < 6 * DEG
    # Flipped: 20°–60° composed with 1° noise stays within 6° of the flip range.
    assert err[truth.flipped].min() > 14 * DEG and err[truth.flipped].max() < 66 * DEG
    _chi2_bound(truth.noise, sensor.noise_std)

    _, st = CameraSensor(optical_axis=(0.0, 1.0, 1.0), flip_probability=0.5).sample(drive, 42)
    dots = st.flip_rotvecs @ (np.array([0.0, 1.0, 1.0]) / np.sqrt(2))
    assert st.flipped.mean() > 0.4 and np.abs(dots).max() < 1e-14


def test_dropouts_create_gaps_and_keep_everything_else():
    drive = make_drive(120.0, seed=50)
    sensor = AttitudeSensor(dropout_rate=0.2, dropout_length=0.3)
    samples, truth = sensor.sample(drive, 51)
    _, full_truth = replace(sensor, dropout_rate=0.0).sample(drive, 51)
    gaps = truth.gaps
    assert gaps.shape[1] == 2 and 10 <= len(gaps) <= 45  # Poisson(24): ±4.3 std
    grid = full_truth.true_times
    inside = ((grid[:, None] >= gaps[:, 0]) & (grid[:, None] < gaps[:, 1])).any(1)
    # Exactly the grid samples outside the gaps remain, with unchanged noise.
    np.testing.assert_array_equal(truth.true_times, grid[~inside])
    np.testing.assert_array_equal(truth.noise, full_truth.noise[~inside])
    assert inside.sum() > 100  # ≈ 24 gaps × 0.3 s × 200 Hz ≈ 1400 samples dropped
    period = 1.0 / sensor.rate
    assert np.diff(samples.times).max() > 10 * period


def test_jitter_and_latency_shift_only_the_stamps():
    drive = make_drive(60.0, seed=60)
    sensor = GyroSensor(jitter_std=2e-4, latency=3e-3)
    samples, truth = sensor.sample(drive, 61)
    offset = samples.times - truth.true_times - 3e-3
    _chi2_bound(offset, 2e-4)
    plain, _ = replace(sensor, jitter_std=0.0, latency=0.0).sample(drive, 61)
    np.testing.assert_array_equal(samples.rates, plain.rates)


def test_sensors_are_deterministic_per_seed():
    drive = make_drive(30.0, seed=70)
    suite = SensorSuite.standard()
    a, b, c = suite.sample(drive, 1), suite.sample(drive, 1), suite.sample(drive, 2)
    for name in ("imu", "camera"):
        np.testing.assert_array_equal(a.samples[name].times, b.samples[name].times)
        np.testing.assert_array_equal(
            a.samples[name].rotations.as_quat(), b.samples[name].rotations.as_quat()
        )
        assert not np.array_equal(a.truths[name].noise, c.truths[name].noise)
    np.testing.assert_array_equal(a.samples["gyro"].rates, b.samples["gyro"].rates)
    # Adding a sensor at the end leaves the earlier sensors' randomness unchanged.
    more = SensorSuite((*suite.sensors, CameraSensor(source="camera2"))).sample(drive, 1)
    np.testing.assert_array_equal(more.truths["imu"].noise, a.truths["imu"].noise)


def test_suites_match_the_spec():
    std = SensorSuite.standard()
    imu, gyro, cam = std.sensors
    assert (imu.rate, imu.noise_std) == (200.0, 0.2 * DEG)
    assert (gyro.rate, gyro.noise_std, gyro.bias) == (200.0, 0.01, 0.005)
    assert (cam.rate, cam.noise_std, cam.flip_probability) == (30.0, 1.0 * DEG, 0.02)
    fast = SensorSuite.fast_imu()
    assert [s.rate for s in fast.sensors] == [1000.0, 200.0, 30.0]
    rec = fast.sample(make_drive(5.0, seed=71), 3)
    assert [s.source for s in rec.orientations] == ["imu", "camera"]
    assert [s.source for s in rec.rates] == ["gyro"]
    assert abs(len(rec.samples["imu"]) - 5000) <= 1
    with pytest.raises(ValueError, match="duplicates"):
        SensorSuite((AttitudeSensor(), AttitudeSensor()))


# --------------------------------------------------------------------------- CSV


def test_truth_csv_round_trip_is_exact(tmp_path):
    drive = make_drive(5.0, seed=80, profile="aggressive")
    truth = drive.sample(100.0)
    path = tmp_path / "truth.csv"
    write_truth_csv(path, truth)
    header = path.read_text().splitlines()[0]
    assert header == ",".join(TRUTH_COLUMNS)
    # The output schema's names, quaternion scalar last: a truth and a `smooth -o` estimate
    # share their columns.
    rates = [f"omega_body_{c}_dps" for c in "xyz"] + [f"alpha_body_{c}_dps2" for c in "xyz"]
    assert header == ",".join(["t_s", "qx", "qy", "qz", "qw", *rates])
    names = schema.column_names()
    assert [n for n in names if n in TRUTH_COLUMNS] == list(TRUTH_COLUMNS)
    back = read_truth_csv(path)
    # 17 significant digits round-trip every double exactly: times to the bit; quaternions
    # to 1 ulp, because scipy renormalises on construction; ω, α to a few ulp, from the
    # rad -> degree -> rad conversion (a rounded product each way).
    np.testing.assert_array_equal(back.times, truth.times)
    np.testing.assert_allclose(back.rotations.as_quat(), truth.rotations.as_quat(), atol=3e-16)
    for got, want in (
        (back.angular_velocity, truth.angular_velocity),
        (back.angular_acceleration, truth.angular_acceleration),
    ):
        np.testing.assert_allclose(got, want, rtol=4 * np.finfo(float).eps, atol=0)
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(truth_table(truth), table)
    np.testing.assert_allclose(table[:, 5:8], np.degrees(truth.angular_velocity), rtol=1e-15)
    np.testing.assert_array_equal(table[:, 1:5], truth.rotations.as_quat())  # scalar last
    assert len(back) == 501


def test_truth_csv_column_order_from_a_hand_written_file():
    truth = read_truth_csv(FILES / "truth_hand.csv")
    np.testing.assert_array_equal(truth.times, [0.0, 0.5, 1.0])
    # Row 1: qw = qz = √½ is +90° yaw, mapping x to y; row 2: +90° roll maps y to z.
    np.testing.assert_allclose(truth.rotations[1].apply([1.0, 0, 0]), [0, 1.0, 0], atol=1e-15)
    np.testing.assert_allclose(truth.rotations[2].apply([0, 1.0, 0]), [0, 0, 1.0], atol=1e-15)
    np.testing.assert_array_equal(truth.angular_velocity[2], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(truth.angular_acceleration[2], [-0.1, -0.2, -0.3])


def test_truth_csv_rejects_a_wrong_header(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("time_s,a,b,c,d,wx,wy,wz,ax,ay,az\n0,0,0,0,1,0,0,0,0,0,0\n")
    with pytest.raises(ValueError, match=r"header of truth file .* t_s,qx,qy,qz,qw"):
        read_truth_csv(path)
    path.write_text(",".join(TRUTH_COLUMNS) + "\n0,2,0,0,0,0,0,0,0,0,0\n")
    with pytest.raises(ValueError, match="unit quaternions"):
        read_truth_csv(path)
    # Attitude alone (an AprilTag truth.csv, say) is a truth, but not one of TruthSamples.
    path.write_text("t_s,qx,qy,qz,qw\n0,0,0,0,1\n")
    with pytest.raises(ValueError, match=r"angular velocity and acceleration columns \(omega_"):
        read_truth_csv(path)


def test_truth_csv_reads_either_quaternion_order_by_header(tmp_path):
    """The older scalar-first layout (rad/s) and the schema's scalar-last one, with columns in
    any order, give the same truth."""
    truth = make_drive(1.0, seed=81).sample(50.0)
    new = tmp_path / "new.csv"
    write_truth_csv(new, truth)
    table = np.loadtxt(new, delimiter=",", skiprows=1)
    rad = np.radians(table[:, 5:])
    old = tmp_path / "old.csv"
    with old.open("w") as f:
        f.write("t,qw,qx,qy,qz,wx,wy,wz,ax,ay,az\n")
        np.savetxt(f, np.column_stack([table[:, [0, 4, 1, 2, 3]], rad]), "%.17g", ",")
    shuffled = tmp_path / "shuffled.csv"
    order = [4, 0, 3, 2, 1, *range(5, 11)]
    with shuffled.open("w") as f:
        f.write(",".join(TRUTH_COLUMNS[i] for i in order) + "\n")
        np.savetxt(f, table[:, order], "%.17g", ",")
    for path in (old, shuffled):
        back = read_truth_csv(path)
        np.testing.assert_array_equal(back.times, truth.times)
        np.testing.assert_allclose(back.rotations.as_quat(), truth.rotations.as_quat(), atol=3e-16)
        np.testing.assert_allclose(back.angular_velocity, truth.angular_velocity, rtol=1e-14)


def test_simulate_is_the_one_seed_rule():
    from replay.synth import SUITES, seed_sequences, sensor_suite, simulate

    a = simulate(3.0, seed=5, profile="aggressive", suite="standard")
    b = simulate(3.0, seed=5, profile="aggressive", suite="fast")  # alias of fast_imu
    t = np.linspace(0.0, 3.0, 31)
    # the drive depends on (duration, seed, profile) only: the suite leaves it unchanged
    assert np.array_equal(a.trajectory.evaluate(t).rotations.as_quat(),
                          b.trajectory.evaluate(t).rotations.as_quat())  # fmt: skip
    drive_seq, sensor_seq = seed_sequences(5)
    want = make_drive(3.0, np.random.default_rng(drive_seq), "aggressive")
    assert np.array_equal(want.evaluate(t).rotations.as_quat(),
                          a.trajectory.evaluate(t).rotations.as_quat())  # fmt: skip
    rec = SUITES["standard"]().sample(want, sensor_seq)
    assert np.array_equal(rec.samples["imu"].rotations.as_quat(),
                          a.samples["imu"].rotations.as_quat())  # fmt: skip
    assert len(b.samples["imu"]) == 3000  # 1 kHz
    with pytest.raises(ValueError, match=r"Expected `suite` to be one of \['standard', "):
        sensor_suite("fast_imu2")
    with pytest.raises(ValueError, match="Expected `seed` to be a non-negative integer, got -1"):
        simulate(1.0, seed=-1)
