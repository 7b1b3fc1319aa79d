"""Throughput of the track-level slow-state solve (fusion.smoother._track.solve_track).

Run: python tests/bench/bench_track.py [--durations 60 300 600] [--spacing]

Stream: 1 kHz gyro + 1 kHz drifting IMU attitude + 30 Hz camera in view ~60 % with 2 % flips
(the seeded generator of tests/track_oracle.py). Prints samples/s of `solve_track` (best of 2,
the first run also warms the numba cache) beside today's `AttitudeSmoother.fit` batch on the
same samples in the same process (ratio > 1: the track stage costs less than the whole
of today's smoother), and the track stage without the levelling model (``levelling=False``:
the Gauss–Markov tilt alone, one solve) beside it. Target for the track stage: ≥ 1e6
samples/s (the smoother's batch target is 3.5e5 samples/s, and the track stage must be a
small part of it).

``--spacing`` also prints the attitude / bias RMS error against truth and the time for node
spacings 0.02, 0.05 and 0.1 s (200 Hz IMU and gyro, 3 seeds × 120 s), the measurement behind
`DEFAULT_NODE_SPACING`.
"""

from __future__ import annotations

import argparse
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
from fusion.smoother._track import DEFAULT_SOURCE_MODELS, solve_track  # noqa: E402

TARGET = 1e6  # samples/s
SOURCES = [DEFAULT_SOURCE_MODELS["camera"], DEFAULT_SOURCE_MODELS["imu"]]


def best_of(n, fn):
    """Best wall time and best CPU time (process_time: less sensitive to a shared machine)."""
    el, cpu, out = np.inf, np.inf, None
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        el = min(el, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return el, cpu, out


def throughput(durations):
    print(
        "duration  samples   track [samples/s] wall / cpu   iters  "
        "no levelling [samples/s] cpu   smoother [samples/s] wall / cpu   ratio (cpu)"
    )
    for dur in durations:
        d = make_drive(0, dur, gyro_rate=1000.0, imu_rate=1000.0)
        t, q, s = d.merged()
        n = t.size + d.gyro_times.size
        el, cpu, sol = best_of(
            2, lambda d=d, t=t, q=q, s=s: solve_track(d.gyro_times, d.gyro_rates, t, q, s, SOURCES)
        )
        _, cpu_gm, _ = best_of(
            2,
            lambda d=d, t=t, q=q, s=s: solve_track(
                d.gyro_times, d.gyro_rates, t, q, s, SOURCES, levelling=False
            ),
        )
        sm = AttitudeSmoother(orientation_noise={"imu": 0.1 * DEG, "camera": 1.0 * DEG})
        orient = [
            OrientationSamples(d.imu_times, Rotation.from_quat(d.imu_quats), "imu"),
            OrientationSamples(d.cam_times, Rotation.from_quat(d.cam_quats), "camera"),
        ]
        rates = RateSamples(d.gyro_times, d.gyro_rates, "gyro")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            base, base_cpu, _ = best_of(1, lambda o=orient, r=rates, sm=sm: sm.fit(o, r))
        print(
            f"{dur:8.0f}  {n:8d}  {n / el:13.3g} / {n / cpu:8.3g}  {sol.iterations:5d}  "
            f"{n / cpu_gm:24.3g}   {n / base:16.3g} / {n / base_cpu:8.3g}  {base_cpu / cpu:11.1f}"
            + ("" if n / cpu >= TARGET else "   (below target)")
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
    ap.add_argument("--spacing", action="store_true")
    args = ap.parse_args()
    throughput(args.durations)
    if args.spacing:
        spacing()


if __name__ == "__main__":
    main()
