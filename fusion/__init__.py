"""Pure maths on arrays: geodesics, nearly cubic splines on SO(3) and Sᵐ, smoothing.

No I/O and no CAN here; `ingest` produces the sample containers, `replay` consumes results.

Public API
----------
Geodesic, SphereGeodesic
    Geodesics of bi-invariant SO(3) and of Sᵐ, with least-squares ``fit``.
NearlyCubicSpline, SphereNearlyCubicSpline
    L. Noakes' nearly cubic interpolating splines, O(n).
OrientationSamples, RateSamples
    Vectorised sample containers.
AttitudeSmoother, StreamingSmoother, SmootherResult, OutsideTracksError
    The windowed smoother of noisy multi-sensor streams, batch and streaming.
ConjugateIntervalError, FarFromGeodesicError, PoorApproximationWarning
    Errors (both `ValueError`) and the warning for data far from the geodesic.
"""

from ._exceptions import ConjugateIntervalError, FarFromGeodesicError, PoorApproximationWarning
from ._geodesic import Geodesic, SphereGeodesic
from ._samples import OrientationSamples, RateSamples
from ._smoother import AttitudeSmoother, OutsideTracksError, SmootherResult, StreamingSmoother
from ._sphere import SphereNearlyCubicSpline
from ._spline import NearlyCubicSpline

__all__ = [
    "AttitudeSmoother",
    "OutsideTracksError",
    "SmootherResult",
    "StreamingSmoother",
    "ConjugateIntervalError",
    "FarFromGeodesicError",
    "Geodesic",
    "NearlyCubicSpline",
    "OrientationSamples",
    "PoorApproximationWarning",
    "RateSamples",
    "SphereGeodesic",
    "SphereNearlyCubicSpline",
]
