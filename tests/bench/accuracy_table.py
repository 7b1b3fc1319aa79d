"""Accuracy of fusion.AttitudeSmoother vs truth-tuned baselines on seeded synthetic drives.

Run: python tests/bench/accuracy_table.py [--duration 60] [--seeds 3] [--first-seed 0]
     [--profiles city,highway,aggressive,city:drifting_mild,city:drifting_severe,...]

``--first-seed 10`` runs held-out seeds (10, 11, …): defaults are chosen on other seeds than
the table's, and this checks them there.

A profile is ``DRIVE[:SUITE]``: a `replay.synth.make_drive` profile and a `replay.synth.SUITES`
sensor suite (default ``standard``: IMU 200 Hz σ 0.2°, gyro 200 Hz σ 0.01 rad/s + 0.005 rad/s
bias, camera 30 Hz σ 1° with 2 % flips; the ``drifting_*`` suites add a drifting AHRS attitude
(white σ 0.1°), a random-walk gyro bias and a camera in view 60 % of the time). Errors are RMS
over a 100 Hz grid (first/last second excluded) against the analytic truth; attitude is the
rotation angle, ω and α the norm of the body-frame vector error.

Fairness rules (the table is meant to be unflattering to us):

* every baseline is tuned against truth, separately per column and per seed, on grids wide
  enough that the optimum is interior; the chosen setting is printed per row, and any optimum
  on a grid edge is flagged (EDGE) and listed at the end;
* ours uses the suite's datasheet settings only (`SensorSuite.smoother_settings`: white σ's,
  the AHRS heading drift, the gyro bias walk, the speed σ) and defaults — no truth tuning.

Baselines: scipy `RotationSpline` / `Slerp` through the IMU; a smoothing spline on the
unwrapped IMU rotation vectors (λ tuned); Savitzky–Golay on the gyro for ω and α (order and
window tuned); and a GTSAM factor-graph smoother (tests/bench/gtsam_baseline.py: gyro
preintegration with random-walk bias keys, Huber camera priors, the IMU as a prior with its σ
and the bias random walk tuned, ω and α from a tuned smoothing spline of the bias-corrected
gyro, and from Savitzky–Golay (order and window tuned) on that gyro: the strongest rate
baselines). The script ends with the runtime of GTSAM (build + one solve) against ours on one drive,
side by side in this process.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import make_smoothing_spline
from scipy.signal import lfilter, savgol_filter
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

from fusion import AttitudeSmoother
from replay.synth import SUITES, make_drive

sys.path.insert(1, str(Path(__file__).parent))  # after the repo root: gtsam_baseline beside us

DEG = 180 / np.pi
COLUMNS = ("attitude", "ω", "α")
DEFAULT_PROFILES = (
    "city,highway,aggressive,city:drifting_mild,city:drifting_severe,aggressive:drifting_severe"
)
#: λ of the smoothing splines (rotation vectors; gyro rates), log-spaced; searched locally
#: from `LAMBDA_START` (the errors are unimodal in log λ), so the wide range costs nothing.
LAMBDAS = 10.0 ** np.arange(-12.0, 2.01, 0.5)
LAMBDA_START = 1e-4
#: Savitzky–Golay polynomial orders and windows (samples, odd; up to 2.5 s at 200 Hz).
SG_ORDERS = tuple(range(0, 10))
SG_WINDOWS = np.unique(np.round(np.geomspace(3, 501, 36) / 2).astype(int) * 2 + 1)
#: GTSAM grids: IMU σ (deg), bias random walk (rad/s/√s) and, for the offset-state variant,
#: the IMU offset random walk (rad/√s). Some ends are limits, not truncations, and are not
#: flagged: σ_imu = ∞ leaves the IMU out; σ_b = 1e-9 is a constant bias (≈ 1e-8 rad/s of
#: wander in a minute); σ_off = 1e-8 is a constant offset (≈ 1e-7 rad in a minute) and
#: σ_off = 0.3 rad/√s a free one (17° per 1 s key: the IMU then only adds its white noise).
GTSAM_IMU_SIGMAS_DEG = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, np.inf)
GTSAM_BIAS_RW = (1e-9, 1e-7, 1e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1)
GTSAM_OFFSET_RW = (1e-8, 1e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1, 3e-1)
#: With a wheel speed (the drifting suites): the AHRS's Euler roll and pitch corrected by the
#: levelling mechanism the suites simulate, ``(δφ, δθ) = F_τ[k (atan(v ψ'/g), −atan(v'/g))]``
#: (`delevelled_imu`), before the graph: its gain k (0: no correction; 1: pure accelerometer
#: levelling, the physical limit) and filter τ (s) tuned against truth with the graph's σ's.
GTSAM_LEVELLING_GAINS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)
#: τ = 0 (the correction without lag) is a limit, a closed end like k's; the grid once
#: stopped at 0.3 s, which aggressive:drifting_severe seed 1's ω and α columns chose (EDGE).
GTSAM_LEVELLING_TAUS = (0.0, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 10.0, 15.0, 25.0)
#: The wheel-speed derivative v' for that correction: Savitzky–Golay, order 2, over this
#: many seconds (50 Hz speed, 0.05 m/s noise: v' to ~0.02 m/s², 0.1° of pitch at k = 0.5).
SPEED_DERIVATIVE_WINDOW = 0.5
#: Grid ends that are limits (dimension, index): see above.
GTSAM_CLOSED_ENDS = {
    (0, len(GTSAM_IMU_SIGMAS_DEG) - 1),
    (1, 0),
    (2, 0),
    (2, len(GTSAM_OFFSET_RW) - 1),
    (3, 0),
    (3, len(GTSAM_LEVELLING_GAINS) - 1),
    (4, 0),
}
G = 9.80665
#: Marks the baseline rows that use the wheel speed: only our with-speed row is compared with
#: them.
SPEED_TAG = "+ wheel speed"


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=1))))


def att_err(att: Rotation, tr) -> float:
    return float(np.sqrt(np.mean((tr.rotations.inv() * att).magnitude() ** 2))) * DEG


def vec_err(v: np.ndarray, ref: np.ndarray) -> float:
    return rms(v - ref) * DEG


class Tuned:
    """Best value of one column over a grid, with the setting and whether it is on the edge."""

    def __init__(self) -> None:
        self.value, self.setting, self.edge = np.inf, "", False

    def offer(self, value: float, setting: str, edge: bool) -> None:
        if value < self.value:
            self.value, self.setting, self.edge = value, setting, edge

    def dump(self) -> list:
        return [None if not np.isfinite(self.value) else self.value, self.setting, self.edge]

    @classmethod
    def load(cls, data: list) -> Tuned:
        out = cls()
        out.value = np.inf if data[0] is None else float(data[0])
        out.setting, out.edge = data[1], bool(data[2])
        return out


def _edge(i: int, n: int) -> bool:
    return i == 0 or i == n - 1


def local_search(evaluate, n: int, start: int, n_columns: int) -> None:
    """Walk a 1-D grid from `start` towards lower error, per column, until it rises.

    `evaluate(i)` returns the column errors at grid point i (memoised here). Assumes each
    column is unimodal on the grid (true of smoothing parameters); the edge check still
    reports a walk that reached the end.
    """
    cache: dict[int, tuple] = {}

    def err(i: int) -> tuple:
        if i not in cache:
            cache[i] = evaluate(i)
        return cache[i]

    for c in range(n_columns):
        i = start
        while True:
            nbrs = [j for j in (i - 1, i + 1) if 0 <= j < n]
            j = min(nbrs, key=lambda k: err(k)[c])
            if err(j)[c] >= err(i)[c]:
                break
            i = j


# --------------------------------------------------------------------------- baselines


def _unwrap_rotvec(rot: Rotation) -> np.ndarray:
    """Rotation vectors made continuous: each φ or its alternative φ − 2π φ/|φ|, whichever is
    nearer the previous one (sequential; fine in a benchmark)."""
    rv = rot.as_rotvec()
    for i in range(1, rv.shape[0]):
        n = np.linalg.norm(rv[i])
        if n > 0:
            alt = rv[i] * (1 - 2 * np.pi / n)
            if np.linalg.norm(alt - rv[i - 1]) < np.linalg.norm(rv[i] - rv[i - 1]):
                rv[i] = alt
    return rv


def imu_baselines(imu, grid, tr) -> dict[str, list[Tuned]]:
    rows = {}
    rs = RotationSpline(imu.times, imu.rotations)
    cols = [Tuned() for _ in COLUMNS]
    errs = (
        att_err(rs(grid), tr),
        vec_err(rs(grid, 1), tr.angular_velocity),
        vec_err(rs(grid, 2), tr.angular_acceleration),
    )
    for c, v in zip(cols, errs, strict=True):
        c.offer(v, "—", False)
    rows["RotationSpline(IMU)"] = cols
    cols = [Tuned() for _ in COLUMNS]
    cols[0].offer(att_err(Slerp(imu.times, imu.rotations)(grid), tr), "—", False)
    rows["Slerp(IMU)"] = cols

    t, rv = imu.times, _unwrap_rotvec(imu.rotations)
    cols = [Tuned() for _ in COLUMNS]
    h = 1e-4  # ω, α of the rotvec curve by differences of the attitude (exact enough here)

    def evaluate(i: int) -> tuple:
        lam = LAMBDAS[i]
        sp = [make_smoothing_spline(t, rv[:, k], lam=lam) for k in range(3)]
        att, ap, am = (
            Rotation.from_rotvec(np.column_stack([s(grid + d) for s in sp])) for d in (0, h, -h)
        )
        w = (am.inv() * ap).as_rotvec() / (2 * h)
        a = ((att.inv() * ap).as_rotvec() - (am.inv() * att).as_rotvec()) / h**2
        setting = f"λ={lam:.1e}"
        edge = _edge(i, LAMBDAS.size)
        errs = (
            att_err(att, tr),
            vec_err(w, tr.angular_velocity),
            vec_err(a, tr.angular_acceleration),
        )
        for col, e in zip(cols, errs, strict=True):
            col.offer(e, setting, edge)
        return errs

    local_search(evaluate, LAMBDAS.size, int(np.argmin(np.abs(LAMBDAS - 1e-3))), 3)
    rows["smoothing spline on IMU rotvec (λ tuned)"] = cols
    return rows


def savgol_baseline(times, rates, grid, tr) -> list[Tuned]:
    """Savitzky–Golay on gyro rates (G, 3) for ω and α, order and window tuned on truth."""
    dt = float(np.median(np.diff(times)))
    sg = [Tuned() for _ in COLUMNS]
    for io, order in enumerate(SG_ORDERS):
        for iw, win in enumerate(SG_WINDOWS):
            if win <= order + 1:
                continue
            edge = _edge(io, len(SG_ORDERS)) or _edge(iw, SG_WINDOWS.size)
            setting = f"order {order}, window {win} ({win * dt:.2f} s)"
            for col, deriv, ref in ((1, 0, tr.angular_velocity), (2, 1, tr.angular_acceleration)):
                if deriv > order:
                    continue
                d = savgol_filter(rates, win, order, deriv=deriv, delta=dt, axis=0)
                v = np.column_stack([np.interp(grid, times, d[:, k]) for k in range(3)])
                # Order 0 cannot differentiate: its edge in the α column is order 1.
                sg[col].offer(vec_err(v, ref), setting, edge and not (col == 2 and io == 1))
    return sg


def gyro_baselines(gyro, grid, tr) -> dict[str, list[Tuned]]:
    raw = [Tuned() for _ in COLUMNS]
    w = np.column_stack([np.interp(grid, gyro.times, gyro.rates[:, k]) for k in range(3)])
    raw[1].offer(vec_err(w, tr.angular_velocity), "—", False)
    sg = savgol_baseline(gyro.times, gyro.rates, grid, tr)
    return {"raw gyro": raw, "Savitzky–Golay gyro (order, window tuned)": sg}


def delevelled_imu(imu, gyro, speed, gain: float, tau: float):
    """The AHRS attitude with the levelling mechanism's Euler roll/pitch error removed, from
    the wheel speed v (its derivative by Savitzky–Golay, `SPEED_DERIVATIVE_WINDOW`) and the
    gyro's z rate as ψ', through the first-order filter of time constant `tau` (started in
    steady state): the correction an expert would apply given k and τ."""
    from fusion import OrientationSamples

    if gain == 0.0:
        return imu
    t = imu.times
    ds = float(np.median(np.diff(speed.times)))
    win = max(5, round(SPEED_DERIVATIVE_WINDOW / ds) // 2 * 2 + 1)
    dv = savgol_filter(speed.speed, win, 2, deriv=1, delta=ds)
    v = np.interp(t, speed.times, speed.speed)
    a_lon = np.interp(t, speed.times, dv)
    yaw_rate = np.interp(t, gyro.times, gyro.rates[:, 2])
    u = gain * np.column_stack([np.arctan(v * yaw_rate / G), -np.arctan(a_lon / G)])
    a = float(np.exp(-np.median(np.diff(t)) / tau)) if tau > 0 else 0.0  # τ = 0: e = u
    e = lfilter([1.0 - a], [1.0, -a], u, axis=0, zi=a * u[:1])[0]
    eul = imu.rotations.as_euler("ZYX")  # ψ, θ, φ
    eul[:, 1] -= e[:, 1]
    eul[:, 2] -= e[:, 0]
    return OrientationSamples(t, Rotation.from_euler("ZYX", eul), imu.source)


def levelled_graphs(graph, imu, gyro, speed):
    """``graph_for(i_k, i_τ)``: `graph` with its IMU priors from `delevelled_imu` at the
    grid's k and τ (the gyro factors shared; the last one kept)."""
    import copy

    last: dict = {}

    def graph_for(ik: int, it: int):
        key = (ik, it)
        if key not in last:
            corrected = delevelled_imu(
                imu, gyro, speed, GTSAM_LEVELLING_GAINS[ik], GTSAM_LEVELLING_TAUS[it]
            )
            g = copy.copy(graph)
            g.imu = corrected
            g.priors = {**graph.priors, "imu": graph._attach(corrected)}
            last.clear()
            last[key] = g
        return last[key]

    return graph_for


def gtsam_baseline(
    graph, grid, tr, camera_sigma, offsets: bool, graph_for=None
) -> tuple[list[Tuned], dict]:
    """Coordinate descent over the graph's σ's on the attitude error (1-D scans, alternated
    until the point stops moving), then ω and α from a smoothing spline of the bias-corrected
    gyro (λ searched) for the 2 visited solutions with the best raw ω; best per column. With
    `graph_for` (`levelled_graphs`) the levelling correction's k and τ are two more
    dimensions of the descent (offset states on)."""
    levelling = graph_for is not None
    offsets = offsets or levelling
    sizes = [len(GTSAM_IMU_SIGMAS_DEG), len(GTSAM_BIAS_RW)] + (
        [len(GTSAM_OFFSET_RW)] if offsets else []
    )
    if levelling:
        sizes += [len(GTSAM_LEVELLING_GAINS), len(GTSAM_LEVELLING_TAUS)]
    names = ["σ_imu", "σ_b", "σ_off", "k", "τ"]
    solved: dict[tuple[int, ...], tuple[float, object]] = {}

    def solve(idx: tuple[int, ...]) -> float:
        if idx not in solved:
            g = graph_for(idx[3], idx[4]) if levelling else graph
            sol = g.solve(
                GTSAM_IMU_SIGMAS_DEG[idx[0]] / DEG,
                GTSAM_BIAS_RW[idx[1]],
                camera_sigma=camera_sigma,
                imu_offset_random_walk=GTSAM_OFFSET_RW[idx[2]] if offsets else None,
            )
            solved[idx] = (att_err(sol.attitude(grid), tr), sol)
        return solved[idx][0]

    point = (GTSAM_IMU_SIGMAS_DEG.index(0.5 if offsets else 5.0), GTSAM_BIAS_RW.index(1e-4))
    order = [0, 1]
    if offsets:  # scan the offset first: with a wrong offset model the IMU only hurts
        point, order = (*point, GTSAM_OFFSET_RW.index(1e-2)), [2, 0, 1]
    if levelling:  # the correction first: it decides how much the IMU can be trusted
        point = (*point, GTSAM_LEVELLING_GAINS.index(0.2), GTSAM_LEVELLING_TAUS.index(3.0))
        order = [3, 4, 2, 0, 1]
    for rnd in range(5):
        old = point
        for d in order:

            def at(k: int, d: int = d, p: tuple = point) -> tuple[int, ...]:
                return (*p[:d], k, *p[d + 1 :])

            if rnd == 0:  # a full scan first, then walks to a neighbour while it improves
                best = min(range(sizes[d]), key=lambda k, at=at: solve(at(k)))
            else:
                best = point[d]
                while True:
                    nbrs = [k for k in (best - 1, best + 1) if 0 <= k < sizes[d]]
                    k = min(nbrs, key=lambda k, at=at: solve(at(k)))
                    if solve(at(k)) >= solve(at(best)):
                        break
                    best = k
            point = at(best)
        if point == old:
            break

    def describe(idx: tuple[int, ...]) -> tuple[str, bool]:
        parts, edge = [], False
        for d, k in enumerate(idx):
            v = (
                GTSAM_IMU_SIGMAS_DEG, GTSAM_BIAS_RW, GTSAM_OFFSET_RW, GTSAM_LEVELLING_GAINS,
                GTSAM_LEVELLING_TAUS,
            )[d][k]  # fmt: skip
            if d == 0:
                parts.append("σ_imu=∞ (IMU left out)" if np.isinf(v) else f"σ_imu={v:g}°")
            elif d >= 3:
                parts.append(f"{names[d]}={v:g}" + (" s" if d == 4 else ""))
            else:
                parts.append(f"{names[d]}={v:.0e}")
            edge |= (k == 0 or k == sizes[d] - 1) and (d, k) not in GTSAM_CLOSED_ENDS
        return ", ".join(parts), edge

    cols = [Tuned() for _ in COLUMNS]
    for idx, (a_err, _) in solved.items():
        cols[0].offer(a_err, *describe(idx))
    raw_w = {k: vec_err(sol.rates(grid)[0], tr.angular_velocity) for k, (_, sol) in solved.items()}
    for idx in sorted(raw_w, key=raw_w.get)[:2]:
        text, edge = describe(idx)
        cols[1].offer(raw_w[idx], text + ", raw gyro − b", edge)
        sol = solved[idx][1]

        def evaluate(i: int, sol=sol, text=text, edge=edge) -> tuple:
            w, a = sol.rates(grid, lam=LAMBDAS[i])
            e = edge or _edge(i, LAMBDAS.size)
            errs = (vec_err(w, tr.angular_velocity), vec_err(a, tr.angular_acceleration))
            cols[1].offer(errs[0], f"{text}, λ={LAMBDAS[i]:.0e}", e)
            cols[2].offer(errs[1], f"{text}, λ={LAMBDAS[i]:.0e}", e)
            return errs

        lam0 = int(np.argmin(np.abs(LAMBDAS - LAMBDA_START)))
        local_search(evaluate, LAMBDAS.size, lam0, 2)
    best = min(solved, key=lambda k: solved[k][0])
    # The strongest rate baseline: Savitzky–Golay (order, window tuned) on the gyro with the
    # bias of the solution whose raw ω is best removed.
    first = min(raw_w, key=raw_w.get)
    sol = solved[first][1]
    sg = savgol_baseline(sol.gyro.times, sol.corrected_rates(), grid, tr)
    text, edge = describe(first)
    for c in sg[1:]:
        c.setting, c.edge = f"{text}, {c.setting}", c.edge or edge
    return cols, {"setting": describe(best)[0], "n_solves": len(solved), "best": best, "savgol": sg}


# --------------------------------------------------------------------------- ours


def datasheet(suite) -> dict:
    """The settings a user reads off the suite's datasheets (no truth):
    `replay.synth.SensorSuite.smoother_settings`."""
    return suite.smoother_settings()


def ours(rec, suite, grid, tr) -> tuple[dict[str, list[Tuned]], AttitudeSmoother]:
    imu, cam, gyro = rec.samples["imu"], rec.samples["camera"], rec.samples["gyro"]
    smoother = AttitudeSmoother(**datasheet(suite))
    # The track level's contribution: the same fit with the blocks alone (an ablation row,
    # not a baseline).
    blocks_alone = AttitudeSmoother(**datasheet(suite), track_level=False)
    # The rate refinement's contribution: the blocks' ω and α (another ablation row).
    blocks_rates = AttitudeSmoother(**datasheet(suite), rate_refinement=False)
    rows = {}
    runs = {
        OURS: ([imu, cam], gyro, smoother, None),
        "ours: IMU+gyro (camera left out)": ([imu], gyro, smoother, None),
        "ours, blocks alone (track_level=False)": ([imu, cam], gyro, blocks_alone, None),
        "ours, blocks' ω and α (rate_refinement=False)": ([imu, cam], gyro, blocks_rates, None),
    }
    speed = rec.samples.get("speed")
    if speed is not None:  # the suite has a wheel-speed sensor: the same fit with it too
        runs = {OURS_SPEED: ([imu, cam], gyro, smoother, speed), **runs}
    for name, (o, g, sm, sp) in runs.items():
        res = sm.fit(o, g, speed=sp)
        cols = [Tuned() for _ in COLUMNS]
        angle = (tr.rotations.inv() * res.attitude(grid)).magnitude()
        errs = (
            angle[:, None],
            res.angular_velocity(grid) - tr.angular_velocity,
            res.angular_acceleration(grid) - tr.angular_acceleration,
        )
        for col, e in zip(cols, errs, strict=True):
            bad = ~np.isfinite(e).all(axis=1)
            # A NaN estimate is not an error of 0: report the RMS over the finite part and
            # say how much of the grid it leaves out (none is expected inside one track).
            note = f"NaN on {bad.mean():.1%} of the grid" if bad.any() else "defaults"
            col.offer(rms(e[~bad]) * DEG, note, False)
        rows[name] = cols
    return rows, smoother


OURS = "ours: IMU+camera+gyro (datasheet settings)"
#: Our row with the suite's wheel speed as well (drifting suites): the baselines have no
#: speed input, so its ratio is stated apart from `OURS`'s.
OURS_SPEED = "ours: IMU+camera+gyro + wheel speed (datasheet settings)"
#: The rows whose ratio to the best tuned baseline the table states.
OURS_ROWS = (OURS, OURS_SPEED)


def run(profile: str, duration: float, seed: int, cache: dict | None) -> dict[str, list[Tuned]]:
    """Every row on one seeded drive; baselines come from `cache` when it has them (they do
    not depend on our code, so a rerun after a smoother change only recomputes ours)."""
    drive_name, _, suite_name = profile.partition(":")
    suite = SUITES[suite_name or "standard"]()
    drive = make_drive(duration, seed=seed, profile=drive_name)
    rec = suite.sample(drive, seed=100 + seed)
    grid = np.arange(1.0, duration - 1.0, 0.01)
    tr = drive.evaluate(grid)
    imu, gyro = rec.samples["imu"], rec.samples["gyro"]
    t0 = time.perf_counter()
    rows, _ = ours(rec, suite, grid, tr)
    t1 = time.perf_counter()
    key = f"{profile}|{duration:g}|{seed}"
    if cache is not None and key in cache:
        rows.update({name: [Tuned.load(c) for c in cols] for name, cols in cache[key].items()})
        if rec.samples.get("speed") is not None and not any(SPEED_TAG in k for k in cache[key]):
            # a cache from before the speed baseline: add it (the rest does not change)
            graph, cam_sigma = gtsam_graph(rec, suite)
            extra = gtsam_speed_rows(graph, rec, grid, tr, cam_sigma)
            rows.update(extra)
            cache[key].update({n: [c.dump() for c in cols] for n, cols in extra.items()})
        log(f"  {profile} seed {seed}: ours {t1 - t0:.1f} s, baselines from the cache")
        return rows
    rows.update(imu_baselines(imu, grid, tr))
    rows.update(gyro_baselines(gyro, grid, tr))
    t2 = time.perf_counter()
    graph, cam_sigma = gtsam_graph(rec, suite)
    n_solves = 0
    for name, offsets in (
        ("GTSAM factor graph, IMU prior (σ_imu, σ_b, λ tuned)", False),
        ("GTSAM factor graph, IMU with offset states (σ_imu, σ_b, σ_off, λ tuned)", True),
    ):
        rows[name], info = gtsam_baseline(graph, grid, tr, cam_sigma, offsets)
        n_solves += info["n_solves"]
        rows[name.replace("λ tuned", "Savitzky–Golay on its bias-corrected gyro")] = info["savgol"]
    if rec.samples.get("speed") is not None:
        rows.update(gtsam_speed_rows(graph, rec, grid, tr, cam_sigma))
    t3 = time.perf_counter()
    log(
        f"  {profile} seed {seed}: ours {t1 - t0:.1f} s, simple baselines {t2 - t1:.1f} s, "
        f"GTSAM {t3 - t2:.1f} s ({n_solves} solves)"
    )
    if cache is not None:
        cache[key] = {
            name: [c.dump() for c in cols]
            for name, cols in rows.items()
            if not name.startswith("ours")
        }
    return rows


def gtsam_graph(rec, suite):
    """The drive's GTSAM graph (IMU, gyro, camera; the gyro's datasheet σ) and the camera's
    datasheet σ its priors take."""
    from gtsam_baseline import GtsamAttitudeSmoother

    sheet = datasheet(suite)
    imu, cam, gyro = rec.samples["imu"], rec.samples["camera"], rec.samples["gyro"]
    graph = GtsamAttitudeSmoother(imu, gyro, cam, gyro_sigma=sheet["gyro_noise"])
    return graph, sheet["orientation_noise"]["camera"]


def gtsam_speed_rows(graph, rec, grid, tr, cam_sigma) -> dict[str, list[Tuned]]:
    """The GTSAM rows with the wheel speed: the IMU de-levelled (`delevelled_imu`), k and τ
    tuned with the σ's."""
    imu, gyro, speed = rec.samples["imu"], rec.samples["gyro"], rec.samples["speed"]
    name = (
        f"GTSAM factor graph {SPEED_TAG}: IMU de-levelled, offset states "
        "(σ_imu, σ_b, σ_off, k, τ, λ tuned)"
    )
    cols, info = gtsam_baseline(
        graph, grid, tr, cam_sigma, True, levelled_graphs(graph, imu, gyro, speed)
    )
    log(f"    GTSAM {SPEED_TAG}: {info['n_solves']} solves, best {info['setting']}")
    return {
        name: cols,
        name.replace("λ tuned", "Savitzky–Golay on its bias-corrected gyro"): info["savgol"],
    }


def fmt(values: np.ndarray) -> str:
    if not np.isfinite(values).all():
        return "—"
    return f"{np.mean(values):.4g} ± {np.std(values):.2g}"


def table(profile: str, results: list[dict[str, list[Tuned]]], edges: list[str]) -> None:
    names = list(results[0])
    print(f"### {profile}\n")
    print(
        "| method | attitude RMS (°) | ω RMS (°/s) | α RMS (°/s²) | chosen setting per seed "
        "(attitude / ω / α) |"
    )
    print("|---|---|---|---|---|")
    for name in names:
        vals = np.array([[r[name][c].value for c in range(3)] for r in results])
        settings = []
        for c, col in enumerate(COLUMNS):
            chosen = [r[name][c].setting for r in results]
            if not np.isfinite(vals[:, c]).all() or all(s in ("", "—") for s in chosen):
                continue
            flagged = [
                s + (" EDGE" if r[name][c].edge else "")
                for s, r in zip(chosen, results, strict=True)
            ]
            if any(r[name][c].edge for r in results):
                edges.append(f"{profile} / {name} / {col}: {'; '.join(flagged)}")
            if any(s != "defaults" for s in chosen):
                settings.append(f"{col}: " + "; ".join(flagged))
        cells = " | ".join(fmt(vals[:, c]) for c in range(3))
        print(f"| {name} | {cells} | {' — '.join(settings) or '—'} |")
    for ours_row in OURS_ROWS:
        if ours_row not in results[0]:
            continue
        ours_vals = np.array([[r[ours_row][c].value for c in range(3)] for r in results])
        print(
            f"\nbest tuned baseline / ours per seed, mean ± std (> 1: ours better; ours = "
            f"{ours_row})\n"
        )
        print("| column | best baseline | ratio |")
        print("|---|---|---|")
        for c, col in enumerate(COLUMNS):
            ratios, who = [], []
            for i, r in enumerate(results):
                base = {
                    k: v[c].value
                    for k, v in r.items()
                    if not k.startswith("ours") and (ours_row == OURS_SPEED or SPEED_TAG not in k)
                }
                k = min(base, key=base.get)
                ratios.append(base[k] / ours_vals[i, c])
                who.append(k)
            print(f"| {col} | {', '.join(sorted(set(who)))} | {fmt(np.array(ratios))} |")
    print()


def runtime_comparison(duration: float) -> None:
    """GTSAM (graph build + one LM solve at a typical tuned setting) vs ours, one drive."""
    from gtsam_baseline import GtsamAttitudeSmoother

    suite = SUITES["drifting_severe"]()
    drive = make_drive(duration, seed=0, profile="city")
    rec = suite.sample(drive, seed=100)
    imu, cam, gyro = rec.samples["imu"], rec.samples["camera"], rec.samples["gyro"]
    n = sum(len(s) for s in rec.samples.values())
    times = {"ours": [], "gtsam": []}
    for _ in range(3):  # min of 3 alternating runs: the machine is shared
        t0 = time.perf_counter()
        AttitudeSmoother(**datasheet(suite)).fit([imu, cam], gyro)
        t1 = time.perf_counter()
        graph = GtsamAttitudeSmoother(imu, gyro, cam)
        graph.solve(20.0 / DEG, 1e-4)
        t2 = time.perf_counter()
        times["ours"].append(t1 - t0)
        times["gtsam"].append(t2 - t1)
    ours_s, gtsam_s = min(times["ours"]), min(times["gtsam"])
    print(f"### runtime, one {duration:g} s city drive, drifting_severe suite ({n} samples)\n")
    print("| method | seconds (min of 3) | samples/s |")
    print("|---|---|---|")
    print(f"| ours (AttitudeSmoother.fit) | {ours_s:.3f} | {n / ours_s:.3g} |")
    print(f"| GTSAM (build + one LM solve) | {gtsam_s:.3f} | {n / gtsam_s:.3g} |")
    print(f"\nGTSAM / ours: {gtsam_s / ours_s:.2f}×\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per drive (60)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per profile (3)")
    ap.add_argument("--first-seed", type=int, default=0, help="first seed (0)")
    ap.add_argument("--profiles", default=DEFAULT_PROFILES, help="DRIVE[:SUITE],...")
    ap.add_argument("--no-runtime", action="store_true", help="skip the runtime comparison")
    ap.add_argument(
        "--baseline-cache",
        type=Path,
        help="JSON file of baseline results: reused when present, written after each drive",
    )
    args = ap.parse_args()
    cache = None
    if args.baseline_cache is not None:
        cache = json.loads(args.baseline_cache.read_text()) if args.baseline_cache.exists() else {}
    print(
        f"duration {args.duration:g} s, seeds {args.first_seed}–"
        f"{args.first_seed + args.seeds - 1}; mean ± std over seeds. "
        "Baselines are tuned against truth per column and per seed (chosen settings shown); "
        "ours uses the suite's datasheet settings and defaults, no truth tuning.\n"
    )
    edges: list[str] = []
    for profile in args.profiles.split(","):
        results = []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            log(f"{profile}: seed {seed}")
            results.append(run(profile, args.duration, seed, cache))
            if cache is not None:
                tmp = args.baseline_cache.with_suffix(".tmp")
                tmp.write_text(json.dumps(cache, ensure_ascii=False, indent=0))
                tmp.replace(args.baseline_cache)
        table(profile, results, edges)
    if edges:
        print("Optima on a grid edge (the grid should be widened):\n")
        for e in edges:
            print(f"- {e}")
        print()
    else:
        print("No baseline optimum on a grid edge.\n")
    if not args.no_runtime:
        runtime_comparison(args.duration)


if __name__ == "__main__":
    main()
