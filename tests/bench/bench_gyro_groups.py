"""What averaging a fast gyro in 5 ms groups costs in accuracy and saves in time.

Run: python tests/bench/bench_gyro_groups.py [--duration 60] [--seeds 2] [--repeat 3]

Gyro samples closer than `fusion.smoother._inputs.GYRO_GROUP_SPACING` (5 ms) enter the
blocks and the track-level solve as the means of consecutive groups (`gyro_groups`: weight
count/σ², restarted after gaps, every sample in exactly one group). This bench fits the same
1 kHz recordings with the groups (the default) and without them (the spacing set to 0 for
the run: every sample on its own; the rate refinement keeps its own 5 ms averaging either
way, `fusion.smoother._rates.REFINE_STEP`), side by side in one process, and prints per drive:

- attitude, ω and α RMS against the analytic truth (100 Hz grid, first/last second out),
  with the rate refinement (the default) and without it (``rate_refinement=False``: the
  blocks' own ω and α, where the groups act directly);
- the fit's CPU time (``process_time``, best of `--repeat` after a warm-up), default model.

Recordings: `replay.synth` drives (city and aggressive) with the `standard` and
`drifting_severe` suites, the IMU attitude and the gyro at 1 kHz (the suites' other settings
as they are; the datasheet σ's as the accuracy table's rows use them).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

# this checkout's packages, whatever the install points at
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from fusion import AttitudeSmoother
from fusion.smoother import _inputs
from replay.synth import SUITES, AttitudeSensor, GyroSensor, SensorSuite, make_drive

DEG = 180.0 / np.pi
CASES = (("city", "standard"), ("aggressive", "standard"), ("city", "drifting_severe"))
DEFAULT_SPACING = _inputs.GYRO_GROUP_SPACING


def recording(profile: str, suite: str, duration: float, seed: int):
    sensors = []
    for s in SUITES[suite]().sensors:
        if isinstance(s, GyroSensor) or (isinstance(s, AttitudeSensor) and s.source == "imu"):
            s = dataclasses.replace(s, rate=1000.0)
        sensors.append(s)
    drive = make_drive(duration, seed=seed, profile=profile)
    rec = SensorSuite(tuple(sensors)).sample(drive, seed=seed)
    gyro = next(s for s in sensors if isinstance(s, GyroSensor))
    noise = {s.source: s.noise_std for s in sensors if not isinstance(s, GyroSensor)}
    return drive, rec, {"gyro_noise": gyro.noise_std, "orientation_noise": noise}


def errors(result, drive, grid) -> tuple[float, float, float]:
    """Attitude (rotation angle), ω and α (norm of the body-frame vector error) RMS, degrees."""
    truth = Rotation.from_quat(drive.quaternions(grid))
    angle = (truth.inv() * result.attitude(grid)).magnitude()
    w = result.angular_velocity(grid) - drive.angular_velocity(grid)
    a = result.angular_acceleration(grid) - drive.angular_acceleration(grid)
    rms = [np.sqrt(np.mean(angle**2))] + [np.sqrt(np.mean(np.sum(e**2, axis=1))) for e in (w, a)]
    return tuple(float(r) * DEG for r in rms)


def grouped(on: bool) -> None:
    """The solves' groups on (the default spacing) or off (0: every sample on its own)."""
    _inputs.GYRO_GROUP_SPACING = DEFAULT_SPACING if on else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    print("| drive | seed | groups | attitude ° | ω °/s | α °/s² | blocks' ω °/s | blocks' α °/s² "
          "| fit CPU s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    ratio = []
    for profile, suite in CASES:
        for seed in range(args.seeds):
            drive, rec, kw = recording(profile, suite, args.duration, seed)
            grid = np.arange(1.0, args.duration - 1.0, 0.01)
            best = {}
            for _ in range(args.repeat):
                for on in (False, True):
                    grouped(on)
                    sm = AttitudeSmoother(**kw)
                    if on not in best:
                        sm.fit(rec.orientations, rec.rates)  # warm-up
                        best[on] = np.inf
                    c0 = time.process_time()
                    sm.fit(rec.orientations, rec.rates)
                    best[on] = min(best[on], time.process_time() - c0)
            for on in (False, True):
                grouped(on)
                full = errors(AttitudeSmoother(**kw).fit(rec.orientations, rec.rates), drive, grid)
                blocks = errors(
                    AttitudeSmoother(**kw, rate_refinement=False).fit(rec.orientations, rec.rates),
                    drive,
                    grid,
                )
                print(
                    f"| {profile}:{suite} | {seed} | {'5 ms' if on else 'none'} | {full[0]:.5f} "
                    f"| {full[1]:.4f} | {full[2]:.3f} | {blocks[1]:.4f} | {blocks[2]:.3f} "
                    f"| {best[on]:.3f} |"
                )
            ratio.append(best[False] / best[True])
    grouped(True)
    print(f"fit time without / with the groups: {min(ratio):.2f}–{max(ratio):.2f}×")


if __name__ == "__main__":
    main()
