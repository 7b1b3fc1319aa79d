"""A slower source's sample older than the open track's start (issue: validate logged
"Skipping track [6.80, 5.99]: fewer than 2 sample times", a track ending before its start).

The camera sample at 5.99 s arrives after the IMU has opened a track at 6.8 s (frames of a
slower source come later; nothing after 5.99 s is solved yet, so it is not late). The track
must start there: it is a one-sample track [5.99, 5.99] (skipped), then the IMU's track from
6.8 s, exactly as the batch fit of the same samples reports it.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother, OrientationSamples, RateSamples


def orientation(t: np.ndarray, source: str) -> OrientationSamples:
    return OrientationSamples(t, Rotation.from_rotvec(np.c_[0.1 * t, 0.0 * t, 0.0 * t]), source)


def gyro(t: np.ndarray) -> RateSamples:
    return RateSamples(t, np.tile([0.1, 0.0, 0.0], (t.size, 1)), "gyro")


def test_sample_older_than_the_open_track_starts_it(caplog):
    t1, t2, t3 = np.arange(0, 3.0, 0.005), np.arange(6.8, 7.6, 0.005), np.arange(7.6, 12, 0.005)
    late_camera = np.array([5.99])
    smoother = AttitudeSmoother(track_level=False)
    stream = smoother.stream()
    rows = [
        stream.push([orientation(t1, "imu")], [gyro(t1)]),
        stream.push([orientation(t2, "imu")], [gyro(t2)]),
        stream.push([orientation(late_camera, "camera")], []),
        stream.push([orientation(t3, "imu")], [gyro(t3)]),
    ]
    with caplog.at_level(logging.WARNING, logger="fusion.smoother._engine"):
        rows.append(stream.finish())
    out = np.concatenate(rows)
    assert stream.report["skipped_tracks"] == [(5.99, 5.99)]  # was [(6.8, 5.99)]
    assert stream.report["late"] == 0
    assert "Skipping track [5.990000, 5.990000]" in caplog.text
    batch = smoother.fit(
        [orientation(np.concatenate([t1, t2, t3]), "imu"), orientation(late_camera, "camera")],
        gyro(np.concatenate([t1, t2, t3])),
    )
    assert batch.report["skipped_tracks"] == stream.report["skipped_tracks"]
    assert batch.tracks == [(0.0, t1[-1]), (6.8, t3[-1])]
    for k, (a, b) in enumerate(batch.tracks):
        times = out["t"][out["track"] == k]
        assert a <= times[0] < a + 0.01 and b - 0.01 < times[-1] <= b
