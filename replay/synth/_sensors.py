"""Seeded sensor models: IMU attitude, gyro, wheel speed and AprilTag camera poses from a
`Trajectory`.

Every sensor samples on a uniform grid ``phase + k / rate`` inside the drive, draws its
randomness on that full grid from one independent stream per stage (phase, noise, flips or
bias, dropouts, jitter; so changing one option, e.g. the dropouts, does not change the noise of
the samples that remain), removes samples inside random dropout gaps and stamps the rest with
``true time + latency + jitter``. It returns the `fusion` sample
container and a truth record of exactly what was injected, aligned sample by sample.

Noise conventions
-----------------
* Attitude noise is a body-frame (right) perturbation ``R_meas = R_true · Exp(n)`` with
  ``n ~ N(0, σ² I₃)``: σ is the per-axis standard deviation of the rotation vector, so the
  error angle ``|n|`` is σ times a chi(3) variable (mean 1.596 σ).
* Gyro: ``ω_meas = ω_true + b(t) + n``, ``n ~ N(0, σ² I₃)`` per sample, bias ``b`` constant
  plus a random walk of density ``σ_b`` rad/s/√s.
* Wheel speed (`SpeedSensor`): ``v_meas = (1 + s) v_true + n``, ``n ~ N(0, σ²)`` per sample,
  ``s`` a constant scale error (tyre radius against the one the ECU assumes), then rounded
  to the output resolution; ``v`` is the signed forward speed (m/s) of `Trajectory.speed`.
* AHRS drift (`AhrsSensor`): ``R_meas = Rz(ψ+δψ) Ry(θ+δθ) Rx(φ+δφ) · Exp(m) · Exp(n)``. The
  heading error ``δψ(t) = δψ₀ + r t + W(t) + G(t)`` is an initial offset, a constant drift
  rate, a random walk ``W`` of density ``σ_ψ`` rad/√s and a first-order Gauss–Markov
  disturbance ``G`` (stationary σ_G, correlation time T: magnetic disturbances near steel),
  ``E[G(t) G(t+τ)] = σ_G² exp(−|τ|/T)``, drawn exactly as an AR(1) on the sample grid. The
  tilt errors follow the accelerometer's levelling mistake: it takes the specific force
  ``(a_lon, a_lat, g)`` for gravity, so its steady-state roll error is ``k atan(a_lat/g)`` and
  its pitch error ``−k atan(a_lon/g)`` (ISO 8855 signs, ``a_lat = v ψ'``, ``a_lon = v'``),
  reached through a first-order filter of time constant τ (``ė = (e_ss − e)/τ``, discretised
  exactly for inputs held over a sample).
  ``m`` is a constant mounting misalignment (body rotation vector) and ``n`` the white noise.
* Camera visibility: an alternating renewal process of in-view and out-of-view segments with
  gamma-distributed durations (stated means, shape `visibility_shape`); samples out of view
  are not emitted (`OrientationTruth.hidden`). In the long run the camera is in view
  ``mean_visible / (mean_visible + mean_hidden)`` of the time.
* Camera flips model the IPPE two-fold ambiguity of a planar tag pose: the tag's tilt is
  reflected about the line of sight, i.e. the pose is rotated by 20°–60° about an axis
  perpendicular to the optical axis. In the vehicle attitude that is a body-frame rotation
  about an axis perpendicular to the camera's optical axis expressed in the vehicle frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples, RateSamples, SpeedSamples
from fusion.quaternion import from_euler_zyx, qconj, qexp, qlog, qmul

from . import _quat
from ._truth import Trajectory

__all__ = [
    "SUITES",
    "AhrsSensor",
    "AhrsTruth",
    "AttitudeSensor",
    "CameraSensor",
    "GyroSensor",
    "OrientationTruth",
    "RateTruth",
    "SensorSuite",
    "SpeedSensor",
    "SpeedTruth",
    "SyntheticRecording",
]

_DEG = np.pi / 180.0
#: Standard gravity (m/s²): the accelerometer levelling reference of `AhrsSensor`.
GRAVITY = 9.80665
#: Interval (s) over which `SensorSuite.smoother_settings` matches an `AhrsSensor`'s heading
#: error (drift rate + random walk + Gauss–Markov disturbance) by the smoother's heading random
#: walk: the variance of the change over it. The suites' camera gaps are ~4–6 s and their
#: segments 6–9 s, so 10 s is the scale over which the heading must be carried.
HEADING_MATCH_INTERVAL = 10.0


def _rng(seed: int | np.random.Generator | np.random.SeedSequence) -> np.random.Generator:
    """A Generator from a seed; a Generator passed in is used (and advanced) as is."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def _check_nonneg(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"Expected `{name}` to be finite and ≥ 0, got {value}")
    return value


@dataclass(frozen=True, eq=False)
class OrientationTruth:
    """What an attitude sensor injected, one row per emitted sample.

    Attributes
    ----------
    true_times : ndarray, shape (N,)
        Instants the sensor measured at (the stamps add latency and jitter to these).
    rotations : Rotation, length N
        True vehicle attitude at `true_times`.
    noise : ndarray, shape (N, 3)
        Drawn body-frame rotation-vector noise (rad), before flips and quantisation.
    errors : ndarray, shape (N, 3)
        Total injected error ``log(R_true⁻¹ R_meas)`` (rad): noise, flip and quantisation.
    flipped : ndarray of bool, shape (N,)
        Samples that carry a pose flip (always False for an IMU).
    flip_rotvecs : ndarray, shape (N, 3)
        The flip rotation vector (rad), zero where not flipped.
    gaps : ndarray, shape (K, 2)
        Dropout intervals ``[start, end)`` in true time (s).
    hidden : ndarray, shape (J, 2)
        Out-of-view intervals ``[start, end)`` in true time (s) starting inside the drive (the
        last may end past it); empty for a sensor that always sees (see `CameraSensor`).
    """

    true_times: np.ndarray
    rotations: Rotation
    noise: np.ndarray = field(repr=False)
    errors: np.ndarray = field(repr=False)
    flipped: np.ndarray = field(repr=False)
    flip_rotvecs: np.ndarray = field(repr=False)
    gaps: np.ndarray = field(repr=False)
    hidden: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)

    def __len__(self) -> int:
        return self.true_times.size


@dataclass(frozen=True, eq=False, kw_only=True)
class AhrsTruth(OrientationTruth):
    """What an `AhrsSensor` injected: the `OrientationTruth` plus its slow error states.

    Attributes
    ----------
    heading_error : ndarray, shape (N,)
        ``δψ`` (rad) added to the yaw: initial offset + drift rate · t + random walk.
    heading_random_walk : ndarray, shape (N,)
        The random-walk part ``W(t)`` of `heading_error` alone (rad).
    heading_disturbance : ndarray, shape (N,)
        The Gauss–Markov part ``G(t)`` of `heading_error` alone (rad).
    tilt_error : ndarray, shape (N, 2)
        ``(δφ, δθ)`` (rad) added to roll and pitch by the filtered levelling error.
    tilt_drive : ndarray, shape (N, 2)
        The filter's input: steady-state ``(k atan(a_lat/g), −k atan(a_lon/g))`` (rad).
    misalignment : ndarray, shape (3,)
        Mounting misalignment ``m``, a body rotation vector (rad).
    offsets : ndarray, shape (N, 3)
        The whole slow error as a body rotation vector ``log(R_true⁻¹ R_drifted)`` (rad), i.e.
        `errors` without the white noise: what a drifting-source model should estimate.
    offsets_world : ndarray, shape (N, 3)
        The same error in the world frame, ``log(R_drifted R_true⁻¹)`` (rad); its z component is
        ≈ `heading_error`.
    """

    heading_error: np.ndarray = field(repr=False)
    heading_random_walk: np.ndarray = field(repr=False)
    heading_disturbance: np.ndarray = field(repr=False)
    tilt_error: np.ndarray = field(repr=False)
    tilt_drive: np.ndarray = field(repr=False)
    misalignment: np.ndarray = field(repr=False)
    offsets: np.ndarray = field(repr=False)
    offsets_world: np.ndarray = field(repr=False)


@dataclass(frozen=True, eq=False)
class RateTruth:
    """What a gyro injected, one row per emitted sample.

    Attributes
    ----------
    true_times : ndarray, shape (N,)
        Instants the sensor measured at.
    rates : ndarray, shape (N, 3)
        True body angular velocity (rad/s).
    bias : ndarray, shape (N, 3)
        Bias at each sample (rad/s): constant plus random walk.
    noise : ndarray, shape (N, 3)
        White noise drawn (rad/s).
    errors : ndarray, shape (N, 3)
        Total error ``measured − true`` (rad/s): bias, noise and quantisation.
    gaps : ndarray, shape (K, 2)
        Dropout intervals ``[start, end)`` in true time (s).
    """

    true_times: np.ndarray
    rates: np.ndarray = field(repr=False)
    bias: np.ndarray = field(repr=False)
    noise: np.ndarray = field(repr=False)
    errors: np.ndarray = field(repr=False)
    gaps: np.ndarray = field(repr=False)

    def __len__(self) -> int:
        return self.true_times.size


@dataclass(frozen=True, eq=False)
class SpeedTruth:
    """What a wheel-speed sensor injected, one row per emitted sample.

    Attributes
    ----------
    true_times : ndarray, shape (N,)
        Instants the sensor measured at.
    speed : ndarray, shape (N,)
        True forward speed (m/s, signed) at `true_times`.
    scale_error : float
        The constant scale error ``s`` (dimensionless): ``(1 + s) v`` before noise.
    noise : ndarray, shape (N,)
        White noise drawn (m/s).
    errors : ndarray, shape (N,)
        Total error ``measured − true`` (m/s): scale, noise and quantisation.
    gaps : ndarray, shape (K, 2)
        Dropout intervals ``[start, end)`` in true time (s).
    """

    true_times: np.ndarray
    speed: np.ndarray = field(repr=False)
    scale_error: float
    noise: np.ndarray = field(repr=False)
    errors: np.ndarray = field(repr=False)
    gaps: np.ndarray = field(repr=False)

    def __len__(self) -> int:
        return self.true_times.size


@dataclass(frozen=True, kw_only=True)
class _Sensor:
    """Timing shared by all sensors.

    Parameters
    ----------
    rate : float
        Sample rate in Hz.
    source : str
        Name written into the samples (the smoother looks up its noise by it).
    dropout_rate : float
        Mean number of dropout gaps per second (Poisson process); 0 disables dropouts.
    dropout_length : float
        Mean gap length in seconds (exponentially distributed).
    jitter_std : float
        Standard deviation (s) of Gaussian timestamp jitter. Large jitter may reorder stamps;
        the samples are kept in measurement order, aligned with the truth.
    latency : float
        Constant delay (s) between the measurement instant and its timestamp.
    phase : float or None
        Time of the first sample in ``[0, 1/rate)``; None draws it uniformly.
    """

    rate: float
    source: str
    dropout_rate: float = 0.0
    dropout_length: float = 0.1
    jitter_std: float = 0.0
    latency: float = 0.0
    phase: float | None = None

    def __post_init__(self) -> None:
        rate = float(self.rate)
        if not np.isfinite(rate) or rate <= 0:
            raise ValueError(f"Expected `rate` to be positive and finite (Hz), got {self.rate}")
        for name in ("dropout_rate", "dropout_length", "jitter_std"):
            _check_nonneg(name, getattr(self, name))
        if not np.isfinite(self.latency):
            raise ValueError(f"Expected `latency` to be finite, got {self.latency}")
        if self.phase is not None and not 0.0 <= self.phase < 1.0 / rate:
            raise ValueError(
                f"Expected `phase` in [0, 1/rate) = [0, {1.0 / rate}), got {self.phase}"
            )

    def _grid(self, duration: float, rng: np.random.Generator) -> np.ndarray:
        phase = rng.uniform(0.0, 1.0 / self.rate) if self.phase is None else self.phase
        n = int(np.floor((duration - phase) * self.rate + 1e-9)) + 1
        return phase + np.arange(max(n, 0)) / self.rate

    def _dropouts(
        self, times: np.ndarray, duration: float, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gaps (K, 2) and the keep mask (N,) for sorted `times`."""
        n_gaps = rng.poisson(self.dropout_rate * duration) if self.dropout_rate > 0 else 0
        starts = np.sort(rng.uniform(0.0, duration, n_gaps))
        lengths = rng.exponential(self.dropout_length, n_gaps)
        gaps = np.column_stack((starts, starts + lengths))
        return gaps, ~_inside(times, gaps)

    def _stamps(self, times: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        jitter = rng.normal(0.0, self.jitter_std, times.size) if self.jitter_std > 0 else 0.0
        return times + self.latency + jitter


def _inside(times: np.ndarray, intervals: np.ndarray) -> np.ndarray:
    """Mask (N,) of sorted `times` inside any of the (possibly overlapping) ``[start, end)``."""
    # Count open intervals at each sample with a difference array: O(N + K), no per-interval
    # pass over the samples.
    opened = np.zeros(times.size + 1)
    np.add.at(opened, np.searchsorted(times, intervals[:, 0], side="left"), 1.0)
    np.add.at(opened, np.searchsorted(times, intervals[:, 1], side="left"), -1.0)
    return np.cumsum(opened[:-1]) >= 0.5


def _quantise(values: np.ndarray, resolution: float) -> np.ndarray:
    return np.round(values / resolution) * resolution if resolution > 0 else values


def _check_trajectory(trajectory: Trajectory) -> None:
    if not isinstance(trajectory, Trajectory):
        raise TypeError(
            f"Expected `trajectory` to be a Trajectory, got {type(trajectory).__name__}"
        )


@dataclass(frozen=True, kw_only=True)
class _AttitudeModel(_Sensor):
    noise_std: float = 0.2 * _DEG
    quantization: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_nonneg("noise_std", self.noise_std)
        _check_nonneg("quantization", self.quantization)

    def _flips(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return np.zeros((n, 3))

    def _systematic(
        self, trajectory: Trajectory, times: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]] | None:
        """Slowly varying error, or None: drifted quaternions (N, 4), their truth per sample
        (arrays of first dimension N) and constants (`AhrsTruth` fields)."""
        return None

    def _hidden(self, duration: float, rng: np.random.Generator) -> np.ndarray:
        """Out-of-view intervals (J, 2); none for a sensor that always sees."""
        return np.zeros((0, 2))

    def sample(
        self, trajectory: Trajectory, rng: int | np.random.Generator = 0
    ) -> tuple[OrientationSamples, OrientationTruth]:
        """Measure `trajectory`.

        Parameters
        ----------
        trajectory : Trajectory
            The truth.
        rng : int or numpy Generator
            Randomness (seed or generator).

        Returns
        -------
        samples : fusion.OrientationSamples
            Measured attitudes with stamped times, source `source`.
        truth : OrientationTruth
            Injected errors, aligned with `samples`.
        """
        _check_trajectory(trajectory)
        # One independent stream per stage: toggling dropouts or jitter keeps the noise.
        gen = _rng(rng)
        r_grid, r_noise, r_flip, r_drop, r_jitter = gen.spawn(5)
        # Streams of the drift and visibility models are spawned after (children 5 and 6), so
        # the five above, and hence sensors without these models, are unchanged by them.
        r_drift, r_visible = gen.spawn(2)
        times = self._grid(trajectory.duration, r_grid)
        q_true = trajectory.quaternions(times)
        noise = r_noise.normal(0.0, self.noise_std, (times.size, 3))
        flips = self._flips(times.size, r_flip)
        flipped = np.any(flips != 0.0, axis=1)
        systematic = self._systematic(trajectory, times, r_drift)
        q = q_true.copy() if systematic is None else systematic[0]
        if flipped.any():  # compose only where needed: an IMU never flips
            q[flipped] = qmul(q[flipped], qexp(flips[flipped]))
        q = qmul(q, qexp(noise))
        # Send as a CAN encoder would: w ≥ 0, components rounded to the resolution.
        q = _quantise(_quat.canonical(q), self.quantization)
        norms = np.linalg.norm(q, axis=1)
        if np.any(norms == 0):  # only possible with a resolution coarser than 0.5
            i = int(np.flatnonzero(norms == 0)[0])
            raise ValueError(
                f"`quantization` {self.quantization} rounds sample {i} to the zero quaternion"
            )
        q /= norms[:, None]
        errors = qlog(qmul(qconj(q_true), q))
        gaps, keep = self._dropouts(times, trajectory.duration, r_drop)
        hidden = self._hidden(trajectory.duration, r_visible)
        if hidden.size:
            keep &= ~_inside(times, hidden)
        stamps = self._stamps(times, r_jitter)
        samples = OrientationSamples(stamps[keep], Rotation.from_quat(q[keep]), self.source)
        common = {
            "true_times": times[keep],
            "rotations": Rotation.from_quat(q_true[keep]),
            "noise": noise[keep],
            "errors": errors[keep],
            "flipped": flipped[keep],
            "flip_rotvecs": flips[keep],
            "gaps": gaps,
            "hidden": hidden,
        }
        if systematic is None:
            return samples, OrientationTruth(**common)
        _, per_sample, constants = systematic
        per_sample = {k: v[keep] for k, v in per_sample.items()}
        return samples, AhrsTruth(**common, **per_sample, **constants)


@dataclass(frozen=True, kw_only=True)
class AttitudeSensor(_AttitudeModel):
    """IMU attitude output (e.g. a fused AHRS quaternion on CAN).

    Parameters
    ----------
    rate : float
        Hz (default 200).
    noise_std : float
        Per-axis σ (rad) of the body rotation-vector noise (default 0.2°).
    quantization : float
        Resolution of each transmitted quaternion component (e.g. ``2**-15``); 0 = none.
    source, dropout_rate, dropout_length, jitter_std, latency, phase
        See the timing parameters of all sensors (`_Sensor`).
    """

    rate: float = 200.0
    source: str = "imu"


@dataclass(frozen=True, kw_only=True)
class AhrsSensor(AttitudeSensor):
    """Drifting AHRS/INS attitude output: heading drift, acceleration-induced tilt, misalignment.

    The error model is in the module docstring (``R_meas = Rz(ψ+δψ) Ry(θ+δθ) Rx(φ+δφ) Exp(m)
    Exp(n)``); its truth, sample by sample, is an `AhrsTruth`. With every drift parameter 0
    it is an `AttitudeSensor` (different random streams, so not the same noise draws).

    Parameters
    ----------
    heading_offset : float
        Magnitude (rad) of the initial heading error ``δψ₀``; the sign is drawn (± equally).
    heading_drift_rate : float
        Magnitude (rad/s) of the constant heading drift rate ``r``; sign drawn independently.
    heading_random_walk : float
        Density ``σ_ψ`` (rad/√s) of the heading random walk: ``Var W(t) = σ_ψ² t``.
    heading_disturbance_std : float
        Stationary σ_G (rad) of the Gauss–Markov heading disturbance (0 = none).
    heading_disturbance_time : float
        Its correlation time T (s, > 0).
    tilt_gain : float
        Fraction ``k`` (dimensionless, 0–1) of the horizontal specific force that the levelling
        mistakes for gravity: 1 is a pure accelerometer levelling, 0 a perfect one.
    tilt_time_constant : float
        Time constant τ (s) of the first-order levelling filter; 0 follows the acceleration
        without lag.
    mounting_misalignment : (3,) float
        Constant body rotation vector ``m`` (rad) between the sensor and the vehicle frame.
    rate, noise_std, quantization, source, dropout_rate, dropout_length, jitter_std, latency, phase
        As for `AttitudeSensor` (`noise_std` is the white part, per axis, rad).
    """

    heading_offset: float = 0.0
    heading_drift_rate: float = 0.0
    heading_random_walk: float = 0.0
    heading_disturbance_std: float = 0.0
    heading_disturbance_time: float = 30.0
    tilt_gain: float = 0.0
    tilt_time_constant: float = 0.0
    mounting_misalignment: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in (
            "heading_offset",
            "heading_drift_rate",
            "heading_random_walk",
            "heading_disturbance_std",
            "tilt_gain",
            "tilt_time_constant",
        ):
            _check_nonneg(name, getattr(self, name))
        t_gm = float(self.heading_disturbance_time)
        if not (np.isfinite(t_gm) and t_gm > 0):
            raise ValueError(
                f"Expected `heading_disturbance_time` > 0 (s), got {self.heading_disturbance_time}"
            )
        m = np.asarray(self.mounting_misalignment, dtype=float)
        if m.shape != (3,) or not np.isfinite(m).all():
            raise ValueError(
                "Expected `mounting_misalignment` to be a finite 3-vector (rad), got "
                f"{self.mounting_misalignment}"
            )

    def _systematic(
        self, trajectory: Trajectory, times: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
        r_sign, r_walk, r_gm = rng.spawn(3)
        sign_offset, sign_rate = r_sign.choice([-1.0, 1.0], 2)
        steps = r_walk.normal(0.0, self.heading_random_walk / np.sqrt(self.rate), times.size)
        if times.size:
            steps[0] = 0.0  # the walk starts at 0 on the first sample
        walk = np.cumsum(steps)
        disturbance = _gauss_markov(
            r_gm, times.size, self.heading_disturbance_std, self.heading_disturbance_time, self.rate
        )
        heading = (
            sign_offset * self.heading_offset
            + sign_rate * self.heading_drift_rate * times
            + walk
            + disturbance
        )
        acc = trajectory.planar_acceleration(times)  # (a_lon, a_lat), m/s²
        drive = self.tilt_gain * np.column_stack(
            (np.arctan(acc[:, 1] / GRAVITY), -np.arctan(acc[:, 0] / GRAVITY))
        )
        tilt = _first_order(drive, self.tilt_time_constant, 1.0 / self.rate)
        e = trajectory.euler(times)[0]  # (N, 3): yaw, pitch, roll
        q = from_euler_zyx(e[:, 0] + heading, e[:, 1] + tilt[:, 1], e[:, 2] + tilt[:, 0])
        m = np.asarray(self.mounting_misalignment, dtype=float)
        if np.any(m != 0.0):
            q = qmul(q, qexp(np.broadcast_to(m, (times.size, 3))))
        q_true = trajectory.quaternions(times)
        per_sample = {
            "heading_error": heading,
            "heading_random_walk": walk,
            "heading_disturbance": disturbance,
            "tilt_error": tilt,
            "tilt_drive": drive,
            "offsets": qlog(qmul(qconj(q_true), q)),
            "offsets_world": qlog(qmul(q, qconj(q_true))),
        }
        return q, per_sample, {"misalignment": m.copy()}


def _gauss_markov(
    rng: np.random.Generator, n: int, std: float, time_constant: float, rate: float
) -> np.ndarray:
    """Stationary first-order Gauss–Markov samples (n,) at `rate`: exact AR(1),
    ``x_i = a x_{i−1} + √(1 − a²) σ w_i``, ``a = exp(−1/(rate T))``, ``x_0 ~ N(0, σ²)``."""
    w = rng.standard_normal(n)
    if std == 0.0 or n == 0:
        return np.zeros(n)
    a = np.exp(-1.0 / (rate * time_constant))
    drive = std * np.sqrt(1.0 - a * a) * w
    drive[0] = std * w[0]  # start in the stationary distribution
    return lfilter([1.0], [1.0, -a], drive)


def _first_order(drive: np.ndarray, time_constant: float, dt: float) -> np.ndarray:
    """Response (N, k) of ``ė = (u − e)/τ`` to `drive` u (N, k) held over each step `dt`.

    Exact for piecewise-constant input: ``e_i = a e_{i−1} + (1 − a) u_i`` with
    ``a = exp(−dt/τ)``, started in steady state (``e_0 = u_0``). τ = 0 returns `u`.
    """
    if time_constant == 0.0 or drive.shape[0] == 0:
        return drive.copy()
    a = np.exp(-dt / time_constant)
    return lfilter([1.0 - a], [1.0, -a], drive, axis=0, zi=a * drive[:1])[0]


@dataclass(frozen=True, kw_only=True)
class CameraSensor(_AttitudeModel):
    """AprilTag camera attitude with pose flips.

    Parameters
    ----------
    rate : float
        Hz (default 30).
    noise_std : float
        Per-axis σ (rad) of the body rotation-vector noise (default 1°).
    flip_probability : float
        Probability that a sample is a pose flip (default 0.02).
    flip_angle : (float, float)
        Range (rad) of the flip angle, drawn uniformly (default 20°–60°).
    optical_axis : (3,) array_like
        Camera optical axis in the vehicle frame (default forward, x). Flip axes are drawn
        uniformly in the plane perpendicular to it (the image plane).
    mean_visible : float
        Mean duration (s) of an in-view segment (default ∞: tags always in view).
    mean_hidden : float
        Mean duration (s) of an out-of-view segment (default 0: never hidden). The long-run
        in-view fraction is ``mean_visible / (mean_visible + mean_hidden)``.
    visibility_shape : float
        Shape ``k`` of the gamma distribution of both segment durations (default 4: coefficient
        of variation ``1/√k`` = 0.5, segments of "several seconds" rather than the many short
        ones of an exponential, k = 1). The first segment is in view with the long-run
        probability and has a full (not residual) duration.
    quantization, source, dropout_rate, dropout_length, jitter_std, latency, phase
        As for `AttitudeSensor`.
    """

    rate: float = 30.0
    source: str = "camera"
    noise_std: float = 1.0 * _DEG
    flip_probability: float = 0.02
    flip_angle: tuple[float, float] = (20 * _DEG, 60 * _DEG)
    optical_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    mean_visible: float = np.inf
    mean_hidden: float = 0.0
    visibility_shape: float = 4.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (self.mean_visible > 0.0):  # ∞ allowed: always in view
            raise ValueError(f"Expected `mean_visible` > 0 (s), got {self.mean_visible}")
        _check_nonneg("mean_hidden", self.mean_hidden)
        if np.isinf(self.mean_visible) and self.mean_hidden > 0.0:
            raise ValueError(
                "Expected a finite `mean_visible` with `mean_hidden` > 0, got "
                f"mean_visible = {self.mean_visible}"
            )
        if not (np.isfinite(self.visibility_shape) and self.visibility_shape > 0.0):
            raise ValueError(f"Expected `visibility_shape` > 0, got {self.visibility_shape}")
        if not 0.0 <= self.flip_probability <= 1.0:
            raise ValueError(f"Expected `flip_probability` in [0, 1], got {self.flip_probability}")
        lo, hi = self.flip_angle
        if not 0.0 <= lo <= hi <= np.pi:
            raise ValueError(f"Expected `flip_angle` = (lo, hi), 0 ≤ lo ≤ hi ≤ π, got {lo, hi}")
        axis = np.asarray(self.optical_axis, dtype=float)
        if axis.shape != (3,) or not np.isfinite(axis).all() or np.linalg.norm(axis) == 0:
            raise ValueError(
                f"Expected `optical_axis` to be a finite non-zero 3-vector, got {self.optical_axis}"
            )

    def _flips(self, n: int, rng: np.random.Generator) -> np.ndarray:
        axis = np.asarray(self.optical_axis, dtype=float)
        axis /= np.linalg.norm(axis)
        # Orthonormal basis (e1, e2) of the image plane.
        helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
        e1 = np.cross(axis, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        is_flip = rng.random(n) < self.flip_probability
        direction = rng.uniform(0.0, 2.0 * np.pi, n)
        angle = rng.uniform(self.flip_angle[0], self.flip_angle[1], n)
        vec = np.cos(direction)[:, None] * e1 + np.sin(direction)[:, None] * e2
        return np.where(is_flip[:, None], vec * angle[:, None], 0.0)

    def _hidden(self, duration: float, rng: np.random.Generator) -> np.ndarray:
        if self.mean_hidden == 0.0:
            return np.zeros((0, 2))
        k, mv, mh = self.visibility_shape, self.mean_visible, self.mean_hidden
        starts_visible = rng.random() < mv / (mv + mh)
        # Draw segment pairs in batches until they cover the drive (one batch nearly always).
        n = int(np.ceil(duration / (mv + mh))) + 8
        ends = np.zeros(0)
        t0 = 0.0
        while t0 <= duration:
            first = rng.gamma(k, (mv if starts_visible else mh) / k, n)
            second = rng.gamma(k, (mh if starts_visible else mv) / k, n)
            lengths = np.column_stack((first, second)).ravel()
            ends = np.concatenate((ends, t0 + np.cumsum(lengths)))
            t0 = ends[-1]
        edges = np.concatenate(([0.0], ends))
        # Segment j spans [edges[j], edges[j+1]); hidden ones are the odd (or even) ones.
        hidden = np.column_stack((edges[:-1], edges[1:]))[(1 if starts_visible else 0) :: 2]
        return hidden[hidden[:, 0] <= duration]


@dataclass(frozen=True, kw_only=True)
class GyroSensor(_Sensor):
    """Body-frame gyro with white noise, bias and quantisation.

    Parameters
    ----------
    rate : float
        Hz (default 200).
    noise_std : float
        Per-axis σ (rad/s) of the white noise per sample (default 0.01).
    bias : float or (3,) array_like
        Constant bias (rad/s). A float ``b`` gives ``b`` on each axis with a random sign
        (|b| per axis); a 3-vector is used as given (default 0.005).
    bias_random_walk : float
        Bias random-walk density (rad/s/√s): the bias drifts by ``N(0, σ_b² Δt)`` per sample.
    quantization : float
        Output resolution (rad/s per LSB); 0 = none.
    source, dropout_rate, dropout_length, jitter_std, latency, phase
        See the timing parameters of all sensors (`_Sensor`).
    """

    rate: float = 200.0
    source: str = "gyro"
    noise_std: float = 0.01
    bias: float | tuple[float, float, float] = 0.005
    bias_random_walk: float = 0.0
    quantization: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("noise_std", "bias_random_walk", "quantization"):
            _check_nonneg(name, getattr(self, name))
        b = np.asarray(self.bias, dtype=float)
        if b.shape not in ((), (3,)) or not np.isfinite(b).all():
            raise ValueError(f"Expected `bias` to be a finite float or 3-vector, got {self.bias}")

    def sample(
        self, trajectory: Trajectory, rng: int | np.random.Generator = 0
    ) -> tuple[RateSamples, RateTruth]:
        """Measure `trajectory`'s body rates.

        Parameters
        ----------
        trajectory : Trajectory
            The truth.
        rng : int or numpy Generator
            Randomness (seed or generator).

        Returns
        -------
        samples : fusion.RateSamples
            Measured body rates (rad/s) with stamped times.
        truth : RateTruth
            Injected bias, noise and errors, aligned with `samples`.
        """
        _check_trajectory(trajectory)
        # One independent stream per stage: toggling dropouts or jitter keeps the noise.
        r_grid, r_bias, r_noise, r_drop, r_jitter = _rng(rng).spawn(5)
        times = self._grid(trajectory.duration, r_grid)
        w_true = trajectory.angular_velocity(times, frame="body")
        b = np.asarray(self.bias, dtype=float)
        b0 = b * r_bias.choice([-1.0, 1.0], 3) if b.ndim == 0 else b
        if self.bias_random_walk > 0:
            sd = self.bias_random_walk / np.sqrt(self.rate)
            steps = r_bias.normal(0.0, sd, (times.size, 3))
            steps[0] = 0.0  # the walk starts at b0 on sample 0
            bias = b0 + np.cumsum(steps, axis=0)
        else:
            bias = np.broadcast_to(b0, (times.size, 3))
        noise = r_noise.normal(0.0, self.noise_std, (times.size, 3))
        measured = _quantise(w_true + bias + noise, self.quantization)
        gaps, keep = self._dropouts(times, trajectory.duration, r_drop)
        stamps = self._stamps(times, r_jitter)
        samples = RateSamples(stamps[keep], measured[keep], self.source)
        truth = RateTruth(
            true_times=times[keep],
            rates=w_true[keep],
            bias=bias[keep],
            noise=noise[keep],
            errors=(measured - w_true)[keep],
            gaps=gaps,
        )
        return samples, truth


@dataclass(frozen=True, kw_only=True)
class SpeedSensor(_Sensor):
    """Wheel speed (vehicle forward speed, e.g. from the ABS ECU) with noise and scale error.

    ``v_meas = (1 + scale_error) · v_true + n``, ``n ~ N(0, noise_std²)`` per sample, rounded
    to `quantization`; ``v_true`` is `Trajectory.speed` (signed, m/s).

    Parameters
    ----------
    rate : float
        Hz (default 50, a typical wheel-speed message cycle of 20 ms).
    noise_std : float
        σ (m/s) of the white noise per sample (default 0.05 m/s = 0.18 km/h).
    scale_error : float
        Constant relative scale error ``s`` (dimensionless, > −1; default 0.01: a tyre 1 %
        larger than the ECU assumes, a few mm of radius from wear or pressure).
    quantization : float
        Output resolution (m/s per LSB); 0 = none (default).
    source, dropout_rate, dropout_length, jitter_std, latency, phase
        See the timing parameters of all sensors (`_Sensor`).
    """

    rate: float = 50.0
    source: str = "speed"
    noise_std: float = 0.05
    scale_error: float = 0.01
    quantization: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("noise_std", "quantization"):
            _check_nonneg(name, getattr(self, name))
        scale = float(self.scale_error)
        if not (np.isfinite(scale) and scale > -1.0):
            raise ValueError(
                f"Expected `scale_error` to be finite and > -1, got {self.scale_error}"
            )

    def sample(
        self, trajectory: Trajectory, rng: int | np.random.Generator = 0
    ) -> tuple[SpeedSamples, SpeedTruth]:
        """Measure `trajectory`'s forward speed.

        Parameters
        ----------
        trajectory : Trajectory
            The truth (its `speed` signal; a trajectory without one stands still, 0 m/s).
        rng : int or numpy Generator
            Randomness (seed or generator).

        Returns
        -------
        samples : fusion.SpeedSamples
            Measured forward speed (m/s) with stamped times.
        truth : SpeedTruth
            True speed, injected noise and errors, aligned with `samples`.
        """
        _check_trajectory(trajectory)
        # One independent stream per stage: toggling dropouts or jitter keeps the noise.
        r_grid, r_noise, r_drop, r_jitter = _rng(rng).spawn(4)
        times = self._grid(trajectory.duration, r_grid)
        v_true = np.asarray(trajectory.speed(times), dtype=float)
        noise = r_noise.normal(0.0, self.noise_std, times.size)
        measured = _quantise((1.0 + self.scale_error) * v_true + noise, self.quantization)
        gaps, keep = self._dropouts(times, trajectory.duration, r_drop)
        stamps = self._stamps(times, r_jitter)
        samples = SpeedSamples(stamps[keep], measured[keep], self.source)
        truth = SpeedTruth(
            true_times=times[keep],
            speed=v_true[keep],
            scale_error=float(self.scale_error),
            noise=noise[keep],
            errors=(measured - v_true)[keep],
            gaps=gaps,
        )
        return samples, truth


#: Every sensor model (AhrsSensor is an AttitudeSensor).
Sensor = AttitudeSensor | CameraSensor | GyroSensor | SpeedSensor
#: A sensor's samples and truth record (what `SensorSuite.sample` collects).
Samples = OrientationSamples | RateSamples | SpeedSamples
Truth = OrientationTruth | RateTruth | SpeedTruth


@dataclass(frozen=True, eq=False)
class SyntheticRecording:
    """Samples of every sensor of a suite plus the truth behind them.

    Attributes
    ----------
    trajectory : Trajectory
        The drive.
    samples : dict of str to OrientationSamples, RateSamples or SpeedSamples
        Keyed by sensor `source`, in suite order.
    truths : dict of str to OrientationTruth, RateTruth or SpeedTruth
        Keyed like `samples`.
    """

    trajectory: Trajectory
    samples: dict[str, Samples]
    truths: dict[str, Truth]

    @property
    def orientations(self) -> list[OrientationSamples]:
        """The attitude sources (IMU, camera, ...), suite order."""
        return [s for s in self.samples.values() if isinstance(s, OrientationSamples)]

    @property
    def rates(self) -> list[RateSamples]:
        """The gyro sources, suite order."""
        return [s for s in self.samples.values() if isinstance(s, RateSamples)]

    @property
    def speed(self) -> SpeedSamples | None:
        """The wheel-speed source (the first, suite order), or None without a `SpeedSensor`."""
        return next((s for s in self.samples.values() if isinstance(s, SpeedSamples)), None)


@dataclass(frozen=True)
class SensorSuite:
    """A set of sensors sampled together with independent, reproducible randomness.

    Parameters
    ----------
    sensors : tuple of AttitudeSensor, CameraSensor, GyroSensor, SpeedSensor
        Sources must have distinct `source` names. Sensor ``i`` draws from child ``i`` of the
        seed (`sample`), so appending a sensor leaves the others' samples unchanged.
    """

    sensors: tuple[Sensor, ...]

    def __post_init__(self) -> None:
        for s in self.sensors:  # types first: a non-sensor has no `source`
            if not isinstance(s, Sensor):  # incl. AhrsSensor
                raise TypeError(f"Expected sensors, got {type(s).__name__}")
        names = [s.source for s in self.sensors]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"Expected distinct sensor `source` names, got duplicates {dup}")

    @classmethod
    def standard(cls) -> SensorSuite:
        """The spec's standard scenario.

        IMU attitude 200 Hz σ = 0.2°; gyro 200 Hz σ = 0.01 rad/s with 0.005 rad/s constant bias
        per axis; camera 30 Hz σ = 1° with 2 % pose flips. No dropouts, jitter or quantisation.
        """
        return cls((AttitudeSensor(), GyroSensor(), CameraSensor()))

    @classmethod
    def fast_imu(cls) -> SensorSuite:
        """1 kHz IMU attitude (σ = 0.2°) + 200 Hz gyro + 30 Hz camera, otherwise as `standard`."""
        return cls((AttitudeSensor(rate=1000.0), GyroSensor(), CameraSensor()))

    @classmethod
    def drifting_mild(cls) -> SensorSuite:
        """A good automotive AHRS, a MEMS gyro and a camera that sees tags 60 % of the time.

        * IMU attitude (`AhrsSensor`) 200 Hz, white σ = 0.1°/axis; heading: initial offset
          1°, drift 0.5°/min, random walk 0.2°/√min; tilt: 20 % of the horizontal specific
          force read as gravity through a τ = 5 s filter (≈ 0.5° roll in a 0.3 g turn held
          for a few seconds); mounting misalignment (0.3°, −0.2°, 0.4°).
        * Gyro 200 Hz, σ = 0.01 rad/s, bias 0.005 rad/s per axis (random signs) plus a random
          walk of 1·10⁻⁴ rad/s/√s (≈ 0.05°/s of wander per minute).
        * Camera 30 Hz, σ = 1°, 2 % pose flips, in view in segments of mean 6 s, out of view
          for mean 4 s (60 % in view).
        * Wheel speed 50 Hz, σ = 0.05 m/s, scale error +1 % (`SpeedSensor` defaults); last, so
          the other sensors' samples are those of the suite without it.
        """
        return cls(
            (
                AhrsSensor(
                    noise_std=0.1 * _DEG,
                    heading_offset=1.0 * _DEG,
                    heading_drift_rate=0.5 * _DEG / 60.0,
                    heading_random_walk=0.2 * _DEG / np.sqrt(60.0),
                    tilt_gain=0.2,
                    tilt_time_constant=5.0,
                    mounting_misalignment=(0.3 * _DEG, -0.2 * _DEG, 0.4 * _DEG),
                ),
                GyroSensor(bias_random_walk=1e-4),
                CameraSensor(mean_visible=6.0, mean_hidden=4.0),
                SpeedSensor(),
            )
        )

    @classmethod
    def drifting_severe(cls) -> SensorSuite:
        """A poor AHRS (no magnetometer, strong accelerometer coupling), a wandering gyro bias
        and a camera out of view for longer stretches.

        * IMU attitude (`AhrsSensor`) 200 Hz, white σ = 0.1°/axis; heading: initial offset
          3°, drift 1.5°/min, random walk 0.6°/√min, a Gauss–Markov disturbance of σ 0.5°
          and correlation time 20 s (steel and motors near the magnetometer); tilt: 50 % of
          the horizontal specific force read as gravity through a τ = 3 s filter (several
          degrees of roll in turns: ≈ 8° at a steady 0.3 g); mounting misalignment (1°, −0.5°,
          1.5°).
        * Gyro 200 Hz, σ = 0.01 rad/s, bias 0.005 rad/s per axis (random signs) plus a random
          walk of 3·10⁻⁴ rad/s/√s.
        * Camera 30 Hz, σ = 1°, 2 % pose flips, in view in segments of mean 9 s, out of view
          for mean 6 s (60 % in view, gaps 1.5× as long as in `drifting_mild`).
        * Wheel speed 50 Hz, σ = 0.05 m/s, scale error +1 % (`SpeedSensor` defaults); last, so
          the other sensors' samples are those of the suite without it.
        """
        return cls(
            (
                AhrsSensor(
                    noise_std=0.1 * _DEG,
                    heading_offset=3.0 * _DEG,
                    heading_drift_rate=1.5 * _DEG / 60.0,
                    heading_random_walk=0.6 * _DEG / np.sqrt(60.0),
                    heading_disturbance_std=0.5 * _DEG,
                    heading_disturbance_time=20.0,
                    tilt_gain=0.5,
                    tilt_time_constant=3.0,
                    mounting_misalignment=(1.0 * _DEG, -0.5 * _DEG, 1.5 * _DEG),
                ),
                GyroSensor(bias_random_walk=3e-4),
                CameraSensor(mean_visible=9.0, mean_hidden=6.0),
                SpeedSensor(),
            )
        )

    def smoother_settings(self) -> dict:
        """`fusion.AttitudeSmoother` keyword arguments as a user reads them off the suite's
        datasheets: no truth, no tuning (the accuracy table's and the tests' "ours" settings).

        * ``orientation_noise``: each attitude source's white σ (an `AhrsSensor`'s white part);
          ``gyro_noise``: the gyro's σ; ``speed_noise``: the wheel speed's σ.
        * An `AhrsSensor` (drifting): ``sources`` with its `fusion.smoother.DriftModel`, the
          heading random walk whose variance over `HEADING_MATCH_INTERVAL` equals that of the
          datasheet's drift rate r, random walk σ_ψ and disturbance (σ_G, T):
          ``(r Δ)² + σ_ψ² Δ + 2 σ_G² (1 − e^(−Δ/T))``; the heading prior and the tilt
          process stay the defaults' (the levelling model fits the tilt mechanism).
        * A gyro with a bias random walk: ``gyro_bias_random_walk`` (its datasheet rate random
          walk); without one the default.
        """
        from fusion.smoother import DEFAULT_SOURCE_MODELS, DriftModel, SourceModel

        out: dict = {"orientation_noise": {}}
        for s in self.sensors:
            if isinstance(s, AttitudeSensor | CameraSensor):
                out["orientation_noise"][s.source] = s.noise_std
            elif isinstance(s, GyroSensor):
                out["gyro_noise"] = s.noise_std
                if s.bias_random_walk > 0:
                    out["gyro_bias_random_walk"] = s.bias_random_walk
            elif isinstance(s, SpeedSensor):
                out["speed_noise"] = s.noise_std
            if isinstance(s, AhrsSensor):
                dt = HEADING_MATCH_INTERVAL
                var = (
                    (s.heading_drift_rate * dt) ** 2
                    + s.heading_random_walk**2 * dt
                    + 2
                    * s.heading_disturbance_std**2
                    * (1 - math.exp(-dt / s.heading_disturbance_time))
                )
                default = DEFAULT_SOURCE_MODELS["imu"].drift
                walk = math.sqrt(var / (dt / 60.0)) / _DEG  # deg/√min
                drift = DriftModel(
                    walk, default.heading_initial_deg, default.tilt_sigma_deg,
                    default.tilt_time_constant_s,
                )  # fmt: skip
                out.setdefault("sources", {})[s.source] = SourceModel(s.noise_std, drift)
        return out

    def sample(
        self, trajectory: Trajectory, seed: int | np.random.SeedSequence = 0
    ) -> SyntheticRecording:
        """Sample every sensor; sensor ``i`` uses child ``i`` of ``SeedSequence(seed)``.

        Independent children mean adding or changing one sensor leaves the others' noise
        unchanged.
        """
        seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        samples: dict[str, Samples] = {}
        truths: dict[str, Truth] = {}
        for sensor, child in zip(self.sensors, seq.spawn(len(self.sensors)), strict=True):
            samples[sensor.source], truths[sensor.source] = sensor.sample(
                trajectory, np.random.default_rng(child)
            )
        return SyntheticRecording(trajectory, samples, truths)


#: The named sensor suites: the one source of suite names (CLI ``--suite``, benchmarks).
SUITES: dict[str, Callable[[], SensorSuite]] = {
    "standard": SensorSuite.standard,
    "fast_imu": SensorSuite.fast_imu,
    "drifting_mild": SensorSuite.drifting_mild,
    "drifting_severe": SensorSuite.drifting_severe,
}
