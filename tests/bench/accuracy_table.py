"""Accuracy of fusion.AttitudeSmoother vs tuned baselines on seeded synthetic drives.

Run: python tests/bench/accuracy_table.py [--duration 60] [--seeds 3]
     [--profiles city,highway,aggressive]

Scenario: replay.synth `SensorSuite.standard()` (IMU 200 Hz σ = 0.2°, gyro 200 Hz σ = 0.01
rad/s + 0.005 rad/s bias, camera 30 Hz σ = 1° with 2 % pose flips) on city and highway drives.
Errors are RMS over a 100 Hz grid (first/last second excluded) vs the analytic truth. Every
baseline is tuned against truth on the same data (grid over its parameter, best per column,
per seed); ours uses smoothing="auto" (λ per block from the data's evidence, no truth).
"""

import argparse

import numpy as np
from scipy.interpolate import make_smoothing_spline
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

from fusion._smoother import AttitudeSmoother
from replay.synth import SensorSuite, make_drive

DEG = 180 / np.pi


def rms(x):
    return float(np.sqrt(np.mean(np.sum(x * x, axis=1))))


def errors(att, w, a, tr):
    e_att = (tr.rotations.inv() * att).as_rotvec() * DEG if att is not None else None
    out = [rms(e_att) if att is not None else np.nan]
    out.append(rms((w - tr.angular_velocity) * DEG) if w is not None else np.nan)
    out.append(rms((a - tr.angular_acceleration) * DEG) if a is not None else np.nan)
    return np.array(out)


def baselines(imu, gyro, grid, tr):
    rows = {}
    t, x = imu.times, imu.rotations
    rs = RotationSpline(t, x)
    rows["RotationSpline(IMU)"] = errors(rs(grid), rs(grid, 1), rs(grid, 2), tr)
    rows["Slerp(IMU)"] = errors(Slerp(t, x)(grid), None, None, tr)
    # Euclidean smoothing spline on unwrapped rotation vectors, λ tuned per column.
    rv = x.as_rotvec()
    # Unwrap: each rotation vector φ has the alternative φ − 2π φ/|φ| (same rotation); pick
    # the one nearest the previous sample (sequential, fine in a benchmark).
    for i in range(1, rv.shape[0]):
        n = np.linalg.norm(rv[i])
        if n > 0:
            alt = rv[i] * (1 - 2 * np.pi / n)
            k = np.round(np.linalg.norm(rv[i] - rv[i - 1]) - np.linalg.norm(alt - rv[i - 1]))
            if np.linalg.norm(alt - rv[i - 1]) < np.linalg.norm(rv[i] - rv[i - 1]) and k >= 0:
                rv[i] = alt
    best = np.full(3, np.inf)
    for lam in 10.0 ** np.arange(-9, -1, 0.5):
        sp = [make_smoothing_spline(t, rv[:, k], lam=lam) for k in range(3)]
        val = np.column_stack([s(grid) for s in sp])
        att = Rotation.from_rotvec(val)
        # Rates from the rotvec curve: body ω = J_r(φ) φ' evaluated by finite differences of
        # the attitude (exact enough at 1e-4 s) rather than the Euclidean derivative.
        h = 1e-4
        ap = Rotation.from_rotvec(np.column_stack([s(grid + h) for s in sp]))
        am = Rotation.from_rotvec(np.column_stack([s(grid - h) for s in sp]))
        w = (am.inv() * ap).as_rotvec() / (2 * h)
        wp = (att.inv() * ap).as_rotvec() / h
        wm = (am.inv() * att).as_rotvec() / h
        a = (wp - wm) / h
        best = np.minimum(best, errors(att, w, a, tr))
    rows["smoothing spline rotvec (λ tuned)"] = best
    if gyro is not None:
        best = np.inf
        dt = np.median(np.diff(gyro.times))
        for win in range(5, 151, 4):
            for order in (2, 3):
                if win <= order + 1:
                    continue
                d = savgol_filter(gyro.rates, win, order, deriv=1, delta=dt, axis=0)
                a = np.column_stack([np.interp(grid, gyro.times, d[:, k]) for k in range(3)])
                best = min(best, rms((a - tr.angular_acceleration) * DEG))
        w = np.column_stack([np.interp(grid, gyro.times, gyro.rates[:, k]) for k in range(3)])
        rows["Savitzky–Golay gyro (window tuned) / raw gyro ω"] = np.array(
            [np.nan, rms((w - tr.angular_velocity) * DEG), best]
        )
    return rows


def run(profile, duration, seed):
    """Errors of every method on one seeded drive: {name: (attitude, ω, α)}."""
    drive = make_drive(duration, seed=seed, profile=profile)
    rec = SensorSuite.standard().sample(drive, seed=100 + seed)
    grid = np.arange(1.0, duration - 1.0, 0.01)
    tr = drive.evaluate(grid)
    imu, cam, gyro = rec.samples["imu"], rec.samples["camera"], rec.samples["gyro"]
    out = {}
    for name, (o, g, kw) in {
        "ours: IMU": ([imu], None, {}),
        "ours: IMU+camera": ([imu, cam], None, {}),
        "ours: IMU+camera+gyro": ([imu, cam], gyro, {}),
        "ours: IMU+camera+gyro, penalty=jerk": ([imu, cam], gyro, {"penalty": "jerk"}),
        "ours: IMU+camera+gyro, penalty=jerk, λ=2 fixed, knots 0.05 s (previous default)": (
            [imu, cam], gyro, {"penalty": "jerk", "smoothing": 2.0, "knot_spacing": 0.05}
        ),
    }.items():  # fmt: skip
        res = AttitudeSmoother(**kw).fit(o, g)
        out[name] = errors(
            res.attitude(grid), res.angular_velocity(grid), res.angular_acceleration(grid), tr
        )
    out.update(baselines(imu, gyro, grid, tr))
    return out


def fmt(values):
    m, s = np.mean(values), np.std(values)
    return "—" if np.isnan(m) else f"{m:.4g} ± {s:.2g}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--profiles", default="city,highway,aggressive")
    args = ap.parse_args()
    ours_key = "ours: IMU+camera+gyro"
    print(f"duration={args.duration}s seeds={args.seeds}; mean ± std over seeds\n")
    for profile in args.profiles.split(","):
        table = {}
        for seed in range(args.seeds):
            for name, e in run(profile, args.duration, seed).items():
                table.setdefault(name, []).append(e)
        table = {k: np.array(v) for k, v in table.items()}
        print(f"### profile {profile}\n")
        print("| method | attitude RMS (deg) | ω RMS (deg/s) | α RMS (deg/s²) |")
        print("|---|---|---|---|")
        for k, v in table.items():
            print(f"| {k} | " + " | ".join(fmt(v[:, c]) for c in range(3)) + " |")
        print(f"\nratio baseline / {ours_key} per seed, mean ± std (> 1: ours better)\n")
        print("| baseline | attitude | ω | α |")
        print("|---|---|---|---|")
        ours = table[ours_key]
        for k, v in table.items():
            if k.startswith("ours"):
                continue
            print(f"| {k} | " + " | ".join(fmt(v[:, c] / ours[:, c]) for c in range(3)) + " |")
        print()


if __name__ == "__main__":
    main()
