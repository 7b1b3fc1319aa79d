"""Settings of the attitude smoother: defaults, validated configuration."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from ._checks import positive, within
from ._track import DEFAULT_GYRO_MODEL, DEFAULT_SOURCE_MODELS, DEFAULT_SPEED_NOISE

__all__ = [
    "CHUNK_BLOCKS",
    "MEMORY_LIMIT_BYTES",
    "check_memory",
    "AUTO_PSD",
    "DEFAULT_GYRO_NOISE",
    "DEFAULT_SPEED_NOISE",
    "DEFAULT_KNOT_SPACING",
    "DEFAULT_ORIENTATION_NOISE",
    "DEFAULT_PENALTY",
    "SmootherConfig",
    "positive",
    "within",
    "SMOOTHING_RANGE",
    "NOISE_RANGE",
]

#: λ = 1 / q with q the power spectral density of the white noise that drives the penalised
#: derivative in the penalty's Bayesian reading: the smoothing spline is the posterior mean
#: when the penalised derivative is white with PSD q and the samples have their stated σ
#: (residuals are weighted by 1/σ²). q is a property of the vehicle's motion, not of the
#: sensors: z″ ≈ α for ``penalty="acceleration"``, z‴ ≈ α̇ for ``"jerk"``, z⁗ ≈ α̈ for
#: ``"snap"``, z⁽⁶⁾ ≈ α⁽⁴⁾ for ``"pop"`` (``"crackle"``, z⁽⁵⁾, between). With
#: ``smoothing="auto"`` these are only the centres of the per-block evidence search
#: (±3 decades, `fusion.smoother._block.LAMBDA_GRID_STEP`); a number λ is used for every
#: penalty. The pop centre is the geometric middle of the evidence maximisers measured on
#: seeds 10–12 (3·10⁷ city … 6·10⁹ aggressive); crackle's is between snap and pop.
AUTO_PSD = {"acceleration": 0.005, "jerk": 0.5, "snap": 1000.0, "crackle": 3e5, "pop": 1e8}

#: Default penalty: "auto" = pop (`fusion.smoother._block.AUTO_GYRO_PENALTY`) in blocks with
#: gyro samples, acceleration in blocks without. Why pop: the gyro's noise is white, so its
#: α noise grows as f² and the α error is set by how sharply the filter cuts off above the
#: motion's band (road noise up to 3–4 Hz); the difference penalty of order k acts on ω as
#: 1 / (1 + c f²ᵏ⁻²), a Butterworth of order k − 1, and snap's (k = 4) passed noise at 4–6 Hz
#: (error spectrum vs the tuned Savitzky–Golay, city seed 0). Measured on seeds 10–12 (30 s,
#: not the table's 0–2), α error against the truth-tuned Savitzky–Golay (ratio, > 1 ours
#: better), snap → pop: city 0.81–0.93 → 1.12–1.19, highway 0.96–0.99 → 1.03–1.09,
#: aggressive 0.61–0.66 → 1.02–1.08, city:drifting_severe 0.78–0.92 → 1.06–1.16; ω improves
#: by 6–16 % and attitude is unchanged. k = 7 is no better (city seed 0) and k = 8 worse
#: (the cubic basis and float64 conditioning limit the order). The evidence itself prefers
#: snap over crackle and pop (by 20–70 in −2 log evidence per block): it scores the fit to
#: the samples, not to the derivatives, so the order is fixed here rather than selected.
#: Without the gyro, acceleration keeps the lowest attitude error.
DEFAULT_PENALTY = "auto"

#: Default knot spacing (s) of the B-spline offset field. Measured (standard scenario, snap
#: penalty, λ by evidence): 0.05 → 0.025 s lowers the α error on aggressive drives from 11.4
#: to 8.4 °/s² (α is piecewise linear between knots) and changes city/highway by < 7 %;
#: 0.1 s makes the city α error 1.5× worse than 0.05 s.
DEFAULT_KNOT_SPACING = 0.025

#: The default white σ per orientation source (rad, per axis of one sample): the white part
#: of `DEFAULT_SOURCE_MODELS` (imu 0.2°, camera 1°), the one place the application's default
#: sensor σ's live (`AttitudeSmoother`'s ``orientation_noise``, ``nearcubic smooth --noise``,
#: the live pipeline, ``nearcubic validate``). "imu" 0.2° is the attitude noise of the
#: standard synthetic IMU and of the shipped message set's ``noise_sigma``.
#: Read-only: copy it to change a value.
DEFAULT_ORIENTATION_NOISE: Mapping[str, float] = MappingProxyType(
    {name: model.sigma for name, model in DEFAULT_SOURCE_MODELS.items()}
)

#: The default gyro σ (rad/s, per axis of one sample): `DEFAULT_GYRO_MODEL`'s.
DEFAULT_GYRO_NOISE: float = DEFAULT_GYRO_MODEL.noise

#: Blocks solved together as one banded system (measured at 1 kHz: 4…64 give the same speed,
#: peak memory grows ~3 MB per block; any chunking gives the same
#: numbers because blocks are independent).
CHUNK_BLOCKS = 8

#: Working memory of a chunk solve per B-spline coefficient (3 per knot) of the chunk, bytes:
#: the interleaved and split bands, the stacked λ-grid factorisations and their copies.
#: Measured with tracemalloc (200 Hz, 2 s blocks): 3.2e3 B at 1 ms knots, 3.4e3 at 2.5 ms,
#: more per coefficient at coarse knots where the samples dominate; rounded up.
CHUNK_BYTES_PER_COEFFICIENT = 3.5e3
#: Stored per coefficient of a solved block (float64), bytes.
STORED_BYTES_PER_COEFFICIENT = 8.0

#: Largest allocation the smoother plans for (bytes) before refusing the settings with a
#: clear error instead of being killed by the OS (issue 10: ``knot_spacing=1e-6``).
MEMORY_LIMIT_BYTES = 2 * 2**30


@dataclass(frozen=True)
class SmootherConfig:
    """Validated settings of `AttitudeSmoother` (see there)."""

    window: float
    overlap: float
    smoothing: float | str | None
    orientation_noise: Mapping[str, float]
    gyro_noise: float
    max_gap: float
    robust: str | None
    robust_scale: float
    knot_spacing: float
    estimate_bias: bool
    penalty: str
    #: Error model per orientation source (its ``sigma`` equals `orientation_noise`).
    source_models: Mapping = None  # type: ignore[assignment]
    #: The gyro's error model (``noise`` equals `gyro_noise`).
    gyro_model: object = None
    #: Solve the track-level slow states and correct the block inputs (with a gyro).
    track_level: bool = True
    #: Sources whose model the user declared (`sources=`); the others are defaults.
    declared_sources: frozenset = frozenset()
    #: Batch ω and α from the bias-corrected gyro under its fitted motion spectrum
    #: (`fusion.smoother._rates`), where the track level ran.
    rate_refinement: bool = True
    #: White σ (m/s) of one forward-speed sample.
    speed_noise: float = DEFAULT_SPEED_NOISE
    #: The refinement's motion spectrum: ``"bands"`` (estimated per piece, `local_wiener`)
    #: or ``"parametric"`` (one fitted rational spectrum per segment), `RATE_SPECTRA`.
    rate_spectrum: str = "bands"

    @property
    def step(self) -> float:
        return self.window - self.overlap

    @property
    def lam(self) -> dict[str, float]:
        """λ per penalty: 1/`AUTO_PSD` for "auto", else the given number for both."""
        if self.smoothing is None:
            return dict.fromkeys(AUTO_PSD, 0.0)
        if self.smoothing == "auto":
            return {k: 1.0 / q for k, q in AUTO_PSD.items()}
        return dict.fromkeys(AUTO_PSD, float(self.smoothing))  # type: ignore[arg-type]


#: Accepted penalty weights λ. The system weighs residuals by 1/σ² and the penalty by λ; a λ
#: beyond this range drowns the data (or the penalty) by more than float64 can resolve, and
#: 1e300 overflowed into NaN quaternions deep inside the solve (issue 10). Physical values
#: are 1e-3…1e3 (`AUTO_PSD`).
SMOOTHING_RANGE = (1e-12, 1e12)

#: Accepted white-noise σ's (rad, rad/s): the solve weighs by 1/σ², which overflows float64
#: for σ ≲ 1e-154; below 1e-12 rad no sensor exists, above 1e6 a sample carries nothing.
NOISE_RANGE = (1e-12, 1e6)


def check_memory(
    window: float, overlap: float, max_gap: float, knot_spacing: float, span: float = 0.0
) -> None:
    """Refuse settings whose planned allocation exceeds `MEMORY_LIMIT_BYTES` (`ValueError`).

    A chunk holds `CHUNK_BLOCKS` blocks of `window` seconds (one of them may be merged over a
    gap of up to `max_gap`, see `fusion.smoother._engine.Engine`), 3 coefficients per knot;
    a batch fit over `span` seconds stores every block's coefficients (span / step blocks).
    """
    step = window - overlap
    longest = window + max_gap + overlap + step  # a block merged over a gap
    per_chunk = 3.0 * ((CHUNK_BLOCKS - 1) * window + longest) / knot_spacing
    need = CHUNK_BYTES_PER_COEFFICIENT * per_chunk
    what = f"per chunk of {CHUNK_BLOCKS} blocks of {window} s"
    budget = CHUNK_BYTES_PER_COEFFICIENT * 3.0 * ((CHUNK_BLOCKS - 1) * window + longest)
    if span > 0:
        stored_per_s = STORED_BYTES_PER_COEFFICIENT * 3.0 * (window / step)
        if stored_per_s * span / knot_spacing > need:
            need = stored_per_s * span / knot_spacing
            what = f"to store the blocks of {span:.6g} s of data"
            budget = stored_per_s * span
    if need > MEMORY_LIMIT_BYTES:
        raise ValueError(
            f"Expected `knot_spacing` coarse enough for the memory limit, got {knot_spacing!r} "
            f"s: it needs about {need / 2**30:.3g} GiB {what} (limit "
            f"{MEMORY_LIMIT_BYTES / 2**30:.3g} GiB); use knot_spacing ≥ "
            f"{budget / MEMORY_LIMIT_BYTES:.3g} s"
        )
