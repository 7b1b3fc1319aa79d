"""`replay.synth.SpeedSensor`: the wheel-speed model, its truth record and the suites with it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples, RateSamples, SpeedSamples
from replay.synth import (
    SUITES,
    Constant,
    SensorSuite,
    SpeedSensor,
    SpeedTruth,
    Trajectory,
    make_drive,
    simulate,
)


@pytest.fixture(scope="module")
def drive():
    return make_drive(20.0, seed=5, profile="city")


def test_measurement_is_scaled_truth_plus_the_drawn_noise(drive):
    sensor = SpeedSensor(noise_std=0.05, scale_error=0.01)
    samples, truth = sensor.sample(drive, rng=3)
    assert isinstance(samples, SpeedSamples) and isinstance(truth, SpeedTruth)
    assert samples.source == "speed" and len(samples) == len(truth)
    # 50 Hz over 20 s: 1000 samples (the phase is drawn in [0, 1/rate))
    assert len(samples) in (1000, 1001)
    np.testing.assert_allclose(np.diff(truth.true_times), 0.02, rtol=1e-9)
    # the truth is the drive's own speed signal at the measurement instants
    np.testing.assert_array_equal(truth.speed, drive.speed(truth.true_times))
    # measured = (1 + s) v + n, exactly as recorded (no quantisation here)
    np.testing.assert_allclose(samples.speed, 1.01 * truth.speed + truth.noise, rtol=0, atol=1e-12)
    np.testing.assert_allclose(truth.errors, samples.speed - truth.speed, rtol=0, atol=1e-12)
    assert truth.scale_error == 0.01
    # the drawn noise has the stated σ: 1000 draws give the sample std within ~5 % (3σ of
    # its sampling error √(1/2n) = 2.2 %: 6.7 %)
    assert np.std(truth.noise) == pytest.approx(0.05, rel=0.067)
    # city speeds are 5–14 m/s: the 1 % scale error is a 5–14 cm/s bias, above the noise mean
    assert np.mean(truth.errors - truth.noise) == pytest.approx(0.01 * np.mean(truth.speed))


def test_quantisation_dropouts_and_jitter_keep_the_noise(drive):
    base = SpeedSensor(phase=0.0)
    s0, t0 = base.sample(drive, rng=7)
    q = 0.01
    sq, tq = dataclasses.replace(base, quantization=q).sample(drive, rng=7)
    # rounded to the resolution; the same draws underneath
    np.testing.assert_array_equal(tq.noise, t0.noise)
    np.testing.assert_allclose(sq.speed, np.round(s0.speed / q) * q, rtol=0, atol=1e-12)
    assert np.abs(sq.speed - s0.speed).max() <= q / 2 + 1e-12
    # dropouts remove samples; the remaining ones keep their noise (own streams per stage)
    sd, td = dataclasses.replace(base, dropout_rate=0.5, dropout_length=0.5).sample(drive, rng=7)
    assert len(sd) < len(s0) and td.gaps.shape[1] == 2 and td.gaps.shape[0] > 0
    keep = np.isin(t0.true_times, td.true_times)
    np.testing.assert_array_equal(td.noise, t0.noise[keep])
    # jitter and latency move the stamps only
    sj, tj = dataclasses.replace(base, jitter_std=1e-3, latency=0.01).sample(drive, rng=7)
    np.testing.assert_array_equal(sj.speed, s0.speed)
    assert 0.005 < np.mean(sj.times - tj.true_times) < 0.015


def test_signed_speed_and_a_drive_without_speed():
    reversing = Trajectory(Constant(0.0), Constant(0.0), Constant(0.0), 2.0, speed=Constant(-3.0))
    s, _ = SpeedSensor(noise_std=0.0, scale_error=0.02).sample(reversing, rng=0)
    np.testing.assert_allclose(s.speed, -3.06)
    parked = Trajectory(Constant(0.0), Constant(0.0), Constant(0.0), 2.0)
    s, _ = SpeedSensor(noise_std=0.0).sample(parked, rng=0)
    np.testing.assert_array_equal(s.speed, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"noise_std": -0.1}, "Expected `noise_std` to be finite and ≥ 0, got -0.1"),
        ({"quantization": np.nan}, "Expected `quantization` to be finite and ≥ 0, got nan"),
        ({"scale_error": -1.0}, "Expected `scale_error` to be finite and > -1, got -1.0"),
        ({"rate": 0.0}, "Expected `rate` to be positive and finite (Hz), got 0.0"),
    ],
)
def test_parameter_errors(kwargs, message):
    with pytest.raises(ValueError) as exc:
        SpeedSensor(**kwargs)
    assert str(exc.value) == message


@pytest.mark.parametrize("name", ["drifting_mild", "drifting_severe"])
def test_appending_the_speed_sensor_leaves_the_other_samples_bit_identical(name):
    """Sensor i draws from child i of the seed: the drifting suites with the wheel speed
    appended last give exactly the samples of the same suites without it."""
    suite = SUITES[name]()
    assert isinstance(suite.sensors[-1], SpeedSensor)
    without = SensorSuite(suite.sensors[:-1])
    drive = make_drive(15.0, seed=11, profile="city")
    rec, old = suite.sample(drive, 4), without.sample(drive, 4)
    assert list(rec.samples) == [*old.samples, "speed"]
    for source, s in old.samples.items():
        new = rec.samples[source]
        np.testing.assert_array_equal(new.times, s.times)
        if isinstance(s, OrientationSamples):
            np.testing.assert_array_equal(new.rotations.as_quat(), s.rotations.as_quat())
        else:
            assert isinstance(s, RateSamples)
            np.testing.assert_array_equal(new.rates, s.rates)
    assert rec.speed is rec.samples["speed"] and old.speed is None
    # the named-suite path (nearcubic synth) carries the speed too
    assert len(simulate(4.0, seed=2, suite=name).speed) in (200, 201)
    assert simulate(4.0, seed=2, suite="standard").speed is None


def test_suite_rejects_a_non_sensor():
    with pytest.raises(TypeError, match="Expected sensors, got Rotation"):
        SensorSuite((SpeedSensor(), Rotation.identity()))
