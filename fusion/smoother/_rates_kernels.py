"""Compiled (numba) kernels of the locally stationary rate smoother
(`fusion.smoother._rates.local_wiener`).

The FFTs stay in pocketfft (`np.fft`, whose ``out`` lets `_rates._local_wiener_compiled`
reuse one batch's buffers throughout); what lies between them runs here, one pass per
batch of pieces instead of ~40 numpy operations on fresh (B, 3, F) and (2, B, 3, m)
temporaries, writing into the caller's buffers:

- `mirrored_blocks`: the blocks of the mirror-extended rates, gathered straight into
  (B, 3, m) rows (no extended copy, no stack);
- `band_gains`: from each block's untapered spectrum X, the Hann-tapered one by the window's
  three taps, X_w[f] = ½ X[f] − ¼ (X[f − 1] + X[f + 1]) (the periodic Hann, exact up to
  rounding: the tapered FFT is not needed), its periodogram, the running band means, the
  detection, the gain H, the posterior variances and the spectrum H·(1 + 2πif) whose one
  inverse FFT holds both ω's impulse response h (its even part) and α's h' (its odd part);
  with an attitude channel also the piece's error spectrum and the two-channel share;
- `cut_kernels`: the lag window applied to the even and odd parts, ω's kernel rescaled to
  sum 1, both kernels in one real row (ω's even, α's odd: one forward FFT yields both
  spectra, the real and imaginary parts);
- `synthesis`: the block spectra times the kernels' spectra (ω's and α's rows);
- `overlap_add`: the middle halves weighted by the pieces' cos² windows (α with the
  window's derivative), added into the outputs;
- `blend_variances`: the pieces' variances at the samples (`column_means`: their means).

The numpy path of `local_wiener` (``compiled=False``) is the oracle:
``tests/test_rates_local.py`` asserts both paths agree to rounding (tolerance explained
there). The paths differ by rounding only (the taper by its taps instead of a product and an
FFT, sequential instead of pairwise sums, the kernels' two spectra from one FFT).
``cache=True``: machine code is cached on disk (see `fusion._kernels`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "band_gains",
    "blend_variances",
    "column_means",
    "cut_kernels",
    "mirrored_blocks",
    "overlap_add",
    "synthesis",
]


@njit(cache=True)
def mirrored_blocks(x, first, offset, hop, out):
    """Into `out` (b, 3, m): block j's rows r = first + j·hop + k (k < m) of `x` (N, 3)
    extended by its mirror image at both ends and shifted by `offset` rows
    (`_rates._mirrored`), per axis."""
    n = x.shape[0]
    b, _, m = out.shape
    for j in range(b):
        base = first + j * hop - offset
        for k in range(m):
            r = (base + k) % (2 * n)
            if r >= n:
                r = 2 * n - 1 - r
            for a in range(3):
                out[j, a, k] = x[r, a]


@njit(cache=True)
def _tapered(row, out):
    """The periodic Hann taper's spectrum `out` (F,) from the untapered rfft `row` (F,) of m =
    2(F − 1) samples: ½ X[f] − ¼ (X[f − 1] + X[f + 1]), bins −1 and F the conjugates of 1 and
    F − 2 (the Hermitian spectrum of a real row)."""
    last = row.size - 1
    out[0] = 0.5 * row[0] - 0.25 * (np.conj(row[1]) + row[1])
    for f in range(1, last):
        out[f] = 0.5 * row[f] - 0.25 * (row[f - 1] + row[f + 1])
    out[last] = 0.5 * row[last] - 0.25 * (row[last - 1] + np.conj(row[last - 1]))


@njit(cache=True)
def _band_mean(power, lo, hi, count, out, cum):
    """Running band means of `power` (F,) into `out` (F,): the bins [lo, hi) of each."""
    cum[0] = 0.0
    for f in range(power.size):
        cum[f + 1] = cum[f] + power[f]
    for f in range(power.size):
        out[f] = (cum[hi[f]] - cum[lo[f]]) / count[f]


@njit(cache=True)
def band_gains(
    spec, d_spec, norm, lo, hi, count, levels, noise, noise_a, var, passed, weight, w2,
    two_pi_f, channel, g, var_w, var_a,
):  # fmt: skip
    """The gains of a batch of blocks.

    Parameters
    ----------
    spec : complex ndarray (B, 3, F)
        The blocks' untapered rfft (F = m // 2 + 1 bins, m even).
    d_spec : complex ndarray (B, 3, F)
        With `channel`: the untapered rfft of the blocks of a − x (else unused).
    norm : float
        Σ w² of the taper.
    lo, hi, count : ndarray (F,)
        The band of each bin (`_rates._band_layout`).
    levels : ndarray (B, F)
        The detection level per block and bin.
    noise : ndarray (3, F)
        The noise spectrum without a channel (σ² on every bin).
    noise_a : ndarray (3, F)
        With `channel`: the segment's error spectrum N_a of the channel.
    var : float
        The gyro's σ².
    passed : bool ndarray (F,)
        The bins where H = 1.
    weight, w2, two_pi_f : ndarray (F,)
        The two-sided weights / m of the variance sums, (2πf)² and 2πf.
    channel : bool
        With an attitude channel.
    g : complex ndarray (R, B, 3, F)
        Out: R ≥ 1 (R ≥ 2 with `channel`): H·(1 + 2πif), and with a channel H·W_a·(1 + 2πif).
    var_w, var_a : ndarray (B, 3)
        Out: Σ N·H·weight, Σ N·H·weight·(2πf)².
    """
    b, _, nf = spec.shape
    power = np.empty(nf)
    mean = np.empty(nf)
    cum = np.empty(nf + 1)
    est = np.empty(nf, dtype=np.complex128)
    d_est = np.empty(nf, dtype=np.complex128)
    nz = np.empty(nf)
    share = np.empty(nf)
    for j in range(b):
        for a in range(3):
            _tapered(spec[j, a], est)
            if channel:
                _tapered(d_spec[j, a], d_est)
                for f in range(nf):
                    d = d_est[f]
                    power[f] = (d.real**2 + d.imag**2) / norm
                _band_mean(power, lo, hi, count, mean, cum)
                for f in range(nf):
                    na = max(noise_a[a, f], mean[f] - var)
                    sh = var / (var + na)
                    share[f] = sh
                    nz[f] = na * sh
                    est[f] += sh * d_est[f]
            else:
                for f in range(nf):
                    nz[f] = noise[a, f]
            for f in range(nf):
                e = est[f]
                power[f] = (e.real**2 + e.imag**2) / norm
            _band_mean(power, lo, hi, count, mean, cum)
            sw = 0.0
            sa = 0.0
            for f in range(nf):
                n_f = nz[f]
                if passed[f]:
                    gain = 1.0
                elif mean[f] > levels[j, f] * n_f:
                    signal = mean[f] - n_f
                    gain = signal / (signal + n_f)
                else:  # (0 / N: no division)
                    gain = 0.0
                post = n_f * gain * weight[f]
                sw += post
                sa += post * w2[f]
                g[0, j, a, f] = complex(gain, gain * two_pi_f[f])
                if channel:
                    gs = gain * share[f]
                    g[1, j, a, f] = complex(gs, gs * two_pi_f[f])
            var_w[j, a] = sw
            var_a[j, a] = sa


@njit(cache=True)
def cut_kernels(s, lag_window, d_lag_window, hop):
    """The kernels, in place of `s` (R, B, 3, m), the inverse FFT of H·(1 + 2πif): its even
    part h (ω's impulse response) and odd part h' (α's) times the lag window `lag_window`
    (at lags 0 … hop − 1; its derivative `d_lag_window`), ω's k = λh and α's k' = λ'h + λh'
    in one row (k even, k' odd), zero at |lag| ≥ hop; row 0 (the gain's) rescaled so ω's
    kernel sums to 1."""
    rows, b, _, m = s.shape
    even = np.empty(hop)
    odd = np.empty(hop)
    for r in range(rows):
        for j in range(b):
            for a in range(3):
                row = s[r, j, a]
                even[0] = row[0]
                odd[0] = 0.0
                total = lag_window[0] * even[0]
                for t in range(1, hop):
                    even[t] = 0.5 * (row[t] + row[m - t])
                    odd[t] = 0.5 * (row[t] - row[m - t])
                    total += 2.0 * (lag_window[t] * even[t])
                scale = 1.0 / total if r == 0 else 1.0
                row[0] = scale * (lag_window[0] * even[0])
                for t in range(1, hop):
                    kw = lag_window[t] * even[t]
                    ka = d_lag_window[t] * even[t] + lag_window[t] * odd[t]
                    row[t] = scale * (kw + ka)
                    row[m - t] = scale * (kw - ka)
                for t in range(hop, m - hop + 1):
                    row[t] = 0.0


@njit(cache=True)
def synthesis(spec, d_spec, c, channel):
    """In place of `c` (2, B, 3, F), whose rows hold the kernels' spectra (row 0, with
    `channel` row 1 too): the block spectra `spec` (B, 3, F) times ω's kernel spectrum (the
    real part of row 0) into row 0 and times α's (i times its imaginary part) into row 1;
    with `channel` plus a − x's spectra `d_spec` times row 1's."""
    b, _, nf = spec.shape
    for j in range(b):
        for a in range(3):
            for f in range(nf):
                x = spec[j, a, f]
                k = c[0, j, a, f]
                w = x * k.real
                al = x * complex(0.0, k.imag)
                if channel:
                    d = d_spec[j, a, f]
                    k1 = c[1, j, a, f]
                    w += d * k1.real
                    al += d * complex(0.0, k1.imag)
                c[0, j, a, f] = w
                c[1, j, a, f] = al


@njit(cache=True)
def overlap_add(y, piece, d_piece, hop, j0, pad_l, omega, alpha):
    """Add the blocks' middle halves of `y` (2, B, 3, m) (ω, α through each block's kernel)
    weighted by the piece's window `piece` (2 hop,) into `omega`, `alpha` (N, 3), in place:
    ω += w·y_ω, α += w·y_α + w'·y_ω. Block j (of the batch starting at piece `j0`) covers
    the samples (j0 + j + 1)·hop − `pad_l` + k, k < 2 hop."""
    n = omega.shape[0]
    b = y.shape[1]
    for j in range(b):
        start = (j0 + j + 1) * hop - pad_l
        for k in range(2 * hop):
            p = start + k
            if p < 0 or p >= n:
                continue
            for a in range(3):
                yw = y[0, j, a, hop + k]
                omega[p, a] += yw * piece[k]
                alpha[p, a] += y[1, j, a, hop + k] * piece[k] + yw * d_piece[k]


@njit(cache=True)
def blend_variances(v, c2, hop, n):
    """(n, 3): c2·(v[j] − v[j + 1]) + v[j + 1] at sample p, j = p // hop (the last piece
    held), from the pieces' variances `v` (J, 3) and the weights `c2` (hop,) at p − j·hop."""
    n_win = v.shape[0]
    out = np.empty((n, 3))
    for p in range(n):
        j = p // hop
        jn = min(j + 1, n_win - 1)
        c = c2[p - j * hop]
        for a in range(3):
            out[p, a] = (v[j, a] - v[jn, a]) * c + v[jn, a]
    return out


@njit(cache=True)
def column_means(v):
    """The mean (3,) of each column of `v` (N, 3), the rows added in order (as numpy's
    reduction over the first axis of a C-ordered (N, 3) array adds them, at a tenth of its
    cost at N = 6000)."""
    out = np.zeros(3)
    for p in range(v.shape[0]):
        for a in range(3):
            out[a] += v[p, a]
    return out / v.shape[0]
