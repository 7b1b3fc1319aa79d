"""Tests of fusion.AttitudeSmoother / StreamingSmoother on seeded synthetic data."""

import io

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother, OrientationSamples, OutsideTracksError, RateSamples
from fusion.smoother import SourceModel

DEG = np.pi / 180


def truth(t):
    """A smooth, non-geodesic attitude with analytic body ω (yaw-pitch-roll sinusoids)."""
    e = np.column_stack([0.3 * np.sin(0.7 * t), 0.05 * np.sin(1.3 * t + 1), 0.04 * np.cos(1.1 * t)])
    return Rotation.from_euler("ZYX", e)


def body_rate(t, dt=1e-5):
    r0, r1 = truth(t - dt), truth(t + dt)
    return (r0.inv() * r1).as_rotvec() / (2 * dt)


def make_data(seed=0, duration=8.0, sigma=0.2 * DEG, gyro_bias=0.0, gyro=True):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1 / 200)
    x = truth(t) * Rotation.from_rotvec(rng.normal(0, sigma, (t.size, 3)))
    ori = OrientationSamples(t, x, "imu")
    if not gyro:
        return ori, None
    w = body_rate(t) + gyro_bias + rng.normal(0, 0.01, (t.size, 3))
    return ori, RateSamples(t, w, "gyro")


def test_geodesic_data_is_reproduced():
    # Noise-free samples of a geodesic: the block geodesic fit recovers it and the offset field
    # is zero, so the estimate equals γ to round-off (1e-9 rad allows for the IRLS/solve
    # tolerance scaled by the tiny residuals).
    t = np.arange(0.0, 5.0, 0.01)
    rate = np.array([0.1, -0.2, 0.4])
    x = Rotation.from_rotvec([0.3, 0.1, -0.2]) * Rotation.from_rotvec(t[:, None] * rate)
    res = AttitudeSmoother(smoothing=10.0).fit(OrientationSamples(t, x, "imu"))
    tt = np.linspace(0.01, 4.98, 777)
    xt = Rotation.from_rotvec([0.3, 0.1, -0.2]) * Rotation.from_rotvec(tt[:, None] * rate)
    assert (res.attitude(tt).inv() * xt).magnitude().max() < 1e-9
    assert np.abs(res.angular_velocity(tt) - rate).max() < 1e-8
    assert np.abs(res.angular_acceleration(tt)).max() < 1e-6


def test_c2_at_block_joins():
    ori, gyro = make_data(1)
    res = AttitudeSmoother().fit(ori, gyro)
    joins = [b.start for b in res.blocks[1:]] + [b.end for b in res.blocks[:-1]]
    h = 1e-4
    for tj in joins:
        for t in (tj - 2e-3, tj, tj + 2e-3):
            tt = np.array([t - h, t, t + h])
            x = res.attitude(tt)
            w_fd = (x[0].inv() * x[2]).as_rotvec() / (2 * h)
            w = res.angular_velocity(tt)
            a = res.angular_acceleration(tt)
            # Central differences: error O(h² · |third derivative|) ≲ 1e-6 here.
            assert np.abs(w_fd - w[1]).max() < 1e-5
            assert np.abs((w[2] - w[0]) / (2 * h) - a[1]).max() < 1e-3
        # No jump: one-sided limits at the join itself agree (|α| ~ 1 rad/s², so a jump in
        # α of 1e-6 would be visible; continuity means O(ε) differences only).
        eps = 1e-9
        a_l, a_r = res.angular_acceleration(np.array([tj - eps, tj + eps]))
        assert np.abs(a_l - a_r).max() < 1e-5


def _stream(sm, ori, gyro, duration, push=0.25, **kw):
    st = sm.stream(output_step=0.01, **kw)
    rows = []
    for lo in np.arange(0.0, duration, push):
        m = (ori.times >= lo) & (ori.times < lo + push)
        rows.append(st.push([ori.select(m)], gyro.select(m)))
    rows.append(st.finish())
    return st, np.concatenate(rows)


def _assert_rows_equal(out, res, tol=1e-9):
    assert np.all(np.diff(out["t"]) > 0)
    ref = res.to_structured(out["t"])
    for name in out.dtype.names:
        # Same blocks, same samples, same arithmetic: equal up to the sign of q and round-off.
        if name.startswith("q"):
            continue
        assert np.abs(out[name] - ref[name]).max() < tol, name
    qa = Rotation.from_quat(np.column_stack([out[f"q{c}"] for c in "xyzw"]))
    qb = res.attitude(out["t"])
    assert (qa.inv() * qb).magnitude().max() < tol


def test_streaming_equals_batch():
    # Without a lag the stream runs the blocks alone: it equals the batch fit without the
    # track-level model.
    ori, gyro = make_data(2, duration=9.0)
    sm = AttitudeSmoother(track_level=False)
    res = sm.fit(ori, gyro)
    _, out = _stream(sm, ori, gyro, 9.0)
    _assert_rows_equal(out, res)
    assert out["t"][0] <= 0.01 and out["t"][-1] >= 8.98


def test_fixed_lag_streaming_equals_batch_when_the_lag_covers_the_track():
    ori, gyro = make_data(2, duration=9.0)
    sm = AttitudeSmoother(sources={"imu": SourceModel(0.2 * DEG)})
    res = sm.fit(ori, gyro)
    assert res.slow_states  # the track-level model ran
    st, out = _stream(sm, ori, gyro, 9.0, lag=10.0)
    _assert_rows_equal(out, res)
    assert st.latency == pytest.approx(2.0 + 10.0 * 1.25)
    assert out["t"][0] <= 0.01 and out["t"][-1] >= 8.98


def test_fixed_lag_streaming_with_a_short_lag_stays_close_to_batch():
    # A 3 s lag on a 20 s track: released stretches are corrected by windows of 6 s; the slow
    # states (bias, here) differ from the whole-track solution by their own uncertainty only.
    ori, gyro = make_data(5, duration=20.0, gyro_bias=np.array([0.01, -0.01, 0.005]))
    sm = AttitudeSmoother(sources={"imu": SourceModel(0.2 * DEG)})
    res = sm.fit(ori, gyro)
    _, out = _stream(sm, ori, gyro, 20.0, lag=3.0)
    ref = res.to_structured(out["t"])
    qa = Rotation.from_quat(np.column_stack([out[f"q{c}"] for c in "xyzw"]))
    # Attitude noise σ 0.2° at 200 Hz: both estimates are within ~0.02° of the truth.
    assert (qa.inv() * res.attitude(out["t"])).magnitude().max() < 0.05 * DEG
    for c in "xyz":
        assert np.abs(out[f"b{c}"] - ref[f"b{c}"]).max() < 3e-3  # bias σ ≈ 1e-3 rad/s


def test_outliers_flagged_and_harmless():
    ori, gyro = make_data(3)
    clean = AttitudeSmoother().fit(ori, gyro)
    rng = np.random.default_rng(4)
    idx = rng.choice(len(ori), 20, replace=False)
    axes = rng.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    flips = Rotation.from_rotvec(axes * rng.uniform(3 * DEG, 40 * DEG, 20)[:, None])
    rot = ori.rotations.as_quat()
    rot[idx] = (ori.rotations[idx] * flips).as_quat()
    bad = OrientationSamples(ori.times, Rotation.from_quat(rot), "imu")
    res = AttitudeSmoother().fit(bad, gyro)
    _, _, flag = res.residuals("imu")
    assert flag[idx].all()
    assert flag.sum() < 20 + 5  # a handful of false alarms at most (P ≈ 1.5e-5 each)
    tt = np.linspace(0.1, 7.9, 500)
    diff = (res.attitude(tt).inv() * clean.attitude(tt)).magnitude()
    # The estimate moves by far less than the noise σ = 0.2°.
    assert diff.max() < 0.02 * DEG


def test_gaps_split_tracks():
    ori, gyro = make_data(5, duration=10.0)
    keep = (ori.times < 4.0) | (ori.times > 5.5)
    res = AttitudeSmoother(max_gap=0.5).fit(ori.select(keep), gyro)
    assert len(res.tracks) == 2
    assert res.tracks[0][1] < 4.0 < 5.5 < res.tracks[1][0]
    assert res.report["gyro_outside_tracks"] > 0
    with pytest.raises(OutsideTracksError, match="inside a track"):
        res.attitude([4.5])
    with pytest.raises(OutsideTracksError):
        res.angular_velocity([11.0])


def test_unsorted_and_duplicates():
    ori, gyro = make_data(6, duration=5.0, gyro=True)
    res = AttitudeSmoother().fit(ori, gyro)
    perm = np.random.default_rng(0).permutation(len(ori))
    dup = np.concatenate([perm, perm[:10]])
    shuffled = OrientationSamples(ori.times[dup], ori.rotations[dup], "imu")
    res2 = AttitudeSmoother().fit(shuffled, gyro)
    assert res2.report["duplicates"]["imu"] == 10
    assert res2.report["unsorted"]["imu"] > 0
    tt = np.linspace(0.1, 4.9, 100)
    # Exact duplicates average to themselves: same estimate to round-off.
    assert (res.attitude(tt).inv() * res2.attitude(tt)).magnitude().max() < 1e-9


def test_bias_recovered():
    ori, gyro = make_data(7, duration=8.0, gyro_bias=np.array([0.005, -0.005, 0.005]))
    # The synthetic "imu" here has no drift: declared absolute, the bias is identified against
    # its attitude's slope (a drifting source's tilt offset could absorb part of it).
    res = AttitudeSmoother(sources={"imu": SourceModel(0.2 * DEG)}).fit(ori, gyro)
    b = res.gyro_bias(np.linspace(0.5, 7.5, 50))
    # The bias is identified against the attitude's slope: per 2 s block of 400 samples at
    # σ = 0.2° its precision is σ·sqrt(12 / (N T²)) ≈ 3e-4 rad/s, so 2e-3 is ~6σ per block;
    # averaged over the evaluation times (dominated by the edge block, whose data are
    # one-sided) it must be inside 1e-3, i.e. the bias is found to 20 % or better.
    err = b - [0.005, -0.005, 0.005]
    assert np.abs(err).max() < 2e-3
    assert np.abs(err.mean(axis=0)).max() < 1e-3


def test_bad_input():
    ori, gyro = make_data(8, duration=3.0)
    with pytest.raises(ValueError, match=r"unknown|noise"):
        AttitudeSmoother().fit(OrientationSamples(ori.times, ori.rotations, "lidar"))
    with pytest.raises(ValueError, match="orientation_noise"):
        AttitudeSmoother(orientation_noise={"imu": 0.0})
    with pytest.raises(ValueError, match="gyro_noise"):
        AttitudeSmoother(gyro_noise=-1)
    with pytest.raises(ValueError, match="overlap"):
        AttitudeSmoother(window=1.0, overlap=1.0)
    with pytest.raises(ValueError, match="window"):
        AttitudeSmoother(window=float("nan"))
    with pytest.raises(ValueError, match="robust"):
        AttitudeSmoother(robust="tukey")
    with pytest.raises(ValueError, match="smoothing"):
        AttitudeSmoother(smoothing="gcv")
    with pytest.raises(ValueError, match="at least one"):
        AttitudeSmoother().fit([OrientationSamples(np.empty(0), Rotation.random(0), "imu")])
    with pytest.raises(ValueError, match="finite"):
        OrientationSamples(np.array([0.0, np.nan]), Rotation.random(2, rng=0), "imu")
    with pytest.raises(TypeError, match="RateSamples"):
        AttitudeSmoother().fit(ori, [ori])
    res = AttitudeSmoother().fit(ori, gyro)
    with pytest.raises(ValueError, match="finite"):
        res.attitude([np.nan])
    with pytest.raises(ValueError, match="frame"):
        res.angular_velocity([1.0], frame="ned")


def test_csv_and_world_frame():
    ori, gyro = make_data(9, duration=3.0)
    res = AttitudeSmoother().fit(ori, gyro)
    tt = np.linspace(0.5, 2.5, 11)
    buf = io.StringIO()
    res.to_csv(buf, tt)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("t,track,qx") and len(lines) == 12
    x = res.attitude(tt)
    assert np.allclose(res.angular_velocity(tt, "world"), x.apply(res.angular_velocity(tt)))


def _with_outliers(ori, seed, n=20):
    """`ori` with n samples rotated by 3°–40° about random axes; returns samples and indices."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(ori), n, replace=False)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    flips = Rotation.from_rotvec(axes * rng.uniform(3 * DEG, 40 * DEG, n)[:, None])
    rot = ori.rotations.as_quat()
    rot[idx] = (ori.rotations[idx] * flips).as_quat()
    return OrientationSamples(ori.times, Rotation.from_quat(rot), ori.source), idx


def test_cauchy_loss_flags_and_ignores_outliers():
    ori, gyro = make_data(10)
    clean = AttitudeSmoother(robust="cauchy").fit(ori, gyro)
    bad, idx = _with_outliers(ori, 11)
    res = AttitudeSmoother(robust="cauchy").fit(bad, gyro)
    _, _, flag = res.residuals("imu")
    assert flag[idx].all()
    assert flag.sum() < 20 + 5  # P(false alarm) ≈ 1.5e-5 per sample (χ₃ > 5)
    tt = np.linspace(0.1, 7.9, 500)
    diff = (res.attitude(tt).inv() * clean.attitude(tt)).magnitude()
    # Cauchy weights of 3°+ outliers (≥ 15σ) are ≤ 1/(1 + 36) ≈ 3 %: the estimate moves by
    # far less than the noise σ = 0.2°.
    assert diff.max() < 0.02 * DEG
    # Without a robust loss the same outliers visibly pull the estimate (the test can fail).
    plain = AttitudeSmoother(robust=None).fit(bad, gyro)
    assert (plain.attitude(tt).inv() * clean.attitude(tt)).magnitude().max() > 0.05 * DEG


def test_outliers_counted_once_in_overlaps():
    ori, gyro = make_data(12)
    bad, idx = _with_outliers(ori, 13, n=40)
    res = AttitudeSmoother().fit(bad, gyro)
    _, _, flag = res.residuals("imu")
    # Overlaps are 0.5 s of every 1.5 s: some outliers sit in two blocks, yet count once.
    in_overlap = [i for i in idx if sum(b.start <= ori.times[i] <= b.end for b in res.blocks) > 1]
    assert in_overlap
    assert res.report["outliers"]["imu"] == int(flag.sum())


def test_fast_motion_splits_blocks():
    # Yaw 1.2·sin(2t): over a 2 s window the attitude leaves any geodesic by ≫ 0.25 rad.
    t = np.arange(0.0, 8.0, 1 / 200)
    rng = np.random.default_rng(14)

    def fast(tt):
        return Rotation.from_euler("ZYX", np.column_stack([1.2 * np.sin(2 * tt), 0 * tt, 0 * tt]))

    x = fast(t) * Rotation.from_rotvec(rng.normal(0, 0.2 * DEG, (t.size, 3)))
    res = AttitudeSmoother().fit(OrientationSamples(t, x, "imu"))
    assert res.report["split_blocks"] > 0
    # After splitting, every block is near its geodesic or too short (< 3·overlap) to split.
    for b in res.blocks:
        assert b.mu <= 0.25 or b.end - b.start < 1.5
    tt = np.linspace(0.5, 7.5, 400)
    err = (res.attitude(tt).inv() * fast(tt)).magnitude()
    # Smoothing 200 Hz samples of σ = 0.2° leaves an error well below σ; 0.1° allows for the
    # |α| = 4.8 rad/s² peaks that the penalty flattens a little.
    assert np.sqrt(np.mean(err**2)) < 0.1 * DEG


def test_interpolation_mode():
    t = np.arange(0.0, 6.0, 1 / 50)
    x = truth(t)
    res = AttitudeSmoother(smoothing=None).fit(OrientationSamples(t, x, "imu"))
    # Every block interpolates, so does the blend of two blocks: the curve passes through
    # every sample (round-off of the tridiagonal solves and the quaternion blend: 1e-9 rad).
    _, resid, flag = res.residuals("imu")
    assert np.nanmax(resid) < 1e-9 and not flag.any()
    assert len(res.blocks) > 2
    # Between samples it approximates the smooth truth (cubic-spline error O(h⁴ |x''''|)).
    tt = np.linspace(0.1, 5.9, 300)
    assert (res.attitude(tt).inv() * truth(tt)).magnitude().max() < 1e-4
    st = AttitudeSmoother(smoothing=None).stream(output_step=0.01)
    rows = [st.push([OrientationSamples(t[m], x[m], "imu")]) for m in np.array_split(
        np.arange(t.size), 12)]  # fmt: skip
    out = np.concatenate([*rows, st.finish()])
    ref = res.to_structured(out["t"])
    for name in ("wx", "wy", "wz", "ax", "ay", "az"):
        assert np.abs(out[name] - ref[name]).max() < 1e-9, name  # same blocks, same numbers
    ori, gyro = make_data(15, duration=3.0)
    cam = OrientationSamples(ori.times + 1e-3, ori.rotations, "camera")
    with pytest.raises(ValueError, match="single orientation source"):
        AttitudeSmoother(smoothing=None).fit([ori, cam])
    with pytest.raises(ValueError, match="rates"):
        AttitudeSmoother(smoothing=None).fit(ori, gyro)


def test_penalty_argument():
    with pytest.raises(ValueError, match="penalty"):
        AttitudeSmoother(penalty="wobble")
    ori, gyro = make_data(16, duration=4.0)
    tt = np.linspace(0.5, 3.5, 50)
    a = AttitudeSmoother(penalty="acceleration").fit(ori, gyro).attitude(tt)
    j = AttitudeSmoother(penalty="jerk").fit(ori, gyro).attitude(tt)
    s = AttitudeSmoother(penalty="snap").fit(ori, gyro).attitude(tt)
    p = AttitudeSmoother(penalty="pop").fit(ori, gyro).attitude(tt)
    # Four priors, one truth: the estimates agree to within the noise level (σ = 0.2°).
    assert (a.inv() * j).magnitude().max() < 0.1 * DEG
    assert (s.inv() * j).magnitude().max() < 0.1 * DEG
    assert (p.inv() * j).magnitude().max() < 0.1 * DEG


def test_next_due_tracks_the_block_grid():
    ori, gyro = make_data(3, duration=5.0)
    st = AttitudeSmoother(window=2.0, overlap=0.5).stream(output_step=0.01)  # step 1.5 s
    assert st.next_due == -np.inf  # no data yet
    # (pushed up to, next block due when samples reach): block k covers [1.5 k, 1.5 k + 2]
    for lo, hi, due in [(0.0, 1.0, 2.0), (1.0, 2.2, 3.5), (2.2, 3.8, 5.0)]:
        m = (ori.times >= lo) & (ori.times < hi)
        rows = st.push([ori.select(m)], gyro.select(m))
        assert st.next_due == pytest.approx(due)
        assert (rows.size > 0) == (hi > 2.0)  # nothing is final before block 0 is solved


def test_block_too_sparse_for_the_penalty_still_solves():
    # Two attitude samples and six gyro samples in 0.17 s (a track cut short by lost frames):
    # the data do not pin down the penalty's null space. Found by a seeded random search of
    # sparse tracks; Cholesky failed on it without the ridge (`RIDGE_RELATIVE`).
    t = np.array([0.02019507, 0.09392229])
    tg = np.array([0.01240255, 0.0290456, 0.09827495, 0.10760663, 0.16025993, 0.17070428])
    x = Rotation.from_rotvec(
        [[0.00321689, -0.00375507, 0.00922164], [0.00934868, 0.00410371, 0.02726824]]
    )
    rates = np.array(
        [
            [0.08378455, -0.01801717, 0.28888234],
            [0.10957406, -0.01478373, 0.29965765],
            [0.09286874, 0.01353493, 0.30057629],
            [0.09029281, 0.00131972, 0.31276249],
            [0.10352135, 0.00262, 0.28452094],
            [0.10985822, 0.00164851, 0.3095731],
        ]
    )
    res = AttitudeSmoother().fit(OrientationSamples(t, x, "imu"), RateSamples(tg, rates, "gyro"))
    # the samples carry 0.2° (3.5 mrad) noise: the estimate stays within a few σ of them
    assert (res.attitude(t).inv() * x).magnitude().max() < 0.02
    assert np.isfinite(res.angular_acceleration(np.linspace(t[0], t[-1], 5))).all()


def test_rate_spectrum_selects_the_refinement_s_spectrum():
    """``rate_spectrum``: the band spectra per piece (default, no fitted coefficients) or the
    parametric fit (its coefficients per axis); anything else is refused, naming it."""
    from replay.synth import SUITES
    from replay.synth import make_drive as synth_drive

    with pytest.raises(
        ValueError,
        match=r"^Expected `rate_spectrum` to be one of \['bands', 'parametric'\], got 'fft'$",
    ):
        AttitudeSmoother(rate_spectrum="fft")
    suite = SUITES["standard"]()
    rec = suite.sample(synth_drive(20.0, seed=3, profile="city"), seed=103)
    t = np.arange(2.0, 18.0, 0.01)
    fits = {
        name: AttitudeSmoother(**suite.smoother_settings(), rate_spectrum=name).fit(
            rec.orientations, rec.rates
        )
        for name in ("bands", "parametric")
    }
    assert fits["bands"].rate_segments and fits["parametric"].rate_segments
    assert all(seg.coefficients is None for seg in fits["bands"].rate_segments)
    assert all(seg.coefficients.shape[0] == 3 for seg in fits["parametric"].rate_segments)
    w_b, w_p = (fits[k].angular_velocity(t) for k in ("bands", "parametric"))
    assert np.all(np.isfinite(w_b)) and not np.allclose(w_b, w_p)
    # the attitude is the blocks', whichever spectrum the rates use
    np.testing.assert_array_equal(
        fits["bands"].attitude(t).as_quat(), fits["parametric"].attitude(t).as_quat()
    )
