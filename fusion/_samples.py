"""Vectorised sample containers: what `ingest` produces and the smoother consumes.

One container holds the samples of one source (an IMU, a camera, a gyro), as arrays, never as
per-sample Python objects. Times are seconds on one common clock (the bus's timestamps).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ._so3 import as_times

__all__ = ["OrientationSamples", "RateSamples", "SpeedSamples"]


@dataclass(frozen=True)
class OrientationSamples:
    """Attitude samples of one source, already in the vehicle frame.

    Parameters
    ----------
    times : array_like, shape (N,)
        Sample times in seconds. Need not be sorted; the smoother sorts and counts.
    rotations : Rotation, length N
        Vehicle-to-world attitude at each time.
    source : str
        Name of the source (``"imu"``, ``"camera"``, ...); the smoother looks up its noise.
    """

    times: np.ndarray
    rotations: Rotation
    source: str = "imu"

    def __post_init__(self) -> None:
        t = as_times(self.times, minimum=0, increasing=False)
        if not isinstance(self.rotations, Rotation):
            raise TypeError(
                f"Expected `rotations` to be a scipy Rotation, got {type(self.rotations).__name__}"
            )
        n_rot = 1 if self.rotations.single else len(self.rotations)
        if self.rotations.single or n_rot != t.size:
            raise ValueError(
                f"Expected `rotations` to have length {t.size} (as `times`), got {n_rot}"
            )
        object.__setattr__(self, "times", t)

    def __len__(self) -> int:
        return self.times.size

    def select(self, mask: np.ndarray) -> OrientationSamples:
        """Samples where the boolean or integer index `mask` selects, same source."""
        return OrientationSamples(self.times[mask], self.rotations[mask], self.source)


@dataclass(frozen=True)
class RateSamples:
    """Angular-rate (gyro) samples of one source, body frame of the vehicle, rad/s.

    Parameters
    ----------
    times : array_like, shape (N,)
        Sample times in seconds.
    rates : array_like, shape (N, 3)
        Body-frame angular velocity in rad/s (already rotated into the vehicle frame).
    source : str
        Name of the source; the smoother looks up its noise.
    """

    times: np.ndarray
    rates: np.ndarray = field(repr=False)
    source: str = "gyro"

    def __post_init__(self) -> None:
        t = as_times(self.times, minimum=0, increasing=False)
        w = np.asarray(self.rates, dtype=float)
        if w.shape != (t.size, 3):
            raise ValueError(f"Expected `rates` to have shape ({t.size}, 3), got {w.shape}")
        bad = np.argwhere(~np.isfinite(w))
        if bad.size:
            i = bad[0, 0]
            raise ValueError(f"Expected `rates` to be finite, got {w[i].tolist()} at index {i}")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "rates", w)

    def __len__(self) -> int:
        return self.times.size

    def select(self, mask: np.ndarray) -> RateSamples:
        """Samples where `mask` selects, same source."""
        return RateSamples(self.times[mask], self.rates[mask], self.source)


@dataclass(frozen=True)
class SpeedSamples:
    """Forward-speed samples of the vehicle (wheel speed, odometry), m/s.

    The smoother's levelling model of a drifting AHRS uses them: an AHRS that levels with
    its accelerometer takes the centripetal (speed × yaw rate) and longitudinal (speed rate)
    acceleration for gravity, and the speed makes both known.

    Parameters
    ----------
    times : array_like, shape (N,)
        Sample times in seconds (same clock as the attitude and gyro samples).
    speed : array_like, shape (N,)
        Forward speed in m/s, signed (negative when reversing). A constant scale error (tyre
        radius) is absorbed by the levelling gain the smoother fits.
    source : str
        Name of the source (default ``"speed"``).
    """

    times: np.ndarray
    speed: np.ndarray = field(repr=False)
    source: str = "speed"

    def __post_init__(self) -> None:
        t = as_times(self.times, minimum=0, increasing=False)
        v = np.asarray(self.speed, dtype=float)
        if v.shape != t.shape:
            raise ValueError(
                f"Expected `speed` to have shape {t.shape} (as `times`), got {v.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ValueError(f"Expected `speed` to be finite, got {v[bad[0]]} at index {bad[0]}")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "speed", v)

    def __len__(self) -> int:
        return self.times.size

    def select(self, mask: np.ndarray) -> SpeedSamples:
        """Samples where `mask` selects, same source."""
        return SpeedSamples(self.times[mask], self.speed[mask], self.source)
