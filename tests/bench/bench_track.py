"""Throughput of the track-level slow-state solve (fusion.smoother._track.solve_track).

Run: python tests/bench/bench_track.py [--durations 60 300 600] [--repeat 3] [--spacing]

Stream: 1 kHz gyro + 1 kHz drifting IMU attitude + 30 Hz camera in view ~60 % with 2 % flips
(the seeded generator of tests/track_oracle.py). Every figure is the best of `--repeat` rounds
after one untimed warm-up run (it loads or compiles the numba kernels), the configurations
run in turn within each round; samples/s by CPU time (``process_time``: the figure to read on
a shared machine), the track stage also by wall time.
Columns, all on the same samples in the same process:

- track: `solve_track` with the levelling model (default), and its Gauss–Newton iterations;
- no levelling: `solve_track(levelling=False)` (the Gauss–Markov tilt alone, one solve);
- + speed: the track stage with a 50 Hz forward speed (10 m/s ± 2, σ 0.05 m/s: the
  levelling fit's speed factors, its Euler-error form and the mounting-heading step);
- numpy lvl: the track stage with the levelling fit's numpy path (``compiled=False``, the
  oracle of `fusion.smoother._levelling_kernels`, the implementation before the kernels);
- smoother: the whole `AttitudeSmoother.fit` batch (prepass, track, blocks), then the same
  with the numpy levelling fit; ratio: the track stage's share of the whole fit.

Targets: track stage ≥ 1e6 samples/s, whole smoother ≥ 3.5e5 samples/s (issue 9).

``--spacing`` also prints the attitude / bias RMS error against truth and the time for node
spacings 0.02, 0.05 and 0.1 s (200 Hz IMU and gyro, 3 seeds × 120 s), the measurement behind
`DEFAULT_NODE_SPACING`.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

# this checkout's packages and tests/ (track_oracle), whatever the install points at
sys.path[:0] = [str(Path(__file__).resolve().parents[2]), str(Path(__file__).resolve().parents[1])]

from track_oracle import DEG, attitude_error, make_drive  # noqa: E402

from fusion import AttitudeSmoother, OrientationSamples, RateSamples  # noqa: E402
from fusion.smoother import _track  # noqa: E402
from fusion.smoother._track import DEFAULT_SOURCE_MODELS, solve_track  # noqa: E402

TARGET = 1e6  # samples/s, track stage
SMOOTHER_TARGET = 3.5e5  # samples/s, whole batch fit
SOURCES = [DEFAULT_SOURCE_MODELS["camera"], DEFAULT_SOURCE_MODELS["imu"]]


def best_of(n, fns):
    """Best wall and CPU times (process_time: less sensitive to a shared machine) of each of
    `fns` (name → callable) over `n` rounds after an untimed warm-up of each; the rounds run
    the callables in turn, so a slow spell of the machine hits them alike."""
    out = {name: fn() for name, fn in fns.items()}
    wall = dict.fromkeys(fns, np.inf)
    cpu = dict.fromkeys(fns, np.inf)
    for _ in range(n):
        for name, fn in fns.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name] = min(wall[name], time.perf_counter() - t0)
            cpu[name] = min(cpu[name], time.process_time() - c0)
    return wall, cpu, out


@contextlib.contextmanager
def numpy_levelling():
    """The track stage's levelling fit on its numpy path (``compiled=False``)."""
    original = _track.fit_levelling_strided
    _track.fit_levelling_strided = functools.partial(original, compiled=False)
    try:
        yield
    finally:
        _track.fit_levelling_strided = original


def with_numpy_levelling(fn):
    def run():
        with numpy_levelling():
            return fn()

    return run


def throughput(durations, repeat):
    print(
        "duration  samples  track [samples/s] wall / cpu  iters  no levelling  + speed  "
        "numpy lvl  smoother [samples/s] cpu  numpy lvl  ratio"
    )
    for dur in durations:
        d = make_drive(0, dur, gyro_rate=1000.0, imu_rate=1000.0)
        t, q, s = d.merged()
        n = t.size + d.gyro_times.size

        def track(d=d, t=t, q=q, s=s, **kw):
            return solve_track(d.gyro_times, d.gyro_rates, t, q, s, SOURCES, **kw)

        ts = np.arange(0.0, dur, 0.02)
        speed = (ts, 10.0 + 2.0 * np.sin(0.1 * ts), 0.05)
        sm = AttitudeSmoother(orientation_noise={"imu": 0.1 * DEG, "camera": 1.0 * DEG})
        orient = [
            OrientationSamples(d.imu_times, Rotation.from_quat(d.imu_quats), "imu"),
            OrientationSamples(d.cam_times, Rotation.from_quat(d.cam_quats), "camera"),
        ]
        rates = RateSamples(d.gyro_times, d.gyro_rates, "gyro")

        def fit(o=orient, r=rates, sm=sm):
            return sm.fit(o, r)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            wall, cpu, out = best_of(
                repeat,
                {
                    "track": track,
                    "no levelling": functools.partial(track, levelling=False),
                    "speed": functools.partial(track, speed=speed),
                    "track, numpy lvl": with_numpy_levelling(track),
                    "smoother": fit,
                    "smoother, numpy lvl": with_numpy_levelling(fit),
                },
            )
        c_tr, c_sm = cpu["track"], cpu["smoother"]
        flags = ("" if n / c_tr >= TARGET else "   (track below target)") + (
            "" if n / c_sm >= SMOOTHER_TARGET else "   (smoother below target)"
        )
        print(
            f"{dur:8.0f}  {n:7d}  {n / wall['track']:12.3g} / {n / c_tr:8.3g}  "
            f"{out['track'].iterations:5d}  {n / cpu['no levelling']:12.3g}  "
            f"{n / cpu['speed']:7.3g}  "
            f"{n / cpu['track, numpy lvl']:9.3g}  {n / c_sm:24.3g}  "
            f"{n / cpu['smoother, numpy lvl']:9.3g}  {c_tr / c_sm:5.2f}" + flags
        )


def spacing():
    print("spacing [s]  attitude RMS [deg]  bias RMS [rad/s]  time [s]")
    for h in (0.02, 0.05, 0.1):
        att, bias, el = [], [], 0.0
        for seed in range(3):
            d = make_drive(seed, 120.0)
            t, q, s = d.merged()
            t0 = time.perf_counter()
            sol = solve_track(d.gyro_times, d.gyro_rates, t, q, s, SOURCES, node_spacing=h)
            el += time.perf_counter() - t0
            tt = np.arange(t[0], t[-1], 0.01)
            att.append(np.sum(attitude_error(sol.attitude(tt), d.truth.attitude(tt)) ** 2, 1))
            gi = (d.gyro_times >= t[0]) & (d.gyro_times <= t[-1])
            bias.append(np.sum((sol.bias(d.gyro_times[gi]) - d.bias_true[gi]) ** 2, 1))
        a = np.sqrt(np.mean(np.concatenate(att))) / DEG
        b = np.sqrt(np.mean(np.concatenate(bias)))
        print(f"{h:11.2f}  {a:18.4f}  {b:16.3g}  {el:8.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--durations", type=float, nargs="+", default=[60.0, 300.0, 600.0])
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per figure (best kept)")
    ap.add_argument("--spacing", action="store_true")
    args = ap.parse_args()
    # the drive's unsplittable blocks log a warning on every fit: not what is measured here
    logging.getLogger("fusion").setLevel(logging.ERROR)
    throughput(args.durations, args.repeat)
    if args.spacing:
        spacing()


if __name__ == "__main__":
    main()
