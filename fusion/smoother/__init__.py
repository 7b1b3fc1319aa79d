"""The attitude smoother of noisy multi-sensor streams, batch and streaming.

One concept per module:

``_config``
    Defaults (incl. the default sensor σ's `DEFAULT_ORIENTATION_NOISE`, `DEFAULT_GYRO_NOISE`)
    and the validated `SmootherConfig`.
``_inputs``
    Input normalisation, sorting and duplicate merging.
``_block``
    The block problem: penalised nearly cubic smoothing with gyro and bias, many blocks at
    once as one banded system.
``_blend``
    C² blending of consecutive blocks on the manifold; evaluation of a track's blocks.
``_engine``
    The incremental engine: tracks, the absolute block grid, chunks, block splitting.
``_result``
    `SmootherResult` and the output table `OUTPUT_DTYPE`.
``_streaming``
    `StreamingSmoother`.
``_smoother``
    `AttitudeSmoother`, the public front.
``_posterior``
    Selected inversion of banded Cholesky factors (posterior covariance of the blocks).
``_track``, ``_track_kernels``
    Track-level slow states (attitude, random-walk gyro bias, drifting-source offsets): source
    and gyro error models, `solve_track` (helper h1's module).
``_levelling``
    The accelerometer-levelling model of a drifting source's tilt (fitted per track).
``_rates``
    Rate refinement: batch ω and α from the bias-corrected gyro under a motion spectrum fitted
    per axis (Whittle likelihood), `RateSegment`.

See ``docs/smoother.md`` for the maths.
"""

from .._exceptions import GyroGapError, OutsideTracksError, UnobservableHeadingWarning
from ._config import (
    AUTO_PSD,
    DEFAULT_GYRO_NOISE,
    DEFAULT_KNOT_SPACING,
    DEFAULT_ORIENTATION_NOISE,
    DEFAULT_PENALTY,
    DEFAULT_SPEED_NOISE,
    SmootherConfig,
)
from ._engine import MU_SPLIT
from ._rates import RateSegment
from ._result import CSV_COLUMNS, OUTPUT_DTYPE, SmootherResult
from ._smoother import AttitudeSmoother
from ._streaming import StreamingSmoother
from ._track import (
    DEFAULT_GYRO_MODEL,
    DEFAULT_SOURCE_MODELS,
    DriftModel,
    GyroModel,
    LevellingSummary,
    SourceModel,
    TrackSolution,
    solve_track,
)

__all__ = [
    "GyroGapError",
    "AUTO_PSD",
    "CSV_COLUMNS",
    "DEFAULT_GYRO_MODEL",
    "DEFAULT_GYRO_NOISE",
    "DEFAULT_SOURCE_MODELS",
    "DEFAULT_KNOT_SPACING",
    "DEFAULT_ORIENTATION_NOISE",
    "DEFAULT_PENALTY",
    "DEFAULT_SPEED_NOISE",
    "MU_SPLIT",
    "OUTPUT_DTYPE",
    "AttitudeSmoother",
    "DriftModel",
    "GyroModel",
    "LevellingSummary",
    "OutsideTracksError",
    "RateSegment",
    "SmootherConfig",
    "SmootherResult",
    "SourceModel",
    "StreamingSmoother",
    "TrackSolution",
    "UnobservableHeadingWarning",
    "solve_track",
]
