"""Deprecated location of the attitude smoother: use `fusion` (or `fusion.smoother`).

Kept so that existing imports (``from fusion._smoother import AttitudeSmoother``) still work.
"""

from .smoother import (  # noqa: F401
    AUTO_PSD,
    DEFAULT_KNOT_SPACING,
    DEFAULT_PENALTY,
    MU_SPLIT,
    OUTPUT_DTYPE,
    AttitudeSmoother,
    OutsideTracksError,
    SmootherConfig,
    SmootherResult,
    StreamingSmoother,
)

__all__ = [
    "AttitudeSmoother",
    "OutsideTracksError",
    "SmootherResult",
    "StreamingSmoother",
]
