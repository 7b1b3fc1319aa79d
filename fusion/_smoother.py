"""`AttitudeSmoother`: windowed penalised nearly cubic smoothing of multi-source attitude.

Algorithm (one code path for batch and streaming; batch is the streaming engine run to the end)

1. Samples of each source are sorted, duplicate timestamps merged (quaternion mean, rates
   mean) and counted. Orientation sources are merged into one time-ordered stream.
2. Tracks: consecutive orientation samples more than `max_gap` apart end a track; nothing is
   estimated between tracks.
3. Blocks on a fixed absolute grid: block k covers [k·step, k·step + window] (step = window −
   overlap), clipped to its track. Block k of a track [T0, T1] is used for
   k = ⌊T0/step⌋ … min{k : k·step + window ≥ T1}. Each block is solved independently
   (`fusion._smooth_block.fit_block`): geodesic fit, penalised nearly cubic smoothing in γ's
   parallel frame with gyro and bias, IRLS. A block whose samples stray more than
   `MU_SPLIT` from its geodesic is split in two halves overlapping by `overlap` (recursively).
4. Consecutive blocks are blended over their overlap with a quintic smoothstep on unit
   quaternions (`fusion._smooth_blend`): C² everywhere inside a track.

Because blocks depend only on the samples inside them and the grid is absolute, an estimate
at time t is final once the block after t's block is solved: the streaming latency is about
one window, and its numbers equal the batch numbers.
"""

from __future__ import annotations

import io
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from ._samples import OrientationSamples, RateSamples
from ._smooth_blend import blend, smoothstep
from ._smooth_block import (
    OUTLIER_GATE_FRACTION,
    BlockFit,
    BlockSpec,
    SampleBuffers,
    SolverSettings,
    fit_blocks,
    interpolate_block,
)

__all__ = [
    "AUTO_PSD",
    "MU_SPLIT",
    "AttitudeSmoother",
    "OutsideTracksError",
    "SmootherResult",
    "StreamingSmoother",
]

logger = logging.getLogger(__name__)

#: λ = 1 / q with q the power spectral density of the white noise that drives the penalised
#: derivative in the penalty's Bayesian reading: the smoothing spline is the posterior mean
#: when the penalised derivative is white with PSD q and the samples have their stated σ
#: (residuals are weighted by 1/σ²). q is a property of the vehicle's motion, not of the
#: sensors: z″ ≈ α for ``penalty="acceleration"``, z‴ ≈ α̇ for ``"jerk"``, z⁗ ≈ α̈ for
#: ``"snap"``. With ``smoothing="auto"`` these are only the centres of the per-block evidence
#: search (`fusion._smooth_block.LAMBDA_GRID_STEP`); a number λ is used for every penalty.
AUTO_PSD = {"acceleration": 0.005, "jerk": 0.5, "snap": 1000.0}

#: Default penalty: "auto" = snap in blocks with gyro samples, acceleration in blocks without.
#: Measured (accuracy table, city/highway/aggressive, 3 seeds each, λ by evidence): with the
#: gyro, snap (prior: α' Brownian) beats jerk on α and ω (the synthetic motion, road
#: undulations and smooth manoeuvres, is smoother than a Brownian α) and beats the per-run
#: tuned Savitzky–Golay α; without the gyro, acceleration keeps the lowest attitude error.
DEFAULT_PENALTY = "auto"

#: Blocks solved together as one banded system (measured at 1 kHz: 4…64 give the same speed,
#: peak memory grows ~3 MB per block; any chunking gives the same
#: numbers because blocks are independent).
CHUNK_BLOCKS = 8

#: A block whose inlier samples lie farther than this (rad) from its geodesic is split: the
#: linearisation error of the gyro model and the penalty is O(µ²) (MATH.md §3).
MU_SPLIT = 0.25

#: Default knot spacing (s) of the B-spline offset field. Measured (standard scenario, snap
#: penalty, λ by evidence): 0.05 → 0.025 s lowers the α error on aggressive drives from 11.4
#: to 8.4 °/s² (α is piecewise linear between knots) and changes city/highway by < 7 %;
#: 0.1 s makes the city α error 1.5× worse than 0.05 s.
DEFAULT_KNOT_SPACING = 0.025

#: Minimum orientation samples for a track to be estimated (a B-spline fit needs two
#: distinct times; three keeps a one-off glitch from becoming a track).
MIN_TRACK_SAMPLES = 3

_DEG = math.pi / 180.0

#: Output table columns of `SmootherResult.to_structured` and `StreamingSmoother`.
OUTPUT_DTYPE = np.dtype(
    [("t", "f8"), ("track", "i4")]
    + [(f"q{c}", "f8") for c in "xyzw"]
    + [(f"w{c}", "f8") for c in "xyz"]
    + [(f"a{c}", "f8") for c in "xyz"]
    + [(f"b{c}", "f8") for c in "xyz"]
)


class OutsideTracksError(ValueError):
    """An estimate was requested where there is none: in a gap, or outside the data."""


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


def _positive(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TypeError(f"Expected `{name}` to be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"Expected `{name}` to be positive and finite, got {value!r}")
    return v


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
        `fusion._smooth_block.LAMBDA_DERIVATIVE_FACTOR` (see there).
    orientation_noise : mapping of str to float
        Per-axis σ (rad) of each orientation source's rotation-vector noise. Default
        ``{"imu": 0.2°, "camera": 1°}``. Samples of an unlisted source are an error.
    gyro_noise : float
        Per-axis σ (rad/s) of the gyro (default 0.01).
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
        Estimate a constant gyro bias per block (blended) when orientation and gyro are both
        present (default True).
    penalty : {"auto", "snap", "jerk", "acceleration"}
        Roughness penalty: Σ_knots |[z‴]|²/h ≈ ∫|α̈|² ("snap", prior: α' Brownian),
        ∫|D Lz|² ≈ ∫|α̇|² ("jerk", prior: α Brownian) or ∫|Lz|² ≈ ∫|α|² ("acceleration",
        prior: α white). "auto" (default, `DEFAULT_PENALTY`) uses snap in blocks with gyro
        samples and acceleration in blocks without.
    """

    def __init__(
        self,
        window: float = 2.0,
        overlap: float = 0.5,
        smoothing: float | Literal["auto"] | None = "auto",
        orientation_noise: Mapping[str, float] | None = None,
        gyro_noise: float = 0.01,
        max_gap: float = 0.5,
        robust: Literal["huber", "cauchy"] | None = "huber",
        robust_scale: float = 2.5,
        knot_spacing: float = DEFAULT_KNOT_SPACING,
        estimate_bias: bool = True,
        penalty: Literal["auto", "snap", "jerk", "acceleration"] = DEFAULT_PENALTY,
    ) -> None:
        window = _positive("window", window)
        overlap = _positive("overlap", overlap)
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
            smoothing = _positive("smoothing", smoothing)
        if orientation_noise is None:
            orientation_noise = {"imu": 0.2 * _DEG, "camera": 1.0 * _DEG}
        if not isinstance(orientation_noise, Mapping) or not orientation_noise:
            raise ValueError(
                "Expected `orientation_noise` to be a non-empty mapping of source name to σ "
                f"(rad), got {orientation_noise!r}"
            )
        noise = {
            str(k): _positive(f"orientation_noise[{k!r}]", v) for k, v in orientation_noise.items()
        }
        gyro_noise = _positive("gyro_noise", gyro_noise)
        max_gap = _positive("max_gap", max_gap)
        if robust not in ("huber", "cauchy", None):
            raise ValueError(f'Expected `robust` to be "huber", "cauchy" or None, got {robust!r}')
        robust_scale = _positive("robust_scale", robust_scale)
        knot_spacing = _positive("knot_spacing", knot_spacing)
        if penalty not in ("auto", "snap", "jerk", "acceleration"):
            raise ValueError(
                f'Expected `penalty` to be "auto", "snap", "jerk" or "acceleration", got '
                f"{penalty!r}"
            )
        if knot_spacing > overlap:
            raise ValueError(f"Expected `knot_spacing` ≤ `overlap`, got {knot_spacing} > {overlap}")
        self.config = SmootherConfig(
            window, overlap, smoothing, noise, gyro_noise, max_gap, robust, robust_scale,
            knot_spacing, bool(estimate_bias), penalty,
        )  # fmt: skip

    def fit(
        self,
        orientations: OrientationSamples | Sequence[OrientationSamples],
        rates: RateSamples | Sequence[RateSamples] | None = None,
    ) -> SmootherResult:
        """Smooth a whole recording.

        Parameters
        ----------
        orientations : OrientationSamples or sequence of them
            One container per source (vehicle frame, seconds).
        rates : RateSamples or sequence of them, optional
            Gyro samples (body frame, rad/s).

        Returns
        -------
        SmootherResult
        """
        orientations, rates = _normalise_inputs(orientations, rates, require_orientation=True)
        engine = _Engine(self.config, record_outliers=True)
        engine.push(orientations, rates)
        engine.finish()
        return SmootherResult(self.config, engine, orientations)

    def stream(self, output_step: float = 0.01, arrival_slack: float = 0.0) -> StreamingSmoother:
        """A `StreamingSmoother` with this configuration."""
        return StreamingSmoother(self, output_step, arrival_slack)


def _normalise_inputs(
    orientations: object, rates: object, require_orientation: bool
) -> tuple[list[OrientationSamples], list[RateSamples]]:
    if isinstance(orientations, OrientationSamples):
        orientations = [orientations]
    if orientations is None:
        orientations = []
    orientations = list(orientations)  # type: ignore[call-overload]
    for i, o in enumerate(orientations):
        if not isinstance(o, OrientationSamples):
            raise TypeError(
                f"Expected `orientations[{i}]` to be OrientationSamples, got {type(o).__name__}"
            )
    if require_orientation and not any(len(o) for o in orientations):
        raise ValueError("Expected at least one orientation sample in `orientations`, got none")
    if rates is None:
        rates = []
    elif isinstance(rates, RateSamples):
        rates = [rates]
    rates = list(rates)  # type: ignore[call-overload]
    for i, r in enumerate(rates):
        if not isinstance(r, RateSamples):
            raise TypeError(f"Expected `rates[{i}]` to be RateSamples, got {type(r).__name__}")
    return orientations, rates


def _sort_merge(
    t: np.ndarray, values: np.ndarray, key: np.ndarray, ids: np.ndarray, quaternion: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sort by (t, key); merge entries with equal t and key (mean; quaternions sign-aligned).

    Returns t, values, key, ids (the first id of each merged group) and, per key, the number
    of samples merged away (an array indexed by key).
    """
    order = np.lexsort((key, t))
    t, values, key, ids = t[order], values[order], key[order], ids[order]
    n_keys = int(key.max(initial=-1)) + 1
    if t.size < 2:
        return t, values, key, ids, np.zeros(n_keys, dtype=np.int64)
    new = np.concatenate([[True], (np.diff(t) != 0) | (np.diff(key) != 0)])
    dup = np.bincount(key[~new], minlength=n_keys)
    if not dup.any():
        return t, values, key, ids, dup
    group = np.cumsum(new) - 1
    first = np.flatnonzero(new)
    if quaternion:
        ref = values[first][group]
        values = values * np.where(np.sum(values * ref, 1) < 0, -1.0, 1.0)[:, None]
    sums = np.zeros((first.size, values.shape[1]))
    np.add.at(sums, group, values)
    merged = sums / np.bincount(group)[:, None]
    if quaternion:
        merged /= np.linalg.norm(merged, axis=1, keepdims=True)
    return t[first], merged, key[first], ids[first], dup


@dataclass
class _Track:
    """A track: blocks in time order with their clipped ranges [lo, hi]."""

    index: int
    t0: float
    t1: float = math.nan
    blocks: list[BlockFit] = field(default_factory=list)
    queued: int = 0  # blocks waiting in the engine's chunk queue


class _Engine:
    """The incremental smoother (shared by batch and streaming).

    Orientation buffer: times, quaternions, σ, source index, sample id; gyro buffer: times,
    rates. A live offset into the buffers avoids O(n²) copying in batch mode.
    """

    def __init__(self, config: SmootherConfig, record_outliers: bool) -> None:
        self.config = config
        self.record_outliers = record_outliers
        self.settings = SolverSettings(
            config.knot_spacing, config.lam, config.penalty, config.gyro_noise, config.robust,
            config.robust_scale, config.estimate_bias, config.smoothing == "auto",
        )  # fmt: skip
        self.queue: list[tuple[_Track, BlockSpec]] = []
        self.recent_ids = np.empty(0, dtype=np.int64)  # flagged ids that may recur (overlap)
        self.recent_t = np.empty(0)
        self.seen_sources: set[str] = set()
        self.sources = list(config.orientation_noise)
        self.sigma = np.array([config.orientation_noise[s] for s in self.sources])
        self.ot = np.empty(0)
        self.oq = np.empty((0, 4))
        self.okey = np.empty(0, dtype=np.int64)  # source index
        self.oid = np.empty(0, dtype=np.int64)
        self.gt = np.empty(0)
        self.gw = np.empty((0, 3))
        self.gkey = np.empty(0, dtype=np.int64)
        self.o_start = 0
        self.g_start = 0
        self.next_id = 0
        self.newest = -math.inf
        self.watermark = -math.inf
        self.solved_until = -math.inf  # samples before this are late
        self.track: _Track | None = None
        self.k = 0  # next block of the current track
        self.last_orient = -math.inf  # latest orientation time of the current track
        self.tracks: list[_Track] = []
        self.n_tracks = 0
        self.finished_until = -math.inf  # outputs at t < this (or ≤ for a closed track) final
        self.report = {
            "unsorted": {},
            "duplicates": {},
            "late": 0,
            "outliers": dict.fromkeys(self.sources, 0),
            "gyro_outside_tracks": 0,
            "skipped_tracks": [],
            "split_blocks": 0,
        }
        self.outlier_ids: list[np.ndarray] = []
        self.interpolate = config.smoothing is None

    # -- input ---------------------------------------------------------------------------
    def push(self, orientations: list[OrientationSamples], rates: list[RateSamples]) -> None:
        if self.interpolate and any(len(r) for r in rates):
            raise ValueError(
                "Expected no gyro `rates` with smoothing=None (interpolation uses orientation "
                "only); pass a smoothing λ or 'auto' to fuse the gyro"
            )
        if self.interpolate:
            sources = self.seen_sources | {o.source for o in orientations if len(o)}
            if len(sources) > 1:
                raise ValueError(
                    "Expected a single orientation source in `orientations` with "
                    f"smoothing=None (one spline cannot interpolate several sensors), got "
                    f"{sorted(sources)}; pass a smoothing λ or 'auto' to fuse them"
                )
            self.seen_sources = sources
        ts, qs, keys = [], [], []
        for o in orientations:
            if o.source not in self.config.orientation_noise:
                raise ValueError(
                    f"Expected every orientation source to have a noise in "
                    f"`orientation_noise` (known: {sorted(self.config.orientation_noise)}), "
                    f"got source {o.source!r}"
                )
            if not len(o):
                continue
            ts.append(o.times)
            qs.append(o.rotations.as_quat())
            keys.append(np.full(len(o), self.sources.index(o.source), dtype=np.int64))
            self._count("unsorted", o.source, int(np.count_nonzero(np.diff(o.times) < 0)))
        if ts:
            t, q, key = np.concatenate(ts), np.concatenate(qs), np.concatenate(keys)
            late = t < self.solved_until
            self._late(late, "orientation")
            t, q, key = t[~late], q[~late], key[~late]
            ids = self.next_id + np.arange(t.size, dtype=np.int64)
            self.next_id += t.size
            t_all, q_all, k_all, id_all, dup = _sort_merge(
                np.concatenate([self.ot[self.o_start :], t]),
                np.concatenate([self.oq[self.o_start :], q]),
                np.concatenate([self.okey[self.o_start :], key]),
                np.concatenate([self.oid[self.o_start :], ids]),
                quaternion=True,
            )
            for i in np.flatnonzero(dup):
                self._count("duplicates", self.sources[i], int(dup[i]))
            self.ot, self.oq, self.okey, self.oid = t_all, q_all, k_all, id_all
            self.o_start = 0
            self.newest = max(self.newest, float(t.max(initial=-math.inf)))
        gts, gws = [], []
        for r in rates:
            if not len(r):
                continue
            gts.append(r.times)
            gws.append(r.rates)
            self._count("unsorted", r.source, int(np.count_nonzero(np.diff(r.times) < 0)))
        if gts:
            t, w = np.concatenate(gts), np.concatenate(gws)
            late = t < self.solved_until
            self._late(late, "gyro")
            t, w = t[~late], w[~late]
            t_all = np.concatenate([self.gt[self.g_start :], t])
            w_all = np.concatenate([self.gw[self.g_start :], w])
            k_all = np.zeros(t_all.size, dtype=np.int64)
            t_all, w_all, k_all, _, dup = _sort_merge(
                t_all, w_all, k_all, np.zeros(t_all.size, dtype=np.int64), quaternion=False
            )
            self._count("duplicates", "gyro", int(dup.sum()))
            self.gt, self.gw, self.gkey = t_all, w_all, k_all
            self.g_start = 0
            self.newest = max(self.newest, float(t.max(initial=-math.inf)))
        self.watermark = self.newest

    def _count(self, what: str, source: str, n: int) -> None:
        if n:
            d = self.report[what]
            d[source] = d.get(source, 0) + n

    def _late(self, late: np.ndarray, kind: str) -> None:
        n = int(np.count_nonzero(late))
        if n:
            self.report["late"] += n
            logger.warning(
                "Excluded %d late %s samples (older than the solved frontier %.6f s)",
                n, kind, self.solved_until,
            )  # fmt: skip

    # -- processing ------------------------------------------------------------------------
    def finish(self) -> None:
        self.watermark = math.inf
        self.process()

    def process(self) -> None:
        """Queue every block the data so far allow, then solve the queue."""
        self._process()
        self._flush()

    def _process(self) -> None:
        cfg = self.config
        step, window = cfg.step, cfg.window
        while True:
            ot = self.ot
            if self.track is None:
                if self.o_start >= ot.size or ot[self.o_start] > self.watermark:
                    return
                t0 = float(ot[self.o_start])
                self.track = _Track(self.n_tracks, t0)
                self.n_tracks += 1
                self.tracks.append(self.track)
                self.k = math.floor(t0 / step)
                self.finished_until = t0
            track = self.track
            lo = max(track.t0, self.k * step)
            e = self.k * step + window
            # Samples of this track from the live start: find the first gap.
            i0 = self.o_start
            i_e = int(np.searchsorted(ot, e, side="right"))
            seg = ot[i0 : min(i_e + 1, ot.size)]
            gaps = np.flatnonzero(np.diff(seg) > cfg.max_gap)
            closed = False
            if gaps.size:
                t1 = float(seg[gaps[0]])
                closed = t1 <= e
            if not closed:
                if i_e >= ot.size:
                    # No orientation sample after e yet: track end unknown.
                    last = float(ot[-1]) if ot.size else -math.inf
                    if self.watermark >= last + cfg.max_gap or self.watermark == math.inf:
                        t1, closed = last, True
                    else:
                        return
                elif self.watermark < e:
                    return
            if closed:
                hi = t1
            else:
                hi = e
            if closed and hi - lo < 0 and (track.blocks or track.queued):
                hi = lo
            self._solve(track, lo, hi)
            if closed:
                self._close_track(track, hi)
            else:
                self.k += 1
                self.finished_until = self.k * step
                self._advance(self.k * step)

    def _advance(self, t_keep: float) -> None:
        """Drop buffered samples before `t_keep` (the next block's start)."""
        self.o_start = int(np.searchsorted(self.ot, t_keep, side="left"))
        g_new = int(np.searchsorted(self.gt, t_keep, side="left"))
        self.g_start = g_new
        # Compact occasionally: amortised O(n) in batch, bounded memory in streaming.
        if (self.o_start > 4096 and self.o_start > self.ot.size // 2) or (
            self.g_start > 4096 and self.g_start > self.gt.size // 2
        ):
            self._flush()  # queued blocks index into the buffers
        if self.o_start > 4096 and self.o_start > self.ot.size // 2:
            self.ot = self.ot[self.o_start :].copy()
            self.oq = self.oq[self.o_start :].copy()
            self.okey = self.okey[self.o_start :].copy()
            self.oid = self.oid[self.o_start :].copy()
            self.o_start = 0
        if self.g_start > 4096 and self.g_start > self.gt.size // 2:
            self.gt = self.gt[self.g_start :].copy()
            self.gw = self.gw[self.g_start :].copy()
            self.gkey = self.gkey[self.g_start :].copy()
            self.g_start = 0

    def _close_track(self, track: _Track, t1: float) -> None:
        self._flush()
        track.t1 = t1
        self.finished_until = math.inf
        # Gyro samples before the next track start are outside tracks.
        i_next = int(np.searchsorted(self.ot, t1, side="right"))
        self.track = None
        self.solved_until = t1
        t_next = float(self.ot[i_next]) if i_next < self.ot.size else math.inf
        g_hi = int(np.searchsorted(self.gt, t_next, side="left"))
        g_lo = int(np.searchsorted(self.gt, t1, side="right"))
        self.report["gyro_outside_tracks"] += max(g_hi - g_lo, 0)
        self.o_start = i_next
        self.g_start = g_hi if t_next < math.inf else self.gt.size
        if not track.blocks:
            self.report["skipped_tracks"].append((track.t0, t1))

    def _solve(self, track: _Track, lo: float, hi: float) -> None:
        """Queue block [lo, hi] of `track`; solved in chunks by `_flush`."""
        i0 = max(int(np.searchsorted(self.ot, lo, side="left")), self.o_start)
        i1 = int(np.searchsorted(self.ot, hi, side="right"))
        n_distinct = np.unique(self.ot[i0:i1]).size
        if n_distinct < 2 or (hi - lo) <= 0:
            if track.blocks or track.queued:
                return  # the previous block already covers [lo, hi] (degenerate tail)
            logger.warning("Skipping track [%.6f, %.6f]: fewer than 2 sample times", lo, hi)
            return
        g0 = max(int(np.searchsorted(self.gt, lo, side="left")), self.g_start)
        g1 = int(np.searchsorted(self.gt, hi, side="right"))
        self.queue.append((track, BlockSpec(lo, hi, i0, i1, g0, g1)))
        track.queued += 1
        self.solved_until = hi
        if len(self.queue) >= CHUNK_BLOCKS:
            self._flush()

    def _buffers(self) -> SampleBuffers:
        return SampleBuffers(self.ot, self.oq, self.sigma, self.oid, self.okey, self.gt, self.gw)

    def _flush(self) -> None:
        """Solve the queued blocks (one chunk) and append them to their tracks in order."""
        if not self.queue:
            return
        buf = self._buffers()
        specs = [spec for _, spec in self.queue]
        if self.interpolate:
            results = [[interpolate_block(buf, spec)] for spec in specs]
        else:
            results = self._solve_chunk(buf, specs)
        for (track, _), fits in zip(self.queue, results, strict=True):
            track.queued -= 1
            for fit in fits:
                track.blocks.append(fit)
                self._count_outliers(fit)
        self.queue = []

    def _count_outliers(self, fit: BlockFit) -> None:
        """Count each flagged sample once, although overlapping blocks may both flag it."""
        keep = self.recent_t >= fit.start  # older flags cannot recur: blocks come in order
        self.recent_ids, self.recent_t = self.recent_ids[keep], self.recent_t[keep]
        ids = fit.index[fit.outlier]
        if not ids.size:
            return
        new = ~np.isin(ids, self.recent_ids)
        src = fit.source[fit.outlier][new]
        for s, c in zip(*np.unique(src, return_counts=True), strict=True):
            self.report["outliers"][self.sources[s]] += int(c)
        self.recent_ids = np.concatenate([self.recent_ids, ids])
        self.recent_t = np.concatenate([self.recent_t, fit.sample_t[fit.outlier]])
        if self.record_outliers:
            self.outlier_ids.append(ids)

    def _solve_chunk(self, buf: SampleBuffers, specs: list[BlockSpec]) -> list[list[BlockFit]]:
        """Fit blocks at once; split the ones too far from their geodesic (recursively)."""
        cfg = self.config
        fits = fit_blocks(buf, specs, self.settings)
        out: list[list[BlockFit]] = [[f] for f in fits]
        subs, owner = [], []
        for k, (spec, fit) in enumerate(zip(specs, fits, strict=True)):
            length = spec.end - spec.start
            gated = np.count_nonzero(fit.gated) > OUTLIER_GATE_FRACTION * fit.n_orientation
            too_far = fit.mu > MU_SPLIT or gated
            if not too_far:
                continue
            if length < 3 * cfg.overlap:
                logger.warning(
                    "Block [%.3f, %.3f] is µ = %.3g rad from its geodesic but too short to "
                    "split further", spec.start, spec.end, fit.mu,
                )  # fmt: skip
                continue
            self.report["split_blocks"] += 1
            mid_a = spec.start + 0.5 * (length + cfg.overlap)
            mid_b = spec.start + 0.5 * (length - cfg.overlap)
            for a, b in ((spec.start, mid_a), (mid_b, spec.end)):
                ot = buf.t[spec.i0 : spec.i1]
                gt = buf.gyro_t[spec.g0 : spec.g1]
                subs.append(
                    BlockSpec(
                        a,
                        b,
                        spec.i0 + int(np.searchsorted(ot, a, side="left")),
                        spec.i0 + int(np.searchsorted(ot, b, side="right")),
                        spec.g0 + int(np.searchsorted(gt, a, side="left")),
                        spec.g0 + int(np.searchsorted(gt, b, side="right")),
                    )
                )
                owner.append(k)
        if subs:
            for k in set(owner):
                out[k] = []
            for k, part in zip(owner, self._solve_chunk(buf, subs), strict=True):
                out[k].extend(part)
        return out


def _evaluate_blocks(
    blocks: Sequence[BlockFit], t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quaternions, body ω, body α (each (M, ·)) and bias (M, 3) of one track at times `t`.

    Block i alone on [hi_{i−1}, lo_{i+1}]; blocks i−1 and i blended on [lo_i, hi_{i−1}].
    """
    lo = np.array([b.start for b in blocks])
    hi = np.array([b.end for b in blocks])
    idx = np.clip(np.searchsorted(lo, t, side="right") - 1, 0, len(blocks) - 1)
    blending = np.zeros(t.size, dtype=bool)
    blending[idx > 0] = t[idx > 0] < hi[idx[idx > 0] - 1]
    q = np.empty((t.size, 4))
    w = np.empty((t.size, 3))
    a = np.empty((t.size, 3))
    bias = np.empty((t.size, 3))
    for i in np.unique(idx):
        sel = np.flatnonzero((idx == i) & ~blending)
        if sel.size:
            q[sel], w[sel], a[sel] = blocks[i].evaluate(t[sel])
            bias[sel] = blocks[i].bias
        sel = np.flatnonzero((idx == i) & blending)
        if sel.size:
            ts = t[sel]
            length = hi[i - 1] - lo[i]
            s = smoothstep((ts - lo[i]) / length, length)
            q[sel], w[sel], a[sel] = blend(blocks[i - 1].evaluate(ts), blocks[i].evaluate(ts), s)
            bias[sel] = (1 - s[0])[:, None] * blocks[i - 1].bias + s[0][:, None] * blocks[i].bias
    return q, w, a, bias


def _table(
    t: np.ndarray, track: np.ndarray, q: np.ndarray, w: np.ndarray, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    out = np.empty(t.size, dtype=OUTPUT_DTYPE)
    out["t"], out["track"] = t, track
    for i, c in enumerate("xyzw"):
        out[f"q{c}"] = q[:, i]
    for i, c in enumerate("xyz"):
        out[f"w{c}"], out[f"a{c}"], out[f"b{c}"] = w[:, i], a[:, i], b[:, i]
    return out


class SmootherResult:
    """The smoothed recording: attitude, ω and α inside tracks, residuals and diagnostics.

    Attributes
    ----------
    tracks : list of (float, float)
        Time ranges [t0, t1] with estimates; between them are gaps.
    blocks : list of BlockFit
        Per-block diagnostics, time order: ``start``, ``end``, ``geodesic``, ``mu`` (rad),
        ``lam``, ``bias`` (rad/s, body), ``outlier`` (flags of its samples), ``iterations``.
    report : dict
        Counts: ``unsorted`` and ``duplicates`` (per source), ``late``, ``outliers`` (per
        source), ``gyro_outside_tracks``, ``skipped_tracks``, ``split_blocks``.
    """

    def __init__(
        self, config: SmootherConfig, engine: _Engine, orientations: list[OrientationSamples]
    ) -> None:
        self.config = config
        self._tracks = [tr for tr in engine.tracks if tr.blocks]
        self.tracks = [(tr.blocks[0].start, tr.t1) for tr in self._tracks]
        self.blocks = [b for tr in self._tracks for b in tr.blocks]
        self.report = engine.report
        self._t0 = np.array([tr[0] for tr in self.tracks])
        self._t1 = np.array([tr[1] for tr in self.tracks])
        outlier_ids = (
            np.unique(np.concatenate(engine.outlier_ids)) if engine.outlier_ids else np.empty(0)
        )
        self._samples: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        offset = 0
        per_source: dict[str, list] = {}
        for o in orientations:
            ids = offset + np.arange(len(o), dtype=np.int64)
            offset += len(o)
            per_source.setdefault(o.source, []).append((o.times, o.rotations.as_quat(), ids))
        for source, parts in per_source.items():
            t = np.concatenate([p[0] for p in parts])
            q = np.concatenate([p[1] for p in parts])
            ids = np.concatenate([p[2] for p in parts])
            t, q, _, ids, _ = _sort_merge(t, q, np.zeros(t.size, np.int64), ids, True)
            self._samples[source] = (t, q, np.isin(ids, outlier_ids))

    def _locate(self, t: object) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"Expected `t` to have shape (M,), got {t.shape}")
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise ValueError(f"Expected `t` to be finite, got {t[bad[0]]} at index {bad[0]}")
        k = np.searchsorted(self._t0, t, side="right") - 1
        inside = (k >= 0) & (t <= self._t1[np.maximum(k, 0)]) if self.tracks else k < -1
        if not inside.all():
            i = int(np.flatnonzero(~inside)[0])
            raise OutsideTracksError(
                f"Expected `t` inside a track {self._describe()}, got {t[i]} at index {i}: "
                "nothing is estimated in gaps or outside the data"
            )
        return t, k

    def _describe(self) -> str:
        shown = ", ".join(f"[{a:.6g}, {b:.6g}]" for a, b in self.tracks[:4])
        return f"({shown}{', …' if len(self.tracks) > 4 else ''})"

    def _evaluate(self, t: object) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        t, k = self._locate(t)
        q = np.empty((t.size, 4))
        w = np.empty((t.size, 3))
        a = np.empty((t.size, 3))
        b = np.empty((t.size, 3))
        for i in np.unique(k):
            sel = np.flatnonzero(k == i)
            q[sel], w[sel], a[sel], b[sel] = _evaluate_blocks(self._tracks[i].blocks, t[sel])
        return t, k, (q, w, a, b)

    def attitude(self, t: object) -> Rotation:
        """Vehicle-to-world attitude at times `t` (M,), a Rotation of length M."""
        return Rotation.from_quat(self._evaluate(t)[2][0])

    def angular_velocity(self, t: object, frame: Literal["body", "world"] = "body") -> np.ndarray:
        """ω (M, 3) rad/s: body (x' = x·hat(ω)) or world (ω_world = x·ω_body) frame."""
        return self._rate(t, 1, frame)

    def angular_acceleration(
        self, t: object, frame: Literal["body", "world"] = "body"
    ) -> np.ndarray:
        """dω/dt (M, 3) rad/s² in the body or world frame (α_world = x·α_body)."""
        return self._rate(t, 2, frame)

    def gyro_bias(self, t: object) -> np.ndarray:
        """Estimated gyro bias (M, 3) rad/s (body), blended like the attitude; 0 if none."""
        return self._evaluate(t)[2][3]

    def _rate(self, t: object, order: int, frame: str) -> np.ndarray:
        if frame not in ("body", "world"):
            raise ValueError(f'Expected `frame` to be "body" or "world", got {frame!r}')
        q, w, a, _ = self._evaluate(t)[2]
        out = w if order == 1 else a
        return Rotation.from_quat(q).apply(out) if frame == "world" else out

    def residuals(self, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-sample residuals of one orientation source (sorted, duplicates merged).

        Returns
        -------
        times : ndarray (N,)
        residual : ndarray (N,)
            Angle (rad) between each sample and the estimate; NaN outside tracks.
        outlier : ndarray of bool (N,)
            Flagged by the robust fit (or gated as gross outliers).
        """
        if source not in self._samples:
            raise ValueError(
                f"Expected `source` to be one of {sorted(self._samples)}, got {source!r}"
            )
        t, q, flag = self._samples[source]
        res = np.full(t.size, np.nan)
        k = np.searchsorted(self._t0, t, side="right") - 1
        inside = (k >= 0) & (t <= self._t1[np.maximum(k, 0)]) if self.tracks else k < -1
        if inside.any():
            est = self.attitude(t[inside])
            rel = est.inv() * Rotation.from_quat(q[inside])
            res[inside] = rel.magnitude()
        return t, res, flag

    def to_structured(self, t: object) -> np.ndarray:
        """Table at times `t`: fields of `OUTPUT_DTYPE` (t, track, quaternion xyzw, body ω,
        body α, gyro bias)."""
        t, k, (q, w, a, b) = self._evaluate(t)
        return _table(t, k, q, w, a, b)

    def to_csv(self, buffer: io.TextIOBase, t: object) -> None:
        """Write `to_structured(t)` as CSV (header + one row per time) to a text buffer."""
        table = self.to_structured(t)
        buffer.write(",".join(table.dtype.names) + "\n")
        cols = [table[n] for n in table.dtype.names]
        fmt = ["%.9f", "%d"] + ["%.12g"] * (len(cols) - 2)
        np.savetxt(buffer, np.column_stack(cols), fmt=fmt, delimiter=",")


class StreamingSmoother:
    """Push samples as they arrive; receive final estimates on a fixed output grid.

    Estimates on the grid ``m·output_step`` become final once the block after theirs is
    solved, i.e. about one `window` after their time (latency ≤ window + arrival_slack).
    Memory is bounded by one window of samples and two blocks. The numbers equal
    `AttitudeSmoother.fit` on the same data evaluated on the same grid.

    Parameters
    ----------
    smoother : AttitudeSmoother
        The configuration.
    output_step : float
        Output grid spacing (s).
    arrival_slack : float
        How long (s) after a block's end to wait for late samples of slower sources before
        solving it. Samples older than the solved frontier are excluded and counted in
        ``report["late"]``.
    """

    def __init__(
        self, smoother: AttitudeSmoother, output_step: float = 0.01, arrival_slack: float = 0.0
    ) -> None:
        self.config = smoother.config
        self.output_step = _positive("output_step", output_step)
        slack = float(arrival_slack)
        if not math.isfinite(slack) or slack < 0:
            raise ValueError(f"Expected `arrival_slack` ≥ 0 and finite, got {arrival_slack!r}")
        self.arrival_slack = slack
        self._engine = _Engine(self.config, record_outliers=False)
        self._emitted = -math.inf  # grid index of the last emitted row

    @property
    def next_due(self) -> float:
        """Sample time whose arrival lets the next block be solved (−inf before any data).

        Block k of the current track covers [k·step, k·step + window]; it is solved once the
        newest sample, less `arrival_slack`, reaches its end. A live reader can batch its
        decoding until then.
        """
        eng = self._engine
        if eng.track is None:
            return -math.inf
        return eng.k * self.config.step + self.config.window + self.arrival_slack

    @property
    def report(self) -> dict:
        """Counts as in `SmootherResult.report` (so far)."""
        return self._engine.report

    def push(
        self,
        orientations: OrientationSamples | Sequence[OrientationSamples] = (),
        rates: RateSamples | Sequence[RateSamples] | None = None,
    ) -> np.ndarray:
        """Add samples; return the newly final rows (structured, `OUTPUT_DTYPE`)."""
        orientations, rates = _normalise_inputs(orientations, rates, require_orientation=False)
        eng = self._engine
        eng.push(orientations, rates)
        eng.watermark = eng.newest - self.arrival_slack
        eng.process()
        return self._emit()

    def finish(self) -> np.ndarray:
        """End of stream: solve the remaining blocks, return the last rows."""
        self._engine.finish()
        return self._emit()

    def _emit(self) -> np.ndarray:
        eng = self._engine
        rows = []
        for tr in list(eng.tracks):
            closed = not math.isnan(tr.t1)
            if tr.blocks:
                t_lo = tr.blocks[0].start
                if closed:
                    t_hi = tr.t1
                    m1 = math.floor(t_hi / self.output_step + 1e-9)
                else:
                    t_hi = eng.finished_until
                    m1 = math.ceil(t_hi / self.output_step - 1e-9) - 1
                m0 = max(math.ceil(t_lo / self.output_step - 1e-9), self._emitted + 1)
                if m1 >= m0:
                    t = np.arange(m0, m1 + 1) * self.output_step
                    t = t[(t >= t_lo) & (t < t_hi) | (closed & (t <= t_hi))]
                    if t.size:
                        q, w, a, b = _evaluate_blocks(tr.blocks, t)
                        rows.append(_table(t, np.full(t.size, tr.index), q, w, a, b))
                    self._emitted = m1
                if not closed:
                    # Later rows (t ≥ t_hi) only need blocks reaching t_hi: bounded memory.
                    del tr.blocks[: sum(1 for b in tr.blocks if b.end < t_hi)]
            if closed:
                eng.tracks.remove(tr)
        return np.concatenate(rows) if rows else np.empty(0, dtype=OUTPUT_DTYPE)
