"""Test helpers for `fusion.smoother._track`: a seeded drifting-sensor generator and a dense
oracle that assembles the linearised track objective as one literal least-squares problem.

The generator is deliberately simple and self-contained (replay.synth holds the product's
synthetic suites): a smooth truth from analytic body rates, a gyro with a random-walk bias,
an AHRS attitude with a heading offset (initial + drift + random walk) and a tilt error (a
Gauss–Markov part plus a turn-induced part through a first-order filter), and a camera in
view in multi-second segments with tag flips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusion._quat import qconj, qexp, qlog, qmul
from fusion.smoother._track_kernels import quat_chain

DEG = math.pi / 180.0


def body_rate(t: np.ndarray) -> np.ndarray:
    """Smooth body rates (M, 3) rad/s: turns (yaw up to ~0.5 rad/s), gentle roll/pitch."""
    t = np.asarray(t, dtype=float)
    return np.stack(
        [
            0.05 * np.sin(2 * np.pi * t / 3.1),
            0.04 * np.sin(2 * np.pi * t / 5.3 + 0.5),
            0.3 * np.sin(2 * np.pi * t / 20.0) + 0.2 * np.sin(2 * np.pi * t / 7.0 + 1.0),
        ],
        axis=-1,
    )


#: Fine integration step of the truth (s); the attitude at any time is a partial step from
#: the fine grid with the midpoint rate (error O(step³·α), ~1e-12 rad).
TRUTH_STEP = 1e-3


@dataclass
class Truth:
    duration: float
    q0: np.ndarray

    def __post_init__(self) -> None:
        n = math.ceil(self.duration / TRUTH_STEP) + 2
        self.grid = TRUTH_STEP * np.arange(n)
        inc = qexp(body_rate(self.grid[:-1] + TRUTH_STEP / 2) * TRUTH_STEP)
        reset = np.full(n - 1, -1)
        reset[0] = 0
        _, after = quat_chain(self.q0[None, :], inc, reset)
        q = np.concatenate([self.q0[None, :], after])
        self.q = q / np.linalg.norm(q, axis=1, keepdims=True)

    def attitude(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        i = np.clip((t / TRUTH_STEP).astype(int), 0, self.grid.size - 2)
        h = t - self.grid[i]
        return qmul(self.q[i], qexp(body_rate(self.grid[i] + h / 2) * h[:, None]))


def _visibility(rng, duration, mean_on, mean_off):
    """Alternating in-view / out-of-view segments with exponential lengths, (J, 2) in view."""
    out, t, on = [], 0.0, True
    while t < duration:
        d = rng.exponential(mean_on if on else mean_off)
        if on:
            out.append([t, min(t + d, duration)])
        t += d
        on = not on
    return np.array(out)


@dataclass
class Drive:
    truth: Truth
    gyro_times: np.ndarray
    gyro_rates: np.ndarray
    bias_true: np.ndarray  # (G, 3) at gyro_times
    imu_times: np.ndarray
    imu_quats: np.ndarray
    imu_offset: np.ndarray  # (Ni, 3) true world-frame offset δ
    cam_times: np.ndarray
    cam_quats: np.ndarray
    cam_flip: np.ndarray  # (Nc,) bool
    visible: np.ndarray  # (J, 2)

    def merged(self, camera: bool = True, imu: bool = True):
        """(times, quats, source) with source 0 = camera, 1 = imu, merged in time order."""
        parts = []
        if camera:
            parts.append((self.cam_times, self.cam_quats, np.zeros(self.cam_times.size, int)))
        if imu:
            parts.append((self.imu_times, self.imu_quats, np.ones(self.imu_times.size, int)))
        t = np.concatenate([p[0] for p in parts])
        q = np.concatenate([p[1] for p in parts])
        s = np.concatenate([p[2] for p in parts])
        order = np.argsort(t, kind="stable")
        return t[order], q[order], s[order]

    def in_view(self, t: np.ndarray, within: float = 0.1) -> np.ndarray:
        """Times (M,) within `within` s of a camera sample."""
        t = np.asarray(t)
        j = np.clip(np.searchsorted(self.cam_times, t), 1, self.cam_times.size - 1)
        near = np.minimum(np.abs(self.cam_times[j - 1] - t), np.abs(self.cam_times[j] - t))
        return near <= within


def make_drive(
    seed: int,
    duration: float = 60.0,
    gyro_rate: float = 200.0,
    imu_rate: float = 200.0,
    cam_rate: float = 30.0,
    gyro_noise: float = 0.01,
    bias_walk: float = 2e-4,
    bias0: tuple[float, float, float] = (0.01, -0.008, 0.015),
    imu_sigma: float = 0.1 * DEG,
    heading0_deg: float = 4.0,
    heading_drift_deg_per_min: float = 0.5,
    heading_walk_deg_per_sqrt_min: float = 0.3,
    tilt_sigma_deg: float = 1.0,
    tilt_tau: float = 3.0,
    turn_tilt_deg_per_rad_s: float = 3.0,
    cam_sigma: float = 1.0 * DEG,
    visible_on: float = 4.0,
    visible_off: float = 2.7,
    flip_fraction: float = 0.02,
    gap: tuple[float, float] | None = None,
) -> Drive:
    """One seeded drive; `gap` removes every orientation sample (camera and IMU) inside it."""
    rng = np.random.default_rng(seed)
    truth = Truth(duration, qexp(rng.normal(0, 0.3, 3)))
    # gyro: sample j is the true rate at the middle of its hold (forward zero-order hold)
    h = 1.0 / gyro_rate
    tg = np.arange(0.0, duration + 0.5 * h, h)
    walk = np.cumsum(rng.normal(0, bias_walk * math.sqrt(h), (tg.size, 3)), axis=0)
    bias = np.asarray(bias0) + walk
    wg = body_rate(tg + h / 2) + bias + rng.normal(0, gyro_noise, (tg.size, 3))
    # IMU attitude with the world-frame offset δ: heading = initial + drift + random walk,
    # tilt = Gauss–Markov + turn-induced roll (lateral acceleration ∝ yaw rate, filtered)
    ti = np.arange(0.0, duration, 1.0 / imu_rate) + 0.3 / imu_rate
    dt = 1.0 / imu_rate
    heading = (
        heading0_deg * DEG
        + heading_drift_deg_per_min * DEG * ti / 60.0
        + np.cumsum(
            rng.normal(0, heading_walk_deg_per_sqrt_min * DEG * math.sqrt(dt / 60), ti.size)
        )
    )
    a = math.exp(-dt / tilt_tau)
    tilt = np.empty((ti.size, 2))
    tilt[0] = rng.normal(0, tilt_sigma_deg * DEG, 2)
    drive_w = rng.normal(0, tilt_sigma_deg * DEG * math.sqrt(1 - a * a), (ti.size, 2))
    turn = np.zeros(ti.size)
    yaw = body_rate(ti)[:, 2]
    for i in range(1, ti.size):  # test-data generator only: a few 10k samples
        tilt[i] = a * tilt[i - 1] + drive_w[i]
        turn[i] = a * turn[i - 1] + (1 - a) * turn_tilt_deg_per_rad_s * DEG * yaw[i]
    offset = np.column_stack([tilt[:, 0] + turn, tilt[:, 1], heading])
    qi = qmul(qexp(offset), qmul(truth.attitude(ti), qexp(rng.normal(0, imu_sigma, (ti.size, 3)))))
    # camera
    tc = np.arange(0.0, duration, 1.0 / cam_rate) + 0.7 / cam_rate
    visible = _visibility(rng, duration, visible_on, visible_off)
    inview = ((tc[:, None] >= visible[:, 0]) & (tc[:, None] <= visible[:, 1])).any(1)
    tc = tc[inview]
    qc = qmul(truth.attitude(tc), qexp(rng.normal(0, cam_sigma, (tc.size, 3))))
    flip = rng.random(tc.size) < flip_fraction
    axis = rng.normal(size=(flip.sum(), 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(10, 40, flip.sum()) * DEG
    qc[flip] = qmul(qexp(axis * angle[:, None]), qc[flip])
    if gap is not None:
        keep_i = (ti < gap[0]) | (ti > gap[1])
        keep_c = (tc < gap[0]) | (tc > gap[1])
        ti, qi, offset = ti[keep_i], qi[keep_i], offset[keep_i]
        tc, qc, flip = tc[keep_c], qc[keep_c], flip[keep_c]
    return Drive(truth, tg, wg, bias, ti, qi, offset, tc, qc, flip, visible)


def attitude_error(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """World-frame error vectors log(R_true R̂ᵀ), (M, 3)."""
    return qlog(qmul(q_true, qconj(q_est)))
