"""Throughput, memory and latency of fusion.AttitudeSmoother (batch and streaming).

Run: python tests/bench/bench_smoother.py [--duration 240] [--stream 120] [--lag 10]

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


def stream(sm, rec, duration, push=0.1, lag=None):
    st = sm.stream(output_step=0.01, lag=lag)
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
    ap.add_argument("--lag", type=float, default=10.0, help="fixed lag of the streaming rows")
    args = ap.parse_args()
    # Side by side in one process: the default (track-level model) and the blocks alone.
    setups = {
        "track-level": AttitudeSmoother(),
        "blocks alone": AttitudeSmoother(track_level=False),
    }
    for name, sm in setups.items():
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
            print(f"batch [{name}] {dur:.0f} s: {n} samples in {el:.2f} s = {n / el:.3g} "
                  f"samples/s ({n / el / TARGET:.2f} of target); tracemalloc peak "
                  f"{peak / 1e6:.1f} MB (input {n * 40 / 1e6:.0f} MB)")  # fmt: skip
    for name, sm, lag in (
        ("blocks alone", setups["blocks alone"], None),
        (f"fixed lag {args.lag:g} s", setups["track-level"], args.lag),
    ):
        for dur in (args.stream / 4, args.stream):
            rec = recording(dur)
            n = sum(len(s) for s in rec.samples.values())
            tracemalloc.start()
            el, lags = stream(sm, rec, dur, lag=lag)
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            lat = (
                f"latency max {lags.max():.2f} s, median {np.median(lags):.2f} s"
                if lags.size
                else "no rows before the end (the lag covers the stream)"
            )
            print(f"streaming [{name}] {dur:.0f} s (0.1 s pushes): {n / el:.3g} samples/s "
                  f"under tracemalloc; tracemalloc peak {peak / 1e6:.1f} MB; {lat} (window "
                  f"{sm.config.window} s)")  # fmt: skip


if __name__ == "__main__":
    main()
