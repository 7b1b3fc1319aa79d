"""Worker-side tasks of :mod:`nearcubic.fleet` (no Dask here: plain picklable functions).

Exact chunking. The smoother solves block k on [k·step, k·step + window] ∩ track from the
samples inside it alone, on an absolute grid (step = window − overlap), and the estimate at
t ∈ [k·step, (k+1)·step) uses blocks k − 1 and k only. A chunk *owns* the times
[B_c, B_{c+1}) with B_c on the grid; it smooths the samples of

    [B_c − step − max_gap − margin,  B_{c+1} − step + window + max_gap + margin]

so that blocks K_c − 1 … K_{c+1} − 1 are the serial run's blocks: every sample they use is
there, their first block starts where the serial one does (a sample at or before it, or a
real gap of more than max_gap before the first sample), and a track end (a gap after the
block) is seen. Everything a chunk reports — estimates, residuals, blocks, decode counts —
is restricted to what it owns, so the pieces partition the log.

Decoding is stateful (counters, "timestamp backwards"): frames from `DECODER_LEAD_IN`
seconds before the window are decoded first and thrown away, so the decoder's state at the
window equals the serial decoder's; only frames with timestamps in the owned range are
counted in the chunk's decode report.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion import AttitudeSmoother
from ingest import (
    STREAM_STOP_SLACK,
    Decoder,
    DecodeReport,
    DecodeResult,
    Mapping,
    atomic_write,
    log_time_range,
    log_timestamps,
    read_log_window,
    schema,
)
from nearcubic import pipeline

log = logging.getLogger(__name__)

#: Decoder lead-in (s) before a chunk's window: the counter and timestamp checks look at the
#: previous accepted frame of each id, so 2 s covers every id sent at ≥ 0.5 Hz.
DECODER_LEAD_IN = 2.0

#: Decoded sample times (a ``sensor_time`` signal) may differ from bus timestamps by at most
#: this (s) for chunking to be exact; checked per chunk (an error names the offending gap).
SENSOR_TIME_SLACK = 1.0


#: Why a log is one chunk with a track-level smoother (see `plan_log`).
TRACK_LEVEL_WHOLE = (
    "the smoother's track-level pass couples the whole track (track_level=True): one chunk "
    "per log, exact; AttitudeSmoother(track_level=False) is block-local and can be chunked"
)


@dataclass(frozen=True)
class LogPlan:
    """How one log is cut: owned ranges [bounds[c], bounds[c+1]) (first −inf, last inf).

    `why_whole` says why a log longer than a chunk is one chunk (``""`` otherwise).
    """

    name: str
    path: str
    t_first: float
    t_last: float
    range_method: str
    bounds: tuple[float, ...]
    why_whole: str = ""

    @property
    def n_chunks(self) -> int:
        return len(self.bounds) - 1


def chunk_bounds(
    times: np.ndarray, step: float, chunk_duration: float, max_disorder: float
) -> tuple[tuple[float, ...], str]:
    """Chunk boundaries on the block grid where frames are, and why there is one chunk.

    Boundaries are multiples of ``per · step`` (``per`` blocks per chunk) at which a frame
    exists: chunks hold data, however the timestamps spread (a first frame at 0 s and the
    rest at Unix time gives two chunks, not 10⁷; a last frame at 1e30 s one more), so the
    number of chunks never exceeds the number of frames. Frames out of order by more than
    `max_disorder` (s) cannot be cut exactly: then the log is one chunk, as serial.
    """
    whole = (-math.inf, math.inf)
    finite = times[np.isfinite(times)]
    if finite.size < 2 or not math.isfinite(chunk_duration):
        return whole, ""
    if finite.max() - finite.min() <= chunk_duration:  # short: one chunk, whatever the order
        return whole, ""
    back = np.maximum.accumulate(finite)[:-1] - finite[1:]
    worst = float(back.max())
    if worst > max_disorder:
        i = int(np.argmax(back)) + 1
        return whole, (
            f"timestamps out of order by {worst:.6g} s (frame {i}: {finite[i]} after "
            f"{np.maximum.accumulate(finite)[i - 1]}): cannot be cut exactly, one chunk"
        )
    length = max(1, round(chunk_duration / step)) * step
    index = np.unique(np.floor(finite / length))
    inner = tuple(float(k * length) for k in index[1:])
    return (-math.inf, *inner, math.inf), ""


def plan_log(name: str, path: str, smoother: AttitudeSmoother, chunk_duration: float) -> LogPlan:
    """Timestamps (one cheap pass) and chunk boundaries on the smoother's block grid.

    A smoother with its track-level pass (``track_level=True``, the default) couples every
    block of a track: its result is not block-local, so a log is one chunk (logs still run
    in parallel); chunks need ``AttitudeSmoother(track_level=False)``.
    """
    if getattr(smoother.config, "track_level", False) and math.isfinite(chunk_duration):
        t0, t1, how = log_time_range(path)
        return LogPlan(name, str(path), t0, t1, how, (-math.inf, math.inf), TRACK_LEVEL_WHOLE)
    if not math.isfinite(chunk_duration):
        t0, t1, how = log_time_range(path)
        return LogPlan(name, str(path), t0, t1, how, (-math.inf, math.inf))
    times, how = log_timestamps(path)
    # candump windows are found by bisection (needs order); streaming readers read on
    # STREAM_STOP_SLACK past a window's end, which tolerates that much disorder.
    disorder = 0.0 if Path(path).suffix.lower() == ".log" else STREAM_STOP_SLACK / 2
    bounds, why = chunk_bounds(times, smoother.config.step, chunk_duration, disorder)
    if why:
        log.warning("log %s: %s", path, why)
    finite = times[np.isfinite(times)]
    t0, t1 = (float(finite.min()), float(finite.max())) if finite.size else (math.nan, math.nan)
    return LogPlan(name, str(path), t0, t1, how, bounds, why)


@dataclass
class SourceStats:
    """Residual sums of one orientation source over a chunk's owned samples."""

    samples: int = 0
    inliers: int = 0
    outliers: int = 0
    sum_sq: float = 0.0  # Σ residual² over inliers (rad²)

    def add(self, other: SourceStats) -> None:
        self.samples += other.samples
        self.inliers += other.inliers
        self.outliers += other.outliers
        self.sum_sq += other.sum_sq


@dataclass
class ChunkMeta:
    """What a chunk reports to the driver (small)."""

    log: str
    chunk: int
    own: tuple[float, float]  # owned time range [lo, hi)
    read_method: str
    report: DecodeReport
    frame_t0: float  # owned frame timestamps, min / max (nan if none)
    frame_t1: float
    tracks: list[tuple[float, float]]  # owned part of each track, chunk-local order
    continues: bool  # the last owned track goes on into the next chunk
    sources: dict[str, SourceStats] = field(default_factory=dict)
    rows: int = 0
    blocks: int = 0


@dataclass
class ChunkResult:
    meta: ChunkMeta
    result: object | None  # SmootherResult, None when the window had no orientation sample
    times: np.ndarray  # owned output grid
    local_to_own: dict[int, int] = field(default_factory=dict)  # result track → meta.tracks


def _decode_window(plan: LogPlan, c: int, mapping: Mapping, smoother: AttitudeSmoother):
    cfg = smoother.config
    lo_own, hi_own = plan.bounds[c], plan.bounds[c + 1]
    margin = cfg.overlap  # rounding of k·step; any extra data is harmless
    d_lo = lo_own - cfg.step - cfg.max_gap - margin
    d_hi = hi_own - cfg.step + cfg.window + cfg.max_gap + margin
    window = read_log_window(plan.path, d_lo - DECODER_LEAD_IN, d_hi)
    batch, method = window.batch, window.method
    ts = batch.timestamps
    # problems belong to the chunk owning the frame before them
    prev = np.searchsorted(batch.locations, [p.position for p in batch.problems]) - 1
    p_time = np.where(prev >= 0, ts[np.maximum(prev, 0)] if ts.size else -math.inf, -math.inf)
    own_problems = [
        p for p, t in zip(batch.problems, p_time, strict=True) if lo_own <= t < hi_own
    ] if batch.problems else []  # fmt: skip
    if c == 0:  # problems before the first frame of the log
        own_problems += [p for p, t in zip(batch.problems, p_time, strict=True) if t == -math.inf]
        own_problems = list(dict.fromkeys(own_problems))
    before = ts < lo_own
    owned = (ts >= lo_own) & (ts < hi_own)
    dec = Decoder(mapping)
    parts = [
        dec.decode(batch.select(before, warnings=batch.warnings)),
        dec.decode(batch.select(owned, own_problems, batch.warnings)),
        dec.decode(batch.select(ts >= hi_own, warnings=batch.warnings)),
    ]
    report = parts[1].report
    decoded = DecodeResult.concatenate(parts)
    frame_t = ts[owned]
    frame_range = (float(frame_t.min()), float(frame_t.max())) if frame_t.size else (math.nan,) * 2
    return decoded, report, method, (d_lo, d_hi), frame_range


def _clip_samples(s, lo: float, hi: float):
    """The samples of any `fusion` container (orientation, rate, speed) in ``[lo, hi]``."""
    return s.select((s.times >= lo) & (s.times <= hi))


def smooth_chunk(
    plan: LogPlan, c: int, mapping: Mapping, smoother: AttitudeSmoother, rate: float
) -> ChunkResult:
    """Read, decode and smooth chunk `c` of a log; keep what it owns."""
    decoded, report, method, (d_lo, d_hi), frange = _decode_window(plan, c, mapping, smoother)
    lo_own, hi_own = plan.bounds[c], plan.bounds[c + 1]
    orient, rates = pipeline.smoother_inputs(decoded, mapping)
    speed = pipeline.speed_input(decoded, mapping)
    if plan.n_chunks > 1:
        for s in [*orient, *rates, *([speed] if speed is not None else [])]:
            bad = (s.times < d_lo - DECODER_LEAD_IN - SENSOR_TIME_SLACK) | (
                s.times > d_hi + SENSOR_TIME_SLACK
            )
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"sample times of source {s.source!r} are more than {SENSOR_TIME_SLACK} s "
                    f"from the bus timestamps (t = {s.times[i]} in a window of frames "
                    f"[{d_lo}, {d_hi}]): such a log cannot be chunked; use one chunk "
                    "(chunk_duration=inf)"
                )
        # lead-in samples go: the smoother's data starts where exactness needs it
        orient = [_clip_samples(s, d_lo, d_hi) for s in orient]
        rates = [_clip_samples(s, d_lo, d_hi) for s in rates]
        speed = _clip_samples(speed, d_lo, d_hi) if speed is not None else None
    orient = [o for o in orient if len(o)]
    rates = [r for r in rates if len(r)]
    speed = speed if speed is not None and len(speed) else None
    meta = ChunkMeta(plan.name, c, (lo_own, hi_own), method, report, *frange, [], False)
    if not orient:
        return ChunkResult(meta, None, np.empty(0))
    result = pipeline.fit_smoother(smoother, orient, rates, speed)
    times = pipeline.output_times(result, rate)
    times = times[(times >= lo_own) & (times < hi_own)]
    local_to_own = {}
    for k, (a, b) in enumerate(result.tracks):
        if b >= lo_own and a < hi_own:
            local_to_own[k] = len(meta.tracks)
            meta.tracks.append((max(a, lo_own), min(b, hi_own)))
    if result.tracks and math.isfinite(hi_own):
        meta.continues = result.tracks[-1][1] >= hi_own and result.tracks[-1][0] < hi_own
    for s in orient:
        if s.source in meta.sources:
            continue
        t, r, flag = result.residuals(s.source)
        own = (t >= lo_own) & (t < hi_own)
        inl = own & np.isfinite(r) & ~flag
        meta.sources[s.source] = SourceStats(
            int(own.sum()), int(inl.sum()), int((own & flag).sum()), float(np.sum(r[inl] ** 2))
        )
    meta.rows = int(times.size)
    meta.blocks = sum(1 for b in result.blocks if lo_own <= b.start < hi_own)
    return ChunkResult(meta, result, times, local_to_own)


def chunk_meta(cr: ChunkResult) -> ChunkMeta:
    return cr.meta


def assign_tracks(metas: list[ChunkMeta]) -> list[list[int]]:
    """Global track index of each chunk's owned tracks (serial numbering)."""
    out: list[list[int]] = []
    next_id = 0
    carry = False
    for m in metas:
        ids = []
        for j in range(len(m.tracks)):
            if j == 0 and carry:
                ids.append(next_id - 1)
            else:
                ids.append(next_id)
                next_id += 1
        out.append(ids)
        carry = m.continues and bool(m.tracks)
    return out


def atomic_parquet(table, path: Path) -> None:
    """Write a pyarrow table with :func:`ingest.atomic_write` (hidden temporary, fsync,
    rename): readers see the old file or the new one, never half; a retried task rewrites
    the same name."""
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as f:
        pq.write_table(table, f)


def part_name(chunk: int) -> str:
    return f"chunk-{chunk:05d}.parquet"


def write_chunk(cr: ChunkResult, track_ids: list[int], output: str) -> ChunkMeta:
    """Write a chunk's estimates, blocks and decode counts (deterministic names, atomic)."""
    import pyarrow as pa

    meta = cr.meta
    root = Path(output)
    part = f"log={meta.log}"
    name = part_name(meta.chunk)
    cols: dict[str, np.ndarray] = {}
    if cr.result is not None and cr.times.size:
        table = cr.result.to_structured(cr.times)
        local = table["track"]
        lut = np.full(len(cr.result.tracks), -1, dtype=np.int32)
        for k, j in cr.local_to_own.items():
            lut[k] = track_ids[j]
        cols = schema.to_table(table)  # nearcubic.schema: the names and units of -o files
        cols["track"] = lut[local]
    else:
        fields = cr.result.to_structured([]).dtype.names if cr.result is not None else None
        cols = {
            n: np.empty(0, dtype=np.int32 if n == "track" else float)
            for n in schema.column_names(fields)
        }
    atomic_parquet(pa.table(cols), root / "estimates" / part / name)
    blocks = []
    if cr.result is not None:
        lo, hi = meta.own
        blocks = [b for b in cr.result.blocks if lo <= b.start < hi]
    bt = {
        "start": np.array([b.start for b in blocks], dtype=float),
        "end": np.array([b.end for b in blocks], dtype=float),
        "mu": np.array([b.mu for b in blocks], dtype=float),
        "lam": np.array([b.lam for b in blocks], dtype=float),
        "bias_x": np.array([b.bias[0] for b in blocks], dtype=float),
        "bias_y": np.array([b.bias[1] for b in blocks], dtype=float),
        "bias_z": np.array([b.bias[2] for b in blocks], dtype=float),
        "samples": np.array([np.size(b.outlier) for b in blocks], dtype=np.int64),
        "outliers": np.array([int(np.sum(b.outlier)) for b in blocks], dtype=np.int64),
        "iterations": np.array([b.iterations for b in blocks], dtype=np.int64),
    }
    atomic_parquet(pa.table(bt), root / "blocks" / part / name)
    rep = meta.report
    rows = [("decoded", m, "", n) for m, n in sorted(rep.decoded.items())]
    rows += [("rejected", m, str(r), n) for (m, r), n in sorted(rep.rejected.items())]
    rows += [("lost", m, "counter gap", n) for m, n in sorted(rep.frames_lost.items())]
    dt = {
        "kind": [r[0] for r in rows],
        "message": [r[1] for r in rows],
        "reason": [r[2] for r in rows],
        "count": np.array([r[3] for r in rows], dtype=np.int64),
        "examples": [
            json.dumps(
                [
                    e.location + ": " + e.detail
                    for e in rep.examples
                    if e.message == r[1] and str(e.reason) == r[2]
                ]
            )
            for r in rows
        ],
    }
    atomic_parquet(pa.table(dt, schema=_decode_schema()), root / "decode" / part / name)
    return meta


def _decode_schema():
    import pyarrow as pa

    return pa.schema(
        [("kind", pa.string()), ("message", pa.string()), ("reason", pa.string()),
         ("count", pa.int64()), ("examples", pa.string())]
    )  # fmt: skip


def merge_reports(metas: list[ChunkMeta]) -> DecodeReport:
    out = DecodeReport()
    for m in metas:
        out.merge(m.report)
    return out
