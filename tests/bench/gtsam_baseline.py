"""A GTSAM factor-graph attitude smoother: the strongest baseline of the accuracy table.

Bench-only (``pip install nearcubic[bench]``): `gtsam` is never a runtime dependency.

The graph
---------
* ``X(k)``, ``Rot3`` keys on a uniform grid (default the IMU rate), vehicle → world.
* ``B(j)``, gyro-bias keys (``Vector3``, rad/s) every `bias_interval` seconds, joined by a random
  walk: ``BetweenFactorVector(B(j), B(j+1), 0, σ_b √Δ)``, with a loose prior on ``B(0)``.
* Gyro: one ``AHRSFactor(X(k), X(k+1), B(j(k)))`` per key interval, preintegrating the gyro
  (linearly interpolated at the midpoints of ``n_sub`` sub-steps, the gyro rate over the key
  rate) with the white-noise density ``σ_g² / f_gyro`` (rad²/s).
* Orientation samples become priors on the nearest key, moved to the key time with the gyro:
  ``R_key ≈ R_s Exp(ω(t_s) (t_key − t_s))`` (|t_key − t_s| ≤ half a key step). The IMU
  attitude is a Gaussian ``PriorFactorRot3`` with σ `imu_sigma` (tuned against truth by the
  table), the camera a robust Huber prior with σ `camera_sigma` (its datasheet value).
* Optionally (``imu_offset_random_walk``) the IMU gets a drifting-source model: offset keys
  ``P(j)`` (``Rot3``, world frame, one per `bias_interval`) joined by a random walk
  ``BetweenFactorRot3(P(j), P(j+1), I, σ_p √Δ)``, and the IMU factors become
  ``BetweenFactorRot3(P(j), X(k), R_imu)``, i.e. ``R_imu ≈ P(j)⁻¹ X(k)`` (``Rz(δψ) R`` for a
  heading error); a loose prior fixes ``P(0)``'s gauge where no camera sees.
* Solved in one batch by Levenberg–Marquardt from the IMU attitude (Slerp) and zero bias.

Outputs: the attitude by Slerp between keys; ω as the bias-corrected gyro ``ω_g − b(t)``
(``b`` linear between bias-key centres), either as is (``lam=None``) or through a smoothing
spline (`scipy.interpolate.make_smoothing_spline`, λ tuned by the table) whose derivative is
α. A spline is needed for α in any case: differencing the raw gyro amplifies its noise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, P, X
from scipy.interpolate import make_smoothing_spline
from scipy.spatial.transform import Rotation, Slerp

from fusion import OrientationSamples, RateSamples

__all__ = ["GtsamAttitudeSmoother", "GtsamSolution"]

#: σ (rad/s) of the prior on the first bias key: a MEMS gyro bias is far below 0.1 rad/s, so
#: this only fixes the gauge of a graph whose bias is otherwise observed from the attitude.
BIAS_PRIOR_SIGMA = 0.1
#: σ (rad) of the prior on the first IMU offset key (gauge only, like `BIAS_PRIOR_SIGMA`).
OFFSET_PRIOR_SIGMA = 1.0
#: Huber threshold in σ units (the usual 95 %-efficiency constant).
HUBER_K = 1.345


@dataclass(frozen=True, eq=False)
class GtsamSolution:
    """Solved keys and what the table evaluates from them.

    Attributes
    ----------
    key_times : ndarray, shape (K,)
    rotations : Rotation, length K
        Attitude at the keys.
    bias_times : ndarray, shape (J,)
        Centres of the bias intervals.
    biases : ndarray, shape (J, 3)
        Gyro bias estimates (rad/s).
    gyro : RateSamples
        The gyro the solution was built from (for ω, α).
    seconds : float
        Wall time of graph assembly and solve.
    """

    key_times: np.ndarray
    rotations: Rotation
    bias_times: np.ndarray
    biases: np.ndarray
    gyro: RateSamples
    seconds: float

    def attitude(self, t: np.ndarray) -> Rotation:
        return Slerp(self.key_times, self.rotations)(t)

    def corrected_rates(self) -> np.ndarray:
        """Bias-corrected gyro at the gyro sample times (N, 3), rad/s."""
        g = self.gyro
        b = np.column_stack(
            [np.interp(g.times, self.bias_times, self.biases[:, i]) for i in range(3)]
        )
        return g.rates - b

    def rates(self, t: np.ndarray, lam: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(ω, α) at `t`: raw corrected gyro (α NaN) or a smoothing spline of parameter `lam`."""
        w = self.corrected_rates()
        if lam is None:
            om = np.column_stack([np.interp(t, self.gyro.times, w[:, i]) for i in range(3)])
            return om, np.full_like(om, np.nan)
        splines = [make_smoothing_spline(self.gyro.times, w[:, i], lam=lam) for i in range(3)]
        om = np.column_stack([s(t) for s in splines])
        al = np.column_stack([s.derivative()(t) for s in splines])
        return om, al


class GtsamAttitudeSmoother:
    """Factor graph of one recording; `solve` re-weights the priors and solves it.

    The gyro factors (the expensive part to build) are made once; each `solve` adds the
    orientation priors and bias random walk of its σ's.

    Parameters
    ----------
    imu : OrientationSamples
        The (possibly drifting) IMU attitude: Gaussian priors.
    gyro : RateSamples
        Body rates, rad/s.
    camera : OrientationSamples, optional
        Absolute attitude with outliers: Huber priors.
    gyro_sigma : float
        Per-sample white-noise σ of the gyro (rad/s), its datasheet value.
    key_rate : float, optional
        Key rate (Hz); default the IMU's median rate.
    bias_interval : float
        Seconds per bias key.
    """

    def __init__(
        self,
        imu: OrientationSamples,
        gyro: RateSamples,
        camera: OrientationSamples | None = None,
        *,
        gyro_sigma: float = 0.01,
        key_rate: float | None = None,
        bias_interval: float = 1.0,
    ) -> None:
        start = time.perf_counter()
        self.imu, self.gyro, self.camera = imu, gyro, camera
        if key_rate is None:
            key_rate = 1.0 / float(np.median(np.diff(imu.times)))
        dt = 1.0 / key_rate
        sources = [imu] + ([camera] if camera is not None and len(camera) else [])
        t0 = min(float(s.times[0]) for s in sources)
        t1 = max(float(s.times[-1]) for s in sources)
        # Keys inside [t0, t1]; a sample after the last key (< dt) is moved back to it.
        n_keys = int(np.floor((t1 - t0) / dt + 1e-9)) + 1
        self.key_times = t0 + dt * np.arange(n_keys)
        self.bias_interval = bias_interval
        self.bias_index = np.floor((self.key_times - t0) / bias_interval).astype(int)
        n_bias = int(self.bias_index.max()) + 1
        self.bias_times = t0 + bias_interval * (np.arange(n_bias) + 0.5)

        gyro_rate = 1.0 / float(np.median(np.diff(gyro.times)))
        n_sub = max(1, round(gyro_rate / key_rate))
        params = gtsam.PreintegratedRotationParams()
        # Continuous-time density² (rad²/s) of a white noise of per-sample σ at the gyro rate.
        params.setGyroscopeCovariance(np.eye(3) * gyro_sigma**2 / gyro_rate)
        h = dt / n_sub
        mid = self.key_times[:-1, None] + h * (np.arange(n_sub) + 0.5)
        w_mid = np.stack(
            [np.interp(mid.ravel(), gyro.times, gyro.rates[:, i]) for i in range(3)], axis=-1
        ).reshape(n_keys - 1, n_sub, 3)
        self.gyro_factors = gtsam.NonlinearFactorGraph()
        for k in range(n_keys - 1):  # bench code: one factor per key interval
            pim = gtsam.PreintegratedAhrsMeasurements(params, np.zeros(3))
            for j in range(n_sub):
                pim.integrateMeasurement(w_mid[k, j], h)
            self.gyro_factors.add(gtsam.AHRSFactor(X(k), X(k + 1), B(int(self.bias_index[k])), pim))
        self.priors = {"imu": self._attach(imu), "camera": self._attach(camera)}
        slerp = Slerp(imu.times, imu.rotations)
        init = slerp(np.clip(self.key_times, imu.times[0], imu.times[-1])).as_matrix()
        self.initial = gtsam.Values()
        for k in range(n_keys):
            self.initial.insert(X(k), gtsam.Rot3(init[k]))
        for j in range(n_bias):
            self.initial.insert(B(j), np.zeros(3))
        self.build_seconds = time.perf_counter() - start

    def _attach(self, samples: OrientationSamples | None) -> tuple[np.ndarray, np.ndarray] | None:
        """(key index (M,), rotation matrices (M, 3, 3)) of `samples` moved to their keys."""
        if samples is None or not len(samples):
            return None
        dt = self.key_times[1] - self.key_times[0]
        k = np.clip(np.rint((samples.times - self.key_times[0]) / dt).astype(int), 0, None)
        k = np.minimum(k, self.key_times.size - 1)
        w = np.column_stack(
            [np.interp(samples.times, self.gyro.times, self.gyro.rates[:, i]) for i in range(3)]
        )
        shift = Rotation.from_rotvec(w * (self.key_times[k] - samples.times)[:, None])
        return k, (samples.rotations * shift).as_matrix()

    def solve(
        self,
        imu_sigma: float,
        bias_random_walk: float,
        camera_sigma: float = np.radians(1.0),
        huber_k: float = HUBER_K,
        imu_offset_random_walk: float | None = None,
        max_iterations: int = 30,
    ) -> GtsamSolution:
        """Solve with IMU σ `imu_sigma` (rad; ∞ leaves the IMU out) and bias random walk
        (rad/s/√s); with `imu_offset_random_walk` (rad/√s) the IMU has offset states."""
        start = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph(self.gyro_factors)
        initial = self.initial
        if np.isfinite(imu_sigma):
            imu_noise = gtsam.noiseModel.Isotropic.Sigma(3, imu_sigma)
            keys, mats = self.priors["imu"]
            if imu_offset_random_walk is None:
                for k, m in zip(keys.tolist(), mats, strict=True):
                    graph.add(gtsam.PriorFactorRot3(X(k), gtsam.Rot3(m), imu_noise))
            else:
                initial = gtsam.Values(self.initial)
                n_off = self.bias_times.size
                for j in range(n_off):
                    initial.insert(P(j), gtsam.Rot3())
                graph.add(
                    gtsam.PriorFactorRot3(
                        P(0), gtsam.Rot3(), gtsam.noiseModel.Isotropic.Sigma(3, OFFSET_PRIOR_SIGMA)
                    )
                )
                off_noise = gtsam.noiseModel.Isotropic.Sigma(
                    3, imu_offset_random_walk * np.sqrt(self.bias_interval)
                )
                for j in range(n_off - 1):
                    graph.add(gtsam.BetweenFactorRot3(P(j), P(j + 1), gtsam.Rot3(), off_noise))
                # gtsam's BetweenFactor(a, b, z) asks a⁻¹ b ≈ z: P⁻¹ X ≈ R_imu, so P⁻¹ is the
                # IMU's world-frame offset, R_imu ≈ P⁻¹ X (a random walk either way).
                for k, m in zip(keys.tolist(), mats, strict=True):
                    graph.add(
                        gtsam.BetweenFactorRot3(
                            P(int(self.bias_index[k])), X(k), gtsam.Rot3(m), imu_noise
                        )
                    )
        if self.priors["camera"] is not None:
            cam_noise = gtsam.noiseModel.Robust.Create(
                gtsam.noiseModel.mEstimator.Huber.Create(huber_k),
                gtsam.noiseModel.Isotropic.Sigma(3, camera_sigma),
            )
            keys, mats = self.priors["camera"]
            for k, m in zip(keys.tolist(), mats, strict=True):
                graph.add(gtsam.PriorFactorRot3(X(k), gtsam.Rot3(m), cam_noise))
        graph.add(
            gtsam.PriorFactorVector(
                B(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, BIAS_PRIOR_SIGMA)
            )
        )
        rw_noise = gtsam.noiseModel.Isotropic.Sigma(
            3, bias_random_walk * np.sqrt(self.bias_interval)
        )
        for j in range(self.bias_times.size - 1):
            graph.add(gtsam.BetweenFactorVector(B(j), B(j + 1), np.zeros(3), rw_noise))
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(max_iterations)
        result = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm).optimize()
        mats = np.array([result.atRot3(X(k)).matrix() for k in range(self.key_times.size)])
        biases = np.array([result.atVector(B(j)) for j in range(self.bias_times.size)])
        return GtsamSolution(
            self.key_times,
            Rotation.from_matrix(mats),
            self.bias_times,
            biases,
            self.gyro,
            time.perf_counter() - start,
        )
