"""Seeded random drives: city, highway, aggressive and static `Trajectory` scenarios.

A drive is built from physically motivated pieces, each a smooth `Signal`:

* speed: piecewise-constant target speeds joined by logistic steps (m/s);
* yaw: turns (logistic steps of ±`turn_angle`) plus lane changes (sech² heading bumps of
  height ``W / (2 τ v)``, the heading of a ``W``-wide tanh lateral offset at speed ``v``);
  turns are widened so their peak lateral acceleration ``v ψ'`` stays below a limit;
* pitch: road grade steps, slow undulation sinusoids, squat/dive ``−k_p v'`` and road noise;
* roll: lean out of turns ``k_r v ψ'`` (proportional to lateral acceleration) and road noise.

Sign conventions follow ISO 8855 (x forward, y left, z up), so positive roll lowers the right
side (the lean in a left turn) and positive pitch lowers the nose (the dive when braking).
The result is near-geodesic over a second or two but curves and twists over the whole drive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._signals import Constant, Signal, Sinusoid, TanhTrain
from ._truth import Trajectory

__all__ = ["PROFILES", "DriveProfile", "make_drive"]

_DEG = np.pi / 180.0
#: Lateral offset y = (W/2)(1 + tanh u) has peak |y''| = (W/2τ²)·max|tanh''| = (2/(3√3))·W/τ².
_LANE_ACC_FACTOR = 2.0 / (3.0 * np.sqrt(3.0))


@dataclass(frozen=True)
class DriveProfile:
    """Parameters of a random drive (see `make_drive`). Intervals are mean gaps in seconds.

    Ranges ``(lo, hi)`` are sampled uniformly. Angles in rad, speeds m/s, widths ``τ`` s.
    """

    name: str
    speed_range: tuple[float, float] = (5.0, 14.0)
    speed_change_interval: float = 15.0
    speed_change_width: tuple[float, float] = (1.5, 4.0)
    turn_interval: float = 20.0
    turn_angle: tuple[float, float] = (20 * _DEG, 90 * _DEG)
    turn_width: tuple[float, float] = (1.0, 2.5)
    max_lateral_acceleration: float = 4.0
    lane_change_interval: float = 25.0
    lane_width: float = 3.5
    lane_change_width: tuple[float, float] = (0.8, 1.5)
    grade_interval: float = 30.0
    grade: tuple[float, float] = (-4 * _DEG, 4 * _DEG)
    grade_width: tuple[float, float] = (2.0, 6.0)
    undulation_amplitude: tuple[float, float] = (0.1 * _DEG, 0.5 * _DEG)
    undulation_frequency: tuple[float, float] = (0.02, 0.2)
    n_undulations: int = 2
    road_noise_amplitude: tuple[float, float] = (0.02 * _DEG, 0.15 * _DEG)
    road_noise_frequency: tuple[float, float] = (0.8, 3.0)
    n_road_noise: int = 3
    roll_gain: float = 0.006  # rad per m/s² of lateral acceleration (≈ 3.4°/g)
    pitch_gain: float = 0.004  # rad per m/s² of longitudinal acceleration (≈ 2.2°/g)
    static: bool = False
    static_tilt: float = 3 * _DEG  # |pitch|, |roll| bound of a parked vehicle


#: Built-in profiles for `make_drive`.
PROFILES: dict[str, DriveProfile] = {
    "city": DriveProfile("city"),
    "highway": DriveProfile(
        "highway",
        speed_range=(22.0, 34.0),
        speed_change_interval=40.0,
        speed_change_width=(4.0, 10.0),
        turn_interval=40.0,
        turn_angle=(3 * _DEG, 20 * _DEG),
        turn_width=(5.0, 15.0),
        max_lateral_acceleration=2.0,
        lane_change_interval=20.0,
        lane_change_width=(1.5, 3.0),
        grade_interval=60.0,
        grade=(-3 * _DEG, 3 * _DEG),
        grade_width=(8.0, 20.0),
        road_noise_amplitude=(0.01 * _DEG, 0.08 * _DEG),
        road_noise_frequency=(1.0, 3.0),
    ),
    "aggressive": DriveProfile(
        "aggressive",
        speed_range=(6.0, 25.0),
        speed_change_interval=6.0,
        speed_change_width=(0.8, 2.0),
        turn_interval=8.0,
        turn_angle=(30 * _DEG, 120 * _DEG),
        turn_width=(0.6, 1.5),
        max_lateral_acceleration=7.0,
        lane_change_interval=6.0,
        lane_change_width=(0.5, 1.0),
        grade_interval=15.0,
        grade=(-6 * _DEG, 6 * _DEG),
        grade_width=(1.0, 3.0),
        undulation_amplitude=(0.3 * _DEG, 1.0 * _DEG),
        road_noise_amplitude=(0.05 * _DEG, 0.4 * _DEG),
        road_noise_frequency=(1.0, 4.0),
        n_road_noise=4,
        roll_gain=0.009,
        pitch_gain=0.006,
    ),
    "static": DriveProfile("static", static=True),
}


def _uniform(rng: np.random.Generator, bounds: tuple[float, float], n: int) -> np.ndarray:
    return rng.uniform(bounds[0], bounds[1], n)


def _event_times(rng: np.random.Generator, duration: float, mean_gap: float) -> np.ndarray:
    """Event centres in ``[0, duration]``: gaps ``mean_gap/2 + Exp(mean_gap/2)``.

    The half-mean floor keeps events from piling up (a turn every 0.1 s is not a drive).
    """
    if not np.isfinite(mean_gap) or mean_gap <= 0:
        return np.zeros(0)
    n = int(np.ceil(duration / (0.5 * mean_gap))) + 1  # enough: every gap ≥ mean_gap/2
    gaps = 0.5 * mean_gap + rng.exponential(0.5 * mean_gap, n)
    times = np.cumsum(gaps) - rng.uniform(0.0, mean_gap)  # random phase of the first event
    return times[(times >= 0.0) & (times <= duration)]


def _sinusoids(
    rng: np.random.Generator,
    n: int,
    amplitude: tuple[float, float],
    frequency: tuple[float, float],
) -> Sinusoid:
    return Sinusoid(
        _uniform(rng, amplitude, n) * rng.choice([-1.0, 1.0], n),
        _uniform(rng, frequency, n),
        rng.uniform(0.0, 2.0 * np.pi, n),
    )


def make_drive(
    duration: float,
    seed: int | np.random.Generator = 0,
    profile: str | DriveProfile = "city",
) -> Trajectory:
    """A seeded random vehicle drive of `duration` seconds.

    Parameters
    ----------
    duration : float
        Length in seconds (> 0).
    seed : int or numpy Generator
        Randomness; the same seed and profile give the same drive.
    profile : str or DriveProfile
        One of `PROFILES` (``"city"``, ``"highway"``, ``"aggressive"``, ``"static"``) or custom
        parameters. ``"static"`` is a parked vehicle: constant attitude, ω = α = 0 exactly.

    Returns
    -------
    Trajectory
        With ``trajectory.speed`` the forward speed signal.
    """
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise ValueError(f"Expected `profile` to be one of {sorted(PROFILES)}, got {profile!r}")
        prof = PROFILES[profile]
    elif isinstance(profile, DriveProfile):
        prof = profile
    else:
        raise TypeError(
            f"Expected `profile` to be a str or DriveProfile, got {type(profile).__name__}"
        )
    duration = float(duration)
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"Expected `duration` to be positive and finite, got {duration}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    yaw0 = rng.uniform(-np.pi, np.pi)
    if prof.static:
        pitch0, roll0 = rng.uniform(-prof.static_tilt, prof.static_tilt, 2)
        return Trajectory(
            Constant(yaw0), Constant(pitch0), Constant(roll0), duration, name=prof.name
        )

    speed = _speed_signal(rng, duration, prof)
    yaw = Constant(yaw0) + _yaw_signal(rng, duration, prof, speed)
    grades = _step_sequence(rng, duration, prof.grade_interval, prof.grade, prof.grade_width)
    pitch = (
        grades
        + _sinusoids(rng, prof.n_undulations, prof.undulation_amplitude, prof.undulation_frequency)
        + _sinusoids(rng, prof.n_road_noise, prof.road_noise_amplitude, prof.road_noise_frequency)
        + (-prof.pitch_gain) * speed.derivative(1)
    )
    roll = prof.roll_gain * speed * yaw.derivative(1) + _sinusoids(
        rng, prof.n_road_noise, prof.road_noise_amplitude, prof.road_noise_frequency
    )
    return Trajectory(yaw, pitch, roll, duration, speed=speed, name=prof.name)


def _step_sequence(
    rng: np.random.Generator,
    duration: float,
    interval: float,
    levels: tuple[float, float],
    widths: tuple[float, float],
) -> TanhTrain:
    """Level + logistic steps between random levels in `levels` (e.g. speeds, grades)."""
    centers = _event_times(rng, duration, interval)
    targets = _uniform(rng, levels, centers.size + 1)
    # A step centred at t=c starts rising ~19 τ before; put the initial level in as a step far
    # in the past (centre −1e6 s, width 1 s) so the signal is a TanhTrain throughout.
    return TanhTrain(
        np.concatenate(([-1e6], centers)),
        np.concatenate(([1.0], _uniform(rng, widths, centers.size))),
        np.concatenate((targets[:1], np.diff(targets))),
    )


def _speed_signal(rng: np.random.Generator, duration: float, prof: DriveProfile) -> TanhTrain:
    return _step_sequence(
        rng, duration, prof.speed_change_interval, prof.speed_range, prof.speed_change_width
    )


def _yaw_signal(
    rng: np.random.Generator, duration: float, prof: DriveProfile, speed: Signal
) -> TanhTrain:
    turns = _event_times(rng, duration, prof.turn_interval)
    angles = _uniform(rng, prof.turn_angle, turns.size) * rng.choice([-1.0, 1.0], turns.size)
    widths = _uniform(rng, prof.turn_width, turns.size)
    # Peak yaw rate of a step is |A|/(2τ); widen so v·ψ' ≤ max lateral acceleration.
    v_turn = speed(turns) if turns.size else np.zeros(0)
    widths = np.maximum(widths, np.abs(angles) * v_turn / (2.0 * prof.max_lateral_acceleration))

    lanes = _event_times(rng, duration, prof.lane_change_interval)
    lane_widths = _uniform(rng, prof.lane_change_width, lanes.size)
    # Widen so the lane change's own peak lateral acceleration stays below the limit.
    lane_widths = np.maximum(
        lane_widths, np.sqrt(_LANE_ACC_FACTOR * prof.lane_width / prof.max_lateral_acceleration)
    )
    v_lane = speed(lanes) if lanes.size else np.zeros(0)
    # Heading of lateral offset (W/2)(1 + tanh u) at speed v: atan(W sech²u / (2τv)) ≈ bump.
    heights = (
        np.arctan(prof.lane_width / (2.0 * lane_widths * v_lane))
        * rng.choice([-1.0, 1.0], lanes.size)
        if lanes.size
        else np.zeros(0)
    )
    return TanhTrain(turns, widths, angles, lanes, lane_widths, heights)
