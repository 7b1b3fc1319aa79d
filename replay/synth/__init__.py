"""Synthetic drives and sensors: exact attitude truth and seeded IMU, gyro, camera and wheel-speed
samples.

* `Trajectory` — analytic vehicle attitude ``R = Rz(ψ) Ry(θ) Rx(φ)`` with exact ω and α (body
  and world frames) from closed-form Euler-angle derivatives; built from smooth `Signal` s.
* `make_drive` — seeded random drives (``"city"``, ``"highway"``, ``"aggressive"``,
  ``"static"``; see `PROFILES`, `DriveProfile`).
* `simulate` — the one seed rule: (duration, seed, profile, suite) → drive and samples, used
  by ``nearcubic synth``, ``play --synth`` and ``validate`` alike (`seed_sequences`,
  `sensor_suite`, `SUITE_ALIASES`).
* `AttitudeSensor`, `AhrsSensor`, `GyroSensor`, `CameraSensor`, `SpeedSensor`, `SensorSuite` —
  seeded sensor models that return `fusion.OrientationSamples` / `fusion.RateSamples` /
  `fusion.SpeedSamples` and the injected truth (`AhrsTruth` holds a drifting AHRS's heading,
  tilt and offset states, `SpeedTruth` a wheel speed's). `SUITES` names the suites:
  ``standard``, ``fast_imu``, ``drifting_mild``, ``drifting_severe`` (the drifting ones with
  a 50 Hz wheel speed).
* `truth_table`, `write_truth_csv`, `read_truth_csv` — truth as a table / CSV file.

Examples
--------
The drive and samples ``nearcubic synth --duration 60 --seed 1 --suite standard`` encodes:

>>> from replay.synth import simulate
>>> rec = simulate(60.0, seed=1, profile="city", suite="standard")
>>> truth = rec.trajectory.evaluate(rec.samples["imu"].times)

The parts, with seeds of your own:

>>> from replay.synth import SensorSuite, make_drive
>>> drive = make_drive(60.0, seed=1, profile="city")
>>> rec = SensorSuite.standard().sample(drive, seed=2)
>>> sorted(rec.samples)
['camera', 'gyro', 'imu']
>>> truth = drive.evaluate(rec.truths["imu"].true_times)
"""

from ._io import TRUTH_COLUMNS, read_truth_csv, truth_from_table, truth_table, write_truth_csv
from ._scenarios import PROFILES, DriveProfile, make_drive
from ._sensors import (
    SUITES,
    AhrsSensor,
    AhrsTruth,
    AttitudeSensor,
    CameraSensor,
    GyroSensor,
    OrientationTruth,
    RateTruth,
    SensorSuite,
    SpeedSensor,
    SpeedTruth,
    SyntheticRecording,
)
from ._signals import Constant, Signal, Sinusoid, TanhTrain
from ._simulate import SUITE_ALIASES, seed_sequences, sensor_suite, simulate
from ._truth import Trajectory, TruthSamples

__all__ = [
    "PROFILES",
    "SUITES",
    "SUITE_ALIASES",
    "TRUTH_COLUMNS",
    "AhrsSensor",
    "AhrsTruth",
    "AttitudeSensor",
    "CameraSensor",
    "Constant",
    "DriveProfile",
    "GyroSensor",
    "OrientationTruth",
    "RateTruth",
    "SensorSuite",
    "Signal",
    "Sinusoid",
    "SpeedSensor",
    "SpeedTruth",
    "SyntheticRecording",
    "TanhTrain",
    "Trajectory",
    "TruthSamples",
    "make_drive",
    "read_truth_csv",
    "seed_sequences",
    "sensor_suite",
    "simulate",
    "truth_from_table",
    "truth_table",
    "write_truth_csv",
]
