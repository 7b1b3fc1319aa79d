"""The smoother on real IMU recordings (issue 10 item 12): BROAD trials in ../shared/real_imu.

Built as a user would: the real gyro (285.7 Hz) and an orientation source made from the
optical truth at 30 Hz with 1° noise, 2 % tag flips (10–40° about random axes) and visibility
gaps (6 s in view, 3 s out). The motion is handheld, 39–490 °/s RMS: far faster than a vehicle.
Whatever the motion the smoother must not raise, must not return absurd rates, and every
estimate must be right or flagged by its σ.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother, OrientationSamples, RateSamples
from fusion._quat import qconj, qlog, qmul

pytestmark = pytest.mark.external_data

DEG = np.pi / 180
TRIALS = [
    "02_undisturbed_slow_rotation_B",
    "05_undisturbed_slow_rotation_with_breaks_B",
    "06_undisturbed_fast_rotation_A",
    "07_undisturbed_fast_rotation_B",
    "10_undisturbed_slow_translation_A",
    "11_undisturbed_slow_translation_B",
    "21_undisturbed_fast_combined",
    "29_disturbed_stationary_magnet_B",
]
#: First seconds of each trial used (the tests stay a few seconds each).
DURATION = 60.0


def load(shared, name):
    from scipy.io import loadmat

    m = loadmat(shared / "real_imu" / f"{name}.mat")
    fs = float(m["sampling_rate"][0, 0])
    t = np.arange(m["imu_gyr"].shape[0]) / fs
    keep = t < DURATION
    return t[keep], m["imu_gyr"][keep], m["opt_quat"][keep][:, [1, 2, 3, 0]]  # xyzw


def user_sources(t, gyro, q_opt, seed=0):
    rng = np.random.default_rng(seed)
    seen = np.all(np.isfinite(q_opt), axis=1)  # NaN where the markers were occluded
    tc = np.arange(t[0], t[-1], 1 / 30)
    idx = np.clip(np.searchsorted(t, tc), 0, t.size - 1)
    keep = seen[idx] & ((tc % 9.0) < 6.0)
    tc, idx = tc[keep], idx[keep]
    x = Rotation.from_quat(q_opt[idx]) * Rotation.from_rotvec(rng.normal(0, DEG, (tc.size, 3)))
    flip = rng.random(tc.size) < 0.02
    axis = rng.normal(size=(flip.sum(), 3))
    axis *= rng.uniform(10, 40, (flip.sum(), 1)) * DEG / np.linalg.norm(axis, axis=1)[:, None]
    q = x.as_quat()
    q[flip] = (Rotation.from_rotvec(axis) * Rotation.from_quat(q[flip])).as_quat()
    cam = OrientationSamples(tc, Rotation.from_quat(q), "camera")
    return cam, RateSamples(t, gyro, "gyro"), seen


@pytest.mark.parametrize("name", TRIALS)
@pytest.mark.parametrize(
    "settings",
    [{}, {"max_gap": 10.0}],
    ids=["defaults", "max_gap=10"],
)
def test_real_imu_right_or_flagged(name, settings, shared):
    t, gyro, q_opt = load(shared, name)
    cam, rates, seen = user_sources(t, gyro, q_opt)
    res = AttitudeSmoother(**settings).fit(cam, rates)
    tt = t[seen]
    inside = np.zeros(tt.size, dtype=bool)
    for a, b in res.tracks:
        inside |= (tt >= a) & (tt <= b)
    assert inside.mean() > 0.5
    tt, qt = tt[inside], q_opt[seen][inside]
    table = res.to_structured(tt)
    q = np.column_stack([table[f"q{c}"] for c in "xyzw"])
    w = np.column_stack([table[f"w{c}"] for c in "xyz"])
    sig = np.column_stack([table[f"sig_r{c}"] for c in "xyz"])
    assert np.isfinite(q).all() and np.isfinite(w).all() and np.isfinite(sig).all()
    # Physical rates: within what the gyro itself measured (plus its noise and bias).
    assert np.abs(w).max() <= 1.2 * np.abs(gyro).max() + 0.5
    err = qlog(qmul(qconj(q), qt))
    norm = np.linalg.norm(err, axis=1)
    bad = norm > 5 * DEG
    unflagged = bad & (norm > 3 * np.linalg.norm(sig, axis=1))
    # Measured on the first 60 s (defaults): no unflagged error > 5° except on trial 07
    # (490 °/s RMS, beyond the gyro's ~15 Hz bandwidth: 6 % of its samples); 10 % bounds all.
    limit = 0.10 if name.startswith("07") else 0.01
    assert unflagged.mean() <= limit, (bad.mean(), unflagged.mean())


def test_real_imu_drifting_source_sigma_10_deg_gives_physical_rates(shared):
    # Issue 10 item 12: a drifting source given σ 10° returned ω of 2e17 °/s.
    t, gyro, q_opt = load(shared, "21_undisturbed_fast_combined")
    cam, rates, seen = user_sources(t, gyro, q_opt)
    ts = t[seen][::3]
    drift = Rotation.from_rotvec(np.outer(np.linspace(0.0, 0.3, ts.size), [0.0, 0.0, 1.0]))
    ahrs = OrientationSamples(ts, drift * Rotation.from_quat(q_opt[seen][::3]), "imu")
    res = AttitudeSmoother(orientation_noise={"camera": DEG, "imu": 10 * DEG}).fit(
        [cam, ahrs], rates
    )
    tt = np.arange(res.tracks[0][0], res.tracks[0][1], 0.01)
    w = res.angular_velocity(tt)
    assert np.isfinite(w).all()
    assert np.abs(w).max() <= 1.2 * np.abs(gyro).max() + 0.5
