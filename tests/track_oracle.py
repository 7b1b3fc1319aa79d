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


# --------------------------------------------------------------------------------------
# dense oracle of the linearised objective


def _rot(q):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q)


def _jr(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3) from its series Σ (−φ^)ⁿ/(n+1)! (independent of the closed form)."""
    h = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    out, term = np.eye(3), np.eye(3)
    for n in range(1, 30):
        term = term @ (-h) / (n + 1)
        out = out + term
    return out


def dense_system(problem, state, weight):
    """Whitened Jacobian J (rows, cols) and residual r0 of the linearised track objective.

    Built factor by factor, one literal row block per factor, with scipy rotations: the
    minimiser of |r0 + J dz|² is the Gauss–Newton step, (JᵀJ)⁻¹ its covariance.
    State layout per node: [x (3), b (3), δ_d (3) per drifting source].
    """
    from scipy.spatial.transform import Rotation

    tau, gy, o = problem.tau, problem.gyro, problem.orient
    K, n = tau.size, problem.n
    dt = np.diff(tau)
    rows, res = [], []

    def block(k_cols):
        return np.zeros((3, K * n)), k_cols

    bias_int = 0.5 * (state.bias[:-1] + state.bias[1:])
    # preintegration per interval, literally: product of held-rate rotations
    dR, starts = [], {}
    for k in range(K - 1):
        seg = np.flatnonzero(gy.interval == k)
        acc = Rotation.identity()
        for s in seg:
            starts[s] = acc
            acc = acc * Rotation.from_rotvec((gy.rate[s] - bias_int[k]) * gy.length[s])
        dR.append(acc)
        # noise: held sample of hold h, segment l: σ² Σ l·h (GyroModel); use problem's value
    R = _rot(state.quat)
    for k in range(K - 1):
        r = (dR[k].inv() * R[k].inv() * R[k + 1]).as_rotvec()
        m = R[k + 1].as_matrix().T
        jb = -dt[k] * _jr(dR[k].as_rotvec())
        j = np.zeros((3, K * n))
        j[:, k * n : k * n + 3] = -m
        j[:, (k + 1) * n : (k + 1) * n + 3] = m
        j[:, k * n + 3 : k * n + 6] = -0.5 * jb
        j[:, (k + 1) * n + 3 : (k + 1) * n + 6] = -0.5 * jb
        wgt = 1 / math.sqrt(gy.noise_var[k])
        rows.append(j * wgt)
        res.append(r * wgt)
    gm = problem.gyro_model
    for k in range(K - 1):
        j = np.zeros((3, K * n))
        j[:, k * n + 3 : k * n + 6] = -np.eye(3)
        j[:, (k + 1) * n + 3 : (k + 1) * n + 6] = np.eye(3)
        wgt = 1 / (gm.bias_random_walk * math.sqrt(dt[k]))
        rows.append(j * wgt)
        res.append((state.bias[k + 1] - state.bias[k]) * wgt)
    for d, s in enumerate(problem.drifting):
        model = problem.sources[s].drift
        for k in range(K - 1):
            a = math.exp(-dt[k] / model.tilt_time_constant_s)
            for ax in range(3):
                c = 1.0 if ax == 2 else a
                sd = (
                    math.sqrt(model.heading_psd * dt[k])
                    if ax == 2
                    else model.tilt_sigma * math.sqrt(1 - a * a)
                )
                j = np.zeros((1, K * n))
                j[0, k * n + 6 + 3 * d + ax] = -c / sd
                j[0, (k + 1) * n + 6 + 3 * d + ax] = 1 / sd
                rows.append(j)
                res.append(np.array([state.offset[d, k + 1, ax] - c * state.offset[d, k, ax]]) / sd)
        for ax in range(3):
            sd = model.heading_initial if ax == 2 else model.tilt_sigma
            j = np.zeros((1, K * n))
            j[0, 6 + 3 * d + ax] = 1 / sd
            rows.append(j)
            # the prior is on the whole offset: heading reference ψ_d plus δ_z
            total = state.offset[d, 0, ax] + (state.heading_ref[d] if ax == 2 else 0.0)
            res.append(np.array([total]) / sd)
    j = np.zeros((3, K * n))
    j[:, 3:6] = np.eye(3) / gm.bias_initial
    rows.append(j)
    res.append(state.bias[0] / gm.bias_initial)
    # orientation samples
    ref_all = []
    for i in range(o.quat.shape[0]):
        s, k, w = o.segment[i], o.interval[i], o.frac[i]
        r_k = (dR[k].inv() * R[k].inv() * R[k + 1]).as_rotvec()
        part = starts[s] * Rotation.from_rotvec((gy.rate[s] - bias_int[k]) * o.into[i])
        ref = R[k] * part * Rotation.from_rotvec(w * r_k)
        ref_all.append(ref.as_quat())
        src = o.source[i]
        j = np.zeros((3, K * n))
        j[:, k * n : k * n + 3] = -(1 - w) * np.eye(3)
        j[:, (k + 1) * n : (k + 1) * n + 3] = -w * np.eye(3)
        off = np.zeros(3)
        psi = 0.0
        if src in problem.drifting:
            d = problem.drifting.index(src)
            off = (1 - w) * state.offset[d, k] + w * state.offset[d, k + 1]
            psi = state.heading_ref[d]
            # the offset enters with Jacobian I (fusion.smoother._track._local_jacobian)
            j[:, k * n + 6 + 3 * d : k * n + 9 + 3 * d] = -(1 - w) * np.eye(3)
            j[:, (k + 1) * n + 6 + 3 * d : (k + 1) * n + 9 + 3 * d] = -w * np.eye(3)
        rz = Rotation.from_rotvec([0.0, 0.0, -psi])
        e = (Rotation.from_rotvec(-off) * rz * _rot(o.quat[i]) * ref.inv()).as_rotvec()
        wgt = math.sqrt(weight[i] / o.var[i])
        rows.append(j * wgt)
        res.append(e * wgt)
    return np.vstack(rows), np.concatenate(res), np.array(ref_all)
