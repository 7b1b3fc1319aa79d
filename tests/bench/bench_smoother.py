"""Throughput, memory and latency of fusion.AttitudeSmoother (batch and streaming).

Run: python tests/bench/bench_smoother.py [--duration 60]

Stream: 1 kHz IMU attitude + 1 kHz gyro + 30 Hz camera (replay.synth sensors), city drive.
Prints samples/s (batch), tracemalloc peak vs duration, and streaming latency (the lag of
each emitted row behind the newest pushed sample).
"""

import argparse
import time
import tracemalloc

import numpy as np

from fusion._smoother import AttitudeSmoother
from replay.synth import AttitudeSensor, CameraSensor, GyroSensor, SensorSuite, make_drive


def recording(duration, seed=0):
    drive = make_drive(duration, seed=seed, profile="city")
    suite = SensorSuite((AttitudeSensor(rate=1000.0), GyroSensor(rate=1000.0), CameraSensor()))
    return suite.sample(drive, seed=seed)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    sm = AttitudeSmoother()
    for dur in (args.duration / 4, args.duration):
        rec = recording(dur)
        n = sum(len(s) for s in rec.samples.values())
        t0 = time.perf_counter()
        sm.fit(rec.orientations, rec.rates)
        el = time.perf_counter() - t0
        tracemalloc.start()
        sm.fit(rec.orientations, rec.rates)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"batch {dur:.0f} s: {n} samples in {el:.2f} s = {n / el:.3g} samples/s; "
              f"tracemalloc peak {peak / 1e6:.1f} MB")  # fmt: skip
    rec = recording(min(args.duration, 30.0))
    st = sm.stream(output_step=0.01)
    lags = []
    tracemalloc.start()
    for lo in np.arange(0.0, min(args.duration, 30.0), 0.1):
        m = [(s.times >= lo) & (s.times < lo + 0.1) for s in rec.orientations]
        g = (rec.rates[0].times >= lo) & (rec.rates[0].times < lo + 0.1)
        out = st.push([s.select(k) for s, k in zip(rec.orientations, m)], rec.rates[0].select(g))
        if out.size:
            lags.append(lo + 0.1 - out["t"].min())
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"streaming: max latency {max(lags):.2f} s (window {sm.config.window} s), "
          f"tracemalloc peak {peak / 1e6:.1f} MB over 30 s")  # fmt: skip


if __name__ == "__main__":
    main()
