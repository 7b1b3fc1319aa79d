"""The rate refinement's two spectra side by side: band spectra per piece (the default) and
the parametric fit (`AttitudeSmoother(rate_spectrum="parametric")`), ω and α RMS against truth.

* ``suite``: the synthetic drives as the accuracy table has them (road noise: a few sinusoids
  per axis, which band spectra resolve exactly);
* ``dense``: the same drives with the road noise spread over 30–40 sinusoids of the same total
  power (a dense spectrum over the same band), to see how much of the gain is the lines';
* ``broad``: the real handheld BROAD trials (``../shared/real_imu``, when present): the real
  gyro, a camera made from the optical truth (30 Hz, 1°), ω MSE against the optical rate
  (central differences over ±3 samples, the gyro's 4.2 ms lag removed). The reference's own
  noise is common to both rows, so their difference is unbiased.

Usage: ``OPENBLAS_NUM_THREADS=1 python tests/bench/bench_rate_spectra.py [--seeds 10,11,12]``
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from fusion import AttitudeSmoother
from replay.synth import PROFILES, SUITES, make_drive

DEG = 180.0 / np.pi
SPECTRA = ("parametric", "bands")
#: Sinusoids per axis of the dense road spectrum, per profile.
DENSE = {"aggressive": 40, "city": 30}


def synthetic(profile, seeds, dense):
    prof = PROFILES[profile]
    if dense:
        n = DENSE[profile]
        scale = np.sqrt(prof.n_road_noise / n)  # same total power
        amp = tuple(a * scale for a in prof.road_noise_amplitude)
        prof = dataclasses.replace(prof, n_road_noise=n, road_noise_amplitude=amp)
    suite = SUITES["drifting_severe"]()
    ms = {s: np.zeros(2) for s in SPECTRA}
    for seed in seeds:
        drive = make_drive(60.0, seed=seed, profile=prof)
        rec = suite.sample(drive, seed=100 + seed)
        grid = np.arange(1.0, 59.0, 0.01)
        truth = drive.evaluate(grid)
        for spectrum in SPECTRA:
            sm = AttitudeSmoother(**suite.smoother_settings(), rate_spectrum=spectrum)
            res = sm.fit(rec.orientations, rec.rates, speed=rec.speed)
            ew = res.angular_velocity(grid) - truth.angular_velocity
            ea = res.angular_acceleration(grid) - truth.angular_acceleration
            ms[spectrum] += [np.mean(np.sum(ew**2, 1)), np.mean(np.sum(ea**2, 1))]
    p, b = (np.sqrt(ms[s] / len(seeds)) * DEG for s in SPECTRA)
    kind = f"{DENSE[profile]} sinusoids" if dense else "suite's road noise"
    print(f"{profile}:drifting_severe + speed, {kind}: ω parametric {p[0]:.4f} bands "
          f"{b[0]:.4f} °/s (ratio {p[0] / b[0]:.3f}); α {p[1]:.3f} {b[1]:.3f} °/s² "
          f"({p[1] / b[1]:.3f})")  # fmt: skip


def broad(shared: Path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "robustness"))
    from test_smoother_real_imu import TRIALS, load, user_sources

    for name in TRIALS:
        t, gyro, q_opt = load(shared, name)
        cam, rates, seen = user_sources(t, gyro, q_opt)
        k, dt = 3, t[1] - t[0]
        ok = np.zeros(t.size, dtype=bool)
        ok[k:-k] = seen[: -2 * k] & seen[2 * k :] & seen[k:-k]
        idx = np.flatnonzero(ok)
        r = Rotation.from_quat(np.where(np.isfinite(q_opt), q_opt, [0.0, 0.0, 0.0, 1.0]))
        w_ref = (r[idx - k].inv() * r[idx + k]).as_rotvec() / (2 * k * dt)
        te = t[idx] + 0.0042  # the gyro lags the optical data by 4.2 ms
        mse = {}
        for spectrum in SPECTRA:
            sm = AttitudeSmoother(gyro_noise=0.002, max_gap=10.0, rate_spectrum=spectrum)
            res = sm.fit(cam, rates)
            inside = np.zeros(te.size, dtype=bool)
            for a, b in res.tracks:
                inside |= (te >= a + 1.0) & (te <= b - 1.0)
            w = res.angular_velocity(te[inside])
            mse[spectrum] = np.mean(np.sum((w - w_ref[inside]) ** 2, 1)) * DEG**2
        print(f"BROAD {name}: ω MSE against the optical rate (°/s)² parametric "
              f"{mse['parametric']:.3f} bands {mse['bands']:.3f} "
              f"(difference {mse['bands'] - mse['parametric']:+.3f})")  # fmt: skip


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="10,11,12", help="drive seeds (10,11,12)")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    warnings.simplefilter("ignore")
    for profile in ("aggressive", "city"):
        for dense in (False, True):
            synthetic(profile, seeds, dense)
    shared = Path(__file__).resolve().parents[3] / "shared"
    if (shared / "real_imu").is_dir():
        broad(shared)
    else:
        print(f"BROAD: skipped, {shared / 'real_imu'} not present (not part of a checkout)")


if __name__ == "__main__":
    main()
