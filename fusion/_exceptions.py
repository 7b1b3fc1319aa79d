"""Exceptions and warnings of `fusion`.

::

    ValueError
     ├── ConjugateIntervalError   an interval reaches the conjugacy limit a·h ≥ π
     ├── FarFromGeodesicError     a sample is a half-turn (SO(3)) or a quarter-turn (Sᵐ) from γ
     └── OutsideTracksError       an estimate was asked for in a gap or outside the data
    UserWarning
     └── PoorApproximationWarning µ_γ(D) is so large that the linearisation is poor

All errors are `ValueError`s, so ``except ValueError`` catches every bad-input case.
"""

__all__ = [
    "ConjugateIntervalError",
    "FarFromGeodesicError",
    "OutsideTracksError",
    "PoorApproximationWarning",
]


class ConjugateIntervalError(ValueError):
    """An interval is too long for the geodesic's speed: the bi-Jacobi system is singular."""


class FarFromGeodesicError(ValueError):
    """A sample is outside the domain of the quasi-exponential's inverse around γ."""


class OutsideTracksError(ValueError):
    """An estimate was requested where there is none: in a gap, or outside the data."""


class PoorApproximationWarning(UserWarning):
    """The data lie so far from the geodesic that the nearly cubic approximation is poor."""
