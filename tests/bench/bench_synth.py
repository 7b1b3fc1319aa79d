"""Benchmark: synthetic truth and sensors for a long drive vs a scipy-Rotation baseline.

Run: ``python tests/bench/bench_synth.py [--seconds 3600] [--rate 1000]``

Prints, side by side in one process (wall and CPU seconds, and the ratio to the baseline):
* `Trajectory.evaluate` (attitude, exact body ω and α) on the full grid, vs the baseline
  ``Rotation.from_euler("ZYX", drive.euler(t))`` (the same angles, scipy's conversion only,
  without any rates) — i.e. what a straightforward scipy implementation would pay for R alone;
* `AttitudeSensor.sample` at `--rate` (noise, quantisation, dropouts, jitter, truth record) vs
  the baseline ``R_true * Rotation.from_rotvec(noise)`` plus ``(R_true⁻¹ R_meas).as_rotvec()``;
* `GyroSensor.sample` at `--rate` and a `SensorSuite.standard()` sampling.
The machine is shared: CPU time is the steadier number.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from replay.synth import AttitudeSensor, GyroSensor, SensorSuite, make_drive


def timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def row(label: str, wall: float, cpu: float, base_cpu: float | None = None) -> None:
    ratio = f"{cpu / base_cpu:6.2f}× baseline" if base_cpu else ""
    print(f"{label:<48s} wall {wall:7.2f} s   cpu {cpu:7.2f} s   {ratio}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--profile", default="city")
    args = ap.parse_args()

    drive = make_drive(args.seconds, seed=1, profile=args.profile)
    n = int(args.seconds * args.rate) + 1
    t = np.arange(n) / args.rate
    print(f"{args.profile} drive, {args.seconds:g} s at {args.rate:g} Hz = {n} samples")

    euler = drive.euler(t)[0]
    _, bw, bc = timed(lambda: Rotation.from_euler("ZYX", euler))
    row("baseline scipy from_euler (R only)", bw, bc)
    _, w, c = timed(lambda: drive.evaluate(t))
    row("Trajectory.evaluate (R, ω, α)", w, c, bc)

    truth = drive.attitude(t)
    noise = np.random.default_rng(0).normal(0.0, 0.0035, (n, 3))

    def baseline_sensor():
        meas = truth * Rotation.from_rotvec(noise)
        return meas, (truth.inv() * meas).as_rotvec()

    _, bw2, bc2 = timed(baseline_sensor)
    row("baseline scipy compose + error rotvec", bw2, bc2)
    imu = AttitudeSensor(rate=args.rate, quantization=2**-15, dropout_rate=0.1, jitter_std=1e-4)
    _, w, c = timed(lambda: imu.sample(drive, 2))
    row("AttitudeSensor.sample (incl. truth attitude)", w, c, bc2)
    _, w, c = timed(lambda: GyroSensor(rate=args.rate, bias_random_walk=1e-4).sample(drive, 3))
    row("GyroSensor.sample (incl. truth ω)", w, c, bc2)
    _, w, c = timed(lambda: SensorSuite.standard().sample(drive, 4))
    row("SensorSuite.standard().sample", w, c, bc2)


if __name__ == "__main__":
    main()
