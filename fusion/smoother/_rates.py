"""Rate refinement: ω and α from the bias-corrected gyro under a motion spectrum fitted to it.

The blocks' motion prior is one penalty order with one λ for all three axes: a spectrum shape
fixed in advance. Vehicle motion is not that shape: a manoeuvre band below ~1 Hz, a body/road
band at 1–5 Hz, different per axis (yaw carries the manoeuvres, roll and pitch the body
modes). For ω and α, which the gyro dominates, the estimate that is best under a Gaussian
motion model is the Wiener smoother of the gyro with the motion's own spectrum, and the
optimal α is the derivative of the optimal ω (one posterior, consistent). The spectrum is
fitted per axis and per uniformly sampled gyro segment, by maximising the Whittle likelihood
of the periodogram with the gyro's datasheet white noise σ as the noise floor (empirical
Bayes: no truth, no tuning), in the rational family

    S_ω(f) ∝ 1 / q(x),   q(x) = Σ_{1≤j≤SPECTRUM_DEGREE} b_j x^j,   x = (f / f_ref)²,

with every b_j ≥ 0: the spectrum of a continuous-time autoregressive process (ω integrated
white noise at the lowest frequencies, ever steeper above), monotone in f, whose fall-off
is fitted piece by piece (the power law of each decade is free) instead of fixed to one
order and one corner as the blocks' penalty is. No band or line is
modelled (a q with signed coefficients could place narrow bands: tried, a signed refinement
from this fit never raised the likelihood, 0 of 6 axis fits on city and aggressive seed 0).
Degree 7: measured on the synthetic drives (seeds 0–1 of the accuracy table's profiles),
degree 5 gave α errors 10–25 % higher.

The smoother is applied in the frequency domain to each segment, extended by its mirror image
(no wrap-around jump); within `EDGE_BLEND` of a segment's ends, where the mirror's
assumption of symmetry biases α, the result is blended into the blocks' estimate. The
posterior σ is the stationary one of the fitted model (σ_g² · mean H for ω).

That is the stationary smoother (`refine_rates(..., local=False)`). The default is locally
stationary (`local_wiener`): pieces of `LOCAL_WINDOW` s blended by a partition of unity,
each with the Wiener gain of its own band spectrum (the periodogram's band means less the
noise, where they exceed what noise alone reaches), and a posterior σ per sample. On the
accuracy table's held-out drives it lowers ω's error by 15–27 % and α's by 32–38 % against
the stationary fit: mostly because the band spectrum follows the motion's lines and its
steep fall-off above them, which the monotone rational family cannot; the locality adds a
few % (docs/notes/ns.md).

An orientation source sampled at the grid's rate is a second observation of ω
(`attitude_channel`): its body rate over the grid's intervals, whose error spectrum N_a is
estimated from the signal-free difference with the gyro (raw samples: independent of the
gyro, unlike the de-drifted ones, see docs/smoother.md). Per frequency the two combine into
x + W_a·(a − x), W_a = σ²/(σ² + N_a), of noise N_eff = σ² N_a/(σ² + N_a); fit and smoother
then take N_eff for σ² (`_two_channel`). Batch only:
the streaming smoother keeps the blocks' ω and α (it has no whole segment to fit on).

Pure numpy/scipy on arrays: a few FFTs per segment and a small smooth optimisation (a few
parameters per axis), no loop over samples; `local_wiener`'s steps between its FFTs run by
default in the numba kernels of `fusion.smoother._rates_kernels` (its numpy path,
``compiled=False``, their oracle).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.fft import irfft, next_fast_len, rfft, rfftfreq
from scipy.optimize import nnls
from scipy.special import gammaincinv

from .._quat import qconj, qexp, qlog, qmul
from . import _rates_kernels as _rk
from ._inputs import GYRO_GROUP_SPACING

__all__ = [
    "ATTITUDE_BAND_BINS",
    "ATTITUDE_BAND_RATIO",
    "EDGE_BLEND",
    "FILTER_BLOCK",
    "FISHER_HALVINGS",
    "FISHER_MAX_ITERATIONS",
    "FISHER_TOLERANCE",
    "KERNEL_MAX_HALF",
    "KERNEL_TAIL",
    "LOCAL_BAND_BINS",
    "LOCAL_BAND_RATIO",
    "LOCAL_BATCH",
    "LOCAL_FALSE_ALARM",
    "LOCAL_WINDOW",
    "MAX_SPACING_DEVIATION",
    "MIN_SEGMENT_DURATION",
    "RATE_SPECTRA",
    "REFINE_STEP",
    "SPECTRUM_BAND_RATIO",
    "SPECTRUM_DEGREE",
    "SPECTRUM_REFERENCE_FREQUENCY",
    "SPECTRUM_RESOLVED_FREQUENCY",
    "AttitudeChannel",
    "RateSegment",
    "attitude_channel",
    "filter_rates",
    "fit_rate_spectrum",
    "local_wiener",
    "refine_rates",
    "uniform_segments",
    "wiener_kernels",
    "wiener_rates",
]

logger = logging.getLogger(__name__)

#: Degree of the polynomial q of the fitted spectrum 1/q(x) in x = f² (terms x¹ … x⁷; no
#: constant: S → ∞ as f → 0, so the smoother passes a steady rate unshrunk, as the blocks'
#: penalties leave the constant-rate geodesic free).
SPECTRUM_DEGREE = 7
#: Frequency (Hz) that scales x = (f / f_ref)² so the coefficients are of comparable size for
#: the optimiser (the middle of the vehicle body band; only conditioning depends on it).
SPECTRUM_REFERENCE_FREQUENCY = 3.0
#: Shortest gyro segment (s) the spectrum is fitted on: its periodogram must resolve the
#: motion bands (0.1 Hz bins at 10 s) and average enough bins per band.
MIN_SEGMENT_DURATION = 10.0
#: A segment is uniformly sampled: every spacing within this fraction of the median (the FFT
#: takes sample k at k·dt; a dropout or a rate change starts a new segment).
MAX_SPACING_DEVIATION = 0.25
#: Gyros faster than 1 / `REFINE_STEP` are averaged in groups down to this spacing (s)
#: before the fit and the smoother (`_block_means`): the spacing the blocks and the track
#: average to (`fusion.smoother._inputs.GYRO_GROUP_SPACING`). The refinement's own groups
#: are whole ones only (the FFT needs uniform samples; the segment's last samples are left
#: to the blocks), the solves' keep every sample.
REFINE_STEP = GYRO_GROUP_SPACING
#: Within this time (s) of a segment's ends the estimate is blended (quintic smoothstep) from
#: the blocks' into the refined one: the mirror extension assumes α is 0 at the ends.
EDGE_BLEND = 1.0
#: The smoother's impulse responses are computed over ±`KERNEL_MAX_HALF` s and cut where
#: what lies beyond holds less than `KERNEL_TAIL` of their absolute sum (so the cut changes
#: ω and α by less than that fraction of the largest |rate| times the kernel's gain sum:
#: 1e-7 of a 1 rad/s range is 10⁻⁴ of the gyro's white σ).
KERNEL_MAX_HALF = 15.0
KERNEL_TAIL = 1e-7
#: Samples per FFT block of the smoother's overlap-save convolution (`filter_rates`; rounded
#: up to a fast FFT length, at least 4 kernel lengths): memory of a block, not of the
#: segment (a 10⁷-sample gyro averaged to 200 Hz is 2·10⁶ samples, ~30 blocks), while a
#: segment of up to ~5 min at 200 Hz is one block (3 FFTs of its length per axis; shorter
#: blocks, as `scipy.signal.oaconvolve` picks for the kernel, cost more calls and 1.5–2× the
#: time on the bench stream).
FILTER_BLOCK = 2**16
#: Below this frequency (Hz) the fit uses every periodogram bin; above it, bands.
SPECTRUM_RESOLVED_FREQUENCY = 10.0
#: Relative width of the frequency bands the periodogram is averaged over for the fit.
SPECTRUM_BAND_RATIO = 1.03
#: Fisher scoring of the fit: iterations, the decrease of −log L that ends it (likelihood
#: units: 1e-4 moves no estimate visibly; the seeds' optima differ by units).
FISHER_MAX_ITERATIONS = 100
FISHER_TOLERANCE = 1e-4
#: Step halvings tried before a scoring step is given up.
FISHER_HALVINGS = 40
#: Relative width of the log-frequency bands over which the periodogram of an attitude
#: channel's difference with the gyro (signal-free: the two error processes) is averaged
#: into the channel's error spectrum (`attitude_channel`). Chosen on seeds 10–12 of the
#: accuracy table's drifting profiles (not the table's 0–2), see docs/notes/om.md.
ATTITUDE_BAND_RATIO = 1.2
#: The bands hold at least this many periodogram bins (of 1/duration): the estimate's scatter
#: at the lowest frequencies (single bins scatter by 100 %) would put features of a few bins'
#: width into the gain, whose impulse responses outlast `KERNEL_MAX_HALF` (the kernel path
#: then departs from the oracle `wiener_rates`).
ATTITUDE_BAND_BINS = 10
#: Length (s) of the pieces of the locally stationary smoother (`local_wiener`): cos²
#: pieces at half overlap (a partition of unity); each piece's gain comes from the
#: periodogram over twice this length around it. The constants of `local_wiener` were
#: chosen on the held-out seeds 10–12 of the accuracy table's drives (never on its seeds
#: 0–2), 60 s, with speed, ω RMS ratio stationary fit / local pooled over the 3 seeds
#: (aggressive:drifting_severe / city:drifting_mild; docs/notes/ns.md): 8 s 1.169 / 1.322,
#: 16 s 1.183 / 1.333, 24 s 1.174 / 1.288, 32 s 1.162 / 1.261.
LOCAL_WINDOW = 16.0
#: Relative width of the frequency bands over which each piece's periodogram is averaged
#: (at every bin, the mean of the bins within ±width/2 of it), and the fewest bins (of
#: 1/(2 `LOCAL_WINDOW`)) a band holds. Ratio 0.1 / 0.2 / 0.3: ω ratios 1.171 / 1.183 /
#: 1.153 and 1.360 / 1.333 / 1.234 (0.1 also lowered x's 1σ coverage on city:drifting_mild
#: to 0.64 from 0.74); bins 3 / 6 / 10 (ratio 0.2): 1.183 / 1.186 / 1.188 and
#: 1.333 / 1.365 / 1.357.
LOCAL_BAND_RATIO = 0.2
LOCAL_BAND_BINS = 6
#: A band's signal power is counted only where its mean exceeds the level that noise alone
#: reaches in some band of a piece (and axis) with this probability (`_band_means`, a
#: Bonferroni bound over the piece's bands); below, S = 0. Without a threshold the noise's
#: own scatter keeps S > 0 wherever the noise dominates (ω's error above 8 Hz rose from 0.03
#: to 7 (°/s)²·10⁻³ on aggressive:drifting_severe); a fixed 3σ per band still passed noise
#: bands at 8–30 Hz in a few % of the pieces, which α weighs by f² (α RMS 1.8 → 2.7 °/s²
#: on city:drifting_mild seed 10). 1e-2 / 1e-3 / 1e-4: ω ratios 1.187 / 1.183 / 1.176 and
#: 1.342 / 1.333 / 1.317, α ratios 1.433 / 1.482 / 1.482 and 1.348 / 1.597 / 1.607 (bins 3).
LOCAL_FALSE_ALARM = 1e-3
#: The rate refinement's spectrum estimates (`AttitudeSmoother(rate_spectrum=)`): per piece
#: from the data (`local_wiener`, the default) or the parametric fit (`fit_rate_spectrum`).
RATE_SPECTRA = ("bands", "parametric")

#: Pieces per FFT batch of `local_wiener`: its memory is a batch's (each batch's arrays freed
#: before the next's are made), not the segment's. On a 600 s segment at 200 Hz
#: (`tracemalloc` peak, process time, the numpy path): 6 pieces 24.6 MB 0.143–0.145 s, 8
#: pieces 30.2 MB 0.143–0.146 s (16: 64 MB, 64: 192 MB and slower, helper `ns`'s runs). 6
#: holds a 40 s segment in one batch. (The compiled path reuses one batch's buffers: 16.3
#: MB, 11.5 MB of it the results, docs/notes/pf.md.)
LOCAL_BATCH = 6
#: Variance of the mean of K adjacent periodogram bins of a Hann-tapered white noise, in
#: units of (level²/K): 1 + 2·(2/3)² + 2·(1/6)² = 35/18 (the taper's spectral correlations
#: of adjacent bins −2/3 and of bins two apart 1/6; the power's are their squares).
_HANN_BAND_VARIANCE = 35.0 / 18.0
#: Level factors tried on a start (and on a stalled fit): 10⁻⁸ … 10⁸ in half decades.
_SCALE_GRID = 10.0 ** np.arange(-8.0, 8.01, 0.5)
#: Starting points of the fit: the high-order coefficients relative to the low-frequency
#: level, in decades (the optimiser is local; the best is kept). With the level matched
#: first (`_best_scale`) these two end within 0.002 of each other in −log L on every axis of
#: the accuracy table's drives (its 6 profiles, seeds 0–2 and 10–12, 60 s) but the z axis
#: of 5 of the 12 aggressive ones, where either ends the better, by 0.7 to 37: both needed.
_START_DECADES = (0.0, 4.0)


@dataclass(frozen=True)
class RateSegment:
    """The refined rates of one uniformly sampled gyro segment.

    Attributes
    ----------
    times : ndarray (N,)
        Gyro sample times (s), or the times of their group means for gyros faster than
        1 / `REFINE_STEP`.
    omega, alpha : ndarray (N, 3)
        Body ω (rad/s) and α (rad/s²) at `times`.
    sigma_omega, sigma_alpha : ndarray (3,)
        Stationary posterior 1σ per body axis of the fitted model (rad/s, rad/s²).
    coefficients : ndarray (3, SPECTRUM_DEGREE) or None
        Per axis, b_j of q(x) (see the module docstring); None from the locally stationary
        smoother (`local_wiener`, no parametric fit).
    attitude_source : int or None
        Index (in the `refine_rates` ``attitude`` sequence) of the attitude source used as
        the second ω channel, None for the gyro alone.
    sigma_omega_samples : ndarray (N, 3) or None
        The locally stationary smoother's posterior σ of ω at `times` (`sigma_omega` is its
        RMS over the segment); None from the stationary one.
    """

    times: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray
    sigma_omega: np.ndarray
    sigma_alpha: np.ndarray
    coefficients: np.ndarray | None
    attitude_source: int | None = None
    sigma_omega_samples: np.ndarray | None = field(default=None, repr=False)

    def sigma_omega_at(self, t: np.ndarray) -> np.ndarray:
        """ω's posterior σ (M, 3) at `t` (M,) inside the segment: the per-sample σ linearly
        interpolated, or the stationary `sigma_omega` on every row."""
        if self.sigma_omega_samples is None:
            return np.broadcast_to(self.sigma_omega, (t.size, 3)).copy()
        return np.stack([np.interp(t, self.times, s) for s in self.sigma_omega_samples.T], axis=1)

    @property
    def start(self) -> float:
        return float(self.times[0])

    @property
    def end(self) -> float:
        return float(self.times[-1])

    def weight(self, t: np.ndarray) -> np.ndarray:
        """Blend weight (M,) of the refined estimate at `t`: 1 inside, smoothstep to 0 over
        `EDGE_BLEND` at the ends, 0 outside."""
        u = np.clip(np.minimum(t - self.start, self.end - t) / EDGE_BLEND, 0.0, 1.0)
        return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ω and α (M, 3) at `t` inside the segment: cubic Hermite in ω with α as its
        derivative at the samples, α linear between them."""
        ts = self.times
        i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, ts.size - 2)
        h = ts[i + 1] - ts[i]
        u = ((t - ts[i]) / h)[:, None]
        w0, w1 = self.omega[i], self.omega[i + 1]
        a0, a1 = self.alpha[i], self.alpha[i + 1]
        hh = h[:, None]
        omega = (
            (2 * u**3 - 3 * u**2 + 1) * w0
            + (u**3 - 2 * u**2 + u) * hh * a0
            + (-2 * u**3 + 3 * u**2) * w1
            + (u**3 - u**2) * hh * a1
        )
        return omega, (1.0 - u) * a0 + u * a1


def uniform_segments(times: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i, j) of `times` (N,) sampled uniformly (`MAX_SPACING_DEVIATION`) and at
    least `MIN_SEGMENT_DURATION` long."""
    return _uniform_segments(times)[0]


def _uniform_segments(times: np.ndarray) -> tuple[list[tuple[int, int]], np.ndarray, float]:
    """`uniform_segments`, with the spacings (N − 1,) and their median (NaN below 3 times),
    which `refine_rates` reuses for the segments' own spacing."""
    if times.size < 3:
        return [], np.diff(times), np.nan
    dt = np.diff(times)
    step = _median(dt)
    cuts = np.flatnonzero(np.abs(dt - step) > MAX_SPACING_DEVIATION * step) + 1
    out = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, times.size], strict=True):
        if b - a >= 3 and times[b - 1] - times[a] >= MIN_SEGMENT_DURATION:
            out.append((int(a), int(b)))
    return out, dt, step


def _median(v: np.ndarray) -> float:
    """`np.median` of `v` (M,), M ≥ 1 (the same value: the middle order statistic, or the
    mean of the two), by one `np.partition` at the middle: `np.median` also partitions at
    the end for its NaN check, 4× the cost at 10⁵ spacings; NaN is checked by one pass."""
    if np.isnan(v).any():
        return np.nan
    h = v.size // 2
    if v.size % 2:
        return float(np.partition(v, h)[h])
    return float(np.mean(np.partition(v, [h - 1, h])[h - 1 : h + 1]))


def _design(freq: np.ndarray) -> np.ndarray:
    x = (freq / SPECTRUM_REFERENCE_FREQUENCY) ** 2
    return x[:, None] ** np.arange(1, SPECTRUM_DEGREE + 1)


def _mirrored(v: np.ndarray, span: slice, offset: int) -> np.ndarray:
    """Rows `span` of `v` (N, …) extended by its mirror image at both ends and shifted by
    `offset` rows, as ``np.pad(v, ((offset, …), …), mode="symmetric")[span]`` (the
    symmetric sequence's periodic extension, also for pads longer than N), without the
    extension of the whole of `v`."""
    n = v.shape[0]
    r = np.mod(np.arange(span.start, span.stop) - offset, 2 * n)
    return v[np.where(r < n, r, 2 * n - 1 - r)]


def _blocks(v: np.ndarray, span: slice, offset: int, m: int, hop: int) -> np.ndarray:
    """The blocks (B, …, m) of `m` rows every `hop` of `_mirrored`(v, span, offset): a view
    of one gathered array, the block axis first and the rows last."""
    return np.lib.stride_tricks.sliding_window_view(_mirrored(v, span, offset), m, axis=0)[::hop]


def _hann(n: int) -> np.ndarray:
    """The periodic Hann window (n,), n ≥ 2 (``scipy.signal.get_window("hann", n)`` to
    rounding), from the cosines of its first half (w_k = w_{n−k}): the cosine costs 6 ns a
    sample here, scipy's generic window setup twice that."""
    half = 0.5 - 0.5 * np.cos((2.0 * np.pi / n) * np.arange(n // 2 + 1))
    return np.concatenate([half, half[1 : (n + 1) // 2][::-1]])


@dataclass(frozen=True)
class _Whittle:
    """The Whittle terms of one axis: band design (L, SPECTRUM_DEGREE), its transpose squared
    (for the Fisher columns' norms), √count, band counts, powers (L,) and the noise level
    (a scalar, or per band (L,): the two-channel N_eff)."""

    design: np.ndarray
    design_sq_t: np.ndarray
    root_count: np.ndarray
    count: np.ndarray
    power: np.ndarray
    noise: float | np.ndarray

    def value(self, b: np.ndarray):
        """−log Whittle likelihood at coefficients b (∞ where q ≤ 0), with q, S = 1/q and
        T = S + σ² (L,) for the next scoring step (None where ∞)."""
        q = self.design @ b
        if q.min() <= 0.0:
            return np.inf, None
        s = 1.0 / q
        tot = s + self.noise
        return float(self.count @ (np.log(tot) + self.power / tot)), (q, s, tot)

    def values(self, q: np.ndarray, factors: np.ndarray) -> np.ndarray:
        """−log L (C,) at c·q for each c of `factors` (C,) and q (L,) (all > 0), in place in
        one (C, L) array."""
        tot = factors[:, None] * q
        np.reciprocal(tot, out=tot)
        tot += self.noise
        log_tot = np.log(tot)
        np.divide(self.power, tot, out=tot)
        tot += log_tot
        return tot @ self.count

    def system(self, q: np.ndarray, s: np.ndarray, tot: np.ndarray):
        """The scoring step's least-squares system at q, S, T (L,): the weighted design with
        columns of unit norm (L, SPECTRUM_DEGREE), the weighted target (L,) and the column
        norms (SPECTRUM_DEGREE,). Per term the Fisher weight of q_k is w_k S_k⁴ / T_k² and its
        scoring target q_k + (T_k − P_k) / S_k²; the columns are scaled to unit norm under
        the weights (their scales span tens of decades; the norms from V² and the squared
        weights, one matrix-vector product)."""
        s2 = s * s
        root_w = self.root_count * s2 / tot
        target = q + (tot - self.power) / s2
        scale = np.sqrt(self.design_sq_t @ (root_w * root_w))
        scale[scale == 0.0] = 1.0
        return self.design * (root_w[:, None] * (1.0 / scale)), target * root_w, scale


def fit_rate_spectrum(
    x: np.ndarray, dt: float, sigma: float, channel: AttitudeChannel | None = None
) -> np.ndarray:
    """Whittle fit of the spectrum 1/q of rates `x` sampled every `dt` with white noise of σ
    `sigma` (per sample, the same units), per column.

    With an attitude `channel` (x of shape (N, 3)), the fit is on the two-channel
    observation x + W_a·(a − x) (`_two_channel`; W_a applied to the tapered spectra) with
    its noise N_eff(f) as the floor: the motion spectrum is resolved down to N_eff where the
    attitude source lowers the noise below σ².

    Parameters
    ----------
    x : ndarray (N,) or (N, k)
        One axis, or k axes fitted each on its own (one FFT and one band layout for all).

    Returns
    -------
    ndarray (SPECTRUM_DEGREE,) or (k, SPECTRUM_DEGREE)
        b_j ≥ 0 of q(x): the signal's periodogram level at frequency f is 1/q((f/f_ref)²) in
        per-sample units (the noise's is σ²).
    """
    cols = x.reshape(x.shape[0], -1)
    # Periodogram of the whole segment (its resolution, 1/duration, is what separates the
    # motion's bands; 20 s Welch segments cost 50 % of the yaw ω gain on city seed 0), Hann
    # taper: the low-frequency motion (10⁴ × the noise floor) must not leak into the bands
    # where the fit decides. |X|²/Σw²: per-sample units (white noise of variance σ² has
    # level σ²), scipy.signal.periodogram's density × fs/2 without its setup, which costs 7×
    # this one FFT at 10⁴–10⁵ samples. The columns are transposed first: the centring, the
    # taper and the FFT run along contiguous rows.
    n = cols.shape[0]
    taper = _hann(n)
    rows = np.array(cols.T, dtype=float, order="C")  # a copy (k, N), never a view of `x`
    rows -= rows.mean(axis=1)[:, None]
    rows *= taper
    spec = rfft(rows, axis=-1)[:, 1:]
    freq = rfftfreq(n, dt)[1:]
    floor = None
    if channel is not None:
        noise_a = channel.noise(freq)
        share = sigma**2 / (sigma**2 + noise_a)  # W_a and N_eff as `_two_channel`
        floor = noise_a * share
        spec += share * channel.spectrum
    power = (spec.real**2 + spec.imag**2) / float(taper @ taper)
    # Whittle likelihood of band means: every bin below `SPECTRUM_RESOLVED_FREQUENCY`, bands
    # of relative width `SPECTRUM_BAND_RATIO` above (noise-dominated; a band of L bins counts
    # L times): ~10³ terms whatever the rate and length.
    resolved = int(np.searchsorted(freq, SPECTRUM_RESOLVED_FREQUENCY))
    rest = np.floor(
        np.log(np.maximum(freq / freq[max(resolved - 1, 0)], 1.0)) / np.log(SPECTRUM_BAND_RATIO)
    ).astype(np.int64)
    band = np.where(np.arange(freq.size) < resolved, np.arange(freq.size), resolved + rest)
    count = np.bincount(band).astype(float)
    keep = count > 0
    count = count[keep]
    design = _design(np.bincount(band, freq)[keep] / count)
    design_sq_t = np.ascontiguousarray((design * design).T)
    root_count = np.sqrt(count)
    noise = sigma**2
    out = np.empty((cols.shape[1], SPECTRUM_DEGREE))
    for k in range(cols.shape[1]):
        p = np.bincount(band, power[k])[keep] / count
        if floor is not None:  # the two-channel noise N_eff, band means (L,)
            noise = np.bincount(band, floor[k])[keep] / count
        terms = _Whittle(design, design_sq_t, root_count, count, p, noise)
        level = 1.0 / max(float(np.mean(p[: max(1, p.size // 100)])), float(np.mean(noise)))
        best_value, best = np.inf, None
        for dec in _START_DECADES:
            start = np.r_[level, np.full(SPECTRUM_DEGREE - 1, level * 10.0**dec)]
            b, value = _fisher_scoring(start, terms)
            if value < best_value:
                best_value, best = value, b
        if best is None:
            raise ValueError(f"the rate spectrum fit found no finite likelihood ({n} samples)")
        out[k] = best
    return out[0] if x.ndim == 1 else out


def _best_scale(b, terms: _Whittle):
    """b·c for the c on a grid of `_SCALE_GRID` (decades) that minimises −log L, its value and
    its cache (`_Whittle.value`): the level of a start (or of a stalled fit) matched to the
    data before scoring refines the shape. All the grid's q = c·(V·b) in one product (equal to
    V·(b·c) to rounding), the chosen one's value evaluated as b·c (as the scoring does)."""
    q = terms.design @ b
    if q.min() > 0.0:
        i = int(np.argmin(terms.values(q, _SCALE_GRID)))
    else:  # q ≤ 0 somewhere for every c > 0: ∞ on the whole grid, the first is kept
        i = 0
    scaled = b * _SCALE_GRID[i]
    return scaled, *terms.value(scaled)


def _fisher_scoring(b, terms: _Whittle):
    """Minimise −log L (`_Whittle.value`) over b ≥ 0: Fisher scoring in q = V·b, each step a
    non-negative least-squares problem (`_Whittle.system`, solved by `scipy.optimize.nnls`,
    Lawson–Hanson: the active set is exact, so coefficients can leave and return to 0),
    halved until −log L decreases. q, S and T of the accepted b come from its evaluation.
    Returns b and the value."""
    b, value, cache = _best_scale(b, terms)
    for _ in range(FISHER_MAX_ITERATIONS):
        if cache is None:  # ∞ at the start: no step to linearise about
            break
        a, y, scale = terms.system(*cache)
        try:
            u, _ = nnls(a, y, maxiter=50 * SPECTRUM_DEGREE)
        except RuntimeError:  # Lawson–Hanson did not terminate: keep what we have
            break
        proposal = u / scale
        if not proposal.any():  # far from the data (the linearisation says "no q"): rescale
            scaled, s_value, s_cache = _best_scale(b, terms)
            if s_value >= value - FISHER_TOLERANCE:
                break
            b, value, cache = scaled, s_value, s_cache
            continue
        for _ in range(FISHER_HALVINGS):
            t_value, t_cache = terms.value(proposal)
            if t_value < value:
                break
            proposal = 0.5 * (proposal + b)
        else:
            break
        converged = value - t_value <= FISHER_TOLERANCE
        b, value, cache = proposal, t_value, t_cache
        if converged:
            break
    return b, value


def wiener_rates(
    x: np.ndarray,
    dt: float,
    sigma: float,
    coefficients: np.ndarray,
    attitude: tuple[np.ndarray, AttitudeChannel, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Wiener smoother of rates `x` (N,) with the fitted spectrum: ω (N,), α (N,) and their
    stationary posterior σ, by one FFT of the mirror-extended samples. The reference
    implementation (the tests' oracle for `wiener_kernels` + `filter_rates`, which need
    memory of a few kernel lengths instead of 3N).

    `attitude`: (a, channel, axis), the attitude source's rate a (N,) of this axis on the
    same samples and its `AttitudeChannel`: the two-channel smoother (`_two_channel`),
    H_eff·(x + W_a·(a − x)) with the noise N_eff in the σ's.
    """
    n = x.size
    ext = np.concatenate([x[::-1], x, x[::-1]])  # mirror: no jump where the FFT wraps
    m = ext.size
    spec = np.fft.rfft(ext)
    freq = np.fft.rfftfreq(m, dt)
    if attitude is None:
        gain = _gain(freq, sigma, coefficients)
        noise = sigma  # `_stationary_sigma` squares a scalar σ
    else:
        a, channel, axis = attitude
        gain, share, noise = _two_channel(freq, sigma, coefficients, channel.noise(freq)[axis])
        d = a - x
        spec = spec + np.fft.rfft(np.concatenate([d[::-1], d, d[::-1]])) * share
    omega = np.fft.irfft(spec * gain, m)[n : 2 * n]
    alpha = np.fft.irfft(spec * gain * 2j * np.pi * freq, m)[n : 2 * n]
    return omega, alpha, *_stationary_sigma(freq, gain, m, noise)


def _gain(freq: np.ndarray, sigma: float, coefficients: np.ndarray) -> np.ndarray:
    """H (F,) at `freq` (F,) of `coefficients` (SPECTRUM_DEGREE,), or (k, F) of k rows."""
    for c in coefficients.reshape(-1, SPECTRUM_DEGREE):
        if np.any(c < 0.0) or not np.any(c > 0.0):
            raise ValueError(f"Expected `coefficients` ≥ 0, not all 0, got {c}")
    # H = S / (S + σ²) with S = 1/q: 1 at f = 0, where q = 0
    return 1.0 / (1.0 + sigma**2 * (coefficients @ _design(freq).T))


def _two_channel(freq: np.ndarray, sigma: float, coefficients: np.ndarray, noise_a: np.ndarray):
    """The two-channel Wiener smoother at `freq` (F,), for `coefficients` (SPECTRUM_DEGREE,)
    or (k, SPECTRUM_DEGREE) and the attitude channel's error spectrum `noise_a` (F,) or
    (k, F) (per-sample units, independent of the gyro's white σ² = N_g): the best linear
    combination per frequency of the two observations of ω is x + W_a·(a − x) with
    W_a = N_g / (N_g + N_a), its noise N_eff = N_g N_a / (N_g + N_a), and the gain
    H_eff = S / (S + N_eff). Returns H_eff, W_a and N_eff (each as `noise_a`)."""
    var = sigma**2
    share = var / (var + noise_a)
    noise = noise_a * share
    return _gain_noise(freq, noise, coefficients), share, noise


def _gain_noise(freq: np.ndarray, noise: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
    """H = S / (S + N) (F,) or (k, F) for a noise spectrum `noise` (F,) or (k, F)."""
    for c in coefficients.reshape(-1, SPECTRUM_DEGREE):
        if np.any(c < 0.0) or not np.any(c > 0.0):
            raise ValueError(f"Expected `coefficients` ≥ 0, not all 0, got {c}")
    return 1.0 / (1.0 + noise * (coefficients @ _design(freq).T))


def _stationary_sigma(freq: np.ndarray, gain: np.ndarray, m: int, sigma: float):
    """Posterior σ of ω and α: N·H per frequency averaged over the two-sided grid of `m`
    points (rfft bins other than 0 and Nyquist stand for two). `sigma`: the gyro's σ (the
    noise N = σ²), or an array (F,) of the noise variance N(f) itself (two channels)."""
    weight = np.full(freq.size, 2.0)
    weight[0] = 1.0
    if m % 2 == 0:
        weight[-1] = 1.0
    var = sigma**2 if np.ndim(sigma) == 0 else sigma
    post = var * gain * weight / m
    return float(np.sqrt(np.sum(post))), float(np.sqrt(np.sum(post * (2.0 * np.pi * freq) ** 2)))


def wiener_kernels(
    dt: float, sigma: float, coefficients: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Impulse responses of the Wiener smoother for ω and α (each (2K + 1,), lag −K … K
    samples) and the stationary posterior σ of ω and α."""
    return _wiener_kernels(dt, sigma, coefficients[None, :])[0]


def _kernel_grid(dt: float) -> tuple[int, np.ndarray]:
    m = next_fast_len(2 * round(KERNEL_MAX_HALF / dt))
    return m, np.fft.rfftfreq(m, dt)


def _wiener_kernels(
    dt: float, sigma: float, coefficients: np.ndarray, channel: AttitudeChannel | None = None
) -> list[tuple]:
    """`wiener_kernels` for each row of `coefficients` (k, SPECTRUM_DEGREE): one frequency
    grid and design, one inverse FFT of all 2k responses. With an attitude `channel` (k
    axes), the two-channel smoother (`_two_channel`): per axis also the kernels of ω and α
    applied to the difference a − x (the gain H_eff·W_a), and the σ's under N_eff."""
    m, freq = _kernel_grid(dt)
    if channel is None:
        gain = _gain(freq, sigma, coefficients)  # (k, m // 2 + 1)
        noise = [sigma] * coefficients.shape[0]
        gains = gain
    else:
        gain, share, noise = _two_channel(freq, sigma, coefficients, channel.noise(freq))
        gains = np.concatenate([gain, gain * share])
    cuts, h = _cut_kernels(gains, freq, m)
    rows = coefficients.shape[0]
    out = []
    for i in range(rows):
        kernels = [h[0][i, cuts[0][i]], h[1][i, cuts[1][i]]]
        if channel is not None:
            kernels += [h[0][rows + i, cuts[0][rows + i]], h[1][rows + i, cuts[1][rows + i]]]
        out.append((*kernels[:2], *_stationary_sigma(freq, gain[i], m, noise[i]), *kernels[2:]))
    return out


def _cut_kernels(gains: np.ndarray, freq: np.ndarray, m: int):
    """Impulse responses of ω and α for each gain row (r, F) on the grid of `m` points,
    with the lags kept per row (pairs of ω's and α's: one K for both, the smallest with the
    tails beyond ±K holding < `KERNEL_TAIL` of each kernel's absolute sum)."""
    r = gains.shape[0]
    h = np.fft.irfft(np.concatenate([gains, gains * (2j * np.pi * freq)]), m)  # ω's, then α's
    mag = np.abs(h)
    by_lag = mag[:, : m // 2 + 1].copy()  # |h| at lag j and −j, summed
    by_lag[:, 1 : (m + 1) // 2] += mag[:, ::-1][:, : (m + 1) // 2 - 1]
    beyond = np.cumsum(by_lag[:, ::-1], axis=1)[:, ::-1] - by_lag  # Σ over |lag| > j
    cut = np.argmax(beyond < KERNEL_TAIL * mag.sum(axis=1)[:, None], axis=1)
    idx = []
    for i in range(r):
        k = min(max(int(cut[i]), int(cut[r + i]), 1), m // 2 - 1)
        idx.append(np.r_[m - k : m, 0 : k + 1])
    return (idx, idx), (h[:r], h[r:])


def filter_rates(x: np.ndarray, h_w: np.ndarray, h_a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ω and α (N,) of rates `x` (N,) through the kernels of `wiener_kernels`: overlap-save
    convolution of the mirror-extended samples, in FFT blocks of at most ~`FILTER_BLOCK`
    samples (memory of a few blocks, not N), each block's spectrum shared by both kernels.
    The convolution is exact (`scipy.signal.oaconvolve` of the extension, "valid", to
    rounding).

    ω's kernel is even in the lag (its spectrum H is real) and α's odd (2πif·H, imaginary):
    centred at lag 0, one FFT of their sum yields both spectra, its real and imaginary
    parts."""
    k = h_w.size // 2
    n = x.size
    ext = np.pad(x, k, mode="symmetric")
    size = next_fast_len(min(ext.size, max(FILTER_BLOCK, 4 * h_w.size)), real=True)
    hop = size - 2 * k  # outputs per block: the first and last k circular outputs wrap
    centred = np.zeros(size)
    centred[: k + 1] = h_w[k:] + h_a[k:]  # lags 0 … k
    centred[size - k :] = h_w[:k] + h_a[:k]  # lags −k … −1
    both = rfft(centred)
    kernels = np.stack([both.real, 1j * both.imag])
    out = np.empty((2, n))
    for start in range(0, n, hop):
        stop = min(start + hop, n)
        # the last block is zero-padded to `size` by rfft: its outputs read ext only
        y = irfft(rfft(ext[start : start + size], size) * kernels, size, axis=-1)
        out[:, start:stop] = y[:, k : k + stop - start]
    return out[0], out[1]


def _band_means(
    power: np.ndarray, m: int, df: float, length: float
) -> tuple[np.ndarray, np.ndarray]:
    """Running band means of `power` (..., F) along its last axis (F = m // 2 + 1 rfft bins
    of spacing `df`, the periodogram of a Hann taper of `length` ≤ m samples zero-padded to
    m; or of m samples of which only `length` are independent): at each bin the mean over
    the bins within ±width/2 of it, width
    max(`LOCAL_BAND_RATIO` f, `LOCAL_BAND_BINS` df); and the detection level (F,): the factor
    on the noise level that such a mean of noise alone exceeds with probability
    `LOCAL_FALSE_ALARM` / (the number of disjoint bands), so that over all bands of a
    piece (and axis) noise alone passes with probability ≲ `LOCAL_FALSE_ALARM`
    (Bonferroni). A band mean of noise is taken as Gamma-distributed with mean 1 and
    K_eff = K·(length / m) / `_HANN_BAND_VARIANCE` degrees of freedom (shape) for K bins:
    the variance of the mean of K Hann periodogram bins, whose padding to m oversamples by
    m / length."""
    lo, hi, count = _band_layout(power.shape[-1], df)
    c = np.zeros((*power.shape[:-1], power.shape[-1] + 1))
    np.cumsum(power, axis=-1, out=c[..., 1:])
    return (c[..., hi] - c[..., lo]) / count, _band_level(power.shape[-1], df, m, length)


# The band layout and the detection level depend on the grid alone, and the level's inverse
# incomplete gamma function per bin was 55 % of `local_wiener`'s time (a 30 s segment, one
# call per batch of pieces): both are computed once per grid (read-only arrays).
@functools.lru_cache(maxsize=16)
def _band_layout(n_bins: int, df: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per rfft bin the first and one-past-last bin of its band, and the band's bin count."""
    f = np.arange(n_bins) * df
    half = 0.5 * np.maximum(LOCAL_BAND_RATIO * f, LOCAL_BAND_BINS * df)
    lo = np.searchsorted(f, f - half * (1.0 + 1e-9), side="left")
    hi = np.searchsorted(f, f + half * (1.0 + 1e-9), side="right")
    count = (hi - lo).astype(float)
    for a in (lo, hi, count):
        a.flags.writeable = False
    return lo, hi, count


@functools.lru_cache(maxsize=64)
def _band_level(n_bins: int, df: float, m: int, length: float) -> np.ndarray:
    """The detection level per bin of `_band_means` (read-only)."""
    count = _band_layout(n_bins, df)[2]
    shape = count * (length / m) / _HANN_BAND_VARIANCE
    bands = float(np.sum(1.0 / count))
    level = gammaincinv(shape, 1.0 - LOCAL_FALSE_ALARM / bands) / shape
    level.flags.writeable = False
    return level


def local_wiener(
    x: np.ndarray,
    step: float,
    sigma: float,
    channel: AttitudeChannel | None = None,
    compiled: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Locally stationary Wiener smoother of rates `x` (N, 3) sampled every `step` with white
    noise σ `sigma` (per sample), optionally with an attitude `channel` (`_two_channel`).

    The rates are cut into pieces by cos² windows of length `LOCAL_WINDOW` at half overlap
    (a partition of unity); each piece is filtered with the Wiener gain H_j = S_j/(S_j + N)
    of its own signal spectrum S_j and the pieces' outputs are added (overlap-add): a steady
    spectrum gives the stationary smoother, a spectrum that changes (a burst of turning, a
    stretch of rough road) is followed with a resolution of a piece. S_j is nonparametric:
    the running band mean (`_band_means`) of the Hann periodogram over 2 × `LOCAL_WINDOW`
    around the piece, less the noise N, where it exceeds the level that noise alone reaches
    in some band with probability `LOCAL_FALSE_ALARM` (0 elsewhere): an empirical Bayes
    estimate per band that follows lines and steep fall-offs the rational family of
    `fit_rate_spectrum` cannot (the suites' road noise is a few sinusoids at 1–4 Hz with
    nothing above: most of the gain over the stationary fit is this, not the locality, see
    docs/notes/ns.md).

    Each piece's filter is a gain's impulse response cut to |τ| < ½ `LOCAL_WINDOW` by a cos²
    lag window (the gain smoothed over ±2/`LOCAL_WINDOW` Hz; H = 1 below that, where a piece
    resolves nothing, as the rational family's S → ∞ at f → 0), ω's rescaled to sum 1: a
    steady rate, and a ramp (the kernel is even), pass exactly. The blended ω is
    Σ_j w_j (k_j ∗ y) and α its exact derivative Σ_j (w_j (k_j' ∗ y) + w_j' (k_j ∗ y)),
    k_j' = (λh)' = λ'h + λh'. Applied by one FFT of a block of 4 half-windows per piece
    (the piece's support is the middle half, the kernel reaches a quarter beyond): the
    circular convolution there is the linear one (tests/test_rates_local.py: an oracle
    convolving each window's kernel with the whole signal). The ends are extended by the
    mirror image, as in `wiener_rates`; a block that holds part of the mirror counts only
    the taper's share on the segment's own samples as independent in its detection level.

    With a `channel`, each piece takes the channel's error spectrum as the larger of the
    segment's N_a and the piece's own band means of a − x less σ² (a − x holds no motion):
    an AHRS's error grows in turns (its tilt error couples into its rates), which the
    segment's average hides. Only ever larger: the piece's estimate scatters (a few bins at
    the lowest frequencies), and a scale of N_a fitted per piece instead (a ratio of a − x's
    power to N_a where N_a < σ²) came out between −0.6 and 2 on one drive and lowered ω's 1σ
    coverage in turns to 0.43. With the segment's N_a alone the yaw coverage in turns was
    0.54 on city:drifting_mild (tests/test_smoother_track_level.py's calibration, seeds
    0–11), with the larger of the two 0.61; ω's error changed by < 1 % (held-out drives).

    Parameters
    ----------
    x : ndarray (N, 3)
        Rates (rad/s), N ≥ 2.
    step : float
        Their spacing (s).
    sigma : float
        White noise σ per sample (rad/s).
    channel : AttitudeChannel or None
        A second observation of ω on the same samples.
    compiled : bool
        True (default): the numba kernels between the FFTs (`_rates_kernels`); False: the
        numpy path, the kernels' oracle (equal to rounding, tests/test_rates_local.py).

    Returns
    -------
    omega, alpha : ndarray (N, 3)
        Smoothed ω (rad/s) and α (rad/s²).
    var_omega, var_alpha : ndarray (N, 3)
        Posterior variance per sample: each piece's stationary N·H (and N·H·(2πf)²)
        averaged over frequency, blended by the pieces' weights.
    """
    if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 2:
        raise ValueError(f"Expected `x` of shape (N ≥ 2, 3), got {x.shape}")
    if not step > 0.0:
        raise ValueError(f"Expected `step` > 0, got {step}")
    if not sigma > 0.0:
        raise ValueError(f"Expected `sigma` > 0, got {sigma}")
    hop = max(1, round(0.5 * LOCAL_WINDOW / step))
    if compiled:
        return _local_wiener_compiled(x, step, sigma, channel, hop)
    n = x.shape[0]
    m = 4 * hop
    n_win = -(-(n - 1) // hop) + 1  # centres 0, hop, …, the last at or after n − 1
    pad_l = 2 * hop
    freq = rfftfreq(m, step)
    var = sigma**2
    if channel is None:
        noise = np.full((3, freq.size), var)
        share = None
        d_ext = None
    else:
        noise_a = channel.noise(freq)
        share = var / (var + noise_a)
        noise = noise_a * share
        d_ext = channel.rates - x

    taper = _hann(m)
    norm = float(taper @ taper)
    # the detection level per bin (`_band_means`); near the ends a block holds the mirror
    # image, which repeats the segment's own samples (their noise too): its band means have
    # the degrees of freedom of the share of the taper's energy on the segment's samples
    level = _band_level(freq.size, freq[1], m, m)
    energy = np.r_[0.0, np.cumsum(taper * taper)]  # block j holds samples j·hop − 2 hop + k
    start = np.arange(n_win) * hop - 2 * hop
    own = (energy[np.clip(n - start, 0, m)] - energy[np.clip(-start, 0, m)]) / norm
    levels = {o: _band_level(freq.size, freq[1], m, o * m) for o in np.unique(own[own < 1.0])}
    # the piece's weight on the block's middle half (its outer quarters are 0) and its
    # derivative (1/s): w = sin²(π(k − hop)/(2 hop)), w' = π/(2 hop step)·sin(π(k − hop)/hop)
    k = np.arange(2 * hop)
    piece = np.sin(np.pi * k / (2 * hop)) ** 2
    d_piece = np.pi / (2 * hop * step) * np.sin(np.pi * k / hop)
    # the lag window on the m grid's circular lags τ (samples): cos²(πτ/(2 hop)) over
    # |τ| < hop, 0 beyond, and its derivative in τ (1/s)
    lag = np.arange(m)
    lag = np.where(lag < m - lag, lag, lag - m)
    inside = np.abs(lag) < hop
    lag_window = np.where(inside, np.cos(0.5 * np.pi * lag / hop) ** 2, 0.0)
    d_lag_window = np.where(inside, -np.pi / (2 * hop * step) * np.sin(np.pi * lag / hop), 0.0)
    passed = freq <= 1.0 / (hop * step)  # the lag window's main lobe: H = 1 there
    two_pi_if = 2j * np.pi * freq
    weight = np.full(freq.size, 2.0)  # two-sided sum of the rfft bins (`_stationary_sigma`)
    weight[0] = 1.0
    if m % 2 == 0:
        weight[-1] = 1.0
    weight /= m
    out = np.zeros((2, (n_win + 3) * hop, 3))
    var_w = np.empty((n_win, 3))
    var_a = np.empty((n_win, 3))
    for j0 in range(0, n_win, LOCAL_BATCH):
        j1 = min(j0 + LOCAL_BATCH, n_win)
        b = j1 - j0
        span = slice(j0 * hop, (j1 + 3) * hop)
        bx = _blocks(x, span, pad_l, m, hop)
        est = rfft(bx * taper, axis=-1)  # (B, 3, F)
        if d_ext is not None:
            bd = _blocks(d_ext, span, pad_l, m, hop)
            d_spec = rfft(bd * taper, axis=-1)
            # the channel's error where the piece shows more of it than the segment's
            # average N_a (in turns, the AHRS's tilt error couples into its rates): the band
            # means of a − x's periodogram (signal-free) less the gyro's σ², never below N_a
            p_d = (d_spec.real**2 + d_spec.imag**2) / norm
            noise_aj = np.maximum(noise_a, _band_means(p_d, m, freq[1], m)[0] - var)
            share = var / (var + noise_aj)
            noise = noise_aj * share
            est += share * d_spec
        power = (est.real**2 + est.imag**2) / norm
        mean = _band_means(power, m, freq[1], m)[0]
        floor = np.stack([levels.get(o, level) for o in own[j0:j1]])[:, None, :] * noise
        signal = np.where(mean > floor, mean - noise, 0.0)
        gain = signal / (signal + noise)
        gain[..., passed] = 1.0
        # posterior variance N·H (the signal of bands below the detection level is not
        # counted: adding its unbiased estimate, the band mean less the noise, raised the
        # 1σ coverage of ω to 0.80–0.97 on the held-out drives, from 0.64–0.74)
        post = noise * gain * weight
        var_w[j0:j1] = post.sum(axis=-1)
        var_a[j0:j1] = (post * (2.0 * np.pi * freq) ** 2).sum(axis=-1)
        # the gains' impulse responses h cut to |τ| < hop by the lag window (the gain
        # smoothed over the window's main lobe, ±1/(hop step)): on the block's middle half
        # the circular convolution is then the linear one. α's kernel is the derivative of
        # ω's, (λh)' = λ'h + λh' (h' = the gain × 2πif's response). ω's kernel is rescaled
        # to sum 1: a steady rate and (the kernel is even) a ramp pass exactly.
        rows = np.stack([gain] if d_ext is None else [gain, gain * share])
        h = irfft(np.stack([rows, rows * two_pi_if]), m, axis=-1)
        k_w = h[0] * lag_window
        k_a = h[0] * d_lag_window + h[1] * lag_window
        scale = 1.0 / k_w[0].sum(axis=-1, keepdims=True)
        k_w[0] *= scale
        k_a[0] *= scale
        filt = rfft(np.stack([k_w, k_a]), axis=-1)  # (2, rows, B, 3, F)
        spec = rfft(bx, axis=-1)
        syn = spec * filt[:, 0]
        if d_ext is not None:
            syn += rfft(bd, axis=-1) * filt[:, 1]
        w_a = irfft(syn, m, axis=-1)[..., hop : 3 * hop]
        # ω = Σ w_j ω_j, α = Σ (w_j α_j + w_j' ω_j): the derivative of ω exactly
        om = w_a[0] * piece
        al = w_a[1] * piece + w_a[0] * d_piece
        both = np.stack([om, al]).reshape(2, b, 3, 2, hop)
        acc = np.zeros((2, b + 3, 3, hop))
        acc[:, 1 : b + 1] += both[:, :, :, 0]  # block j's middle half: hops j + 1, j + 2
        acc[:, 2 : b + 2] += both[:, :, :, 1]
        out[:, span] += acc.transpose(0, 1, 3, 2).reshape(2, (b + 3) * hop, 3)
        # a batch's arrays go before the next batch's are made (rebinding frees the old
        # ones only after the new exist): the peak is one batch's, whatever the length
        del est, power, mean, signal, gain, post, rows, h, k_w, k_a, filt, spec, syn, w_a
        del om, al, both, acc, floor
        if d_ext is not None:  # (`share` and `noise` stay: without a channel they are fixed)
            del d_spec, p_d, noise_aj
    del d_ext
    # the pieces' weights at the samples (window j's cos² centred on sample j·hop)
    pos = np.arange(n)
    j = pos // hop
    u = (pos - j * hop) / hop  # in [0, 1): weight cos²(πu/2) for window j, sin² for j + 1
    c2 = np.cos(0.5 * np.pi * u)[:, None] ** 2
    j_next = np.minimum(j + 1, n_win - 1)
    blended = []
    for v in (var_w, var_a):  # c2·v[j] + (1 − c2)·v[j + 1], one (N, 3) temporary at a time
        mix = np.subtract(v[j], v[j_next])
        mix *= c2
        mix += v[j_next]
        blended.append(mix)
    omega = out[0, pad_l : pad_l + n].copy()
    alpha = out[1, pad_l : pad_l + n].copy()
    return omega, alpha, blended[0], blended[1]


@dataclass(frozen=True)
class _LocalGrid:
    """The arrays of `local_wiener` that depend on its grid alone (hop, step), read-only:
    the rfft frequencies (F,), the Hann taper (m,) and Σ w², the taper's energy before each
    sample (m + 1,), the piece's window and its derivative on the block's middle half
    (2 hop,), the lag window and its derivative at lags 0 … hop − 1, the bins where H = 1,
    the variance sums' two-sided weights / m and (2πf)², 2πf, the band layout, the blend
    weights of the variances at the samples (hop,)."""

    freq: np.ndarray
    taper: np.ndarray
    norm: float
    energy: np.ndarray
    piece: np.ndarray
    d_piece: np.ndarray
    lag_window: np.ndarray
    d_lag_window: np.ndarray
    passed: np.ndarray
    weight: np.ndarray
    w2: np.ndarray
    two_pi_f: np.ndarray
    layout: tuple[np.ndarray, np.ndarray, np.ndarray]
    blend: np.ndarray


@functools.lru_cache(maxsize=8)
def _local_grid(hop: int, step: float) -> _LocalGrid:
    """`_LocalGrid` of `hop` and `step` (computed as the numpy path of `local_wiener` does)."""
    m = 4 * hop
    freq = rfftfreq(m, step)
    taper = _hann(m)
    k = np.arange(2 * hop)
    lag = np.arange(hop)
    weight = np.full(freq.size, 2.0)
    weight[0] = 1.0
    if m % 2 == 0:
        weight[-1] = 1.0
    weight /= m
    grid = _LocalGrid(
        freq=freq,
        taper=taper,
        norm=float(taper @ taper),
        energy=np.r_[0.0, np.cumsum(taper * taper)],
        piece=np.sin(np.pi * k / (2 * hop)) ** 2,
        d_piece=np.pi / (2 * hop * step) * np.sin(np.pi * k / hop),
        lag_window=np.cos(0.5 * np.pi * lag / hop) ** 2,
        d_lag_window=-np.pi / (2 * hop * step) * np.sin(np.pi * lag / hop),
        passed=freq <= 1.0 / (hop * step),
        weight=weight,
        w2=(2.0 * np.pi * freq) ** 2,
        two_pi_f=2.0 * np.pi * freq,
        layout=_band_layout(freq.size, freq[1]),
        # the weight cos²(πu/2) of window j at the samples j·hop + i, u = i / hop (i < hop)
        blend=np.cos(0.5 * np.pi * (np.arange(hop) / hop)) ** 2,
    )
    for a in (grid.freq, grid.taper, grid.energy, grid.piece, grid.d_piece, grid.lag_window,
              grid.d_lag_window, grid.passed, grid.weight, grid.w2, grid.two_pi_f,
              grid.blend):  # fmt: skip
        a.flags.writeable = False
    return grid


#: The kernels' dummy arrays without an attitude channel (never read).
_NO_SPECTRUM = np.zeros((0, 3, 0), dtype=complex)
_NO_NOISE = np.zeros((3, 0))


def _local_wiener_compiled(
    x: np.ndarray, step: float, sigma: float, channel: AttitudeChannel | None, hop: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`local_wiener` with the numba kernels of `_rates_kernels` between the FFTs (the same
    batches, the same results to rounding): per batch one rfft of the blocks (of a − x's
    too with a channel), whose tapered spectra come from the taps, one inverse FFT of the
    gains (ω's and α's impulse responses as its even and odd parts), one rfft of the cut
    kernels (ω's and α's spectra as its real and imaginary parts) and one inverse FFT of
    ω's and α's products."""
    n = x.shape[0]
    m = 4 * hop
    n_win = -(-(n - 1) // hop) + 1
    pad_l = 2 * hop
    grid = _local_grid(hop, step)
    freq = grid.freq
    var = sigma**2
    with_channel = channel is not None
    if with_channel:
        noise = _NO_NOISE
        noise_a = np.ascontiguousarray(channel.noise(freq))
        d_ext = channel.rates - x
    else:
        noise = np.full((3, freq.size), var)
        noise_a = _NO_NOISE
        d_ext = None
    # the detection level per block (`local_wiener`'s numpy path: the share of the taper's
    # energy on the segment's own samples)
    level = _band_level(freq.size, freq[1], m, m)
    start = np.arange(n_win) * hop - 2 * hop
    energy = grid.energy
    own = (energy[np.clip(n - start, 0, m)] - energy[np.clip(-start, 0, m)]) / grid.norm
    levels = {o: _band_level(freq.size, freq[1], m, o * m) for o in np.unique(own[own < 1.0])}
    lo, hi, count = grid.layout
    omega = np.zeros((n, 3))
    alpha = np.zeros((n, 3))
    var_w = np.empty((n_win, 3))
    var_a = np.empty((n_win, 3))
    # one batch's buffers, reused by every batch and every step of a batch (each FFT writes,
    # by `np.fft`'s ``out``, into the buffer whose contents the step before consumed): on
    # the bench's 30 s fit the numpy path's fresh arrays cost ~350 page faults a call (0.3
    # ms), these none; a 600 s segment's tracemalloc peak is 16.3 MB (numpy path 24.5 MB),
    # 11.5 MB of it the four (N, 3) results
    size = min(n_win, LOCAL_BATCH) * 3
    f = freq.size
    real = np.empty(2 * size * m)  # blocks (of a − x: second half) → kernels → ω, α blocks
    cplx = np.empty(2 * size * f, dtype=complex)  # gains → kernels' spectra → products
    spec_buf = np.empty(size * f, dtype=complex)
    d_buf = np.empty(size * f, dtype=complex) if with_channel else None
    rows = 2 if with_channel else 1
    for j0 in range(0, n_win, LOCAL_BATCH):
        j1 = min(j0 + LOCAL_BATCH, n_win)
        b = j1 - j0
        blocks = real[: 2 * b * 3 * m].reshape(2, b, 3, m)
        both = cplx[: 2 * b * 3 * f].reshape(2, b, 3, f)
        spec = spec_buf[: b * 3 * f].reshape(b, 3, f)
        _rk.mirrored_blocks(x, j0 * hop, pad_l, hop, blocks[0])
        np.fft.rfft(blocks[0], axis=-1, out=spec)
        d_spec = _NO_SPECTRUM
        if d_ext is not None:
            d_spec = d_buf[: b * 3 * f].reshape(b, 3, f)
            _rk.mirrored_blocks(d_ext, j0 * hop, pad_l, hop, blocks[1])
            np.fft.rfft(blocks[1], axis=-1, out=d_spec)
        lv = np.stack([levels.get(o, level) for o in own[j0:j1]])
        _rk.band_gains(
            spec, d_spec, grid.norm, lo, hi, count, lv, noise, noise_a, var, grid.passed,
            grid.weight, grid.w2, grid.two_pi_f, with_channel, both[:rows], var_w[j0:j1],
            var_a[j0:j1],
        )  # fmt: skip
        np.fft.irfft(both[:rows], m, axis=-1, out=blocks[:rows])
        _rk.cut_kernels(blocks[:rows], grid.lag_window, grid.d_lag_window, hop)
        np.fft.rfft(blocks[:rows], axis=-1, out=both[:rows])
        _rk.synthesis(spec, d_spec, both, with_channel)
        np.fft.irfft(both, m, axis=-1, out=blocks)
        _rk.overlap_add(blocks, grid.piece, grid.d_piece, hop, j0, pad_l, omega, alpha)
    del d_ext, real, cplx, spec_buf, d_buf
    var_w = _rk.blend_variances(var_w, grid.blend, hop, n)
    return omega, alpha, var_w, _rk.blend_variances(var_a, grid.blend, hop, n)


def _block_means(times: np.ndarray, rates: np.ndarray, dt: float, sigma: float):
    """Means of consecutive groups of M = ⌊`REFINE_STEP` / dt⌋ samples (M = 1: the samples
    as they are): times (N // M,), rates (N // M, 3), their spacing M·dt and noise σ/√M.

    Faster gyros are averaged down to ~`REFINE_STEP`: the refined ω and α hold nothing above
    ~10 Hz (H < 1e-12 there on the drives), the mean of M white samples is white with σ²/M,
    and the mean's own low-pass, sinc(π f M dt), is 0.999 at 5 Hz for M dt = 5 ms. The last
    N mod M samples (< M dt at the segment's end, inside its `EDGE_BLEND`) are not averaged:
    the blocks' estimate covers them. Sums in sample order: the times' over the M strided
    slices, the rates' by `np.einsum` (a `mean` over the middle axis of (N // M, M, 3)
    costs 5× as much)."""
    m = max(1, int(np.floor(REFINE_STEP / dt + 1e-9)))
    if m == 1:
        return times, rates, dt, sigma
    n = (times.size // m) * m
    t = times[0:n:m].copy()
    for j in range(1, m):
        t += times[j:n:m]
    t /= m
    x = np.einsum("imk->ik", rates[:n].reshape(-1, m, 3))
    x /= m
    return t, x, m * dt, sigma / np.sqrt(m)


@dataclass(frozen=True)
class AttitudeChannel:
    """An attitude source's body rate as a second observation of ω on a segment's samples.

    Attributes
    ----------
    rates : ndarray (N, 3)
        a_k = log(R(e_k)ᵀ R(e_{k+1})) / (e_{k+1} − e_k) over the samples' intervals
        [e_k, e_{k+1}] (midpoints between sample times), R slerped between the source's
        samples (rad/s).
    knots : ndarray (B,)
        Frequencies (Hz) of the error spectrum's bands.
    excess : ndarray (3, B)
        Per axis, the band means of the periodogram of a − x less the gyro's white σ²: the
        source's error spectrum (per-sample units, the module's convention), estimated
        from data (a − x holds no motion, only the two independent errors).
    floor_level, phase : float
        The source's datasheet white σ² (rad²) and the mean of u(1 − u) of its slerp
        weights u: the floor of the error spectrum (`noise`).
    step : float
        The samples' spacing (s).
    """

    rates: np.ndarray
    knots: np.ndarray
    excess: np.ndarray
    floor_level: float
    phase: float
    step: float
    #: the Hann-tapered, centred a − x's rfft (3, N // 2), bins 1 …: `fit_rate_spectrum`
    #: combines it with the gyro's (the same taper) without a second FFT
    spectrum: np.ndarray = field(repr=False, default=None)  # type: ignore[assignment]

    def noise(self, freq: np.ndarray) -> np.ndarray:
        """The error spectrum N_a (3, F) at `freq` (F,): the band estimate interpolated in
        log f (held at the end bands' values beyond them), at least the white noise of the
        source's samples through the slerp and the difference quotient,
        σ²·(1 − 2 ū(1 − u)·(1 − cos ω))·(2 − 2 cos ω) / step², ω = 2π f step: the
        source cannot be better than its datasheet σ."""
        w = 2.0 * np.pi * freq * self.step
        floor = (
            self.floor_level
            * (1.0 - 2.0 * self.phase * (1.0 - np.cos(w)))
            * (2.0 - 2.0 * np.cos(w))
            / self.step**2
        )
        lf = np.log(np.maximum(freq, self.knots[0]))
        lk = np.log(self.knots)
        est = np.stack([np.interp(lf, lk, e) for e in self.excess])
        return np.maximum(est, floor)


def attitude_channel(
    times: np.ndarray,
    rates: np.ndarray,
    step: float,
    sigma: float,
    source: tuple[np.ndarray, np.ndarray, float],
) -> AttitudeChannel | None:
    """The `AttitudeChannel` of one attitude source on a uniform segment, or None where the
    source does not qualify: its samples must cover the segment's intervals without a gap
    and be spaced like the segment (each spacing within `MAX_SPACING_DEVIATION` of `step`:
    the white floor of `AttitudeChannel.noise` is that of a source at the segment's rate;
    a faster or slower source, or one with a dropout, leaves the gyro alone there), and its
    errors must be independent of the gyro's (a − x at least at the gyro's level above
    `SPECTRUM_RESOLVED_FREQUENCY`: an AHRS integrating this gyro fails that).

    Parameters
    ----------
    times : ndarray (N,)
        The segment's (uniform) sample times (s).
    rates : ndarray (N, 3)
        Its bias-corrected gyro rates (rad/s), white noise σ `sigma` per sample.
    step : float
        Their spacing (s).
    source : (ndarray (M,), ndarray (M, 4), float)
        The source's increasing sample times, its quaternions (scalar last) and its white σ.
    """
    ta, qa, sigma_a = source
    # the outer edges and the source's samples they span first: a source that does not
    # qualify (another rate, a dropout) is told apart before the (N + 1,) edges are made
    first = times[0] - 0.5 * step
    last = times[-1] + 0.5 * step
    if ta.size < 2 or first < ta[0] - step or last > ta[-1] + step:
        return None
    # the source may start or end up to a step inside the segment (the track begins at its
    # first orientation sample): the end intervals are shortened to its samples there
    # (inside `EDGE_BLEND`, where the blocks' estimate is blended in)
    first = min(max(first, ta[0]), ta[-1])
    last = min(max(last, ta[0]), ta[-1])
    i0 = max(int(np.searchsorted(ta, first, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(ta, last, side="left")) + 1, ta.size)
    sub = ta[i0:i1]
    tol = MAX_SPACING_DEVIATION * step
    if sub.size < 2 or abs(sub[1] - sub[0] - step) > tol:  # (its first spacing: at once)
        return None
    if np.any(np.abs(np.diff(sub) - step) > tol):
        return None
    edges = np.empty(times.size + 1)
    edges[1:-1] = 0.5 * (times[1:] + times[:-1])
    edges[0] = first
    edges[-1] = last
    np.clip(edges, ta[0], ta[-1], out=edges)
    if np.any(np.diff(edges) <= 0.0):
        return None
    j = np.clip(np.searchsorted(sub, edges, side="right") - 1, 0, sub.size - 2)
    h = sub[j + 1] - sub[j]
    u = (edges - sub[j]) / h
    q0 = qa[i0:i1][j]
    rel = qlog(qmul(qconj(q0), qa[i0:i1][j + 1]))
    q = qmul(q0, qexp(u[:, None] * rel))
    a = qlog(qmul(qconj(q[:-1]), q[1:])) / np.diff(edges)[:, None]
    # error spectrum of a − x: the periodogram of `fit_rate_spectrum` (Hann, per-sample
    # units), averaged in log-frequency bands of `ATTITUDE_BAND_RATIO`, less the gyro's σ²
    n = times.size
    taper = _hann(n)
    d = np.array((a - rates).T, order="C")
    d -= d.mean(axis=1)[:, None]
    d *= taper
    spec = rfft(d, axis=-1)[:, 1:]
    power = (spec.real**2 + spec.imag**2) / float(taper @ taper)
    freq = rfftfreq(n, step)[1:]
    # bands of relative width ATTITUDE_BAND_RATIO, but at least ATTITUDE_BAND_BINS bins wide
    # (every bin's own band index in the finer of the two layouts, the coarser kept)
    width = np.maximum(freq * (ATTITUDE_BAND_RATIO - 1.0), ATTITUDE_BAND_BINS * freq[0])
    band = np.cumsum(np.r_[0.0, np.diff(freq) / width[1:]]).astype(np.int64)
    # independence: a − x holds both errors, so its level is at least the gyro's σ² at
    # every frequency; an attitude that integrates this very gyro (an AHRS fed by it) has
    # a − x ≈ 0 there instead. Checked above SPECTRUM_RESOLVED_FREQUENCY, where the motion
    # is gone and thousands of bins average the level to a few %.
    high = freq > SPECTRUM_RESOLVED_FREQUENCY
    if not high.any() or np.mean(power[:, high]) < sigma**2:
        return None
    count = np.bincount(band).astype(float)
    keep = count > 0
    knots = np.bincount(band, freq)[keep] / count[keep]
    excess = np.stack([np.bincount(band, p)[keep] / count[keep] for p in power]) - sigma**2
    phase = float(np.mean(u * (1.0 - u)))
    return AttitudeChannel(a, knots, excess, sigma_a**2, phase, step, spec)


def refine_rates(
    times: np.ndarray,
    rates: np.ndarray,
    sigma: float,
    attitude: Sequence[tuple[np.ndarray, np.ndarray, float]] = (),
    local: bool = True,
) -> list[RateSegment]:
    """Refined ω and α on every uniformly sampled segment of a bias-corrected gyro.

    Parameters
    ----------
    times : ndarray (N,)
        Strictly increasing gyro times (s).
    rates : ndarray (N, 3)
        Bias-corrected body rates (rad/s).
    sigma : float
        The gyro's white noise σ per sample and axis (rad/s).
    attitude : sequence of (ndarray (M,), ndarray (M, 4), float)
        Attitude sources as second ω channels (`attitude_channel`): increasing times,
        quaternions (scalar last), white σ (rad), each independent of the gyro. On a
        segment the first that qualifies is used (pass them by increasing σ); none: the
        gyro alone.
    local : bool
        True (default): the locally stationary smoother with band spectra per piece
        (`local_wiener`); False: the stationary one with the spectrum fitted in the
        rational family (`fit_rate_spectrum`, `wiener_kernels`, `filter_rates`).

    Returns
    -------
    list of RateSegment
        Segments where the fit succeeded; elsewhere the caller keeps its own estimate.
    """
    out = []
    segments, spacing, median_spacing = _uniform_segments(times)
    for a, b in segments:
        # the segment's own median spacing (that of all `times` when it is all of them)
        dt = median_spacing if b - a == times.size else _median(spacing[a : b - 1])
        t, x, step, noise = _block_means(times[a:b], rates[a:b], dt, sigma)
        channel, used = None, None
        for i, src in enumerate(attitude):
            channel = attitude_channel(t, x, step, noise, src)
            if channel is not None:
                used = i
                break
        if local:
            omega, alpha, var_w, var_a = local_wiener(x, step, noise, channel)
            del x, channel
            sig_w, sig_a = np.sqrt(_rk.column_means(var_w)), np.sqrt(_rk.column_means(var_a))
            del var_a
            out.append(
                RateSegment(t, omega, alpha, sig_w, sig_a, None, used, np.sqrt(var_w, out=var_w))
            )
            continue
        omega = np.empty((t.size, 3))
        alpha = np.empty((t.size, 3))
        sig_w, sig_a = np.empty(3), np.empty(3)
        try:
            coef = fit_rate_spectrum(x, step, noise, channel)
            for k, (h_w, h_a, s_w, s_a, *h_d) in enumerate(
                _wiener_kernels(step, noise, coef, channel)
            ):
                sig_w[k], sig_a[k] = s_w, s_a
                omega[:, k], alpha[:, k] = filter_rates(x[:, k], h_w, h_a)
                if h_d:
                    dw, da = filter_rates(channel.rates[:, k] - x[:, k], *h_d)
                    omega[:, k] += dw
                    alpha[:, k] += da
        except ValueError as exc:  # the blocks' rates stand there
            logger.debug("rate refinement on [%.3f, %.3f] skipped: %s", t[0], t[-1], exc)
            continue
        out.append(RateSegment(t, omega, alpha, sig_w, sig_a, coef, used))
    return out
