"""The smoother with the track-level model (issue 9): drifting AHRS + intermittent camera.

Data: `track_oracle.make_drive` (h1's seeded generator: gyro with a random-walk bias, an AHRS
with heading offset + drift + random walk and turn-induced tilt, a camera in view in
multi-second segments with 2 % tag flips). Settings are the datasheet σ's and defaults.
"""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from track_oracle import DEG, body_rate, make_drive

from fusion import AttitudeSmoother, OrientationSamples, RateSamples
from fusion._quat import qconj, qlog, qmul
from fusion.smoother import (
    DriftModel,
    SourceModel,
    UnobservableHeadingWarning,
)

NOISE = {"camera": 1.0 * DEG, "imu": 0.1 * DEG}


def inputs(d, camera=True):
    ori = [OrientationSamples(d.imu_times, Rotation.from_quat(d.imu_quats), "imu")]
    if camera:
        ori.append(OrientationSamples(d.cam_times, Rotation.from_quat(d.cam_quats), "camera"))
    return ori, RateSamples(d.gyro_times, d.gyro_rates, "gyro")


def errors(res, d, t):
    e = qlog(qmul(qconj(res.attitude(t).as_quat()), d.truth.attitude(t)))  # body frame
    return e, res.angular_velocity(t) - body_rate(t)


@pytest.fixture(scope="module")
def drives():
    out = []
    for seed in range(3):
        d = make_drive(seed, duration=60.0)
        ori, gyro = inputs(d)
        out.append((d, AttitudeSmoother(orientation_noise=NOISE).fit(ori, gyro)))
    return out


def test_track_level_removes_the_ahrs_drift(drives):
    t = np.arange(1.0, 59.0, 0.01)
    for d, res in drives:
        e, ew = errors(res, d, t)
        ori, gyro = inputs(d)
        old = AttitudeSmoother(orientation_noise=NOISE, track_level=False).fit(ori, gyro)
        e_old, _ = errors(old, d, t)
        rms = np.degrees(np.sqrt((e**2).sum(1).mean()))
        rms_old = np.degrees(np.sqrt((e_old**2).sum(1).mean()))
        # Measured: 0.11–0.15° against 4.5° for the blocks alone (which copy the AHRS
        # drift); the scale of the best baseline is 0.15°.
        assert rms < 0.25, rms
        assert rms < rms_old / 10
        w_rms = np.degrees(np.sqrt((ew**2).sum(1).mean()))
        assert w_rms < 0.25  # measured 0.14 °/s (blocks alone 1.2 °/s, raw gyro ~0.8 °/s)
        # The flips are rejected and the good camera samples are kept (before: 40 % of them
        # were flagged against the drifted IMU).
        assert res.report["outliers"]["camera"] < 0.05 * d.cam_times.size
        _, _, flag = res.residuals("camera")
        order = np.argsort(d.cam_times, kind="stable")
        assert flag[np.flatnonzero(d.cam_flip[order])].mean() > 0.9


#: Calibration pool (`test_one_sigma_is_calibrated_in_camera_segments_gaps_and_turns`): seeds
#: × 60 s city drives per suite. Errors are correlated over seconds (a 60 s drive is a few
#: independent looks per axis and region): with 3 seeds the pooled fraction of one
#: axis/region scattered 0.23–0.93 (seeds 0–2 of drifting_mild, roll in turns 0.31), with 12
#: it is within 0.60–0.78 everywhere (measured, see the test).
CALIBRATION_SEEDS = range(12)

#: The suites of the calibration test; each is fitted with its datasheet settings
#: (`SensorSuite.smoother_settings`: the white σ's, and for the drifting suites the AHRS's
#: heading drift as an equivalent random walk and the gyro's bias random walk).
CALIBRATION_SUITES = ("standard", "drifting_mild", "drifting_severe")


def _datasheet(suite) -> dict:
    """The settings a user reads off the suite's datasheets (as tests/bench/accuracy_table.py)."""
    return suite.smoother_settings()


def _speed(rec):
    """The recording's wheel speed: the drifting suites' `SpeedSensor` (50 Hz, 0.05 m/s
    white, 1 % scale error)."""
    assert rec.speed is not None
    return rec.speed


@pytest.mark.parametrize(
    ("suite_name", "speed"),
    [(name, False) for name in CALIBRATION_SUITES]
    + [("drifting_mild", True), ("drifting_severe", True)],
)
def test_one_sigma_is_calibrated_in_camera_segments_gaps_and_turns(suite_name, speed):
    """|error| < 1σ in 68 % ± 10 % of the samples, per axis, attitude (body frame) and ω, in
    camera segments, camera gaps and turns (|ω_z| > 0.1 rad/s), pooled over 12 seeds × 58 s of
    replay.synth city drives (the issue's criterion; ±10 % is the issue's tolerance, and with
    12 seeds the pooled fraction's scatter between seed sets is a few % — see
    `CALIBRATION_SEEDS`).

    Measured (seeds 0–11, `SensorSuite.smoother_settings`): standard attitude 0.68–0.71,
    ω 0.66–0.73; drifting_mild attitude 0.65–0.76, ω 0.61–0.72; drifting_severe attitude
    0.61–0.77, ω 0.64–0.72. With the suites' wheel speed (`speed`: the levelling fit's σ is
    then its offsets' RMS about the prediction): drifting_mild attitude 0.59–0.76, ω
    0.61–0.72; drifting_severe attitude 0.59–0.77, ω 0.64–0.73 (the low ends in turns:
    attitude roll on drifting_mild and pitch on drifting_severe, 0.587 and 0.591; ω yaw on
    drifting_mild, 0.607–0.610: the band-spectrum rate smoother's σ per piece, with each
    piece's AHRS error, which is largest in turns). The standard suite's camera is always in
    view (no gap region).
    """
    from replay.synth import SUITES
    from replay.synth import make_drive as synth_drive

    suite = SUITES[suite_name]()
    smoother = AttitudeSmoother(**_datasheet(suite))
    pool: dict[str, list[np.ndarray]] = {}
    for seed in CALIBRATION_SEEDS:
        drive = synth_drive(60.0, seed=seed, profile="city")
        rec = suite.sample(drive, seed=seed + 100)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnobservableHeadingWarning)
            res = smoother.fit(rec.orientations, rec.rates, speed=_speed(rec) if speed else None)
        t = np.arange(1.0, 59.0, 0.01)
        t = t[np.any([(t >= a) & (t <= b) for a, b in res.tracks], axis=0)]
        truth = drive.evaluate(t)
        e = qlog(qmul(qconj(res.attitude(t).as_quat()), truth.rotations.as_quat()))
        ew = res.angular_velocity(t) - truth.angular_velocity
        sr, sw = res.sigma(t)
        hidden = np.zeros(t.size, dtype=bool)
        for a, b in rec.truths["camera"].hidden:
            hidden |= (t >= a) & (t < b)
        regions = {
            "view": ~hidden,
            "gap": hidden,
            "turn": np.abs(truth.angular_velocity[:, 2]) > 0.1,
        }
        for where, m in regions.items():
            pool.setdefault(f"attitude {where}", []).append(np.abs(e[m]) < sr[m])
            pool.setdefault(f"ω {where}", []).append(np.abs(ew[m]) < sw[m])
    fractions = {k: np.concatenate(v) for k, v in pool.items()}
    fractions = {k: v.mean(axis=0) for k, v in fractions.items() if v.shape[0] > 1000}
    print(suite_name, speed, {k: v.round(3).tolist() for k, v in fractions.items()})
    assert len(fractions) == (4 if suite_name == "standard" else 6)
    for what, frac in fractions.items():
        assert np.all(np.abs(frac - 0.68) <= 0.10), (suite_name, what, frac)


def test_sigma_columns_in_the_output(drives):
    _, res = drives[0]
    t = np.arange(5.0, 6.0, 0.1)
    table = res.to_structured(t)
    sr, sw = res.sigma(t)
    for i, c in enumerate("xyz"):
        np.testing.assert_array_equal(table[f"sig_r{c}"], sr[:, i])
        np.testing.assert_array_equal(table[f"sig_w{c}"], sw[:, i])
    assert np.all(sr > 0) and np.all(sw > 0)


def test_unobservable_heading_warns_once_and_sigma_shows_it():
    d = make_drive(5, duration=30.0)
    ori, gyro = inputs(d, camera=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = AttitudeSmoother(orientation_noise=NOISE).fit(ori, gyro)
    unobs = [w for w in caught if issubclass(w.category, UnobservableHeadingWarning)]
    assert len(unobs) == 1 and "'imu'" in str(unobs[0].message)
    t = np.arange(1.0, 29.0, 0.1)
    sig = res.sigma(t)[0]
    # The heading σ is the drift prior's (10° initial), the tilt far smaller: σ shows that the
    # heading is not known although the estimate is produced.
    world = res.attitude(t).apply(sig * 0 + 1)  # a result exists at every t
    assert np.isfinite(world).all()
    assert np.all(np.linalg.norm(sig, axis=1) > 3 * DEG)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"gyro_bias_random_walk": 0.0}, "gyro_bias_random_walk"),
        ({"gyro_bias_initial": -1e-3}, "gyro_bias_initial"),
        ({"gyro_bias_initial": float("nan")}, "gyro_bias_initial"),
        ({"gyro_noise": float("inf")}, "gyro_noise"),
    ],
)
def test_bad_priors_name_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=rf"`{name}`"):
        AttitudeSmoother(**kwargs)


@pytest.mark.parametrize(
    "field", ["heading_random_walk_deg_per_sqrt_min", "tilt_sigma_deg", "tilt_time_constant_s"]
)
def test_bad_drift_model_names_the_parameter(field):
    values = dict.fromkeys(
        (
            "heading_random_walk_deg_per_sqrt_min",
            "heading_initial_deg",
            "tilt_sigma_deg",
            "tilt_time_constant_s",
        ),
        1.0,
    )
    values[field] = 0.0
    with pytest.raises(ValueError, match=rf"`{field}`"):
        DriftModel(**values)
    with pytest.raises(ValueError, match=r"`sigma`"):
        SourceModel(-1.0)


def test_sources_override_the_default_models():
    d = make_drive(6, duration=20.0)
    ori, gyro = inputs(d)
    sm = AttitudeSmoother(sources={"imu": SourceModel(0.1 * DEG), "camera": SourceModel(DEG)})
    assert sm.config.orientation_noise == {"imu": 0.1 * DEG, "camera": DEG}
    assert sm.config.source_models["imu"].drift is None
    default = AttitudeSmoother()
    assert default.config.source_models["imu"].drift is not None  # "imu" drifts by default
    assert default.config.source_models["camera"].drift is None
    res = sm.fit(ori, gyro)  # declared absolute, the drifting IMU is fought, not modelled
    t = np.arange(1.0, 19.0, 0.01)
    e, _ = errors(res, d, t)
    good = AttitudeSmoother(orientation_noise=NOISE).fit(ori, gyro)
    e_good, _ = errors(good, d, t)
    assert np.sqrt((e_good**2).mean()) < np.sqrt((e**2).mean()) / 3


@pytest.mark.parametrize(
    ("heading0_deg", "rate"),
    [(4.0, 200.0), (1e-3, 200.0), (4.0, 1000.0)],
    ids=["drifting", "clean", "drifting-1kHz"],
)
def test_fixed_lag_stream_equals_batch_with_default_models(heading0_deg, rate):
    # Default models (imu drifting by default, camera absolute): the drift test of the batch
    # pass (a default-drifting source that agrees with the camera is taken as absolute) is made
    # by the stream too, on the same data when the lag covers the track. At 1 kHz the solves
    # take the gyro in 5 ms groups (`gyro_groups`), the same ones in the stream as in batch.
    kw = (
        {}
        if heading0_deg > 1
        else dict(
            heading_drift_deg_per_min=0.0,
            heading_walk_deg_per_sqrt_min=1e-4,
            tilt_sigma_deg=1e-3,
            turn_tilt_deg_per_rad_s=0.0,
        )
    )
    d = make_drive(7, duration=8.0, heading0_deg=heading0_deg, gyro_rate=rate, imu_rate=rate, **kw)
    ori, gyro = inputs(d)
    sm = AttitudeSmoother(orientation_noise=NOISE)
    res = sm.fit(ori, gyro)
    st = sm.stream(output_step=0.01, lag=10.0)
    rows = []
    for lo in np.arange(0.0, 8.0, 0.5):
        rows.append(
            st.push(
                [o.select((o.times >= lo) & (o.times < lo + 0.5)) for o in ori],
                gyro.select((gyro.times >= lo) & (gyro.times < lo + 0.5)),
            )
        )
    rows.append(st.finish())
    out = np.concatenate(rows)
    ref = res.to_structured(out["t"])
    assert out.size > 700
    for name in ("wx", "wy", "wz", "bx", "by", "bz", "sig_rx", "sig_wz"):
        # Same inputs to the same solves: equal to round-off.
        assert np.abs(out[name] - ref[name]).max() < 1e-9, name
    q = Rotation.from_quat(np.column_stack([out[f"q{c}"] for c in "xyzw"]))
    assert (q.inv() * res.attitude(out["t"])).magnitude().max() < 1e-9
    imu = list(sm.config.source_models).index("imu")
    drifting = res.slow_states[0].solution.drifting
    assert (imu in drifting) == (heading0_deg > 1)  # the drift test decided as expected


def test_five_second_gap_error_grows_as_the_gyro_model_says():
    """A 5 s gap in every orientation source inside a track (max_gap 6 s), the gyro running:
    the reported σ at the gap centre is the endpoints' plus the bridging growth of the gyro's
    noise and bias model, and the observed errors there match it.

    Growth at the centre of a gap of length T bridged from both ends (docs/track.md, *Gaps*):
    angle random walk q·T/4 (q = σ_g²·h) plus the pinned bias walk q_b·T³/48, added to
    ¼(σ_a² + σ_b²) … ¼(σ_a + σ_b)² of the endpoints. A 0.05 rad/s gyro makes the growth
    (0.23° at the centre) dominate the endpoints (~0.05°). Error check: over 8 seeds × 3
    axes, the RMS of error/σ at the centre is 1 for a calibrated σ; for 24 independent
    normal values sqrt(χ²₂₄/24) lies in [0.72, 1.27] with 95 % probability (seeds are
    independent; the axes nearly so), asserted with a little margin: [0.65, 1.35].
    """
    gyro_noise, bias_walk, gap = 0.05, 2e-4, (20.0, 25.0)
    smoother = AttitudeSmoother(
        orientation_noise=NOISE, gyro_noise=gyro_noise, gyro_bias_random_walk=bias_walk,
        max_gap=6.0,
    )  # fmt: skip
    z2 = []
    for seed in range(8):
        d = make_drive(seed, 45.0, gyro_noise=gyro_noise, gap=gap)
        res = smoother.fit(*inputs(d))
        ((t0, t1),) = res.tracks  # one track across the gap: bridged, not ended
        assert t0 < gap[0] and t1 > gap[1]
        t_all = np.sort(np.concatenate([d.imu_times, d.cam_times]))
        a, b = t_all[t_all < gap[0]][-1], t_all[t_all > gap[1]][0]
        centre = np.array([0.5 * (a + b)])
        sig_c = res.sigma(centre)[0][0]
        sa, sb = res.sigma([a])[0][0], res.sigma([b])[0][0]
        T = b - a
        growth = gyro_noise**2 * 0.005 * T / 4 + bias_walk**2 * T**3 / 48  # h = 1/200 s
        low = np.sqrt(growth + (sa**2 + sb**2) / 4)
        high = np.sqrt(growth + (sa + sb) ** 2 / 4)
        # 20 %: the endpoints are the nodes next to the gap, σ grows over their intervals too
        assert np.all(sig_c >= low / 1.2) and np.all(sig_c <= high * 1.2), (seed, sig_c, low, high)
        # the growth shows on the heading beyond even fully correlated endpoints (tilt at an
        # end away from the camera carries the AHRS's tilt-offset uncertainty, which can
        # exceed what bridging adds; docs/track.md)
        assert sig_c[2] ** 2 - ((sa[2] + sb[2]) / 2) ** 2 > 0.5 * growth
        e, _ = errors(res, d, centre)
        z2.append((e[0] / sig_c) ** 2)
    rms_z = float(np.sqrt(np.mean(z2)))
    print("RMS error/σ at the gap centre", rms_z)
    assert 0.65 <= rms_z <= 1.35, rms_z


def test_wheel_speed_makes_the_ahrs_tilt_error_predictable():
    """A speed input lets the levelling model predict the AHRS's acceleration-induced tilt
    between turns and in camera gaps. City drives, seeds 20–25 (not the accuracy table's),
    drifting_mild and drifting_severe: the attitude RMS falls on every drive (with/without
    speed measured 0.68–0.90, mean 0.83; without speed 0.105–0.199°); bounds 0.95 per drive
    and 0.90 on the mean leave room for a platform's rounding, not for a lost effect. ω and α
    come from the gyro: not worse by more than 1 % (a better bias makes ω up to 1.1 %
    better)."""
    from replay.synth import SUITES
    from replay.synth import make_drive as synth_drive

    t = np.arange(1.0, 59.0, 0.01)
    ratios = []
    for suite_name in ("drifting_mild", "drifting_severe"):
        suite = SUITES[suite_name]()
        smoother = AttitudeSmoother(**_datasheet(suite))
        for seed in range(20, 26):
            drive = synth_drive(60.0, seed=seed, profile="city")
            rec = suite.sample(drive, seed=seed + 100)
            truth = drive.evaluate(t)
            errs = []
            for speed in (None, _speed(rec)):
                res = smoother.fit(rec.orientations, rec.rates, speed=speed)
                if speed is not None:
                    _check_levelling_recovers_the_ahrs(res, suite, speed)
                angle = (truth.rotations.inv() * res.attitude(t)).magnitude()
                w = res.angular_velocity(t) - truth.angular_velocity
                a = res.angular_acceleration(t) - truth.angular_acceleration
                errs.append([np.sqrt(np.mean(x**2)) for x in (angle, w, a)])
            (att0, w0, a0), (att1, w1, a1) = errs
            ratios.append(att1 / att0)
            assert att1 <= 0.95 * att0, (suite_name, seed, att0, att1)
            assert w1 <= 1.01 * w0 and a1 <= 1.01 * a0, (seed, w0, w1, a0, a1)
    assert np.mean(ratios) <= 0.90, ratios


def _check_levelling_recovers_the_ahrs(res, suite, speed):
    """With the speed the levelling fit finds the suite's AHRS mechanism: its gain k to
    ±0.03 (measured within 0.012 of 0.2 and 0.5 on seeds 20–25; without speed the k·c valley
    leaves it at 1.2–1.7 and 0.71–0.75) and its filter τ on the candidate grid exactly, with
    every speed sample of the track used (`TrackSolution.levelling`)."""
    from replay.synth import AhrsSensor

    ahrs = next(s for s in suite.sensors if isinstance(s, AhrsSensor))
    found = [lv for span in res.slow_states for lv in span.solution.levelling]
    assert len(found) == 1, found
    (lv,) = found
    assert abs(lv.gain - ahrs.tilt_gain) <= 0.03, (lv.gain, ahrs.tilt_gain)
    assert lv.time_constant == ahrs.tilt_time_constant
    span = res.slow_states[0]
    inside = (speed.times >= span.start) & (speed.times <= span.end)
    assert lv.speed_samples == np.count_nonzero(inside) > 0.98 * len(speed)


def test_mounting_heading_estimate_helps_in_aggressive_driving(monkeypatch):
    """With a speed input the levelling fit runs on the AHRS's own roll and pitch errors,
    and finds the mounting misalignment's heading part m_z through them (it turns with the
    tilt errors of up to 10° into the tilt the AHRS reports). Aggressive drives, seeds
    20–25 (not the accuracy table's), drifting_severe (m_z 1.5°): the estimate (measured
    0.64–1.34°: one step, the fit absorbs part of it) lowers the attitude RMS on every
    drive against the same fit with m_z held at 0 (measured 0.867–0.948, mean 0.924;
    bounds 0.97 per drive and 0.95 on the mean)."""
    from fusion.smoother import _track
    from replay.synth import SUITES
    from replay.synth import make_drive as synth_drive

    suite = SUITES["drifting_severe"]()
    smoother = AttitudeSmoother(**_datasheet(suite))
    t = np.arange(1.0, 59.0, 0.01)
    step = _track.mount_heading_step
    ratios = []
    for seed in range(20, 26):
        drive = synth_drive(60.0, seed=seed, profile="aggressive")
        rec = suite.sample(drive, seed=seed + 100)
        truth = drive.evaluate(t)
        errs = []
        for found in (False, True):
            monkeypatch.setattr(_track, "mount_heading_step", step if found else _zero)
            res = smoother.fit(rec.orientations, rec.rates, speed=_speed(rec))
            errs.append(
                np.sqrt(np.mean((truth.rotations.inv() * res.attitude(t)).magnitude() ** 2))
            )
        (lv,) = res.slow_states[0].solution.levelling
        assert 0.3 * DEG < lv.misalignment[2] < 2.5 * DEG, (seed, lv.misalignment / DEG)
        ratios.append(errs[1] / errs[0])
        assert ratios[-1] <= 0.97, (seed, errs)
    assert np.mean(ratios) <= 0.95, ratios


def _zero(*args, **kwargs) -> float:
    return 0.0


def test_speed_input_errors_name_the_argument():
    ori, gyro = inputs(make_drive(1, duration=5.0))
    with pytest.raises(TypeError, match=r"^Expected `speed` to be SpeedSamples or None, got list$"):
        AttitudeSmoother(orientation_noise=NOISE).fit(ori, gyro, speed=[1.0, 2.0])
    with pytest.raises(ValueError, match="speed_noise"):
        AttitudeSmoother(speed_noise=-0.1)


def test_fixed_lag_stream_with_speed_equals_batch():
    """With a speed input the stream's fixed-lag track level (lag over the whole track) gets
    the same speed samples into the same levelling fit as the batch pass: equal to
    round-off. The speed changes the answer (it is used: ≥ 0.01° apart from the fit
    without it)."""
    from replay.synth import SUITES
    from replay.synth import make_drive as synth_drive

    suite = SUITES["drifting_severe"]()
    drive = synth_drive(30.0, seed=3, profile="city")
    rec = suite.sample(drive, seed=103)
    speed = _speed(rec)
    # the stream keeps the blocks' ω and α: the batch reference without the rate refinement
    sm = AttitudeSmoother(**_datasheet(suite), rate_refinement=False)
    res = sm.fit(rec.orientations, rec.rates, speed=speed)
    without = sm.fit(rec.orientations, rec.rates)
    st = sm.stream(output_step=0.01, lag=40.0)
    rows = []
    for lo in np.arange(0.0, 30.0, 0.5):
        rows.append(
            st.push(
                [o.select((o.times >= lo) & (o.times < lo + 0.5)) for o in rec.orientations],
                [g.select((g.times >= lo) & (g.times < lo + 0.5)) for g in rec.rates],
                speed.select((speed.times >= lo) & (speed.times < lo + 0.5)),
            )
        )
    rows.append(st.finish())
    out = np.concatenate(rows)
    assert out.size > 2500
    q = Rotation.from_quat(np.column_stack([out[f"q{c}"] for c in "xyzw"]))
    assert (q.inv() * res.attitude(out["t"])).magnitude().max() < 1e-9
    ref = res.to_structured(out["t"])
    for name in ("wx", "wy", "wz", "bx", "by", "bz", "sig_rx", "sig_ry"):
        assert np.abs(out[name] - ref[name]).max() < 1e-9, name
    apart = (without.attitude(out["t"]).inv() * res.attitude(out["t"])).magnitude().max()
    assert apart > 0.01 * DEG


def test_stream_without_track_level_counts_unused_speed():
    from fusion import SpeedSamples

    ori, gyro = inputs(make_drive(1, duration=5.0))
    st = AttitudeSmoother(orientation_noise=NOISE).stream()
    st.push(ori, gyro, SpeedSamples([0.0, 0.1, 0.2], [5.0, 5.0, 5.1]))
    assert st.report["speed_unused"] == 3
