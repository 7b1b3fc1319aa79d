"""`AttitudeSmoother`: the public front of the smoother (settings, ``fit``, ``stream``)."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Literal

from .._samples import OrientationSamples, RateSamples, SpeedSamples
from ._config import (
    DEFAULT_GYRO_NOISE,
    DEFAULT_KNOT_SPACING,
    DEFAULT_ORIENTATION_NOISE,
    DEFAULT_PENALTY,
    DEFAULT_SPEED_NOISE,
    NOISE_RANGE,
    SMOOTHING_RANGE,
    SmootherConfig,
    check_memory,
    positive,
    within,
)
from ._engine import Engine
from ._inputs import normalise_inputs, normalise_speed
from ._prepass import BRIDGE_MIN_GAP, gyro_model_for, model_list, prepare
from ._rates import RATE_SPECTRA
from ._result import SmootherResult, refined_rates
from ._streaming import StreamingSmoother
from ._track import DEFAULT_GYRO_MODEL, DEFAULT_SOURCE_MODELS, GyroModel, SourceModel

__all__ = ["AttitudeSmoother"]

logger = logging.getLogger(__name__)


class AttitudeSmoother:
    """Smooth attitude, angular velocity and acceleration from several sources (batch).

    Parameters
    ----------
    window : float
        Block length in seconds (default 2 s).
    overlap : float
        Overlap of consecutive blocks (s), 0 < overlap ≤ window / 2 (default 0.5 s).
    smoothing : None, float or "auto"
        ``None`` interpolates (one orientation source, no gyro; Noakes' nearly cubic spline
        per block); a number is the penalty weight λ (residuals are weighted by 1/σ²; its
        units depend on `penalty`); ``"auto"`` (default) chooses λ per block from its data:
        the maximiser of the marginal likelihood (evidence) under the stated σ, times
        `fusion.smoother._block.LAMBDA_DERIVATIVE_FACTOR` (see there).
    orientation_noise : mapping of str to float
        Per-axis σ (rad) of each orientation source's rotation-vector noise. Default
        `DEFAULT_ORIENTATION_NOISE` (``{"imu": 0.2°, "camera": 1°}``). Samples of an
        unlisted source are an error.
    gyro_noise : float
        Per-axis σ (rad/s) of the gyro (default `DEFAULT_GYRO_NOISE`, 0.01).
    max_gap : float
        Longest gap (s) between orientation samples that is bridged (default 0.5 s); longer
        gaps split the output into tracks.
    robust : {"huber", "cauchy", None}
        Robust loss on the orientation residuals (IRLS), default ``"huber"``.
    robust_scale : float
        Its scale in σ units of the residual norm (default 2.5).
    knot_spacing : float
        B-spline knot spacing (s), default `DEFAULT_KNOT_SPACING`.
    estimate_bias : bool
        Estimate the gyro bias when orientation and gyro are both present (default True): a
        random walk over the track with `track_level`, else a constant per block (blended).
    penalty : {"auto", "pop", "crackle", "snap", "jerk", "acceleration"}
        Roughness penalty: ≈ ∫|z⁽⁶⁾|² ≈ ∫|α⁽⁴⁾|² ("pop"), ∫|z⁽⁵⁾|² ("crackle"),
        Σ_knots |[z‴]|²/h ≈ ∫|α̈|² ("snap", prior: α' Brownian), ∫|D Lz|² ≈ ∫|α̇|² ("jerk",
        prior: α Brownian) or ∫|Lz|² ≈ ∫|α|² ("acceleration", prior: α white). "auto"
        (default, `DEFAULT_PENALTY`) uses pop in blocks with gyro samples and acceleration in
        blocks without.
    sources : mapping of str to SourceModel, optional
        Error model per source: absolute (``drift=None``, e.g. AprilTag camera) or drifting
        (a `DriftModel`: heading random walk, tilt Gauss–Markov, physical units). Default per
        source name from `DEFAULT_SOURCE_MODELS` ("imu" drifting, "camera" absolute; other
        names absolute), with the white σ from `orientation_noise`. A model given here sets
        its source's σ (and `orientation_noise` may then omit it).
    gyro_bias_random_walk : float
        Bias random walk (rad/s/√s) of the track-level model (default
        `DEFAULT_GYRO_MODEL.bias_random_walk`).
    gyro_bias_initial : float
        1σ prior (rad/s) of the bias at a track's start (default
        `DEFAULT_GYRO_MODEL.bias_initial`).
    track_level : bool
        With a gyro (and ``smoothing`` not None): solve the track-level slow states (gyro bias
        random walk, drifting-source offsets, model-relative outlier gate, gyro bridging of
        all-source gaps) over each track, and run the blocks on the corrected inputs
        (`fusion.smoother._prepass`; default True). False: blocks alone, as before.
    rate_refinement : bool
        Batch fits with the track level: ω and α (and ω's σ) from the bias-corrected gyro
        under the motion's spectrum estimated per axis from the gyro itself (`rate_spectrum`,
        with `gyro_noise` as the noise level), on uniformly sampled gyro segments of at least
        `fusion.smoother._rates.MIN_SEGMENT_DURATION`; the blocks' ω and α elsewhere and near
        segment ends (`fusion.smoother._rates`; default True). The attitude is the blocks'.
        Streaming keeps the blocks' ω and α.
    rate_spectrum : {"bands", "parametric"}
        The refinement's motion spectrum: ``"bands"`` (default) estimates it from the data
        per 16 s piece (band means above a noise detection level; it follows the motion's
        bands and the drop above them, and its σ follows a stretch of turns); ``"parametric"``
        fits one monotone rational spectrum per segment (2–6 % better ω where that family is
        the truth; since the band smoother's kernels were compiled the two cost about the
        same; `fusion.smoother._rates`).
    speed_noise : float
        White σ (m/s) of one forward-speed sample given to `fit` (default
        `DEFAULT_SPEED_NOISE`, 0.05).
    """

    def __init__(
        self,
        window: float = 2.0,
        overlap: float = 0.5,
        smoothing: float | Literal["auto"] | None = "auto",
        orientation_noise: Mapping[str, float] | None = None,
        gyro_noise: float = DEFAULT_GYRO_NOISE,
        max_gap: float = 0.5,
        robust: Literal["huber", "cauchy"] | None = "huber",
        robust_scale: float = 2.5,
        knot_spacing: float = DEFAULT_KNOT_SPACING,
        estimate_bias: bool = True,
        penalty: Literal[
            "auto", "pop", "crackle", "snap", "jerk", "acceleration"
        ] = DEFAULT_PENALTY,
        sources: Mapping[str, SourceModel] | None = None,
        gyro_bias_random_walk: float = DEFAULT_GYRO_MODEL.bias_random_walk,
        gyro_bias_initial: float = DEFAULT_GYRO_MODEL.bias_initial,
        track_level: bool = True,
        rate_refinement: bool = True,
        rate_spectrum: str = "bands",
        speed_noise: float = DEFAULT_SPEED_NOISE,
    ) -> None:
        window = positive("window", window)
        overlap = positive("overlap", overlap)
        if window < 2 * overlap:
            raise ValueError(
                f"Expected `overlap` ≤ `window` / 2 so that blends do not collide, got "
                f"overlap = {overlap} with window = {window}"
            )
        if smoothing is not None and smoothing != "auto":
            if isinstance(smoothing, str):
                raise ValueError(
                    f'Expected `smoothing` to be None, a number or "auto", got {smoothing!r}'
                )
            smoothing = within("smoothing", smoothing, SMOOTHING_RANGE, "the penalty weight λ")
        if sources is not None and not isinstance(sources, Mapping):
            raise TypeError(
                f"Expected `sources` to be a mapping of source name to SourceModel, got "
                f"{type(sources).__name__}"
            )
        if orientation_noise is None:
            orientation_noise = {} if sources else dict(DEFAULT_ORIENTATION_NOISE)
        if not isinstance(orientation_noise, Mapping) or not (orientation_noise or sources):
            raise ValueError(
                "Expected `orientation_noise` to be a non-empty mapping of source name to σ "
                f"(rad), got {orientation_noise!r}"
            )
        noise = {
            str(k): within(f"orientation_noise[{k!r}]", v, NOISE_RANGE, "σ in rad")
            for k, v in orientation_noise.items()
        }
        models = {}
        for name, sigma in noise.items():
            default = DEFAULT_SOURCE_MODELS.get(name)
            models[name] = SourceModel(sigma, default.drift if default is not None else None)
        for name, model in (sources or {}).items():
            if not isinstance(model, SourceModel):
                raise TypeError(f"Expected `sources[{name!r}]` to be a SourceModel, got {model!r}")
            models[str(name)] = model
            noise[str(name)] = model.sigma
        gyro_bias_random_walk = positive("gyro_bias_random_walk", gyro_bias_random_walk)
        gyro_bias_initial = positive("gyro_bias_initial", gyro_bias_initial)
        gyro_noise = within("gyro_noise", gyro_noise, NOISE_RANGE, "σ in rad/s")
        speed_noise = within("speed_noise", speed_noise, NOISE_RANGE, "σ in m/s")
        max_gap = positive("max_gap", max_gap)
        if robust not in ("huber", "cauchy", None):
            raise ValueError(f'Expected `robust` to be "huber", "cauchy" or None, got {robust!r}')
        robust_scale = positive("robust_scale", robust_scale)
        knot_spacing = positive("knot_spacing", knot_spacing)
        if penalty not in ("auto", "pop", "crackle", "snap", "jerk", "acceleration"):
            raise ValueError(
                f'Expected `penalty` to be "auto", "pop", "crackle", "snap", "jerk" or '
                f'"acceleration", got {penalty!r}'
            )
        if rate_spectrum not in RATE_SPECTRA:
            raise ValueError(
                f"Expected `rate_spectrum` to be one of {list(RATE_SPECTRA)}, got {rate_spectrum!r}"
            )
        if knot_spacing > overlap:
            raise ValueError(f"Expected `knot_spacing` ≤ `overlap`, got {knot_spacing} > {overlap}")
        check_memory(window, overlap, max_gap, knot_spacing)
        gyro_model = GyroModel(gyro_noise, gyro_bias_random_walk, gyro_bias_initial)
        self.config = SmootherConfig(
            window, overlap, smoothing, noise, gyro_noise, max_gap, robust, robust_scale,
            knot_spacing, bool(estimate_bias), penalty, models, gyro_model, bool(track_level),
            frozenset(str(k) for k in (sources or {})), bool(rate_refinement), speed_noise,
            rate_spectrum,
        )  # fmt: skip

    def fit(
        self,
        orientations: OrientationSamples | Sequence[OrientationSamples],
        rates: RateSamples | Sequence[RateSamples] | None = None,
        speed: SpeedSamples | None = None,
    ) -> SmootherResult:
        """Smooth a whole recording.

        Parameters
        ----------
        orientations : OrientationSamples or sequence of them
            One container per source (vehicle frame, seconds).
        rates : RateSamples or sequence of them, optional
            Gyro samples (body frame, rad/s).
        speed : SpeedSamples, optional
            The vehicle's forward speed (wheel speed, m/s). The levelling model of drifting
            sources takes it as a measurement of its speed state, which makes their
            acceleration-induced tilt error predictable between turns and in camera gaps
            (``docs/track.md``). Used by the track level only (a drifting source next to an
            absolute one); otherwise it is not needed and is logged as unused.

        Returns
        -------
        SmootherResult
        """
        orientations, rates = normalise_inputs(orientations, rates, require_orientation=True)
        speed = normalise_speed(speed)
        cfg = self.config
        times = [o.times for o in orientations if len(o)]
        span = max(float(t.max()) for t in times) - min(float(t.min()) for t in times)
        check_memory(cfg.window, cfg.overlap, cfg.max_gap, cfg.knot_spacing, span)
        prepared = None
        if cfg.track_level and cfg.smoothing is not None and any(len(r) for r in rates):
            _check_sources(cfg, orientations)
            prepared = prepare(
                orientations, rates, cfg.source_models, gyro_model_for(cfg), cfg.max_gap,
                min(BRIDGE_MIN_GAP, 0.5 * cfg.overlap), "gate" if cfg.robust else None,
                cfg.declared_sources, speed, cfg.speed_noise,
            )  # fmt: skip
        elif speed is not None and len(speed):
            logger.info(
                "%d speed samples not used: the levelling model needs the track level (a gyro, "
                "track_level=True, smoothing not None)", len(speed),
            )  # fmt: skip
        engine = Engine(self.config, record_outliers=True, prepared=prepared is not None)
        spans = []
        if prepared is None:  # in time slices: the engine never holds the whole recording
            engine.push_batch(orientations, rates)
        else:
            engine.push_prepared(prepared)
            # the corrected inputs are the engine's, consumed: only the spans live on
            spans = prepared.spans
            del prepared
        segments = []
        if spans and cfg.rate_refinement:
            segments = refined_rates(
                spans, rates, cfg.gyro_noise, orientations, cfg.orientation_noise,
                model_list(cfg.source_models)[0], local=cfg.rate_spectrum == "bands",
            )  # fmt: skip
        return SmootherResult(self.config, engine, orientations, spans, segments)

    def stream(
        self, output_step: float = 0.01, arrival_slack: float = 0.0, lag: float | None = None
    ) -> StreamingSmoother:
        """A `StreamingSmoother` with this configuration (`lag`: fixed lag of the
        track-level model, see there)."""
        return StreamingSmoother(self, output_step, arrival_slack, lag)


def _check_sources(cfg: SmootherConfig, orientations: list[OrientationSamples]) -> None:
    for o in orientations:
        if o.source not in cfg.orientation_noise:
            raise ValueError(
                f"Expected every orientation source to have a noise in `orientation_noise` "
                f"(known: {sorted(cfg.orientation_noise)}), got source {o.source!r}"
            )
