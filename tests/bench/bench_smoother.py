"""Throughput, memory and latency of fusion.AttitudeSmoother (batch and streaming).

Run: python tests/bench/bench_smoother.py [--duration 240] [--stream 120]

Stream: 1 kHz IMU attitude + 1 kHz gyro + 30 Hz camera (replay.synth sensors), city drive.
Prints batch samples/s at duration/4 and duration (best of 2 runs, the first warms caches),
tracemalloc peak of the batch fit, and for streaming (0.1 s pushes) samples/s, tracemalloc
peak at stream/4 and stream seconds (flat = bounded memory) and latency (the lag of each
emitted row behind the newest pushed sample). Target: 1e6 samples/s per core.
"""

import argparse
import time
import tracemalloc

import numpy as np

from fusion import AttitudeSmoother
from replay.synth import AttitudeSensor, CameraSensor, GyroSensor, SensorSuite, make_drive

TARGET = 1e6  # samples/s per core


def recording(duration, seed=0):
    drive = make_drive(duration, seed=seed, profile="city")
    suite = SensorSuite((AttitudeSensor(rate=1000.0), GyroSensor(rate=1000.0), CameraSensor()))
    return suite.sample(drive, seed=seed)


def stream(sm, rec, duration, push=0.1):
    st = sm.stream(output_step=0.01)
    lags = []
    t0 = time.perf_counter()
    for lo in np.arange(0.0, duration, push):
        m = [(s.times >= lo) & (s.times < lo + push) for s in rec.orientations]
        g = (rec.rates[0].times >= lo) & (rec.rates[0].times < lo + push)
        out = st.push(
            [s.select(k) for s, k in zip(rec.orientations, m, strict=True)], rec.rates[0].select(g)
        )
        if out.size:
            lags.append(lo + push - out["t"].min())
    st.finish()
    return time.perf_counter() - t0, np.array(lags)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=240.0)
    ap.add_argument("--stream", type=float, default=120.0)
    args = ap.parse_args()
    sm = AttitudeSmoother()
    for dur in (args.duration / 4, args.duration):
        rec = recording(dur)
        n = sum(len(s) for s in rec.samples.values())
        el = np.inf
        for _ in range(2):
            t0 = time.perf_counter()
            sm.fit(rec.orientations, rec.rates)
            el = min(el, time.perf_counter() - t0)
        tracemalloc.start()
        sm.fit(rec.orientations, rec.rates)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"batch {dur:.0f} s: {n} samples in {el:.2f} s = {n / el:.3g} samples/s "
              f"({n / el / TARGET:.2f} of target); tracemalloc peak {peak / 1e6:.1f} MB "
              f"(input {n * 40 / 1e6:.0f} MB)")  # fmt: skip
    for dur in (args.stream / 4, args.stream):
        rec = recording(dur)
        n = sum(len(s) for s in rec.samples.values())
        tracemalloc.start()
        el, lags = stream(sm, rec, dur)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"streaming {dur:.0f} s (0.1 s pushes): {n / el:.3g} samples/s under tracemalloc; "
              f"tracemalloc peak {peak / 1e6:.1f} MB; latency max {lags.max():.2f} s, "
              f"median {np.median(lags):.2f} s (window {sm.config.window} s)")  # fmt: skip


if __name__ == "__main__":
    main()
