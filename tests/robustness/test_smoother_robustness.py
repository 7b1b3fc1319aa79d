"""Attacks on the attitude smoother (issues 9 and 10): each once gave garbage or died."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother, OrientationSamples, RateSamples

DEG = np.pi / 180


def truth(t):
    e = np.column_stack([0.3 * np.sin(0.7 * t), 0.05 * np.sin(1.3 * t + 1), 0.04 * np.cos(1.1 * t)])
    return Rotation.from_euler("ZYX", e)


def body_rate(t, dt=1e-5):
    return (truth(t - dt).inv() * truth(t + dt)).as_rotvec() / (2 * dt)


def camera_with_gap(seed=0, duration=12.0, gap=(4.0, 8.0), sigma=0.0175):
    rng = np.random.default_rng(seed)
    tc = np.arange(0.0, duration, 1 / 30)
    tc = tc[(tc < gap[0]) | (tc > gap[1])]
    x = truth(tc) * Rotation.from_rotvec(rng.normal(0, sigma, (tc.size, 3)))
    tg = np.arange(0.0, duration, 1 / 200)
    w = body_rate(tg) + rng.normal(0, 0.01, (tg.size, 3))
    return OrientationSamples(tc, x, "camera"), RateSamples(tg, w, "gyro")


def stream_all(sm, ori, gyro, duration, push=0.25, lag=None):
    st = sm.stream(output_step=0.01, lag=lag)
    rows = []
    for lo in np.arange(0.0, duration, push):
        o = ori.select((ori.times >= lo) & (ori.times < lo + push))
        g = None if gyro is None else gyro.select((gyro.times >= lo) & (gyro.times < lo + push))
        rows.append(st.push(o, g))
    rows.append(st.finish())
    return np.concatenate(rows)


def test_gyro_bridges_a_camera_gap_inside_a_track():
    # Issue 9: a 4 s camera gap with the gyro throughout and max_gap = 5 s used to evaluate the
    # block before the gap past its data: 50° error inside one track, then a 49° jump. Now the
    # blocks over the gap are solved as one, pinned by camera samples on both sides.
    ori, gyro = camera_with_gap()
    sm = AttitudeSmoother(orientation_noise={"camera": 0.0175}, gyro_noise=0.01, max_gap=5.0)
    res = sm.fit(ori, gyro)
    assert len(res.tracks) == 1
    t = np.arange(0.05, 11.9, 0.01)
    err = (res.attitude(t).inv() * truth(t)).magnitude()
    # Camera σ 1° per axis at 30 Hz; through the gap the gyro (0.01 rad/s white at 200 Hz: a
    # Brownian bridge of σ ≈ 0.01·√(0.005·4)/2 = 0.04° at the middle) carries it. 1° bounds
    # the error everywhere with a wide margin over the measured 0.4° (noise-limited near the
    # track ends), and is 50× below the old failure.
    assert err.max() < 1.0 * DEG
    gap = (t > 4.0) & (t < 8.0)
    assert err[gap].max() < 0.5 * DEG
    # No jump: the attitude is continuous (consecutive 10 ms estimates within |ω|·dt + noise).
    step = (res.attitude(t[1:]).inv() * res.attitude(t[:-1])).magnitude()
    assert step.max() < 0.01 * np.abs(body_rate(t)).max() * 2 + 1e-4
    # ω in the gap is the gyro's, bias-corrected: within a few gyro σ of the truth.
    werr = np.abs(res.angular_velocity(t[gap]) - body_rate(t[gap]))
    assert werr.max() < 0.02
    # Bridged by the track-level model's gyro-integrated pseudo-samples.
    assert res.report["track_level"]["bridge_samples"] > 50
    # σ inside the gap grows (gyro bridging) but stays far below the bridge limit.
    sig = res.sigma(t)[0].max(axis=1)
    assert sig[gap].max() > sig[~gap].min() and sig[gap].max() < 2 * DEG


def test_blocks_alone_bridge_a_gap_by_merging_blocks():
    # Without the track-level model the blocks over the gap are merged into one (pinned by the
    # camera on both sides, the gyro with the block's bias inside).
    ori, gyro = camera_with_gap()
    sm = AttitudeSmoother(
        orientation_noise={"camera": 0.0175}, gyro_noise=0.01, max_gap=5.0, track_level=False
    )
    res = sm.fit(ori, gyro)
    assert res.report["bridged_gaps"] == 1 and len(res.tracks) == 1
    t = np.arange(0.05, 11.9, 0.01)
    err = (res.attitude(t).inv() * truth(t)).magnitude()
    assert err.max() < 1.0 * DEG  # as above


def test_bridged_streaming_equals_batch():
    ori, gyro = camera_with_gap(1)
    # The stream keeps the blocks' ω and α: it equals the batch fit without the (batch-only)
    # rate refinement, which this 12 s track would otherwise get.
    sm = AttitudeSmoother(
        orientation_noise={"camera": 0.0175}, gyro_noise=0.01, max_gap=5.0, rate_refinement=False
    )
    rows = stream_all(sm, ori, gyro, 12.0, lag=12.0)
    batch = sm.fit(ori, gyro).to_structured(rows["t"])
    assert rows.size > 1000
    for c in ("qx", "qy", "qz", "qw", "wx", "wy", "wz", "ax", "ay", "az", "track"):
        np.testing.assert_array_equal(rows[c], batch[c])


def test_gap_without_gyro_is_interpolated_not_extrapolated():
    # Without a gyro the merged block's penalty interpolates between the two sides (what
    # max_gap = 5 s asks for); before, the first block was extrapolated across 3.5 s.
    ori, _ = camera_with_gap(2)
    res = AttitudeSmoother(orientation_noise={"camera": 0.0175}, max_gap=5.0).fit(ori)
    t = np.arange(4.0, 8.0, 0.05)
    err = (res.attitude(t).inv() * truth(t)).magnitude()
    # The truth turns 0.3·sin(0.7 t): a smooth interpolant over 4 s misses its curvature by a
    # few degrees (measured 4.5°); extrapolation gave 50°.
    assert err.max() < 8 * DEG


def test_streaming_track_ids_equal_batch_after_a_skipped_track():
    # Issue 10 item 4: a lone sample between two gaps is a skipped track; batch numbered the
    # tracks [0, 1], streaming [0, 2].
    rng = np.random.default_rng(3)
    t = np.concatenate([np.arange(0.0, 3.0, 0.005), [4.0], np.arange(5.0, 8.0, 0.005)])
    x = truth(t) * Rotation.from_rotvec(rng.normal(0, 0.2 * DEG, (t.size, 3)))
    ori = OrientationSamples(t, x, "imu")
    sm = AttitudeSmoother()
    res = sm.fit(ori)
    assert len(res.tracks) == 2 and len(res.report["skipped_tracks"]) == 1
    rows = stream_all(sm, ori, None, 8.0)
    assert set(np.unique(rows["track"])) == {0, 1}
    batch = res.to_structured(rows["t"])
    np.testing.assert_array_equal(rows["track"], batch["track"])
    np.testing.assert_array_equal(rows["qw"], batch["qw"])


@pytest.mark.parametrize("knot_spacing", [1e-6, 1e-5])
def test_tiny_knot_spacing_is_refused_before_allocating(knot_spacing):
    # Issue 10 item 7: knot_spacing = 1e-6 was OOM-killed (tens of GB of bands).
    with pytest.raises(ValueError, match=r"Expected `knot_spacing` coarse enough .* GiB"):
        AttitudeSmoother(knot_spacing=knot_spacing)


def test_knot_spacing_refused_for_the_data_span():
    # A spacing fine for one chunk but not for storing a long recording's blocks: the span is
    # known at `fit`, and it refuses there, naming the parameter and the span.
    sm = AttitudeSmoother(knot_spacing=2e-4)  # a chunk: 3·17 s/2e-4·3.5 kB ≈ 0.9 GB, allowed
    t = np.array([0.0, 0.01, 2e5])  # 2e5 s: 2e5/1.5·2/2e-4·24 B ≈ 32 GB of coefficients
    ori = OrientationSamples(t, Rotation.identity(3), "imu")
    with pytest.raises(ValueError, match=r"`knot_spacing`.*to store the blocks of 200000 s"):
        sm.fit(ori)


def test_message_suggests_a_workable_knot_spacing():
    with pytest.raises(ValueError) as info:
        AttitudeSmoother(knot_spacing=1e-6)
    suggested = float(str(info.value).rsplit("≥ ", 1)[1].split(" s")[0])
    AttitudeSmoother(knot_spacing=suggested * 1.01)  # accepted
