"""Track-level pass: solve the slow states per track, then correct the block solves' inputs.

For each track (orientation samples at most `max_gap` apart) covered by the gyro, the
track-level model (`fusion.smoother._track.solve_track`: attitude at nodes, random-walk gyro
bias, drifting-source offsets, a model-relative outlier gate) is solved over the whole track
(batch) or over a fixed-lag window (streaming). Its solution corrects the inputs of the nearly
cubic block solves, which then carry the motion at full rate:

- samples of a drifting source are de-drifted, exp(−δ̂_s(t))·R;
- the gyro has the bias estimate removed, ω − b̂(t) (the blocks estimate no bias of their
  own: the random walk over the track replaces the per-block constant);
- samples the track-level gate rejects keep their place but get σ = `GATED_SIGMA` (no weight)
  and are reported as outliers (the block's fixed gate only guards its chart);
- all-source gaps longer than `BRIDGE_MIN_GAP` get pseudo-samples of the gyro-bridged attitude
  `TrackSolution.attitude` at `BRIDGE_RATE`, σ from `TrackSolution.attitude_sigma`; where the
  bridge σ exceeds the limit (`TrackSolution.bridge_sigma_exceeded`) there are none, and the
  engine ends the track at that gap;
- where the samples themselves carry less information than the track solution (only a
  camera, say), the blocks get the track's attitude as support samples too
  (`support_samples`), in the same pseudo-source.

Samples outside every solved span pass through unchanged (counted).
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .._samples import OrientationSamples, RateSamples, SpeedSamples
from ._config import SmootherConfig
from ._inputs import merged_gyro, sort_merge
from ._track import (
    DEFAULT_SPEED_NOISE,
    MAX_GYRO_GAP,
    GyroModel,
    SourceModel,
    TrackSolution,
    UnobservableHeadingWarning,
    gyro_gaps,
    solve_track,
)

__all__ = [
    "BRIDGE_MIN_GAP",
    "BRIDGE_RATE",
    "BRIDGE_SOURCE",
    "SUPPORT_SHARE",
    "SUPPORT_SPAN",
    "GATED_SIGMA",
    "Prepared",
    "TrackSpan",
    "bridge_samples",
    "pseudo_samples",
    "support_samples",
    "gyro_model_for",
    "implausible",
    "model_list",
    "prepare",
]

logger = logging.getLogger(__name__)

#: Name of the pseudo-source of gyro-bridged samples inside all-source gaps.
BRIDGE_SOURCE = "gyro bridge"
#: Rate (Hz) of the bridge pseudo-samples: a few per knot interval of the block (0.025 s
#: default) would only repeat the gyro the blocks already have; 20 Hz pins the chart.
BRIDGE_RATE = 20.0
#: Support samples (`support_samples`): the span (s) over which the blocks' own information
#: is summed and over which the support samples carry the track's once. Measured with
#: camera + gyro only (drifting_severe's camera and gyro, city and aggressive, seeds 20–25,
#: 60 s; the track solution's own RMS 0.1829°): 2 s (the block window) 0.1911°, 1 s
#: 0.1841°, 0.5 s 0.1822°; without support 0.2498°. Shorter spans would weigh the track
#: beyond what it knows.
SUPPORT_SPAN = 0.5
#: ... and where the blocks' information there is below 1 − this share of the track's: a
#: margin, so that samples about as informative as the track are not doubled. The standard
#: suite's IMU (0.2° at 200 Hz) has 0.72 of its track's there: with 0 or 0.2 it gets
#: support, attitude 0.0286° → 0.0279° (city, seeds 10–12, 60 s; aggressive 0.0289° →
#: 0.0284°), with 0.5 none.
SUPPORT_SHARE = 0.2
#: All-source gaps longer than this (s) are filled with bridge samples (shorter ones are
#: covered by the blocks' own samples and the gyro: no block is ever without data).
BRIDGE_MIN_GAP = 0.2
#: ``estimate_bias=False`` with the track-level model: bias prior and walk (rad/s, rad/s/√s)
#: so small that the bias stays 0 (the model needs positive values).
NO_BIAS_SIGMA = 1e-9

#: A track-level solution that keeps fewer inliers than this, or needs a bias beyond this
#: many prior σ's, is rejected (`implausible`): the gate's false-alarm rate is 1e-4 and a
#: MEMS bias beyond 10σ of a datasheet prior is not a bias but a failed fit.
MIN_INLIER_FRACTION = 0.5
MAX_BIAS_PRIOR_SIGMAS = 10.0

#: A default-drifting source is taken as absolute in a span where every source's inliers fit
#: the all-absolute solution with a mean squared normalised residual at most this (χ²₃ has
#: mean 3; a systematic offset of one σ adds 1). Measured (replay.synth city, seed 0, 60 s):
#: standard suite imu 2.94, camera 2.97; drifting_mild camera 5.01 (imu 2.92: the dense
#: AHRS pulls the solution onto itself); drifting_severe camera 12.5.
CONSISTENT_CHI2 = 3.6
#: ... and at most 3 + this many standard errors √(6/n) of a mean of n χ²₃ values: with the
#: thousands of samples of a long span a fixed 3.6 let a drifting AHRS through (replay.synth
#: city:drifting_mild seed 11, 60 s: camera mean 3.52 over n = 1026, 6.8 standard errors
#: above 3, accepted as clean, 0.74° attitude error; with the drift model 0.13°). Clean
#: sources on seeds 10–12 (city, highway, aggressive, 60 s): camera 2.92–3.06 over n ≈ 1770
#: (≤ 1 standard error), imu 2.95–2.97. 4 standard errors: a clean source fails with
#: probability ≈ 3e-5 (normal approximation).
CONSISTENT_STANDARD_ERRORS = 4.0

#: σ (rad) given to gated samples: weight (σ_source/GATED_SIGMA)² ≈ 1e-10, i.e. none.
GATED_SIGMA = 1e3

#: Samples per call of a per-sample correction (`TrackSolution.correct_orientation`,
#: `correct_gyro`): their temporaries (~10 (M, 4) arrays) stay ~5 MB instead of several
#: times the input (2¹⁶ made them 20 MB: half the input of a 4-minute drifting track at
#: 1 kHz, the pass's peak); the corrections are per sample, so the values do not change.
CORRECTION_CHUNK = 1 << 14
#: dtype of the merged stream's source indices (`solve_track` takes any integers).
_SOURCE_INDEX = np.int32


@dataclass
class TrackSpan:
    """A solved span [start, end] of a track and its slow-state solution."""

    start: float
    end: float
    solution: TrackSolution = field(repr=False)


@dataclass
class Prepared:
    """Corrected inputs of the block solves (see the module docstring).

    orientations : corrected containers in the input order (same lengths; a container with
        nothing to correct is the input's own; quaternions unit to rounding, normalised
        as pushed, see `_as_rotations`); sigmas : per container None (the source's σ,
        `GATED_SIGMA` where gated: `Engine.push_batch`); bridge, bridge_sigma : the
        pseudo-samples (or None) and their σ; gated : per input container, the samples
        rejected by the track-level gate; rates : corrected gyro containers (input order and
        lengths; one with nothing to correct is the input's own); spans : solved spans;
        breaks : (J, 2) gaps beyond the bridge σ limit (the engine ends the track there);
        uncorrected_gyro : gyro samples outside every solved span; support_samples : how
        many of `bridge`'s samples are `support_samples`' (the rest bridge gaps).
    """

    orientations: list[OrientationSamples]
    sigmas: list[np.ndarray | None]
    gated: list[np.ndarray]
    bridge: OrientationSamples | None
    bridge_sigma: np.ndarray
    rates: list[RateSamples]
    spans: list[TrackSpan]
    breaks: np.ndarray
    uncorrected_gyro: int
    support_samples: int = 0


def prepare(
    orientations: Sequence[OrientationSamples],
    rates: Sequence[RateSamples],
    models: Mapping[str, SourceModel],
    gyro: GyroModel,
    max_gap: float,
    min_bridge_gap: float = BRIDGE_MIN_GAP,
    robust: str | None = "gate",
    declared: frozenset = frozenset(),
    speed: SpeedSamples | None = None,
    speed_noise: float = DEFAULT_SPEED_NOISE,
) -> Prepared:
    """Solve the track-level model on every gyro-covered track and correct the inputs.

    Parameters
    ----------
    orientations : sequence of OrientationSamples
        Per source (names keys of `models`).
    rates : sequence of RateSamples
        The gyro (merged, duplicates averaged).
    models : mapping of str to SourceModel
    gyro : GyroModel
    max_gap : float
        Track definition, as `AttitudeSmoother`'s `max_gap` (s).
    min_bridge_gap : float
        All-source gaps longer than this get bridge samples.
    robust : {"gate", None}
        The track-level outlier gate (None: every sample is an inlier).
    declared : set of str
        Sources whose model the user gave: used as given. The others' drift models are
        defaults, tested per span against an absolute source (`CONSISTENT_CHI2`).
    speed : SpeedSamples, optional
        Forward speed for the levelling model (`solve_track`'s ``speed``), with its white σ
        `speed_noise` (m/s).
    """
    names, model_list_ = model_list(models)
    # Merged orientation stream: time and source index sorted by (time, source), and `order`,
    # each entry's place in the concatenation of the containers. No merged quaternion copy:
    # a span gathers its own (`_Entries.quats`), corrections go into one array per drifting
    # container (`q_out`), so the whole-stream copies are 16 B a sample, not ~100.
    entries = _Entries(orientations)
    src = np.concatenate(
        [np.full(len(o), names.index(o.source), _SOURCE_INDEX) for o in entries.containers]
    )
    t = np.concatenate([o.times for o in entries.containers])
    order = np.lexsort((src, t))
    t, src = t[order], src[order]
    entries.order = order.astype(entries.index_dtype)
    del order
    # Duplicates (equal time and source) are one sample to the model, as to the engine
    # (`sort_merge`): solve on the merged stream, map the corrections back to every copy.
    new = np.concatenate([[True], (np.diff(t) != 0) | (np.diff(src) != 0)]) if t.size else t
    if new.all():  # no duplicates: entry k is merged sample k
        tu, su, group = t, src, None
    else:
        group = np.cumsum(new) - 1  # merged sample of each entry
        tu, su = t[new], src[new]
    del new
    # Gyro: one sorted stream with distinct times (the track model needs them increasing).
    gt, gw = merged_gyro(rates)
    # Speed: sorted by time (each span takes its slice; duplicates just average per node)
    if speed is not None and len(speed):
        by_time = np.argsort(speed.times, kind="stable")
        st, sv = speed.times[by_time], speed.speed[by_time]
    else:
        st = sv = np.zeros(0)

    # Corrected quaternions: allocated for a container when a span de-drifts its samples.
    q_out: list[np.ndarray | None] = [None] * len(orientations)
    gated = [np.zeros(len(o), dtype=bool) for o in orientations]
    spans: list[TrackSpan] = []
    bridge_t, bridge_q, bridge_s, breaks = [], [], [], []
    white = np.array([m.sigma for m in model_list_]) ** -2.0  # information of one sample
    n_support = 0
    unobservable: set[str] = set()
    n_unobservable = 0

    cuts = np.flatnonzero(np.diff(tu) > max_gap) + 1
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, tu.size], strict=True):
        for a, b in _covered_spans(tu, lo, hi, gt):
            ts = tu[a:b]
            if ts.size < 2 or ts[-1] <= ts[0]:
                continue
            # the span's entries e0 … e1 − 1 (merged samples a … b − 1)
            if group is None:
                e0, e1 = a, b
                qs = entries.quats(*entries.locate(e0, e1))
            else:
                e0 = int(np.searchsorted(group, a, side="left"))
                e1 = int(np.searchsorted(group, b, side="left"))
                zeros = np.zeros(e1 - e0, np.int64)
                qe = entries.quats(*entries.locate(e0, e1))
                _, qs, _, _, _ = sort_merge(t[e0:e1], qe, src[e0:e1], zeros, True)
                del qe
                del zeros
            g0 = int(np.searchsorted(gt, ts[0] - MAX_GYRO_GAP, side="left"))
            g1 = int(np.searchsorted(gt, ts[-1] + MAX_GYRO_GAP, side="right"))
            args = (gt[g0:g1], gw[g0:g1], ts, qs, su[a:b])
            del qs  # `args` holds it; released with it after the solves
            s0 = int(np.searchsorted(st, ts[0], side="left"))
            s1 = int(np.searchsorted(st, ts[-1], side="right"))
            span_speed = (st[s0:s1], sv[s0:s1], speed_noise) if s1 > s0 else None
            try:
                sol = None
                testable = testable_sources(su[a:b], model_list_, names, declared)
                if testable:
                    # Default-drifting sources next to an absolute one: if they agree with it
                    # as plain white-noise sources, they do not drift here (a clean AHRS):
                    # keep that solution, their absolute information is not given away.
                    trial = [
                        SourceModel(m.sigma) if k in testable else m
                        for k, m in enumerate(model_list_)
                    ]
                    sol = _solve(args, trial, gyro, robust, names, None, True, span_speed)
                    if not consistent(sol, su[a:b], testable):
                        sol = None
                if sol is None:
                    caught: list = []
                    sol = _solve(args, model_list_, gyro, robust, names, caught, speed=span_speed)
                    if caught:
                        unobservable.update(names[d] for d in sol.unobservable_heading)
                        n_unobservable += 1
            except ValueError as exc:  # degenerate data the model refuses: leave as is
                logger.warning(
                    "Track-level model not solved on [%.3f, %.3f] (%s): its samples are "
                    "smoothed without it", ts[0], ts[-1], exc,
                )  # fmt: skip
                continue
            finally:
                del args
            problem = implausible(sol, gyro)
            if problem:
                logger.warning(
                    "Track-level solution on [%.3f, %.3f] rejected (%s): its samples are "
                    "smoothed without it", ts[0], ts[-1], problem,
                )  # fmt: skip
                continue
            spans.append(TrackSpan(float(ts[0]), float(ts[-1]), sol))
            # Every entry of the span: de-drift drifting sources; gate.
            cont, pos = entries.locate(e0, e1)
            se = src[e0:e1]
            for s in sol.drifting:
                sel = np.flatnonzero(se == s)
                for k in range(0, sel.size, CORRECTION_CHUNK):
                    part = sel[k : k + CORRECTION_CHUNK]
                    fixed = sol.correct_orientation(
                        t[e0:e1][part], entries.quats(cont[part], pos[part]), s
                    )
                    for c in _distinct(cont[part]):
                        m = cont[part] == c
                        if q_out[c] is None:
                            q_out[c] = orientations[c].rotations.as_quat()
                        q_out[c][pos[part[m]]] = fixed[m]
                    del fixed
            inlier = sol.inlier if group is None else sol.inlier[group[e0:e1] - a]
            bad = np.flatnonzero(~inlier)
            for c in _distinct(cont[bad]):
                gated[c][pos[bad[cont[bad] == c]]] = True
            del cont, pos, se, inlier, bad
            tp, qp, sp, br, n = pseudo_samples(sol, ts, sol.inlier * white[su[a:b]], min_bridge_gap)
            n_support += n
            if tp.size:
                bridge_t.append(tp)
                bridge_q.append(qp)
                bridge_s.append(sp)
            breaks += br
    del t, src, tu, su, group, entries

    if unobservable:
        # Once per fit, however many tracks (the model warns per solve).
        warnings.warn(
            UnobservableHeadingWarning(
                "Heading offset of drifting source(s) "
                + ", ".join(repr(n) for n in sorted(unobservable))
                + f" is unobservable in {n_unobservable} track(s): no absolute source there; "
                "the heading is the source's own and its σ (result.sigma) is the prior's"
            ),
            stacklevel=3,
        )
    out = [
        o if qq is None else OrientationSamples(o.times, _as_rotations(qq), o.source)
        for o, qq in zip(orientations, q_out, strict=True)
    ]
    del q_out
    bridge = None
    bridge_sigma = np.empty(0)
    if bridge_t:
        bt = np.concatenate(bridge_t)
        bridge = OrientationSamples(bt, Rotation.from_quat(np.concatenate(bridge_q)), BRIDGE_SOURCE)
        bridge_sigma = np.concatenate(bridge_s)
    # Gyro: the bias removed inside the spans, every container kept as it came (order and
    # duplicates too: the engine counts them as without the pass). Chunked: the correction's
    # temporaries stay small (ω − b̂(t) is per sample, so the values are the same).
    rates_out, uncorrected = [], 0
    for r in rates:
        w = None  # copied at its first correction
        for k in range(0, len(r), CORRECTION_CHUNK):
            tk = r.times[k : k + CORRECTION_CHUNK]
            t_lo, t_hi = float(tk.min()), float(tk.max())
            done = np.zeros(tk.size, dtype=bool)
            for span in spans:  # the first span containing a sample corrects it
                if span.start > t_hi or span.end < t_lo:
                    continue
                m = ~done & (tk >= span.start) & (tk <= span.end)
                if m.any():
                    if w is None:
                        w = r.rates.copy()
                    wk = w[k : k + CORRECTION_CHUNK]
                    if m.all():  # the whole chunk in the span: no gathers
                        wk -= span.solution.bias(tk)
                    else:
                        wk[m] = span.solution.correct_gyro(tk[m], wk[m])
                    done |= m
            uncorrected += int(np.count_nonzero(~done))
        rates_out.append(r if w is None else RateSamples(r.times, w, r.source))
    return Prepared(
        out,
        [None] * len(out),
        gated,
        bridge,
        bridge_sigma,
        rates_out,
        spans,
        np.array(breaks, dtype=float).reshape(-1, 2),
        uncorrected,
        n_support,
    )


class _Entries:
    """The orientation containers with samples and the map of the merged stream's entries
    (`order`: each entry's place in their concatenation) back to them."""

    def __init__(self, orientations: Sequence[OrientationSamples]) -> None:
        self.orientations = orientations
        self.index = np.array([i for i, o in enumerate(orientations) if len(o)], dtype=np.intp)
        self.containers = [orientations[i] for i in self.index]
        self.offsets = np.cumsum([0] + [len(o) for o in self.containers])
        # int32 when it fits: < 2³¹ samples (their times alone would be 16 GB)
        self.index_dtype = np.int32 if self.offsets[-1] < 2**31 else np.int64
        self.order = np.empty(0, self.index_dtype)

    def locate(self, e0: int, e1: int) -> tuple[np.ndarray, np.ndarray]:
        """Container (index into the input sequence) and position of entries e0 … e1 − 1."""
        at = self.order[e0:e1]
        live = np.searchsorted(self.offsets, at, side="right") - 1
        return self.index[live], at - self.offsets[live]

    def quats(self, cont: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Quaternions (M, 4) of the samples at (`cont`, `pos`), in that order; in chunks
        (a Rotation's own copy is outside tracemalloc's view, so keep it small too)."""
        out = np.empty((cont.size, 4))
        for k in range(0, cont.size, CORRECTION_CHUNK):
            c_k, p_k, o_k = (a[k : k + CORRECTION_CHUNK] for a in (cont, pos, out))
            for c in _distinct(c_k):
                m = c_k == c
                o_k[m] = self.orientations[c].rotations[p_k[m]].as_quat()
        return out


def _distinct(index: np.ndarray) -> np.ndarray:
    """``np.unique`` of small non-negative integers (container or source indices), ascending,
    by counting instead of sorting."""
    if not index.size:
        return index[:0]
    return np.flatnonzero(np.bincount(index))


def _as_rotations(q: np.ndarray) -> Rotation:
    """`q` (N, 4) wrapped as a Rotation without a copy and, unlike `Rotation.from_quat`,
    without normalising: the engine normalises the prepared containers slice by slice as it
    pushes them (`Engine.push_prepared`), by from_quat's formula, so the values are the
    same."""
    return Rotation(q, normalize=False, copy=False)


def _solve(args, models, gyro, robust, names, unobservable_caught, trial=False, speed=None):
    """`solve_track`, retried without the gate if the gated system loses definiteness (a
    stretch whose samples are all rejected, fast motion; the blocks' robust loss still guards
    them). Unobservable-heading warnings go to `unobservable_caught` (None: dropped). A
    `trial` solve (the drift test) does not log its gate widening: a drifting source taken
    as absolute there is expected to misfit, the solution kept says what it needs."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UnobservableHeadingWarning)
        try:
            sol = solve_track(
                *args, models, gyro, robust=robust, source_names=names,
                _warn_gate_scale=not trial, speed=speed,
            )  # fmt: skip
        except ValueError as exc:
            if robust is None:
                raise
            logger.warning(
                "Track-level model on [%.3f, %.3f] failed with its outlier gate (%s); solved "
                "without it", args[2][0], args[2][-1], exc,
            )  # fmt: skip
            sol = solve_track(*args, models, gyro, robust=None, source_names=names, speed=speed)
    for w in caught:
        if issubclass(w.category, UnobservableHeadingWarning):
            if unobservable_caught is not None:
                unobservable_caught.append(w)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return sol


def testable_sources(
    src: np.ndarray, models: list[SourceModel], names: list[str], declared
) -> list:
    """Default-drifting sources (not declared by the user) with samples in a span that also
    has an absolute source: their drift can be tested against it."""
    present = set(_distinct(src).tolist())
    if not any(models[k].drift is None for k in present):
        return []
    return [k for k in present if models[k].drift is not None and names[k] not in declared]


def consistent(sol: TrackSolution, src: np.ndarray, testable: list) -> bool:
    """Whether every source's inlier samples fit the all-absolute solution as white noise:
    mean squared normalised residual at most `CONSISTENT_CHI2` (χ²₃ has mean 3) and within
    `CONSISTENT_STANDARD_ERRORS` standard errors of 3.

    Every source, not only the tested ones: a dense drifting AHRS pulls the all-absolute
    solution onto itself, and then it is the sparser camera that disagrees. Inliers only:
    gated tag flips say nothing about drift."""
    del testable  # all present sources are checked
    for k in _distinct(src):
        m = (src == k) & sol.inlier
        n = int(m.sum())
        limit = min(CONSISTENT_CHI2, 3.0 + CONSISTENT_STANDARD_ERRORS * np.sqrt(6.0 / max(n, 1)))
        if not n or float(np.mean(sol.normalised_residual[m] ** 2)) > limit:
            return False
    return True


def implausible(sol: TrackSolution, gyro: GyroModel) -> str:
    """Why a track-level solution is not to be used ('' if it is): Gauss–Newton can settle
    in a wrong minimum on data far from its model (handheld motion beyond the gyro's
    bandwidth); it then rejects most samples or needs a bias far outside its prior."""
    inlier = float(sol.inlier.mean()) if sol.inlier.size else 0.0
    if inlier < MIN_INLIER_FRACTION:
        return f"only {inlier:.0%} of the orientation samples are inliers"
    bias = float(np.abs(sol.node_bias).max())
    if bias > MAX_BIAS_PRIOR_SIGMAS * gyro.bias_initial:
        return (
            f"bias {bias:.3g} rad/s is {bias / gyro.bias_initial:.0f}× the prior σ "
            f"{gyro.bias_initial:.3g} rad/s"
        )
    return ""


def gyro_model_for(config: SmootherConfig) -> GyroModel:
    """The configured gyro model; with ``estimate_bias=False`` a bias pinned to ~0."""
    if config.estimate_bias:
        return config.gyro_model  # type: ignore[return-value]
    return GyroModel(config.gyro_noise, NO_BIAS_SIGMA, NO_BIAS_SIGMA)


def model_list(models: Mapping[str, SourceModel]) -> tuple[list[str], list[SourceModel]]:
    """Source names and models in the order `solve_track` indexes them."""
    names = list(models)
    return names, [models[n] for n in names]


def _covered_spans(t: np.ndarray, lo: int, hi: int, gt: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [a, b) of t[lo:hi] between the gyro's gaps (`gyro_gaps`)."""
    if gt.size == 0 or hi - lo < 2:
        return []
    gaps = gyro_gaps(gt, float(t[lo]), float(t[hi - 1]), MAX_GYRO_GAP)
    if not gaps.size:
        return [(lo, hi)]
    out, a = [], lo
    for g_lo, g_hi in gaps:
        b = lo + int(np.searchsorted(t[lo:hi], g_lo, side="right"))
        if b > a:
            out.append((a, b))
        a = max(a, lo + int(np.searchsorted(t[lo:hi], g_hi, side="left")))
    if hi > a:
        out.append((a, hi))
    return out


def pseudo_samples(
    sol: TrackSolution,
    ts: np.ndarray,
    info: np.ndarray,
    min_gap: float,
    lo: float = -math.inf,
    hi: float = math.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[float, float]], int]:
    """`bridge_samples` and `support_samples` of one solution, merged in time order: times
    (P,), attitudes (P, 4), σ (P,), the gaps beyond the bridge σ limit, and how many of the
    P are support samples. `ts` sorted (repeated times allowed), `info` per sample."""
    tp, qp, sp, breaks = bridge_samples(sol, ts, min_gap, lo, hi)
    tk, qk, sk = support_samples(sol, ts, info, min_gap, lo, hi)
    if tk.size:
        by_time = np.argsort(np.r_[tp, tk], kind="stable")
        tp, qp, sp = np.r_[tp, tk][by_time], np.r_[qp, qk][by_time], np.r_[sp, sk][by_time]
    return tp, qp, sp, breaks, tk.size


def support_samples(
    sol: TrackSolution,
    ts: np.ndarray,
    info: np.ndarray,
    min_gap: float,
    lo: float = -math.inf,
    hi: float = math.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pseudo-samples of the track attitude where the blocks' own samples know less than the
    track solution: times (P,) on the `BRIDGE_RATE` grid over `ts` (sorted orientation
    times; the gaps longer than `min_gap`, which `bridge_samples` fills, left out),
    restricted to (lo, hi], attitudes (P, 4) and σ (P,).

    A block solves over a few seconds, the track over all of it: with only a weak source
    (a camera, 1° at 30 Hz, and the gyro) a block's attitude is the camera's average over
    its window, 0.13°, where the track's is 0.08° (and its σ, the track's, was optimistic:
    0.44–0.49 of the errors within 1σ). Where the samples within `SUPPORT_SPAN` of a time
    carry information Σ 1/σ² (`info`, 0 where gated) below `1 − SUPPORT_SHARE` of the
    track's 1/σ_t² (its least certain axis), the block gets the track's attitude as samples
    that carry 1/σ_t² once per `SUPPORT_SPAN`. A dense source (an AHRS at 200 Hz: Σ 1/σ² is
    25–100× the track's) gets none, and its fit is unchanged.
    """
    if ts.size < 2:
        return np.empty(0), np.empty((0, 4)), np.empty(0)
    step = 1.0 / BRIDGE_RATE
    grid = ts[0] + step * np.arange(1, math.ceil((ts[-1] - ts[0]) / step))
    keep = (grid > lo) & (grid <= hi) & (grid < ts[-1])
    # inside a gap longer than min_gap: between its two samples (bridge_samples' territory)
    k = np.clip(np.searchsorted(ts, grid, side="right") - 1, 0, ts.size - 2)
    keep &= ~((ts[k + 1] - ts[k] > min_gap) & (grid > ts[k]) & (grid < ts[k + 1]))
    grid = grid[keep]
    if not grid.size:
        return np.empty(0), np.empty((0, 4)), np.empty(0)
    cum = np.r_[0.0, np.cumsum(info)]
    local = cum[np.searchsorted(ts, grid + 0.5 * SUPPORT_SPAN, side="right")]
    local -= cum[np.searchsorted(ts, grid - 0.5 * SUPPORT_SPAN, side="left")]
    track = sol.attitude_sigma(grid, frame="body").max(axis=1) ** -2.0
    keep = local <= (1.0 - SUPPORT_SHARE) * track
    grid = grid[keep]
    return grid, sol.attitude(grid), np.sqrt(SUPPORT_SPAN * BRIDGE_RATE / track[keep])


def bridge_samples(
    sol: TrackSolution,
    ts: np.ndarray,
    min_gap: float,
    lo: float = -math.inf,
    hi: float = math.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[float, float]]]:
    """Pseudo-samples in the all-source gaps of `ts` (sorted orientation times) longer than
    `min_gap`: times (P,) on a grid of `BRIDGE_RATE` over each whole gap, restricted to
    (lo, hi], attitudes (P, 4) and σ (P,) from `sol`; and the gaps (ta, tb) beyond the bridge
    σ limit, which get none (the track must end there)."""
    out_t, out_q, out_s, breaks = [], [], [], []
    over = sol.bridge_sigma_exceeded
    d = np.diff(ts)
    for k in np.flatnonzero(d > min_gap):
        ta, tb = float(ts[k]), float(ts[k + 1])
        if tb <= lo or ta >= hi:
            continue
        if over.size and np.any((over[:, 0] < tb) & (over[:, 1] > ta)):
            breaks.append((ta, tb))
            continue
        n = max(math.ceil((tb - ta) * BRIDGE_RATE) - 1, 1)
        tp = ta + (tb - ta) * np.arange(1, n + 1) / (n + 1)
        tp = tp[(tp > lo) & (tp <= hi)]
        if tp.size:
            out_t.append(tp)
            out_q.append(sol.attitude(tp))
            out_s.append(sol.attitude_sigma(tp, frame="body").max(axis=1))
    if not out_t:
        return np.empty(0), np.empty((0, 4)), np.empty(0), breaks
    return np.concatenate(out_t), np.concatenate(out_q), np.concatenate(out_s), breaks
