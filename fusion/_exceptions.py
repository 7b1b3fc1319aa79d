"""Exceptions and warnings of `fusion`.

::

    ValueError
     ├── ConjugateIntervalError   an interval reaches the conjugacy limit a·h ≥ π
     ├── FarFromGeodesicError     a sample is a half-turn (SO(3)) or a quarter-turn (Sᵐ) from γ
     ├── OutsideTracksError       an estimate was asked for in a gap or outside the data
     └── GyroGapError             a gyro gap inside a track is longer than the bridge limit
    UserWarning
     ├── PoorApproximationWarning µ_γ(D) is so large that the linearisation is poor
     └── UnobservableHeadingWarning a drifting source's heading has no absolute reference

All errors are `ValueError`s, so ``except ValueError`` catches every bad-input case.
"""

__all__ = [
    "ConjugateIntervalError",
    "FarFromGeodesicError",
    "GyroGapError",
    "OutsideTracksError",
    "PoorApproximationWarning",
    "UnobservableHeadingWarning",
]


class ConjugateIntervalError(ValueError):
    """An interval is too long for the geodesic's speed: the bi-Jacobi system is singular."""


class FarFromGeodesicError(ValueError):
    """A sample is outside the domain of the quasi-exponential's inverse around γ."""


class OutsideTracksError(ValueError):
    """An estimate was requested where there is none: in a gap, or outside the data."""


class PoorApproximationWarning(UserWarning):
    """The data lie so far from the geodesic that the nearly cubic approximation is poor."""


class GyroGapError(ValueError):
    """The gyro has a gap longer than the bridge limit inside the track (see
    `fusion.smoother.gyro_gaps`)."""


class UnobservableHeadingWarning(UserWarning):
    """A drifting source's heading offset has no absolute reference in the track."""
