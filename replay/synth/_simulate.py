"""`simulate`: the one rule from (duration, seed, profile, suite) to a drive and its samples.

``nearcubic synth``, ``nearcubic play --synth`` and ``nearcubic validate`` (and
:func:`replay.validate.drive_frames`) all build their drive here, so the same seed, profile,
suite and duration give the same truth and the same samples in every command.

The seed scheme: ``SeedSequence(seed)`` spawns two children, the first seeds the drive
(`make_drive`), the second the sensors (`SensorSuite.sample`, which spawns one child per
sensor). Independent streams: changing the suite leaves the drive unchanged.
"""

from __future__ import annotations

import numpy as np

from ._scenarios import DriveProfile, make_drive
from ._sensors import SUITES, SensorSuite, SyntheticRecording

__all__ = ["SUITE_ALIASES", "seed_sequences", "sensor_suite", "simulate"]

#: Other spellings of `SUITES` names (``fast`` predates the registry; the CLI accepts it).
SUITE_ALIASES = {"fast": "fast_imu"}


def sensor_suite(name: str) -> SensorSuite:
    """The `SUITES` suite called `name` (or one of its `SUITE_ALIASES`)."""
    key = SUITE_ALIASES.get(name, name)
    if key not in SUITES:
        raise ValueError(
            f"Expected `suite` to be one of {list(SUITES)} (or an alias in "
            f"{sorted(SUITE_ALIASES)}), got {name!r}"
        )
    return SUITES[key]()


def seed_sequences(seed: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """(drive, sensors): the two children of ``SeedSequence(seed)`` `simulate` uses."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"Expected `seed` to be a non-negative integer, got {seed!r}")
    drive, sensors = np.random.SeedSequence(int(seed)).spawn(2)
    return drive, sensors


def simulate(
    duration: float,
    seed: int = 0,
    profile: str | DriveProfile = "city",
    suite: str = "standard",
) -> SyntheticRecording:
    """A seeded drive of `duration` s sampled by the sensor suite `suite`.

    Parameters
    ----------
    duration : float
        Drive seconds (> 0).
    seed : int
        Non-negative; see the module docstring for how it seeds the drive and the sensors.
    profile : str or DriveProfile
        Drive profile (`PROFILES`).
    suite : str
        A `SUITES` name (or alias, `SUITE_ALIASES`).

    Returns
    -------
    SyntheticRecording
        ``recording.trajectory`` is the drive (the truth).
    """
    sensors = sensor_suite(suite)
    drive_seq, sensor_seq = seed_sequences(seed)
    drive = make_drive(duration, np.random.default_rng(drive_seq), profile)
    return sensors.sample(drive, sensor_seq)
