"""Pure maths on arrays: geodesics, nearly cubic splines on SO(3) and Sᵐ, smoothing.

No I/O and no CAN here; `ingest` produces the sample containers, `replay` consumes results.

Public API
----------
Geodesic, SphereGeodesic
    Geodesics of bi-invariant SO(3) and of Sᵐ, with least-squares ``fit``.
NearlyCubicSpline, SphereNearlyCubicSpline
    L. Noakes' nearly cubic interpolating splines, O(n).
OrientationSamples, RateSamples, SpeedSamples
    Vectorised sample containers.
AttitudeSmoother, StreamingSmoother, SmootherResult, OutsideTracksError
    The windowed smoother of noisy multi-sensor streams, batch and streaming
    (`fusion.smoother`); OUTPUT_DTYPE: the columns of its output table.
ConjugateIntervalError, FarFromGeodesicError, PoorApproximationWarning
    Errors (both `ValueError`) and the warning for data far from the geodesic.

Public namespaces besides this one: :mod:`fusion.smoother` (the smoother, its configuration
and constants), :mod:`fusion.baselines` (the paper's comparison interpolants),
:mod:`fusion.quaternion` (vectorised quaternion helpers for the other packages),
:mod:`fusion.paper_examples` (the paper's worked examples as data). Every other module is
private (``_name.py``); what it offers is re-exported here or in one of those.
"""

from ._exceptions import (
    ConjugateIntervalError,
    FarFromGeodesicError,
    GyroGapError,
    OutsideTracksError,
    PoorApproximationWarning,
    UnobservableHeadingWarning,
)
from ._geodesic import Geodesic, SphereGeodesic
from ._samples import OrientationSamples, RateSamples, SpeedSamples
from ._sphere import SphereNearlyCubicSpline
from ._spline import NearlyCubicSpline
from .smoother import OUTPUT_DTYPE, AttitudeSmoother, SmootherResult, StreamingSmoother

__all__ = [
    "OUTPUT_DTYPE",
    "AttitudeSmoother",
    "OutsideTracksError",
    "SmootherResult",
    "StreamingSmoother",
    "ConjugateIntervalError",
    "FarFromGeodesicError",
    "Geodesic",
    "GyroGapError",
    "NearlyCubicSpline",
    "OrientationSamples",
    "PoorApproximationWarning",
    "RateSamples",
    "SpeedSamples",
    "UnobservableHeadingWarning",
    "SphereGeodesic",
    "SphereNearlyCubicSpline",
]
