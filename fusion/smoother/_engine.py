"""The incremental smoother engine shared by batch and streaming: tracks, blocks, chunks.


Algorithm (one code path for batch and streaming; batch is the streaming engine run to the end)

1. Samples of each source are sorted, duplicate timestamps merged (quaternion mean, rates
   mean) and counted. Orientation sources are merged into one time-ordered stream.
2. Tracks: consecutive orientation samples more than `max_gap` apart end a track, and so does
   a gap longer than the blend overlap that the gyro cannot bridge (`Engine._breaks`); nothing is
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
one window, and its numbers equal the batch numbers. The batch fit uses this too: it feeds
the recording in time slices (`Engine.push_batch`), so its buffers hold one slice and the open
block, not the whole input.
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
from ._config import CHUNK_BLOCKS, SmootherConfig
from ._inputs import sort_merge, time_slices
from ._prepass import BRIDGE_SOURCE, GATED_SIGMA, Prepared

__all__ = [
    "BATCH_SLICE_SAMPLES",
    "BRIDGE_MAX_DEVIATION",
    "BRIDGE_MAX_GYRO_GAP",
    "BRIDGE_MAX_TURN",
    "CHUNK_BLOCKS",
    "MU_SPLIT",
    "Engine",
    "Track",
]

logger = logging.getLogger(__name__)

#: A block whose inlier samples lie farther than this (rad) from its geodesic is split: the
#: linearisation error of the gyro model and the penalty is O(µ²) (docs/maths.md §3).
MU_SPLIT = 0.25

#: Longest hole (s) in the gyro inside an orientation gap that the gyro still bridges (at 100
#: Hz and more a hole of 0.1 s is ≥ 10 lost samples: the gyro is not there).
BRIDGE_MAX_GYRO_GAP = 0.1
#: Largest deviation (rad) of the gyro-integrated motion inside a bridged gap from a constant
#: rate (|∫(ω − ω̄) dt|, small-angle): the merged block is linearised around one geodesic, and
#: its Cayley chart distorts by |V|²/4 ≈ 6 % at 0.5 rad. Faster, non-geodesic motion in a gap
#: (a handheld sweep) ends the track instead of being bridged through a broken chart.
BRIDGE_MAX_DEVIATION = 0.5
#: Largest turn (rad) across a bridged gap: the merged block's geodesic is fitted to the
#: orientation samples on both sides, which cannot tell a turn θ from θ − 2π (nor resolve a
#: turn near π); 1 rad (57°) keeps the fit unambiguous with a wide margin.
BRIDGE_MAX_TURN = 1.0

#: Samples (orientation and gyro together) per time slice of a batch push
#: (`Engine.push_batch`): the engine's buffers and sort-merge copies are bounded by a slice
#: plus the open block instead of growing with the recording (2¹⁶ samples: ~5 MB of buffers,
#: ~30 s at 1 kHz attitude + 1 kHz gyro, 15 blocks of the default window: per-slice overhead
#: one more, shorter block chunk).
BATCH_SLICE_SAMPLES = 1 << 16


@dataclass
class Track:
    """A track: blocks in time order with their clipped ranges [lo, hi]."""

    index: int  # position among the estimated tracks; −1 until its first block is solved
    t0: float
    t1: float = math.nan
    blocks: list[BlockFit] = field(default_factory=list)
    queued: int = 0  # blocks waiting in the engine's chunk queue


class Engine:
    """The incremental smoother (shared by batch and streaming).

    Orientation buffer: times, quaternions, σ, source index, sample id; gyro buffer: times,
    rates. A live offset into the buffers avoids O(n²) copying in batch mode.
    """

    def __init__(
        self, config: SmootherConfig, record_outliers: bool, prepared: bool = False
    ) -> None:
        self.config = config
        self.record_outliers = record_outliers
        # With the track-level pass the gyro arrives bias-corrected: no per-block bias.
        self.settings = SolverSettings(
            config.knot_spacing, config.lam, config.penalty, config.gyro_noise, config.robust,
            config.robust_scale, config.estimate_bias and not prepared,
            config.smoothing == "auto",
        )  # fmt: skip
        self.forced_breaks = np.empty((0, 2))  # gaps the track must end at (bridge σ limit)
        self.pre_gated = np.empty(0, dtype=np.int64)  # ids gated by the track-level pass
        self.queue: list[tuple[Track, BlockSpec]] = []
        self.recent_ids = np.empty(0, dtype=np.int64)  # flagged ids that may recur (overlap)
        self.recent_t = np.empty(0)
        self.seen_sources: set[str] = set()
        self.sources = list(config.orientation_noise)
        self.sigma = np.array([config.orientation_noise[s] for s in self.sources])
        if prepared:
            self.sources.append(BRIDGE_SOURCE)
            self.sigma = np.append(self.sigma, np.nan)  # bridge samples carry their own σ
        self.ot = np.empty(0)
        self.oq = np.empty((0, 4))
        self.okey = np.empty(0, dtype=np.int64)  # source index
        self.osig = np.empty(0)  # per-sample σ (rad)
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
        self.gyro_between_tracks = False  # see `_close_track`
        self.k = 0  # next block of the current track
        self.last_orient = -math.inf  # latest orientation time of the current track
        self.tracks: list[Track] = []
        self.n_tracks = 0  # tracks with estimates so far (skipped tracks get no number)
        self.finished_until = -math.inf  # outputs at t < this (or ≤ for a closed track) final
        self.report = {
            "unsorted": {},
            "duplicates": {},
            "late": 0,
            "outliers": dict.fromkeys(self.sources, 0),
            "gyro_outside_tracks": 0,
            "skipped_tracks": [],
            "split_blocks": 0,
            "bridged_gaps": 0,
            "unsplit_blocks": 0,
        }
        self.outlier_ids: list[np.ndarray] = []
        self.interpolate = config.smoothing is None

    # -- input ---------------------------------------------------------------------------
    def push(
        self,
        orientations: list[OrientationSamples],
        rates: list[RateSamples],
        sigmas: list[np.ndarray | None] | None = None,
    ) -> None:
        """Add samples; `sigmas` optionally gives per-sample σ (rad) per container (default:
        the source's σ from `orientation_noise`)."""
        self._check_input(orientations, rates)
        ts, qs, keys, sig = [], [], [], []
        if sigmas is None:
            sigmas = [None] * len(orientations)
        for o, o_sigma in zip(orientations, sigmas, strict=True):
            key = self._source_key(o)
            if not len(o):
                continue
            ts.append(o.times)
            qs.append(o.rotations.as_quat())
            keys.append(np.full(len(o), key, dtype=np.int64))
            sig.append(np.full(len(o), self.sigma[key]) if o_sigma is None else o_sigma)
            self._count("unsorted", o.source, _unsorted(o.times))
        if ts:
            t = np.concatenate(ts)
            ids = self.next_id + np.arange(t.size, dtype=np.int64)
            self.next_id += t.size
            self._append_orientation(
                t, np.concatenate(qs), np.concatenate(keys), np.concatenate(sig), ids
            )
        gts, gws = [], []
        for r in rates:
            if not len(r):
                continue
            gts.append(r.times)
            gws.append(r.rates)
            self._count("unsorted", r.source, _unsorted(r.times))
        if gts:
            self._append_gyro(np.concatenate(gts), np.concatenate(gws))
        self.watermark = self.newest

    def _check_input(
        self, orientations: list[OrientationSamples], rates: list[RateSamples]
    ) -> None:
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
        for o in orientations:
            self._source_key(o)

    def _source_key(self, o: OrientationSamples) -> int:
        if o.source not in self.sources:
            raise ValueError(
                f"Expected every orientation source to have a noise in "
                f"`orientation_noise` (known: {sorted(self.config.orientation_noise)}), "
                f"got source {o.source!r}"
            )
        return self.sources.index(o.source)

    def _append_orientation(
        self, t: np.ndarray, q: np.ndarray, key: np.ndarray, s_new: np.ndarray, ids: np.ndarray
    ) -> None:
        """Merge orientation samples (times, quaternions, source keys, σ, ids) into the buffer."""
        late = t < self.solved_until
        self._late(late, "orientation")
        if late.any():
            t, q, key, s_new, ids = t[~late], q[~late], key[~late], s_new[~late], ids[~late]
        held = slice(self.o_start, None)
        if t.size and (self.ot.size == self.o_start or t.min() > self.ot[-1]):
            # All new samples come after the buffered ones (the live case): the buffer is
            # sorted and merged already, so only the new part is (same order and groups
            # as merging everything; no Python-level work per buffered sample).
            t_n, q_n, k_n, id_n, dup, s_n = sort_merge(t, q, key, ids, True, s_new)
            t_all, q_all = (
                np.concatenate([self.ot[held], t_n]),
                np.concatenate([self.oq[held], q_n]),
            )
            k_all, id_all = (
                np.concatenate([self.okey[held], k_n]),
                np.concatenate([self.oid[held], id_n]),
            )
            s_all = np.concatenate([self.osig[held], s_n])
        else:
            t_all, q_all, k_all, id_all, dup, s_all = sort_merge(
                np.concatenate([self.ot[held], t]),
                np.concatenate([self.oq[held], q]),
                np.concatenate([self.okey[held], key]),
                np.concatenate([self.oid[held], ids]),
                quaternion=True,
                aux=np.concatenate([self.osig[held], s_new]),
            )
        for i in np.flatnonzero(dup):
            self._count("duplicates", self.sources[i], int(dup[i]))
        self.ot, self.oq, self.okey, self.oid = t_all, q_all, k_all, id_all
        self.osig = s_all
        self.o_start = 0
        self.newest = max(self.newest, float(t.max(initial=-math.inf)))

    def _append_gyro(self, t: np.ndarray, w: np.ndarray) -> None:
        """Merge gyro samples (times, rates) into the buffer."""
        late = t < self.solved_until
        self._late(late, "gyro")
        if late.any():
            t, w = t[~late], w[~late]
        held = slice(self.g_start, None)
        if t.size and (self.gt.size == self.g_start or t.min() > self.gt[-1]):
            # after everything buffered: merge the new part alone (as above)
            zeros = np.zeros(t.size, dtype=np.int64)
            t_n, w_n, _, _, dup = sort_merge(t, w, zeros, zeros, quaternion=False)
            t_all = np.concatenate([self.gt[held], t_n])
            w_all = np.concatenate([self.gw[held], w_n])
            k_all = np.zeros(t_all.size, dtype=np.int64)
        else:
            t_all = np.concatenate([self.gt[held], t])
            w_all = np.concatenate([self.gw[held], w])
            k_all = np.zeros(t_all.size, dtype=np.int64)
            t_all, w_all, k_all, _, dup = sort_merge(
                t_all, w_all, k_all, np.zeros(t_all.size, dtype=np.int64), quaternion=False
            )
        self._count("duplicates", "gyro", int(dup.sum()))
        self.gt, self.gw, self.gkey = t_all, w_all, k_all
        self.g_start = 0
        self.newest = max(self.newest, float(t.max(initial=-math.inf)))

    def push_batch(
        self,
        orientations: list[OrientationSamples],
        rates: list[RateSamples],
        sigmas: list[np.ndarray | None] | None = None,
        gated: list[np.ndarray] | None = None,
        breaks: np.ndarray | None = None,
        normalise: list[bool] | None = None,
    ) -> None:
        """Push a whole recording and solve it to its end (this calls `finish`).

        The samples go in as consecutive time slices of about `BATCH_SLICE_SAMPLES` each,
        every slice processed before the next: the buffers (and the sort-merge's copies) hold
        one slice plus the open block instead of the whole recording. The result equals one
        `push` of everything: a slice holds every sample of its time range, so sorting, merged
        duplicates and ids are the same, and the blocks are solved as they would be live.
        `sigmas` as in `push`; `gated` (per container, boolean) and `breaks` as in
        `push_corrected`; a gated sample whose container has no `sigmas` gets `GATED_SIGMA`.
        `normalise` (per container): its quaternions are normalised as `Rotation.from_quat`
        does (q / |q|, row by row: equal to the bit) as they are pushed.
        """
        self._check_input(orientations, rates)
        if sigmas is None:
            sigmas = [None] * len(orientations)
        if breaks is not None and breaks.size:
            self.forced_breaks = np.concatenate([self.forced_breaks, breaks])
        offsets = self.next_id + np.cumsum([0] + [len(o) for o in orientations])
        self.next_id = int(offsets[-1])
        for o in orientations:
            self._count("unsorted", o.source, _unsorted(o.times))
        for r in rates:
            self._count("unsorted", r.source, _unsorted(r.times))
        if gated is not None:
            for o, g in zip(orientations, gated, strict=True):
                self.report["outliers"][o.source] += int(np.count_nonzero(g))
        o_live = [k for k, o in enumerate(orientations) if len(o)]
        r_live = [r for r in rates if len(r)]
        edges = time_slices(
            [orientations[k].times for k in o_live] + [r.times for r in r_live],
            BATCH_SLICE_SAMPLES,
        )
        o_cut = [_slice_positions(orientations[k].times, edges) for k in o_live]
        r_cut = [_slice_positions(r.times, edges) for r in r_live]
        for s in range(edges.size - 1):
            ts, qs, keys, sig, ids, pre = [], [], [], [], [], []
            for k, cut in zip(o_live, o_cut, strict=True):
                o, at = orientations[k], cut(s)
                n = _count_of(at)
                if not n:
                    continue
                key = self.sources.index(o.source)
                ts.append(o.times[at])
                q = o.rotations[at].as_quat()
                if normalise is not None and normalise[k]:
                    q /= np.linalg.norm(q, axis=1)[:, None]
                qs.append(q)
                keys.append(np.full(n, key, dtype=np.int64))
                pos = np.arange(at.start, at.stop) if isinstance(at, slice) else at
                ids.append(offsets[k] + pos)
                o_sigma = sigmas[k]
                if o_sigma is not None:
                    sig.append(o_sigma[at])
                else:
                    sig.append(np.full(n, self.sigma[key]))
                if gated is not None:
                    flagged = gated[k][at]
                    pre.append(offsets[k] + pos[flagged])
                    if o_sigma is None:
                        sig[-1][flagged] = GATED_SIGMA
            if pre:
                self._pre_gate(np.concatenate(pre))
            if ts:
                self._append_orientation(
                    np.concatenate(ts), np.concatenate(qs), np.concatenate(keys),
                    np.concatenate(sig), np.concatenate(ids).astype(np.int64, copy=False),
                )  # fmt: skip
            del ts, qs, keys, sig, ids, pre
            parts = []
            for r, cut in zip(r_live, r_cut, strict=True):
                at = cut(s)
                if _count_of(at):
                    parts.append((r.times[at], r.rates[at]))
            if parts:
                self._append_gyro(
                    np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
                )
            del parts
            self.watermark = self.newest
            self.process()
        self.finish()

    def push_prepared(self, prepared: Prepared) -> None:
        """Push the batch track-level pass's corrected inputs (`fusion.smoother._prepass`)."""
        orientations, sigmas = list(prepared.orientations), list(prepared.sigmas)
        gated = list(prepared.gated)
        if prepared.bridge is not None:
            orientations.append(prepared.bridge)
            sigmas.append(prepared.bridge_sigma)
            gated.append(np.zeros(len(prepared.bridge), dtype=bool))
        self.report["track_level"] = {
            "spans": len(prepared.spans),
            "bridge_samples": (len(prepared.bridge) if prepared.bridge is not None else 0)
            - prepared.support_samples,
            "support_samples": prepared.support_samples,
            "bridge_limit_breaks": int(prepared.breaks.shape[0]),
            "uncorrected_gyro": prepared.uncorrected_gyro,
        }
        # The corrected containers and the passed-through ones are normalised as they are
        # pushed (as `Rotation.from_quat` would; the pass does not copy them to do it); the
        # bridge's quaternions are from `Rotation.from_quat` already.
        normalise = [True] * len(prepared.orientations) + [False] * (
            len(orientations) - len(prepared.orientations)
        )
        self.push_batch(orientations, prepared.rates, sigmas, gated, prepared.breaks, normalise)

    def push_corrected(
        self,
        orientations: list[OrientationSamples],
        sigmas: list[np.ndarray],
        gated: list[np.ndarray],
        rates: list[RateSamples],
        breaks: np.ndarray | None = None,
    ) -> None:
        """Push track-level-corrected samples: per-sample σ, the gate's flags (counted as
        outliers here, not again by the blocks) and gaps the track must end at."""
        if breaks is not None and breaks.size:
            self.forced_breaks = np.concatenate([self.forced_breaks, breaks])
        offset = self.next_id
        ids = []
        for o, g in zip(orientations, gated, strict=True):
            ids.append(offset + np.flatnonzero(g))
            self.report["outliers"][o.source] += int(np.count_nonzero(g))
            offset += len(o)
        if ids:
            self._pre_gate(np.concatenate(ids))
        self.push(orientations, rates, sigmas)

    def _pre_gate(self, ids: np.ndarray) -> None:
        """Sample ids the track-level gate flagged (counted there, not again by the blocks)."""
        if ids.size:
            self.pre_gated = np.concatenate([self.pre_gated, ids])
            if self.record_outliers:
                self.outlier_ids.append(ids)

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
        if self.track is None:
            self._count_gyro_between_tracks(math.inf)

    def _count_gyro_between_tracks(self, t_next: float) -> None:
        """Count the buffered gyro samples before `t_next` that arrived after the previous
        track closed with no next orientation sample buffered (`_close_track`)."""
        if self.gyro_between_tracks:
            g_hi = max(int(np.searchsorted(self.gt, t_next, side="left")), self.g_start)
            self.report["gyro_outside_tracks"] += g_hi - self.g_start
            self.g_start = g_hi
            self.gyro_between_tracks = False

    def process(self) -> None:
        """Queue every block the data so far allow, then solve the queue."""
        self._process()
        self._flush()

    def _process(self) -> None:
        cfg = self.config
        step = cfg.step
        while True:
            ot = self.ot
            if self.track is None:
                if self.o_start >= ot.size or ot[self.o_start] > self.watermark:
                    return
                t0 = float(ot[self.o_start])
                self._count_gyro_between_tracks(t0)
                self.track = Track(-1, t0)  # numbered when it gets its first block
                self.tracks.append(self.track)
                self.k = math.floor(t0 / step)
                self.finished_until = t0
            elif (
                not (self.track.blocks or self.track.queued)
                and self.o_start < ot.size
                and ot[self.o_start] < self.track.t0
            ):
                # A slower source's sample older than the open track's start arrived (not late:
                # nothing after it is solved yet): the track starts there. Else the track would
                # close at a time before its start (reported as skipped [t0, t1], t1 < t0).
                self.track.t0 = float(ot[self.o_start])
                self.k = math.floor(self.track.t0 / step)
                self.finished_until = self.track.t0
            track = self.track
            lo = max(track.t0, self.k * step)
            # Samples of this track from the live start: find the first gap.
            i0 = self.o_start
            last_k, e, i_e, seg = self._bridged_end(i0)
            gaps = np.flatnonzero(self._breaks(seg))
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
            if last_k > self.k:
                self.report["bridged_gaps"] += 1
            self._solve(track, lo, hi)
            if closed:
                self._close_track(track, hi)
            else:
                self.k = last_k + 1
                self.finished_until = self.k * step
                self._advance(self.k * step)

    def _breaks(self, seg: np.ndarray) -> np.ndarray:
        """Which gaps between consecutive orientation times `seg` (N,) end the track, (N − 1,).

        Longer than `max_gap`; or longer than the blend `overlap` (a block would lack
        orientation samples, see `_bridged_end`) and not bridgeable by the gyro: the gyro must
        cover the gap with no hole longer than `BRIDGE_MAX_GYRO_GAP`, and the motion in the
        gap must stay within `BRIDGE_MAX_DEVIATION` of a constant rate and turn by at most
        `BRIDGE_MAX_TURN` (the merged block is solved around one geodesic fitted to both
        sides). No gyro, no bridge check: the penalty interpolates
        between the two sides, as `max_gap` asks.
        """
        cfg = self.config
        d = np.diff(seg)
        out = d > cfg.max_gap
        fb = self.forced_breaks
        if fb.size:
            a, b = seg[:-1, None], seg[1:, None]
            out |= ((fb[None, :, 0] < b) & (fb[None, :, 1] > a)).any(axis=1)
        cand = np.flatnonzero((d > cfg.overlap) & ~out)
        if not cand.size or self.gt.size == 0:
            return out
        for i in cand:
            out[i] = not self._bridgeable(float(seg[i]), float(seg[i + 1]))
        return out

    def _bridgeable(self, ta: float, tb: float) -> bool:
        """Whether the gyro can carry the attitude from `ta` to `tb` (see `_breaks`)."""
        lo = int(np.searchsorted(self.gt, ta, side="left"))
        hi = int(np.searchsorted(self.gt, tb, side="right"))
        tg = self.gt[lo:hi]
        if tg.size < 2:
            return False
        if np.diff(np.concatenate([[ta], tg, [tb]])).max() > BRIDGE_MAX_GYRO_GAP:
            return False
        w = self.gw[lo:hi]
        dt = np.diff(tg)
        wm = 0.5 * (w[1:] + w[:-1])  # trapezoid
        mean = (wm * dt[:, None]).sum(0) / max(tg[-1] - tg[0], 1e-300)
        if np.linalg.norm(mean) * (tb - ta) > BRIDGE_MAX_TURN:
            return False
        drift = np.cumsum((wm - mean) * dt[:, None], axis=0)  # small-angle deviation from γ
        return bool(np.linalg.norm(drift, axis=1).max() <= BRIDGE_MAX_DEVIATION)

    def _bridged_end(self, i0: int) -> tuple[int, float, int, np.ndarray]:
        """End of the block starting at grid index `k`, merged over orientation gaps.

        A gap in the orientation samples longer than the blend `overlap` (but within
        `max_gap`, so inside the track) would leave a block, or a blend, with no orientation
        sample: its spline would only be an extrapolation. Instead the blocks from k up to
        the first one with `overlap` of data after the gap are solved as one block, which has
        orientation samples on both sides of the gap: the gyro (with the block's bias) carries
        the attitude through it, pinned at both ends; without a gyro the penalty interpolates
        between the two sides. The merged block still ends on the grid (at j·step + window),
        so its neighbours blend with it as usual.

        Returns the last grid index j merged, the end e = j·step + window, the index of the
        first sample after e and the samples from `i0` up to and including that one.
        """
        cfg = self.config
        ot = self.ot
        j = self.k
        while True:
            e = j * cfg.step + cfg.window
            i_e = int(np.searchsorted(ot, e, side="right"))
            seg = ot[i0 : min(i_e + 1, ot.size)]
            d = np.diff(seg)
            ends = np.flatnonzero(self._breaks(seg))
            bridge = np.flatnonzero((d > cfg.overlap) & (seg[1:] + cfg.overlap > e))
            if not bridge.size or (ends.size and ends[0] <= bridge[0]):
                return j, e, i_e, seg
            after = float(seg[bridge[0] + 1])  # first sample after the gap
            j = max(j + 1, math.ceil((after + cfg.overlap - cfg.window) / cfg.step - 1e-9))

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
            self.osig = self.osig[self.o_start :].copy()
            if self.pre_gated.size and self.oid.size:
                self.pre_gated = self.pre_gated[self.pre_gated >= self.oid.min()]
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
        # No next track start buffered yet: gyro samples still to come before it are
        # outside tracks too (counted when it starts, or at the end).
        self.gyro_between_tracks = t_next == math.inf
        if not track.blocks:
            self.report["skipped_tracks"].append((track.t0, t1))

    def _solve(self, track: Track, lo: float, hi: float) -> None:
        """Queue block [lo, hi] of `track`; solved in chunks by `_flush`."""
        i0 = max(int(np.searchsorted(self.ot, lo, side="left")), self.o_start)
        i1 = int(np.searchsorted(self.ot, hi, side="right"))
        # ≥ 2 distinct times in the sorted slice iff its last time exceeds its first
        two_times = i1 - i0 >= 2 and self.ot[i1 - 1] > self.ot[i0]
        if not two_times or (hi - lo) <= 0:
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
        return SampleBuffers(self.ot, self.oq, self.osig, self.oid, self.okey, self.gt, self.gw)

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
            if track.index < 0 and fits:
                # Number tracks as `SmootherResult.tracks` does: estimated tracks only, so
                # streaming and batch ids agree after a skipped track.
                track.index = self.n_tracks
                self.n_tracks += 1
            for fit in fits:
                track.blocks.append(fit)
                self._count_outliers(fit)
                if isinstance(fit, BlockFit):
                    fit.release_samples()  # the result holds what it returns
        self.queue = []

    def _count_outliers(self, fit: BlockFit) -> None:
        """Count each flagged sample once, although overlapping blocks may both flag it."""
        keep = self.recent_t >= fit.start  # older flags cannot recur: blocks come in order
        self.recent_ids, self.recent_t = self.recent_ids[keep], self.recent_t[keep]
        flagged = fit.outlier
        if self.pre_gated.size and flagged.any():
            # counted by the pass; membership tested for the flagged samples only (the rest
            # stay unflagged whatever it says)
            at = np.flatnonzero(flagged)
            flagged = flagged.copy()
            flagged[at[np.isin(fit.index[at], self.pre_gated)]] = False
        ids = fit.index[flagged]
        if not ids.size:
            return
        new = ~np.isin(ids, self.recent_ids)
        src = fit.source[flagged][new]
        for s, c in zip(*np.unique(src, return_counts=True), strict=True):
            self.report["outliers"][self.sources[s]] += int(c)
        self.recent_ids = np.concatenate([self.recent_ids, ids])
        self.recent_t = np.concatenate([self.recent_t, fit.sample_t[flagged]])
        if self.record_outliers:
            self.outlier_ids.append(ids)

    def _covered(self, buf: SampleBuffers, spec: BlockSpec) -> bool:
        """Whether orientation samples cover [start, end] with no stretch longer than the
        blend `overlap` (the condition every block of the grid meets, see `_bridged_end`)."""
        t = buf.t[spec.i0 : spec.i1]
        if np.unique(t).size < 2:
            return False
        edges = np.concatenate([[spec.start], t, [spec.end]])
        return bool(np.diff(edges).max() <= self.config.overlap)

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
            halves = []
            if length >= 3 * cfg.overlap:
                mid_a = spec.start + 0.5 * (length + cfg.overlap)
                mid_b = spec.start + 0.5 * (length - cfg.overlap)
                ot = buf.t[spec.i0 : spec.i1]
                gt = buf.gyro_t[spec.g0 : spec.g1]
                for a, b in ((spec.start, mid_a), (mid_b, spec.end)):
                    i0 = spec.i0 + int(np.searchsorted(ot, a, side="left"))
                    i1 = spec.i0 + int(np.searchsorted(ot, b, side="right"))
                    g0 = spec.g0 + int(np.searchsorted(gt, a, side="left"))
                    g1 = spec.g0 + int(np.searchsorted(gt, b, side="right"))
                    halves.append(BlockSpec(a, b, i0, i1, g0, g1))
            if not halves or not all(self._covered(buf, h) for h in halves):
                # Too short, or a half would have a stretch without orientation samples (a
                # gyro-bridged block): keep the block, count it, warn once.
                self.report["unsplit_blocks"] += 1
                log = logger.warning if self.report["unsplit_blocks"] == 1 else logger.debug
                log(
                    "Block [%.3f, %.3f] is µ = %.3g rad from its geodesic but cannot be split "
                    "further (counted in report['unsplit_blocks']; further ones are logged at "
                    "debug level)", spec.start, spec.end, fit.mu,
                )  # fmt: skip
                continue
            self.report["split_blocks"] += 1
            subs += halves
            owner += [k, k]
        if subs:
            for k in set(owner):
                out[k] = []
            for k, part in zip(owner, self._solve_chunk(buf, subs), strict=True):
                out[k].extend(part)
        return out


def _unsorted(t: np.ndarray) -> int:
    """How many times in `t` (N,) are earlier than their predecessor."""
    return int(np.count_nonzero(t[1:] < t[:-1]))


def _slice_positions(t: np.ndarray, edges: np.ndarray):
    """Positions of `t` (N,) in each slice [edges[s], edges[s + 1]): ``cut(s)`` is a slice
    (sorted `t`) or the ascending positions (unsorted `t`: container order kept)."""
    if not _unsorted(t):
        bounds = np.searchsorted(t, edges, side="left")
        return lambda s: slice(int(bounds[s]), int(bounds[s + 1]))
    order = np.argsort(t, kind="stable")
    bounds = np.searchsorted(t[order], edges, side="left")
    return lambda s: np.sort(order[bounds[s] : bounds[s + 1]])


def _count_of(at: slice | np.ndarray) -> int:
    return at.stop - at.start if isinstance(at, slice) else at.size
