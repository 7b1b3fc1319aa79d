"""The engine's buffers do not depend on how the samples were pushed.

`Engine.push` merges only the new samples when they all come after the buffered ones (the live
case) and re-merges everything otherwise; both must give the buffers one push of everything
gives: same times, sources, ids, σ and duplicate counts, quaternions equal to rounding (a
merged quaternion is renormalised; re-normalising an already unit quaternion moves it by at
most an ulp, hence 1e-15).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother, OrientationSamples, RateSamples
from fusion.smoother._engine import Engine

QUAT_ATOL = 1e-15  # see the module docstring


def samples(seed):
    rng = np.random.default_rng(seed)
    t_imu = np.round(np.sort(rng.uniform(0.0, 4.0, 400)), 3)  # rounded: equal times occur
    t_cam = np.round(np.sort(rng.uniform(0.0, 4.0, 60)), 2)
    t_gyro = np.round(np.sort(rng.uniform(0.0, 4.0, 500)), 3)

    def rot(t):
        return Rotation.from_rotvec(
            np.outer(t, [0.1, 0.0, 0.3]) + 0.01 * rng.normal(size=(t.size, 3))
        )

    return t_imu, rot(t_imu), t_cam, rot(t_cam), t_gyro, rng.normal(size=(t_gyro.size, 3))


def push_all(engine, sel, data):
    t_imu, r_imu, t_cam, r_cam, t_gyro, w = data
    a, b, c = sel(t_imu), sel(t_cam), sel(t_gyro)
    engine.push(
        [
            OrientationSamples(t_imu[a], r_imu[a], "imu"),
            OrientationSamples(t_cam[b], r_cam[b], "camera"),
        ],
        [RateSamples(t_gyro[c], w[c], "gyro")],
    )


def test_sliced_pushes_give_the_buffers_of_one_push():
    data = samples(0)
    cfg = AttitudeSmoother().config
    whole = Engine(cfg, record_outliers=False)
    push_all(whole, lambda t: np.ones(t.size, dtype=bool), data)
    sliced = Engine(cfg, record_outliers=False)
    # in order (the fast path), then a slice that reaches back into the buffered times (the
    # full re-merge), then in order again
    for lo, hi in [(0.0, 1.0), (1.0, 2.0), (1.5, 2.5), (2.5, 3.2), (3.2, 9.0)]:

        def sel(t, lo=lo, hi=hi):
            first = (t >= lo) & (t < hi)
            return first & ~((t >= 1.5) & (t < 2.0)) if lo == 1.0 else first

        push_all(sliced, sel, data)
    np.testing.assert_array_equal(sliced.ot, whole.ot)
    np.testing.assert_array_equal(sliced.okey, whole.okey)
    assert sliced.oid.size == whole.oid.size  # ids follow the push order; same count
    np.testing.assert_array_equal(sliced.osig, whole.osig)
    np.testing.assert_allclose(sliced.oq, whole.oq, rtol=0, atol=QUAT_ATOL)
    np.testing.assert_array_equal(sliced.gt, whole.gt)
    np.testing.assert_array_equal(sliced.gw, whole.gw)
    assert sliced.report["duplicates"] == whole.report["duplicates"]
    assert sum(whole.report["duplicates"].values()) > 0  # the case merges duplicates
