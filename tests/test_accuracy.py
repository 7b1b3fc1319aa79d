"""The shared rules of the offline and live workflows: error vs truth (`replay.accuracy`), the
live time base and latency percentiles (`replay.live.TimeBase`, `latency_percentiles`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from replay.accuracy import attitude_error, error_angle, error_summary, rms
from replay.live import LiveStats, TimeBase, latency_percentiles


def test_attitude_error_is_the_truth_in_the_estimates_body_axes():
    # estimate = Rz(1), truth = Rz(1)·Rx(0.2): the truth is 0.2 rad about the estimate's x.
    est = Rotation.from_rotvec([[0.0, 0.0, 1.0], [0.3, -0.2, 0.1]])
    truth = est * Rotation.from_rotvec([[0.2, 0.0, 0.0], [0.0, -0.05, 0.0]])
    np.testing.assert_allclose(attitude_error(est, truth), [[0.2, 0, 0], [0, -0.05, 0]],
                               atol=1e-15)  # fmt: skip
    np.testing.assert_allclose(error_angle(est, truth), [0.2, 0.05], rtol=1e-13)
    assert attitude_error(Rotation.identity(0), Rotation.identity(0)).shape == (0, 3)
    with pytest.raises(ValueError, match="same length, got 2 and 1"):
        error_angle(est, truth[:1])


def test_rms_is_the_rms_of_the_error_norm():
    assert rms(np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])) == math.sqrt(12.5)
    assert rms(np.array([1.0, -1.0, 1.0, -1.0])) == 1.0
    assert math.isnan(rms(np.empty((0, 3))))


def test_error_summary_in_degrees():
    t = np.linspace(0, 1, 5)
    truth = Rotation.from_rotvec(np.outer(t, [0, 0, 1.0]))
    est = truth * Rotation.from_rotvec([0.0, math.radians(2.0), 0.0])  # 2° off everywhere
    w_true = np.tile([0.0, 0.0, 1.0], (5, 1))
    w = w_true + np.radians([3.0, 0.0, 4.0])  # 5°/s off
    summary, per_sample = error_summary(est, truth, w, w_true)
    assert set(summary) == {"attitude_deg", "rate_dps"}
    assert summary["attitude_deg"]["rms"] == pytest.approx(2.0, rel=1e-12)
    assert summary["rate_dps"]["max"] == pytest.approx(5.0, rel=1e-12)
    np.testing.assert_allclose(per_sample["rate_dps"], 5.0, rtol=1e-12)
    with pytest.raises(ValueError, match="both or neither of the estimate and truth for 'accel"):
        error_summary(est, truth, alpha=w)


def test_time_base_maps_bus_and_sample_time_both_ways():
    base = TimeBase(ts0=1000.0, t0=5.0, speed=2.0)  # 2× replay: 1 wall s is 2 drive s
    assert base.sample_time(1001.5) == 8.0
    assert base.bus_time(8.0) == 1001.5
    t = np.array([5.0, 6.25, 9.0])
    np.testing.assert_allclose(base.sample_time(base.bus_time(t)), t, rtol=0, atol=1e-12)
    live = TimeBase(ts0=1.7e9, t0=1.7e9)  # a live bus keeps its timestamps bit for bit
    ts = np.array([1.7e9 + 0.1, 1.7e9 + 0.2])
    assert live.sample_time(ts) is ts
    stats = LiveStats(speed=2.0)
    assert stats.time_base is None
    stats.anchor = (1000.0, 5.0)
    assert stats.time_base == base


def test_latency_percentiles():
    lat = latency_percentiles(np.arange(101) * 1e-3)
    assert lat == pytest.approx({"median": 0.05, "p95": 0.095, "max": 0.1}, rel=1e-12)
    assert all(math.isnan(v) for v in latency_percentiles(np.empty(0)).values())
    stats = LiveStats(latency_s=np.array([0.1, 0.2, 0.3, 9.0]), flushed=1)
    assert stats.latency_percentiles()["max"] == 0.3  # the final flush is left out
