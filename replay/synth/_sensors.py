"""Seeded sensor models: IMU attitude, gyro and AprilTag camera poses from a `Trajectory`.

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
* Camera flips model the IPPE two-fold ambiguity of a planar tag pose: the tag's tilt is
  reflected about the line of sight, i.e. the pose is rotated by 20°–60° about an axis
  perpendicular to the optical axis. In the vehicle attitude that is a body-frame rotation
  about an axis perpendicular to the camera's optical axis expressed in the vehicle frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples, RateSamples
from fusion.quaternion import qconj, qexp, qlog, qmul

from . import _quat
from ._truth import Trajectory

__all__ = [
    "AttitudeSensor",
    "CameraSensor",
    "GyroSensor",
    "OrientationTruth",
    "RateTruth",
    "SensorSuite",
    "SyntheticRecording",
]

_DEG = np.pi / 180.0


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
    """

    true_times: np.ndarray
    rotations: Rotation
    noise: np.ndarray = field(repr=False)
    errors: np.ndarray = field(repr=False)
    flipped: np.ndarray = field(repr=False)
    flip_rotvecs: np.ndarray = field(repr=False)
    gaps: np.ndarray = field(repr=False)

    def __len__(self) -> int:
        return self.true_times.size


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
        # Count open gaps at each sample with a difference array: O(N + K), no per-gap pass.
        opened = np.zeros(times.size + 1)
        np.add.at(opened, np.searchsorted(times, gaps[:, 0], side="left"), 1.0)
        np.add.at(opened, np.searchsorted(times, gaps[:, 1], side="left"), -1.0)
        return gaps, np.cumsum(opened[:-1]) < 0.5

    def _stamps(self, times: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        jitter = rng.normal(0.0, self.jitter_std, times.size) if self.jitter_std > 0 else 0.0
        return times + self.latency + jitter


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
        r_grid, r_noise, r_flip, r_drop, r_jitter = _rng(rng).spawn(5)
        times = self._grid(trajectory.duration, r_grid)
        q_true = trajectory.quaternions(times)
        noise = r_noise.normal(0.0, self.noise_std, (times.size, 3))
        flips = self._flips(times.size, r_flip)
        flipped = np.any(flips != 0.0, axis=1)
        q = q_true.copy()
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
        stamps = self._stamps(times, r_jitter)
        samples = OrientationSamples(stamps[keep], Rotation.from_quat(q[keep]), self.source)
        truth = OrientationTruth(
            true_times=times[keep],
            rotations=Rotation.from_quat(q_true[keep]),
            noise=noise[keep],
            errors=errors[keep],
            flipped=flipped[keep],
            flip_rotvecs=flips[keep],
            gaps=gaps,
        )
        return samples, truth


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
    quantization, source, dropout_rate, dropout_length, jitter_std, latency, phase
        As for `AttitudeSensor`.
    """

    rate: float = 30.0
    source: str = "camera"
    noise_std: float = 1.0 * _DEG
    flip_probability: float = 0.02
    flip_angle: tuple[float, float] = (20 * _DEG, 60 * _DEG)
    optical_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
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


Sensor = AttitudeSensor | CameraSensor | GyroSensor


@dataclass(frozen=True, eq=False)
class SyntheticRecording:
    """Samples of every sensor of a suite plus the truth behind them.

    Attributes
    ----------
    trajectory : Trajectory
        The drive.
    samples : dict of str to OrientationSamples or RateSamples
        Keyed by sensor `source`, in suite order.
    truths : dict of str to OrientationTruth or RateTruth
        Keyed like `samples`.
    """

    trajectory: Trajectory
    samples: dict[str, OrientationSamples | RateSamples]
    truths: dict[str, OrientationTruth | RateTruth]

    @property
    def orientations(self) -> list[OrientationSamples]:
        """The attitude sources (IMU, camera, ...), suite order."""
        return [s for s in self.samples.values() if isinstance(s, OrientationSamples)]

    @property
    def rates(self) -> list[RateSamples]:
        """The gyro sources, suite order."""
        return [s for s in self.samples.values() if isinstance(s, RateSamples)]


@dataclass(frozen=True)
class SensorSuite:
    """A set of sensors sampled together with independent, reproducible randomness.

    Parameters
    ----------
    sensors : tuple of AttitudeSensor, CameraSensor, GyroSensor
        Sources must have distinct `source` names.
    """

    sensors: tuple[Sensor, ...]

    def __post_init__(self) -> None:
        names = [s.source for s in self.sensors]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"Expected distinct sensor `source` names, got duplicates {dup}")
        for s in self.sensors:
            if not isinstance(s, AttitudeSensor | CameraSensor | GyroSensor):
                raise TypeError(f"Expected sensors, got {type(s).__name__}")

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

    def sample(
        self, trajectory: Trajectory, seed: int | np.random.SeedSequence = 0
    ) -> SyntheticRecording:
        """Sample every sensor; sensor ``i`` uses child ``i`` of ``SeedSequence(seed)``.

        Independent children mean adding or changing one sensor leaves the others' noise
        unchanged.
        """
        seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        samples: dict[str, OrientationSamples | RateSamples] = {}
        truths: dict[str, OrientationTruth | RateTruth] = {}
        for sensor, child in zip(self.sensors, seq.spawn(len(self.sensors)), strict=True):
            samples[sensor.source], truths[sensor.source] = sensor.sample(
                trajectory, np.random.default_rng(child)
            )
        return SyntheticRecording(trajectory, samples, truths)
