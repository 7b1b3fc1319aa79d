"""Analytic vehicle attitude: exact R(t), ω(t), α(t) from smooth Euler-angle signals.

Conventions
-----------
* World frame z up (ISO 8855: x forward, y left, z up for the vehicle body frame).
* Attitude ``R(t) = Rz(ψ) · Ry(θ) · Rx(φ)`` maps vehicle (body) vectors to the world, with yaw
  ψ, pitch θ, roll φ (scipy ``from_euler("ZYX", [ψ, θ, φ])``, intrinsic).
* Body angular velocity ω_b is defined by ``R' = R · hat(ω_b)``; world ``ω_w = R ω_b`` so that
  ``R' = hat(ω_w) · R``.
* Angular acceleration ``α_b = d/dt ω_b`` and ``α_w = d/dt ω_w = R α_b`` (because
  ``d/dt (R ω_b) = R hat(ω_b) ω_b + R ω̇_b`` and ``hat(ω_b) ω_b = 0``).

The Euler rates come in closed form from the `Signal` derivatives; ω and α follow from the
Euler-rate Jacobian and its time derivative, written out below for both frames. Nothing here
uses finite differences.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from fusion import RateSamples
from fusion.quaternion import from_euler_zyx

from . import _quat
from ._signals import Constant, Signal, _as_time_array

__all__ = ["Trajectory", "TruthSamples"]

_FRAMES = ("body", "world")
#: Samples per chunk of vectorised evaluation (≈ 0.5 MB per array: fits in cache).
_CHUNK = 1 << 16


@dataclass(frozen=True, eq=False)
class TruthSamples:
    """Ground truth of a trajectory at sample times (body-frame rates).

    Parameters
    ----------
    times : ndarray, shape (M,)
        Times in seconds.
    rotations : Rotation, length M
        Vehicle-to-world attitude.
    angular_velocity : ndarray, shape (M, 3)
        Body-frame ω in rad/s.
    angular_acceleration : ndarray, shape (M, 3)
        Body-frame α in rad/s².
    """

    times: np.ndarray
    rotations: Rotation
    angular_velocity: np.ndarray = field(repr=False)
    angular_acceleration: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        t = _as_time_array(self.times)
        n_rot = 1 if self.rotations.single else len(self.rotations)
        if self.rotations.single or n_rot != t.size:
            raise ValueError(
                f"Expected `rotations` to have length {t.size} (as `times`), got {n_rot}"
            )
        for name in ("angular_velocity", "angular_acceleration"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (t.size, 3):
                raise ValueError(f"Expected `{name}` to have shape ({t.size}, 3), got {a.shape}")
            object.__setattr__(self, name, a)
        object.__setattr__(self, "times", t)

    def __len__(self) -> int:
        return self.times.size

    def as_rate_samples(self, source: str = "truth") -> RateSamples:
        """The exact body rates as a noiseless `fusion.RateSamples`."""
        return RateSamples(self.times, self.angular_velocity, source)


class Trajectory:
    """Vehicle attitude from yaw, pitch and roll signals over ``[0, duration]``.

    Parameters
    ----------
    yaw, pitch, roll : Signal
        Euler angles in rad as smooth signals of time (see `replay.synth.Signal`).
    duration : float
        Length of the drive in seconds; the trajectory is defined on ``[0, duration]``.
    speed : Signal, optional
        Forward speed in m/s (informative: scenario roll/pitch are built from it).
    name : str
        Label (e.g. the scenario profile).

    Notes
    -----
    All methods take times ``t`` of shape (M,) inside ``[0, duration]`` and are vectorised.
    """

    def __init__(
        self,
        yaw: Signal,
        pitch: Signal,
        roll: Signal,
        duration: float,
        *,
        speed: Signal | None = None,
        name: str = "custom",
    ) -> None:
        for arg, val in (("yaw", yaw), ("pitch", pitch), ("roll", roll)):
            if not isinstance(val, Signal):
                raise TypeError(f"Expected `{arg}` to be a Signal, got {type(val).__name__}")
        duration = float(duration)
        if not np.isfinite(duration) or duration <= 0:
            raise ValueError(f"Expected `duration` to be positive and finite, got {duration}")
        self.yaw, self.pitch, self.roll = yaw, pitch, roll
        self.speed = Constant(0.0) if speed is None else speed
        self._duration = duration
        self.name = name

    def __repr__(self) -> str:
        return f"Trajectory(name={self.name!r}, duration={self._duration})"

    @property
    def duration(self) -> float:
        """Length of the drive in seconds."""
        return self._duration

    def _times(self, t: object) -> np.ndarray:
        t = _as_time_array(t)
        if t.size:
            i_lo, i_hi = int(np.argmin(t)), int(np.argmax(t))
            if t[i_lo] < 0.0 or t[i_hi] > self._duration:
                i = i_lo if t[i_lo] < 0.0 else i_hi
                raise ValueError(
                    f"Expected `t` within [0, {self._duration}] (the drive), got {t[i]} "
                    f"at index {i}"
                )
        return t

    def _euler(self, t: np.ndarray, order: int) -> np.ndarray:
        """Euler derivatives, shape (3, order + 1, M): angle-major so rows are contiguous."""
        cache: dict[int, np.ndarray] = {}
        # Pitch and roll first: they need the speed and yaw to one order higher, and the
        # shared cache then serves the yaw itself without recomputation.
        pitch = self.pitch._eval(t, order, cache)
        roll = self.roll._eval(t, order, cache)
        return np.stack([self.yaw._eval(t, order, cache), pitch, roll])

    def _chunked(self, t: object, width: int, fn: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Apply ``fn(t_chunk) -> (m, width)`` over cache-sized chunks of `t`, stacked (M, width).

        Every step is elementwise in time, so chunking changes nothing but speed: arrays of
        `_CHUNK` samples stay in cache instead of streaming 30 MB arrays through memory.
        """
        t = self._times(t)
        out = np.empty((t.size, width))
        for i in range(0, t.size, _CHUNK):
            out[i : i + _CHUNK] = fn(t[i : i + _CHUNK])
        return out

    def euler(self, t: object, order: int = 0) -> np.ndarray:
        """Yaw, pitch, roll and their time derivatives.

        Parameters
        ----------
        t : array_like, shape (M,)
            Times in seconds.
        order : int
            Highest derivative.

        Returns
        -------
        ndarray, shape (order + 1, M, 3)
            ``[k, :, j]`` is the ``k``-th derivative of angle ``j`` (yaw, pitch, roll), rad/sᵏ.
        """
        order = int(order)
        if order < 0:
            raise ValueError(f"Expected `order` to be a non-negative integer, got {order}")
        flat = self._chunked(
            t, 3 * (order + 1), lambda tc: self._euler(tc, order).reshape(-1, tc.size).T
        )
        # flat[:, j * (order + 1) + k] is derivative k of angle j.
        return np.ascontiguousarray(flat.reshape(-1, 3, order + 1).transpose(2, 0, 1))

    def quaternions(self, t: object) -> np.ndarray:
        """Attitude quaternions (M, 4), scalar last, sign-continuous along `t`."""

        def fn(tc: np.ndarray) -> np.ndarray:
            e = self._euler(tc, 0)
            return from_euler_zyx(e[0, 0], e[1, 0], e[2, 0])

        return _quat.continuous(self._chunked(t, 4, fn))

    def attitude(self, t: object) -> Rotation:
        """Vehicle-to-world attitude ``Rz(ψ) Ry(θ) Rx(φ)`` at times `t` (length M)."""
        return Rotation.from_quat(self.quaternions(t))

    def angular_velocity(self, t: object, frame: str = "body") -> np.ndarray:
        """Angular velocity (M, 3) in rad/s, in the ``"body"`` or ``"world"`` frame."""
        frame = _check_frame(frame)
        return self._chunked(t, 3, lambda tc: _omega(self._euler(tc, 1), frame))

    def angular_acceleration(self, t: object, frame: str = "body") -> np.ndarray:
        """Angular acceleration (M, 3) in rad/s², in the ``"body"`` or ``"world"`` frame."""
        frame = _check_frame(frame)
        return self._chunked(t, 3, lambda tc: _alpha(self._euler(tc, 2), frame))

    def planar_acceleration(self, t: object) -> np.ndarray:
        """Longitudinal and lateral acceleration of the vehicle (M, 2) in m/s².

        ``a_lon = v'`` (forward speed rate) and ``a_lat = v ψ'`` (centripetal, positive to the
        left, ISO 8855) from the `speed` and `yaw` signals in closed form. This is the
        horizontal specific force an accelerometer sees on top of gravity; a drive without a
        speed signal has both zero.
        """

        def fn(tc: np.ndarray) -> np.ndarray:
            cache: dict[int, np.ndarray] = {}
            v = self.speed._eval(tc, 1, cache)
            dpsi = self.yaw._eval(tc, 1, cache)[1]
            return np.column_stack((v[1], v[0] * dpsi))

        return self._chunked(t, 2, fn)

    def evaluate(self, t: object) -> TruthSamples:
        """Attitude, body ω and body α at `t` from one evaluation of the Euler signals."""
        t = self._times(t)

        def fn(tc: np.ndarray) -> np.ndarray:
            e = self._euler(tc, 2)
            q = from_euler_zyx(e[0, 0], e[1, 0], e[2, 0])
            return np.concatenate((q, _omega(e, "body"), _alpha(e, "body")), axis=1)

        out = self._chunked(t, 10, fn)
        rot = Rotation.from_quat(_quat.continuous(out[:, :4]))
        return TruthSamples(t, rot, out[:, 4:7], out[:, 7:10])

    def sample(self, rate: float) -> TruthSamples:
        """`evaluate` on the uniform grid ``0, 1/rate, …`` up to `duration`."""
        rate = float(rate)
        if not np.isfinite(rate) or rate <= 0:
            raise ValueError(f"Expected `rate` to be positive and finite (Hz), got {rate}")
        n = int(np.floor(self._duration * rate + 1e-9)) + 1
        return self.evaluate(np.arange(n) / rate)


def _check_frame(frame: str) -> str:
    if frame not in _FRAMES:
        raise ValueError(f"Expected `frame` to be one of {_FRAMES}, got {frame!r}")
    return frame


def _omega(e: np.ndarray, frame: str) -> np.ndarray:
    """ω (M, 3) from Euler angles and rates, ``e`` of shape (3 angles, ≥2, M)."""
    (psi, dpsi), (th, dth), (ph, dph) = e[0, :2], e[1, :2], e[2, :2]
    out = np.empty((e.shape[2], 3))
    if frame == "body":
        # ω_b = φ' e_x + θ' Rx(φ)ᵀ e_y + ψ' (Ry(θ) Rx(φ))ᵀ e_z
        cth, sth, cph, sph = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
        out[:, 0] = dph - dpsi * sth
        out[:, 1] = dth * cph + dpsi * cth * sph
        out[:, 2] = -dth * sph + dpsi * cth * cph
    else:
        # ω_w = ψ' e_z + θ' Rz(ψ) e_y + φ' Rz(ψ) Ry(θ) e_x
        cpsi, spsi, cth, sth = np.cos(psi), np.sin(psi), np.cos(th), np.sin(th)
        out[:, 0] = -dth * spsi + dph * cpsi * cth
        out[:, 1] = dth * cpsi + dph * spsi * cth
        out[:, 2] = dpsi - dph * sth
    return out


def _alpha(e: np.ndarray, frame: str) -> np.ndarray:
    """α = d/dt ω (M, 3) from Euler derivatives, ``e`` of shape (3 angles, ≥3, M)."""
    (psi, dpsi, ddpsi), (th, dth, ddth), (ph, dph, ddph) = e[0, :3], e[1, :3], e[2, :3]
    out = np.empty((e.shape[2], 3))
    if frame == "body":
        cth, sth, cph, sph = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
        # Product rule on each term of `_omega` (body).
        out[:, 0] = ddph - ddpsi * sth - dpsi * dth * cth
        out[:, 1] = (
            ddth * cph
            - dth * dph * sph
            + ddpsi * cth * sph
            - dpsi * dth * sth * sph
            + dpsi * dph * cth * cph
        )
        out[:, 2] = (
            -ddth * sph
            - dth * dph * cph
            + ddpsi * cth * cph
            - dpsi * dth * sth * cph
            - dpsi * dph * cth * sph
        )
    else:
        cpsi, spsi, cth, sth = np.cos(psi), np.sin(psi), np.cos(th), np.sin(th)
        # Product rule on each term of `_omega` (world).
        out[:, 0] = (
            -ddth * spsi
            - dth * dpsi * cpsi
            + ddph * cpsi * cth
            - dph * dpsi * spsi * cth
            - dph * dth * cpsi * sth
        )
        out[:, 1] = (
            ddth * cpsi
            - dth * dpsi * spsi
            + ddph * spsi * cth
            + dph * dpsi * cpsi * cth
            - dph * dth * spsi * sth
        )
        out[:, 2] = ddpsi - ddph * sth - dph * dth * cth
    return out
