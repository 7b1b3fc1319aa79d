"""Support samples (`fusion.smoother._prepass.support_samples`): where the orientation
samples carry less information than the track solution (a camera and a gyro, no AHRS), the
blocks get the track's attitude as pseudo-samples, so the output is as accurate as the
track solution and its σ (the track's) describes it.

Data: `replay.synth` drives, the suites' camera and gyro alone, seeds 20–25 (not the
accuracy table's).
"""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother, OrientationSamples, RateSamples
from fusion._exceptions import UnobservableHeadingWarning
from fusion._quat import qconj, qlog, qmul
from fusion.smoother import _prepass
from replay.synth import SUITES
from replay.synth import make_drive as synth_drive

SEEDS = range(20, 26)


def _camera_only(suite_name):
    suite = SUITES[suite_name]()
    settings = suite.smoother_settings()
    settings["orientation_noise"] = {"camera": settings["orientation_noise"]["camera"]}
    if "sources" in settings:  # the drifting suites declare the AHRS's model only
        settings["sources"] = {k: v for k, v in settings["sources"].items() if k == "camera"}
    return suite, AttitudeSmoother(**settings)


def _no_support(sol, ts, info, min_gap, lo=-np.inf, hi=np.inf):
    return np.empty(0), np.empty((0, 4)), np.empty(0)


def _errors(res, drive):
    t = np.arange(1.0, 59.0, 0.01)
    t = t[np.any([(t >= a) & (t <= b) for a, b in res.tracks], axis=0)]
    truth = drive.evaluate(t)
    e = qlog(qmul(qconj(res.attitude(t).as_quat()), truth.rotations.as_quat()))
    track = np.concatenate(
        [s.solution.attitude(t[(t >= s.start) & (t <= s.end)]) for s in res.slow_states]
    )
    e_track = qlog(qmul(qconj(track), truth.rotations.as_quat()))
    return e, e_track, res.sigma(t)[0]


@pytest.mark.parametrize("profile", ["city", "aggressive"])
def test_camera_and_gyro_alone_are_as_accurate_as_the_track_solution(monkeypatch, profile):
    """drifting_severe's camera (in view ~60 %, 2 % flips) and gyro. Attitude RMS, mean
    over seeds 20–25, measured: city 0.182° with support against 0.249° without (the track
    solution 0.183°), aggressive 0.183° against 0.251°. Bounds: within 3 % of the track
    solution, and 20 % below the fit without support."""
    suite, smoother = _camera_only("drifting_severe")
    ours, track, without = [], [], []
    for seed in SEEDS:
        drive = synth_drive(60.0, seed=seed, profile=profile)
        rec = suite.sample(drive, seed=seed + 100)
        args = ([rec.samples["camera"]], rec.samples["gyro"])
        res = smoother.fit(*args)
        assert res.report["track_level"]["support_samples"] > 0
        e, e_track, _ = _errors(res, drive)
        ours.append(np.sqrt(np.mean(np.sum(e**2, axis=1))))
        track.append(np.sqrt(np.mean(np.sum(e_track**2, axis=1))))
        with monkeypatch.context() as m:
            m.setattr(_prepass, "support_samples", _no_support)
            e, _, _ = _errors(smoother.fit(*args), drive)
        without.append(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    print(profile, np.degrees([np.mean(ours), np.mean(track), np.mean(without)]).round(4))
    assert np.mean(ours) <= 1.03 * np.mean(track)
    assert np.mean(ours) <= 0.8 * np.mean(without)


def test_camera_and_gyro_alone_one_sigma_is_calibrated():
    """The standard suite's camera (always in view) and gyro, city and aggressive drives,
    seeds 20–25 pooled: |error| ≤ 1σ per axis 68 % ± 10 %. Measured 0.71–0.72 (x, y) and
    0.61 (z) with support; without it 0.44–0.49 on drifting_severe's camera."""
    suite, smoother = _camera_only("standard")
    inside = []
    for profile in ("city", "aggressive"):
        for seed in SEEDS:
            drive = synth_drive(60.0, seed=seed, profile=profile)
            rec = suite.sample(drive, seed=seed + 100)
            e, _, sigma = _errors(smoother.fit([rec.samples["camera"]], rec.samples["gyro"]), drive)
            inside.append(np.abs(e) <= sigma)
    frac = np.concatenate(inside).mean(axis=0)
    print(frac.round(3))
    assert np.all(np.abs(frac - 0.68) <= 0.10), frac


def test_a_dense_source_gets_no_support():
    """An AHRS at 200 Hz (0.1°) carries far more information per half second than the
    track solution's σ: no support samples, the fit unchanged."""
    suite = SUITES["drifting_mild"]()
    drive = synth_drive(30.0, seed=21, profile="city")
    rec = suite.sample(drive, seed=121)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnobservableHeadingWarning)
        res = AttitudeSmoother(**suite.smoother_settings()).fit(rec.orientations, rec.rates)
    assert res.report["track_level"]["support_samples"] == 0


def test_support_samples_fill_weak_stretches_only():
    """Unit check on a straight 10 s track: camera-like samples (30 Hz, 1°) for 0–5 s, an
    AHRS-like source (200 Hz, 0.1°) for 5–10 s: support samples only where the weak source
    is alone (their σ: the track's σ spread over `SUPPORT_SPAN`)."""
    t_cam = np.arange(0.0, 5.0, 1 / 30)
    t_imu = np.arange(5.0, 10.0, 1 / 200)
    t_gyro = np.arange(0.0, 10.0, 1 / 200)
    ident = np.tile([0.0, 0.0, 0.0, 1.0], (1, 1))
    cam = OrientationSamples(t_cam, Rotation.from_quat(np.repeat(ident, t_cam.size, 0)), "camera")
    imu = OrientationSamples(t_imu, Rotation.from_quat(np.repeat(ident, t_imu.size, 0)), "imu")
    gyro = RateSamples(t_gyro, np.zeros((t_gyro.size, 3)), "gyro")
    res = AttitudeSmoother(
        orientation_noise={"camera": np.radians(1.0), "imu": np.radians(0.1)}
    ).fit([cam, imu], gyro)
    (span,) = res.slow_states
    ts = np.r_[t_cam, t_imu]
    info = np.r_[
        np.full(t_cam.size, np.radians(1.0) ** -2), np.full(t_imu.size, np.radians(0.1) ** -2)
    ]
    tp, _, sp = _prepass.support_samples(span.solution, ts, info, _prepass.BRIDGE_MIN_GAP)
    assert tp.size > 0
    assert tp.max() < 5.0 + 0.5 * _prepass.SUPPORT_SPAN
    expected = span.solution.attitude_sigma(tp, frame="body").max(axis=1) * np.sqrt(
        _prepass.SUPPORT_SPAN * _prepass.BRIDGE_RATE
    )
    np.testing.assert_allclose(sp, expected)


def test_fixed_lag_stream_with_support_equals_batch():
    """Camera and gyro alone, a lag over the whole track: the stream's support samples are
    the batch's, so the output is the same (to round-off)."""
    suite, smoother = _camera_only("standard")
    drive = synth_drive(12.0, seed=22, profile="city")
    rec = suite.sample(drive, seed=122)
    cam, gyro = rec.samples["camera"], rec.samples["gyro"]
    res = smoother.fit([cam], gyro)
    assert res.report["track_level"]["support_samples"] > 0
    st = smoother.stream(output_step=0.01, lag=20.0)
    rows = []
    for lo in np.arange(0.0, 12.0, 0.25):
        rows.append(
            st.push(
                [cam.select((cam.times >= lo) & (cam.times < lo + 0.25))],
                gyro.select((gyro.times >= lo) & (gyro.times < lo + 0.25)),
            )
        )
    rows.append(st.finish())
    out = np.concatenate(rows)
    qa = Rotation.from_quat(np.column_stack([out[f"q{c}"] for c in "xyzw"]))
    assert (qa.inv() * res.attitude(out["t"])).magnitude().max() < 1e-9
