"""Batch fit memory: the engine is fed in time slices, the track-level pass keeps no copies.

`AttitudeSmoother.fit` pushes the recording into the engine in time slices of
`BATCH_SLICE_SAMPLES` (`Engine.push_batch`) and the track-level pass (`_prepass.prepare`)
keeps 16 B per orientation sample of its own besides the samples a solve needs. The first
test checks that slicing changes nothing (bit for bit, on a recording with several tracks,
duplicates, an unsorted container, a gyro in two containers and gyro samples between
tracks); the others measure memory with tracemalloc, whose byte counts do not depend on
timing or load.

Memory is measured as a slope: the same recording's first half and the whole of it, and
(peak₂ − peak₁) / (input₂ − input₁). Constants (a chunk of blocks, a slice, imports) cancel;
what is left is what grows with the input, the quantity the 10⁷-sample target is about. The
bounds sit above the measured slopes (in the comments) with room for code changes but below
what the old whole-input code paths cost, so a return to them fails.
"""

from __future__ import annotations

import gc
import tracemalloc

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother, OrientationSamples, RateSamples
from fusion.smoother import _engine, _prepass, _smoother
from replay.synth import AttitudeSensor, CameraSensor, GyroSensor, SensorSuite, make_drive


def recording(duration, seed=0):
    drive = make_drive(duration, seed=seed, profile="city")
    suite = SensorSuite((AttitudeSensor(rate=1000.0), GyroSensor(rate=1000.0), CameraSensor()))
    return suite.sample(drive, seed=seed)


def first(rec, until):
    """The recording's samples before `until` (s)."""
    ori = [o.select(o.times < until) for o in rec.orientations]
    return ori, [r.select(r.times < until) for r in rec.rates]


def input_bytes(orientations, rates):
    """Bytes of the input: times and quaternions (40 B), times and rates (32 B) a sample."""
    return sum(40 * len(o) for o in orientations) + sum(32 * len(r) for r in rates)


def awkward(seed=3):
    """25 s with two all-source gaps (1.5 s: a new track, the gyro going on; 0.35 s: bridge
    samples), 150 duplicated IMU samples, the IMU container shuffled, the gyro in two
    containers (one with 40 duplicates), and gyro samples after the last orientation."""
    rec = recording(27.0, seed)
    rng = np.random.default_rng(seed)

    def keep(t):
        return (t < 25.0) & ~((t > 9.0) & (t < 10.5)) & ~((t > 17.0) & (t < 17.35))

    imu, cam = (o.select(keep(o.times)) for o in rec.orientations)
    dup = rng.choice(len(imu), 150, replace=False)
    nudge = Rotation.from_rotvec(rng.normal(scale=1e-3, size=(dup.size, 3)))
    t = np.concatenate([imu.times, imu.times[dup]])
    q = np.concatenate([imu.rotations.as_quat(), (imu.rotations[dup] * nudge).as_quat()])
    perm = rng.permutation(t.size)
    imu = OrientationSamples(t[perm], Rotation.from_quat(q[perm]), imu.source)
    g = rec.rates[0]
    part = rng.random(len(g)) < 0.5
    extra = rng.choice(np.flatnonzero(~part), 40, replace=False)
    rates = [
        g.select(part),
        RateSamples(
            np.concatenate([g.times[~part], g.times[extra]]),
            np.concatenate([g.rates[~part], g.rates[extra] + 1e-3]),
            g.source,
        ),
    ]
    return [imu, cam], rates


@pytest.mark.parametrize("track_level", [True, False])
def test_fit_in_time_slices_equals_one_push(monkeypatch, track_level):
    ori, rates = awkward()
    sm = AttitudeSmoother(track_level=track_level)
    monkeypatch.setattr(_engine, "BATCH_SLICE_SAMPLES", 10**9)  # one slice: one push
    whole = sm.fit(ori, rates)
    monkeypatch.setattr(_engine, "BATCH_SLICE_SAMPLES", 700)  # ~70 slices
    sliced = sm.fit(ori, rates)
    assert len(whole.tracks) == 2
    assert whole.report["gyro_outside_tracks"] > 0  # the gap and after the end
    assert whole.report["duplicates"] == {"imu": 150, "gyro": 40}
    assert whole.report["unsorted"]["imu"] > 0
    if track_level:
        assert whole.report["track_level"]["bridge_samples"] > 0
    assert sliced.tracks == whole.tracks
    assert sliced.report == whole.report
    t = np.concatenate([np.linspace(a, b, 2001) for a, b in whole.tracks])
    a, b = whole.to_structured(t), sliced.to_structured(t)
    for name in a.dtype.names:
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    for source in ("imu", "camera"):
        for x, y in zip(whole.residuals(source), sliced.residuals(source), strict=True):
            np.testing.assert_array_equal(y, x)


def test_slices_hold_their_share_of_the_samples():
    from fusion.smoother._inputs import time_slices

    rng = np.random.default_rng(1)
    times = [np.sort(rng.uniform(0, 100, 50_000)), rng.uniform(0, 100, 30_000)]
    edges = time_slices(times, 10_000)
    assert edges[0] == -np.inf and edges[-1] == np.inf
    counts = sum(np.histogram(t, edges)[0] for t in times)
    assert counts.sum() == 80_000
    # uniform rate: 8 bins per slice, each holding ~1250 ± 3σ (σ ≈ 35) samples
    assert counts.max() <= 10_000 + 1400
    assert time_slices(times, 10**6).tolist() == [-np.inf, np.inf]


def _traced_peak(fn):
    gc.collect()
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def halves():
    rec = recording(80.0)
    warm = recording(3.0)
    for track_level in (True, False):  # kernels loaded, imports done: not in the counts
        AttitudeSmoother(track_level=track_level).fit(warm.orientations, warm.rates)
    return [first(rec, 40.0), (rec.orientations, rec.rates)]


def _slope(halves, measure):
    (o1, r1), (o2, r2) = halves
    y1, y2 = measure(o1, r1), measure(o2, r2)
    return (y2 - y1) / (input_bytes(o2, r2) - input_bytes(o1, r1))


def test_blocks_alone_peak_barely_grows_with_the_input(halves):
    # Measured slope 0.21 (the result's blocks hold 0.10 of the input); one push of the whole
    # input: 1.5 at these sizes (4.8 at 10⁶ samples, where its merged buffers and their
    # sort-merge copies set the peak rather than a chunk of blocks).
    sm = AttitudeSmoother(track_level=False)
    slope = _slope(halves, lambda o, r: _traced_peak(lambda: sm.fit(o, r)))
    assert slope < 1.0


def test_track_level_pass_holds_little_during_the_solve(halves, monkeypatch):
    # What `prepare` itself keeps alive while `solve_track` runs (the traced memory at its
    # call): measured slope 0.69 (the span's gathered quaternions, 32 B, and times, source
    # indices and entry order, 16 B, per orientation sample; the gyro is referenced). With
    # the merged copies of everything (the code before the slices) 1.60.
    at_call = []

    def spy(*args, **kwargs):
        at_call.append(tracemalloc.get_traced_memory()[0])
        return solve_track(*args, **kwargs)

    solve_track = _prepass.solve_track
    monkeypatch.setattr(_prepass, "solve_track", spy)
    sm = AttitudeSmoother()

    def measure(o, r):
        at_call.clear()
        _traced_peak(lambda: sm.fit(o, r))
        return max(at_call)

    assert _slope(halves, measure) < 1.0


def test_engine_phase_of_the_track_level_fit(halves, monkeypatch):
    # The peak from the end of `prepare` to the result: the corrected inputs (IMU
    # quaternions, the gyro rates), the track solution and the blocks, plus one slice.
    # Measured slope 0.98; with one push of the whole input 2.27 (3.03 with the copies the
    # pass made before).
    prepare = _smoother.prepare

    def reset_after(*args, **kwargs):
        out = prepare(*args, **kwargs)
        tracemalloc.reset_peak()
        return out

    monkeypatch.setattr(_smoother, "prepare", reset_after)
    sm = AttitudeSmoother()
    slope = _slope(halves, lambda o, r: _traced_peak(lambda: sm.fit(o, r)))
    assert slope < 2.0


def test_track_level_pass_peak_within_twice_the_input(halves, monkeypatch):
    # The peak inside `prepare` (the whole-track solve: per sample the merged times, source
    # indices and entry order, the gathered quaternions, the segment starts, held samples
    # and intervals, the residuals and d²; per node the system and its covariances) over
    # what was allocated before it. Measured slope 1.77 at these sizes (bench_smoother
    # --memory: 1.89× at 120 s); with the (S, 4) partial products, (S, 3) segment rates,
    # the located per-sample arrays and the system copies of the solve (the code before)
    # 3.37.
    prepare = _smoother.prepare
    peaks = []

    def peak_of(*args, **kwargs):
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        out = prepare(*args, **kwargs)
        peaks.append(tracemalloc.get_traced_memory()[1] - base)
        return out

    monkeypatch.setattr(_smoother, "prepare", peak_of)
    sm = AttitudeSmoother()

    def measure(o, r):
        peaks.clear()
        _traced_peak(lambda: sm.fit(o, r))
        return peaks[0]

    assert _slope(halves, measure) < 2.0


@pytest.mark.parametrize("bins", [8, 64, 1000])
def test_slice_counts_by_binary_search_equal_numpys_histogram(bins):
    """`time_slices`' counts of sorted times by a binary search per bin edge: numpy's
    histogram exactly (samples on the edges included, the last bin closed); unsorted times
    take the histogram itself."""
    from fusion.smoother._inputs import _bin_counts

    rng = np.random.default_rng(bins)
    lo, hi = 0.0, 100.0
    grid = np.linspace(lo, hi, bins + 1)
    t = np.sort(np.concatenate([rng.uniform(lo, hi, 5000), grid, grid[:7], [lo, hi]]))
    np.testing.assert_array_equal(
        _bin_counts(t, bins, lo, hi, grid), np.histogram(t, bins, (lo, hi))[0]
    )
    u = rng.permutation(t)
    np.testing.assert_array_equal(
        _bin_counts(u, bins, lo, hi, grid), np.histogram(u, bins, (lo, hi))[0]
    )
