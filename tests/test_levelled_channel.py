"""The AHRS as the rate refinement's second ω channel, with its levelling fit's predicted tilt
offset removed (`TrackSolution.levelling_tilt`, `fusion.smoother._result.levelled_samples`).

Data: `replay.synth` drives and suites on seeds 20–25 (not the accuracy table's 0–2 or the
held-out 10–12 its constants were checked on), with the suites' wheel speed.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother
from fusion.smoother import TrackSolution
from fusion.smoother._result import levelled_samples
from replay.synth import SUITES
from replay.synth import make_drive as synth_drive

DEG = np.pi / 180.0
SEEDS = range(20, 26)


def _fit(profile, suite_name, seed):
    suite = SUITES[suite_name]()
    drive = synth_drive(60.0, seed=seed, profile=profile)
    rec = suite.sample(drive, seed=seed + 100)
    smoother = AttitudeSmoother(**suite.smoother_settings())
    return smoother, drive, rec


def _no_prediction(self, source, t):
    return None


@pytest.mark.parametrize(
    ("profile", "suite_name", "speed", "mean_bound"),
    [
        ("aggressive", "drifting_severe", True, 0.985),
        ("city", "drifting_mild", True, 0.95),
        ("city", "drifting_mild", False, 0.98),
    ],
)
def test_levelled_ahrs_channel_lowers_the_rate_error(
    monkeypatch, profile, suite_name, speed, mean_bound
):
    """The same fit with the raw AHRS as the rate refinement's second channel (the
    prediction switched off) against the levelled one: ω RMS not higher on any drive, and
    lower on the mean. Measured levelled / raw on seeds 20–25 (the local rate smoother):
    aggressive:drifting_severe with speed 0.961–0.979 (mean 0.971), city:drifting_mild with
    speed 0.900–0.950 (mean 0.925), without speed (roll only) 0.949–0.971 (mean 0.959); with
    the stationary smoother (`refine_rates(local=False)`) 0.972–0.998, 0.925–0.955 and
    0.962–0.981. The bounds leave room for a platform's rounding (the figures are
    deterministic), not for a lost effect."""
    t = np.arange(1.0, 59.0, 0.01)
    ratios = []
    for seed in SEEDS:
        smoother, drive, rec = _fit(profile, suite_name, seed)
        truth = drive.evaluate(t)
        errs = []
        for levelled in (False, True):
            if not levelled:
                monkeypatch.setattr(TrackSolution, "levelling_tilt", _no_prediction)
            else:
                monkeypatch.undo()
            res = smoother.fit(rec.orientations, rec.rates, speed=rec.speed if speed else None)
            assert any(seg.attitude_source is not None for seg in res.rate_segments)
            errs.append(np.sqrt(np.mean((res.angular_velocity(t) - truth.angular_velocity) ** 2)))
        ratios.append(errs[1] / errs[0])
    print(profile, suite_name, speed, np.round(ratios, 4))
    assert max(ratios) <= 1.0, ratios
    assert np.mean(ratios) <= mean_bound, ratios


def test_levelled_samples_remove_the_predicted_tilt():
    """The levelled AHRS's tilt error changes much less over 1 s than the raw one's (its
    levelling error is gone, its white noise and the prediction's error stay): the RMS error
    of the attitude increments over 1 s against the truth's, city:drifting_severe seed 21,
    measured 0.308° levelled against 1.091° raw (0.28); bound 0.5, far from both."""
    smoother, drive, rec = _fit("city", "drifting_severe", 21)
    res = smoother.fit(rec.orientations, rec.rates, speed=rec.speed)
    (span,) = res.slow_states
    names = list(smoother.config.source_models)
    imu = next(o for o in rec.orientations if o.source == "imu")
    t, q = imu.times, imu.rotations.as_quat()
    lt, lq = levelled_samples(span, names.index("imu"), t, q)
    inside = (t >= span.start - 0.05) & (t <= span.end + 0.05)
    np.testing.assert_array_equal(lt, t[inside])
    truth = drive.evaluate(lt).rotations

    def increment_error(qq):
        r = Rotation.from_quat(qq)
        lag = 200  # 1 s at 200 Hz
        meas = r[:-lag].inv() * r[lag:]
        true = truth[:-lag].inv() * truth[lag:]
        return np.sqrt(np.mean((meas.inv() * true).magnitude() ** 2))

    raw, lev = increment_error(q[inside]), increment_error(lq)
    print("1 s increment error raw / levelled (deg)", raw / DEG, lev / DEG)
    assert lev <= 0.5 * raw, (raw / DEG, lev / DEG)
    # absolute sources and drifting sources without a fit are passed through unchanged
    cam = next(o for o in rec.orientations if o.source == "camera")
    _, cq = levelled_samples(span, names.index("camera"), cam.times, cam.rotations.as_quat())
    keep = (cam.times >= span.start - 0.05) & (cam.times <= span.end + 0.05)
    np.testing.assert_array_equal(cq, cam.rotations.as_quat()[keep])
    _, nq = levelled_samples(span, None, t, q)
    np.testing.assert_array_equal(nq, q[inside])
