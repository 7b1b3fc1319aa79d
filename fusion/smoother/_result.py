"""`SmootherResult`: the smoothed recording, evaluated on demand; the output table."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from .._exceptions import OutsideTracksError
from .._quat import qconj, qexp, qlog, qmul
from .._samples import OrientationSamples
from ._blend import evaluate_track, track_sigma
from ._config import SmootherConfig
from ._inputs import merged_gyro, sort_merge
from ._rates import RateSegment, refine_rates

if TYPE_CHECKING:
    from ._engine import Engine
    from ._prepass import TrackSpan

__all__ = [
    "CSV_COLUMNS",
    "OUTPUT_DTYPE",
    "SmootherResult",
    "apply_rate_segments",
    "apply_slow_states",
    "attitude_sources",
    "levelled_samples",
    "rate_segment_sigma",
    "refined_rates",
    "slow_sigma",
    "table",
]

#: Output table columns of `SmootherResult.to_structured` and `StreamingSmoother`: time (s),
#: track id, attitude quaternion (x, y, z, w), body ω (rad/s), body α (rad/s²), gyro bias
#: (rad/s), then the 1σ of the attitude error (rad, body-frame rotation vector, per axis) and
#: of body ω (rad/s, per axis) from the solved system (`SmootherResult.sigma`).
OUTPUT_DTYPE = np.dtype(
    [("t", "f8"), ("track", "i4")]
    + [(f"q{c}", "f8") for c in "xyzw"]
    + [(f"w{c}", "f8") for c in "xyz"]
    + [(f"a{c}", "f8") for c in "xyz"]
    + [(f"b{c}", "f8") for c in "xyz"]
    + [(f"sig_r{c}", "f8") for c in "xyz"]
    + [(f"sig_w{c}", "f8") for c in "xyz"]
)


def table(
    t: np.ndarray,
    track: np.ndarray,
    q: np.ndarray,
    w: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    sig_r: np.ndarray,
    sig_w: np.ndarray,
) -> np.ndarray:
    """Rows of `OUTPUT_DTYPE` from the columns (each (M,) or (M, k))."""
    out = np.empty(t.size, dtype=OUTPUT_DTYPE)
    out["t"], out["track"] = t, track
    for i, c in enumerate("xyzw"):
        out[f"q{c}"] = q[:, i]
    for i, c in enumerate("xyz"):
        out[f"w{c}"], out[f"a{c}"], out[f"b{c}"] = w[:, i], a[:, i], b[:, i]
        out[f"sig_r{c}"], out[f"sig_w{c}"] = sig_r[:, i], sig_w[:, i]
    return out


#: Default columns of `SmootherResult.to_csv`: every field before the σ's.
CSV_COLUMNS = tuple(n for n in OUTPUT_DTYPE.names if not n.startswith("sig_"))

#: Block estimate vs track-level attitude: beyond this many of the latter's σ (norm over the
#: axes; for a consistent pair χ₃ > 5 has probability 1.5e-5) the blocks failed and the
#: track-level estimate is used (`apply_slow_states`).
DISAGREEMENT_SIGMA = 5.0
#: Half-width (s) of the difference quotient of the track-level attitude that gives ω in the
#: fallback rows: the attitude is gyro-propagated, so this is the corrected gyro sample's rate.
FALLBACK_RATE_STEP = 1e-3


def _span_members(spans: Sequence[TrackSpan], t: np.ndarray):
    """(span, indices of `t` in it): each t in the first span containing it."""
    free = np.ones(t.size, dtype=bool)
    for span in spans:
        sel = np.flatnonzero(free & (t >= span.start) & (t <= span.end))
        if sel.size:
            free[sel] = False
            yield span, sel


def apply_slow_states(
    spans: Sequence[TrackSpan],
    t: np.ndarray,
    q: np.ndarray,
    w: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
) -> np.ndarray:
    """Combine the block estimates at `t` (M,) with the track-level solution, in place.

    The bias estimate is added to `b` (the blocks saw the corrected gyro). Where the block
    attitude disagrees with the track-level attitude by more than `DISAGREEMENT_SIGMA` of the
    latter's σ, the blocks failed (motion far too fast for a block's geodesic chart, e.g.
    handheld sweeps of hundreds of °/s, see `fusion.smoother._engine.MU_SPLIT`): there the
    gyro carries the estimate, the track-level attitude and its body rate (the
    bias-corrected gyro) are used, and α, which the gyro does not give, is NaN.

    Returns
    -------
    ndarray (M, 4)
        Per row: 1 if it fell back to the track-level estimate, and the disagreement of the
        two estimates per body axis (rad; 0 elsewhere), which `slow_sigma` takes as a floor
        of the attitude σ: when two estimates disagree, neither is trusted beyond that.
    """
    fallback = np.zeros((t.size, 4))  # flag, |disagreement| per axis (rad)
    for span, sel in _span_members(spans, t):
        sol = span.solution
        ts = t[sel]
        b[sel] += sol.bias(ts)
        qt = sol.attitude(ts)
        d = qlog(qmul(qconj(q[sel]), qt))
        limit = DISAGREEMENT_SIGMA * np.linalg.norm(sol.attitude_sigma(ts, frame="body"), axis=1)
        bad = np.linalg.norm(d, axis=1) > limit
        if bad.any():
            rows, tb = sel[bad], ts[bad]
            lo = np.maximum(tb - FALLBACK_RATE_STEP, span.start)
            hi = np.minimum(tb + FALLBACK_RATE_STEP, span.end)
            q[rows] = qt[bad]
            rel = qmul(qconj(sol.attitude(lo)), sol.attitude(hi))
            w[rows] = qlog(rel) / (hi - lo)[:, None]
            a[rows] = np.nan
            fallback[rows, 0] = 1.0
            fallback[rows, 1:] = np.abs(d[bad])
    return fallback


def slow_sigma(
    spans: Sequence[TrackSpan],
    t: np.ndarray,
    sig_r: np.ndarray,
    sig_w: np.ndarray,
    fallback: np.ndarray,
    gyro_noise: float,
) -> None:
    """Track-level σ in place: the attitude's is the track-level marginal (it carries the
    slow states' uncertainty the blocks took as known), at least the blocks' disagreement
    with it in the `fallback` rows (`apply_slow_states`); ω's gets the bias σ added, and in
    the fallback rows (a bias-corrected gyro sample) it is the gyro noise and bias σ."""
    for span, sel in _span_members(spans, t):
        sol = span.solution
        ts = t[sel]
        fb = fallback[sel]
        sig_r[sel] = np.maximum(sol.attitude_sigma(ts, frame="body"), fb[:, 1:])
        base = np.where(fb[:, :1] > 0, gyro_noise, sig_w[sel])
        sig_w[sel] = np.hypot(base, sol.bias_sigma(ts))


def refined_rates(
    spans: Sequence[TrackSpan],
    rates,
    gyro_noise: float,
    orientations: Sequence[OrientationSamples] = (),
    orientation_noise: Mapping[str, float] | None = None,
    source_names: Sequence[str] = (),
    local: bool = True,
) -> list[RateSegment]:
    """`fusion.smoother._rates.refine_rates` on each track-level span's gyro, corrected by
    the span's bias estimate (the blocks saw the same corrected gyro).

    `orientations` (the input containers, as measured: not de-drifted, whose errors are
    independent of the gyro) with their σ's `orientation_noise`: the attitude sources offered
    to the refinement as a second ω channel, by increasing σ (each segment takes the first
    sampled at its rate and covering it, see `fusion.smoother._rates.attitude_channel`).
    `source_names`: the source names in the order the spans' solutions index them
    (`fusion.smoother._prepass.model_list`); a drifting source with a levelling fit in a
    span is offered with that fit's predicted tilt removed (`levelled_samples`). `local`:
    `refine_rates`'s (band spectra per piece; False: the parametric fit).
    """
    gt, gw = merged_gyro(rates)
    attitude = attitude_sources(orientations, orientation_noise or {})
    index = {name: i for i, name in enumerate(source_names)}
    out: list[RateSegment] = []
    for span in spans:
        a = int(np.searchsorted(gt, span.start, side="left"))
        b = int(np.searchsorted(gt, span.end, side="right"))
        if b - a < 3:
            continue
        ts = gt[a:b]
        corrected = span.solution.bias(ts)  # (N, 3), turned into ω − b in place
        np.subtract(gw[a:b], corrected, out=corrected)
        channels = [
            (*levelled_samples(span, index.get(name), t, q), sigma)
            for name, t, q, sigma in attitude
        ]
        out.extend(refine_rates(ts, corrected, gyro_noise, channels, local=local))
        del corrected, channels
    return out


#: Samples beyond a span's ends offered with it by `levelled_samples` (s): the rate
#: refinement's channel reads the source over the grid's intervals, whose outer edges lie
#: half a 5 ms step beyond the span's gyro.
LEVELLED_MARGIN = 0.05


def levelled_samples(
    span: TrackSpan, source: int | None, t: np.ndarray, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One attitude source's samples for the rate refinement of `span`.

    Parameters
    ----------
    span : TrackSpan
        The span and its track-level solution.
    source : int or None
        The source's index in the solution (None: not one of its sources).
    t : ndarray (M,)
        The source's increasing sample times (s).
    q : ndarray (M, 4)
        Its quaternions, scalar last.

    Returns
    -------
    (ndarray (L,), ndarray (L, 4))
        The samples within `LEVELLED_MARGIN` of the span; where `source` is a drifting
        source with a levelling fit in the span, with the fit's predicted tilt offset
        removed, exp(−T̂(t))·R (`TrackSolution.levelling_tilt`, held at the span's ends
        beyond them); otherwise as given.

    Notes
    -----
    An AHRS's levelling error (the horizontal specific force through its filter) is most of
    its rate error at 0.3–3 Hz. The prediction is driven by the speed and the yaw rate and
    removes much of it without following the gyro, as the solved offset does (which would
    count the gyro twice). Measured: docs/smoother.md, *Levelled channel*.
    """
    lo = int(np.searchsorted(t, span.start - LEVELLED_MARGIN, side="left"))
    hi = int(np.searchsorted(t, span.end + LEVELLED_MARGIN, side="right"))
    t, q = t[lo:hi], q[lo:hi]
    sol = span.solution
    if source is None or source not in sol.drifting or not t.size:
        return t, q
    tilt = sol.levelling_tilt(source, np.clip(t, sol.start, sol.end))
    if tilt is None:
        return t, q
    return t, qmul(qexp(-tilt), q)


def attitude_sources(
    orientations: Sequence[OrientationSamples], noise: Mapping[str, float]
) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """Per source with a σ in `noise` and samples: its name, its containers merged (times
    (M,) increasing, a repeated time's first sample kept; quaternions (M, 4)) and its σ, by
    increasing σ (the order `refine_rates` tries them in)."""
    out = []
    for name in sorted({o.source for o in orientations if len(o) and o.source in noise}):
        parts = [o for o in orientations if o.source == name and len(o)]
        t = np.concatenate([o.times for o in parts])
        q = np.concatenate([o.rotations.as_quat() for o in parts])
        if not (np.diff(t) > 0).all():  # increasing already (one container, as a rule): kept
            order = np.argsort(t, kind="stable")
            t, q = t[order], q[order]
            keep = np.r_[True, np.diff(t) > 0]
            t, q = t[keep], q[keep]
        out.append((name, t, q, float(noise[name])))
    return sorted(out, key=lambda s: s[3])


def _segment_rows(segments: Sequence[RateSegment], t: np.ndarray, fallback: np.ndarray):
    """(segment, rows of `t` inside it that did not fall back, their blend weight (R, 1)).
    Segments are time-ordered and disjoint: each t is located once (searchsorted), not
    tested against every segment."""
    if not segments:
        return
    starts = np.array([seg.start for seg in segments])
    ends = np.array([seg.end for seg in segments])
    k = np.searchsorted(starts, t, side="right") - 1
    inside = (k >= 0) & (t <= ends[np.maximum(k, 0)]) & (fallback[:, 0] == 0)
    for i in np.unique(k[inside]):
        sel = np.flatnonzero(inside & (k == i))
        yield segments[i], sel, segments[i].weight(t[sel])[:, None]


def apply_rate_segments(
    segments: Sequence[RateSegment],
    t: np.ndarray,
    w: np.ndarray,
    a: np.ndarray,
    fallback: np.ndarray,
) -> None:
    """Blend the refined ω and α into the block estimates at `t` (M,), in place, with each
    segment's edge weight. Rows that fell back to the track-level estimate
    (`apply_slow_states`) are left as they are."""
    for seg, sel, u in _segment_rows(segments, t, fallback):
        omega, alpha = seg.evaluate(t[sel])
        w[sel] += u * (omega - w[sel])
        a[sel] += u * (alpha - a[sel])


def rate_segment_sigma(
    segments: Sequence[RateSegment], t: np.ndarray, sig_w: np.ndarray, fallback: np.ndarray
) -> None:
    """ω's σ (before the bias σ is added) of the refined rows, blended like the estimate:
    the segment's own σ at each row (`RateSegment.sigma_omega_at`: per 16 s piece from the
    band-spectrum smoother, which follows a stretch of turns or of rough road; stationary
    from the parametric one)."""
    for seg, sel, u in _segment_rows(segments, t, fallback):
        sig_w[sel] += u * (seg.sigma_omega_at(t[sel]) - sig_w[sel])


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
        source), ``gyro_outside_tracks``, ``skipped_tracks``, ``split_blocks``,
        ``unsplit_blocks``, ``bridged_gaps`` and, with the track-level pass, ``track_level``
        (``spans``, ``bridge_samples``, ``support_samples``, ``bridge_limit_breaks``,
        ``uncorrected_gyro``).
    slow_states : list of TrackSpan
        The track-level solutions (``start``, ``end``, ``solution``: a `TrackSolution` with
        bias, offsets, inlier flags and marginal σ's); empty without the track-level pass.
    rate_segments : list of RateSegment
        The gyro segments whose ω and α (and ω's σ) come from the rate refinement
        (`fusion.smoother._rates`: ``start``, ``end``, per-axis ``coefficients`` of the fitted
        spectrum, ``sigma_omega``, ``sigma_alpha``, ``attitude_source``: the index, among the
        orientation sources by increasing σ, of the one used as a second ω channel, or None);
        empty with ``rate_refinement=False``,
        without the track-level pass, or where no gyro segment is 10 s long.
    """

    def __init__(
        self,
        config: SmootherConfig,
        engine: Engine,
        orientations: list[OrientationSamples],
        slow_states: Sequence[TrackSpan] = (),
        rate_segments: Sequence[RateSegment] = (),
    ) -> None:
        self.config = config
        self.rate_segments = list(rate_segments)
        self.slow_states: list[TrackSpan] = list(slow_states)
        self._tracks = [tr for tr in engine.tracks if tr.blocks]
        self.tracks = [(tr.blocks[0].start, tr.t1) for tr in self._tracks]
        self.blocks = [b for tr in self._tracks for b in tr.blocks]
        self.report = engine.report
        self._t0 = np.array([tr[0] for tr in self.tracks])
        self._t1 = np.array([tr[1] for tr in self.tracks])
        outlier_ids = (
            np.unique(np.concatenate(engine.outlier_ids)) if engine.outlier_ids else np.empty(0)
        )
        # The input containers themselves (references, no copy) and the flagged ids: the
        # merged per-source samples of `residuals` are built when asked for, so the result
        # holds what it returns and no copy of its input.
        self._orientations = list(orientations)
        self._outlier_ids = outlier_ids

    def _source_samples(self, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times, quaternions and outlier flags of one source, sorted, duplicates merged."""
        offset = 0
        parts = []
        for o in self._orientations:
            if o.source == source:
                ids = offset + np.arange(len(o), dtype=np.int64)
                parts.append((o.times, o.rotations.as_quat(), ids))
            offset += len(o)
        t = np.concatenate([p[0] for p in parts])
        q = np.concatenate([p[1] for p in parts])
        ids = np.concatenate([p[2] for p in parts])
        t, q, _, ids, _ = sort_merge(t, q, np.zeros(t.size, np.int64), ids, True)
        return t, q, np.isin(ids, self._outlier_ids)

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
            q[sel], w[sel], a[sel], b[sel] = evaluate_track(self._tracks[i].blocks, t[sel])
        fallback = apply_slow_states(self.slow_states, t, q, w, a, b)
        apply_rate_segments(self.rate_segments, t, w, a, fallback)
        return t, k, (q, w, a, b, fallback)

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
        q, w, a, *_ = self._evaluate(t)[2]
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
        known = sorted({o.source for o in self._orientations})
        if source not in known:
            raise ValueError(f"Expected `source` to be one of {known}, got {source!r}")
        t, q, flag = self._source_samples(source)
        res = np.full(t.size, np.nan)
        k = np.searchsorted(self._t0, t, side="right") - 1
        inside = (k >= 0) & (t <= self._t1[np.maximum(k, 0)]) if self.tracks else k < -1
        if inside.any():
            est = self.attitude(t[inside])
            rel = est.inv() * Rotation.from_quat(q[inside])
            res[inside] = rel.magnitude()
        return t, res, flag

    def sigma(self, t: object) -> tuple[np.ndarray, np.ndarray]:
        """Posterior 1σ at times `t` (M,): attitude (M, 3) and body ω (M, 3).

        Attitude: rad, per axis of the body-frame rotation vector of the error
        (x_true = x̂·exp(e)); ω: rad/s, body frame. From the block systems' posterior (the
        stated σ's as the noise model, the penalty with its λ as the prior, the bias
        included): the covariance of the B-spline coefficients is the selected inverse of the
        banded factor, carried through the basis to the estimates. With the track-level pass
        the attitude σ is the track-level marginal (selected inversion of its
        block-tridiagonal system, gyro bridging included) and the bias σ is added to ω's.
        Where the blocks failed (`apply_slow_states`: the track-level estimate is used, α is
        NaN) ω's σ is the gyro's noise and bias σ.
        NaN with ``smoothing=None`` (interpolation has no noise model).
        """
        t, k, (*_, fallback) = self._evaluate(t)
        return self._sigma(t, k, fallback)

    def _sigma(self, t: np.ndarray, k: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, ...]:
        sig_r = np.empty((t.size, 3))
        sig_w = np.empty((t.size, 3))
        for i in np.unique(k):
            sel = np.flatnonzero(k == i)
            sig_r[sel], sig_w[sel] = track_sigma(self._tracks[i].blocks, t[sel])
        rate_segment_sigma(self.rate_segments, t, sig_w, fallback)
        slow_sigma(self.slow_states, t, sig_r, sig_w, fallback, self.config.gyro_noise)
        return sig_r, sig_w

    def to_structured(self, t: object) -> np.ndarray:
        """Table at times `t`: fields of `OUTPUT_DTYPE` (t, track, quaternion xyzw, body ω,
        body α, gyro bias, 1σ of attitude and ω)."""
        t, k, (q, w, a, b, fallback) = self._evaluate(t)
        sig_r, sig_w = self._sigma(t, k, fallback)
        return table(t, k, q, w, a, b, sig_r, sig_w)

    def to_csv(
        self, buffer: io.TextIOBase, t: object, columns: Sequence[str] | None = None
    ) -> None:
        """Write `to_structured(t)` as CSV (header + one row per time) to a text buffer.

        `columns`: fields of `OUTPUT_DTYPE` to write, default `CSV_COLUMNS` (the columns before
        the σ's were added, so existing readers see the same file; pass
        ``OUTPUT_DTYPE.names`` for all).
        """
        table = self.to_structured(t)
        names = list(CSV_COLUMNS if columns is None else columns)
        unknown = [n for n in names if n not in table.dtype.names]
        if unknown:
            raise ValueError(
                f"Expected `columns` among {list(table.dtype.names)}, got {unknown[0]!r}"
            )
        buffer.write(",".join(names) + "\n")
        cols = [table[n] for n in names]
        fmt = ["%.9f" if n == "t" else "%d" if n == "track" else "%.12g" for n in names]
        np.savetxt(buffer, np.column_stack(cols), fmt=fmt, delimiter=",")
