"""The incremental smoother engine shared by batch and streaming: tracks, blocks, chunks.


Algorithm (one code path for batch and streaming; batch is the streaming engine run to the end)

1. Samples of each source are sorted, duplicate timestamps merged (quaternion mean, rates
   mean) and counted. Orientation sources are merged into one time-ordered stream.
2. Tracks: consecutive orientation samples more than `max_gap` apart end a track; nothing is
   estimated between tracks.
3. Blocks on a fixed absolute grid: block k covers [k·step, k·step + window] (step = window −
   overlap), clipped to its track. Block k of a track [T0, T1] is used for
   k = ⌊T0/step⌋ … min{k : k·step + window ≥ T1}. Each block is solved independently
   (`fusion.smoother._block.fit_blocks`): geodesic fit, penalised nearly cubic smoothing in γ's
   parallel frame with gyro and bias, IRLS. A block whose samples stray more than
   `MU_SPLIT` from its geodesic is split in two halves overlapping by `overlap` (recursively).
4. Consecutive blocks are blended over their overlap with a quintic smoothstep on unit
   quaternions (`fusion.smoother._blend`): C² everywhere inside a track.

Because blocks depend only on the samples inside them and the grid is absolute, an estimate
at time t is final once the block after t's block is solved: the streaming latency is about
one window, and its numbers equal the batch numbers.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .._samples import OrientationSamples, RateSamples
from ._block import (
    OUTLIER_GATE_FRACTION,
    BlockFit,
    BlockSpec,
    SampleBuffers,
    SolverSettings,
    fit_blocks,
    interpolate_block,
)
from ._config import SmootherConfig
from ._inputs import sort_merge

__all__ = ["CHUNK_BLOCKS", "MU_SPLIT", "Engine", "Track"]

logger = logging.getLogger(__name__)

#: Blocks solved together as one banded system (measured at 1 kHz: 4…64 give the same speed,
#: peak memory grows ~3 MB per block; any chunking gives the same
#: numbers because blocks are independent).
CHUNK_BLOCKS = 8

#: A block whose inlier samples lie farther than this (rad) from its geodesic is split: the
#: linearisation error of the gyro model and the penalty is O(µ²) (MATH.md §3).
MU_SPLIT = 0.25


@dataclass
class Track:
    """A track: blocks in time order with their clipped ranges [lo, hi]."""

    index: int
    t0: float
    t1: float = math.nan
    blocks: list[BlockFit] = field(default_factory=list)
    queued: int = 0  # blocks waiting in the engine's chunk queue


class Engine:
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
        self.queue: list[tuple[Track, BlockSpec]] = []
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
        self.track: Track | None = None
        self.k = 0  # next block of the current track
        self.last_orient = -math.inf  # latest orientation time of the current track
        self.tracks: list[Track] = []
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
            t_all, q_all, k_all, id_all, dup = sort_merge(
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
            t_all, w_all, k_all, _, dup = sort_merge(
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
                self.track = Track(self.n_tracks, t0)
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

    def _close_track(self, track: Track, t1: float) -> None:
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

    def _solve(self, track: Track, lo: float, hi: float) -> None:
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
