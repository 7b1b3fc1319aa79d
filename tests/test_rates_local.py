"""The locally stationary rate smoother (`fusion.smoother._rates.local_wiener`): its batched
FFT path against a plain per-window oracle, what passes exactly, the false-alarm control of
its band spectra, its σ, and its gain over the stationary fit on a non-stationary motion."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.fft import rfftfreq
from scipy.special import gammaincinv
from test_rates import DT, SIGMA, TRUE_Q, gaussian_motion
from test_rates_attitude import motion

from fusion.smoother._rates import (
    _HANN_BAND_VARIANCE,
    LOCAL_BAND_BINS,
    LOCAL_BAND_RATIO,
    LOCAL_FALSE_ALARM,
    LOCAL_WINDOW,
    AttitudeChannel,
    _hann,
    attitude_channel,
    local_wiener,
    refine_rates,
    wiener_rates,
)


def reference(x, step, sigma, channel=None):
    """`local_wiener` the plain way: per window j and axis, the periodogram of the mirror-
    extended block around it (a loop), band means by a (F, F) membership matrix, the
    detection level by `gammaincinv` with the block's own share of independent samples (with
    a channel: its error spectrum the larger of N_a and the block's a − x band means less
    σ²), the
    gain's impulse response cut by the lag window, and the whole extended signal convolved
    with that kernel (`np.convolve`, no wrap-around), blended by the window's cos² weight
    (α: the kernel's derivative, plus the weight's derivative times ω)."""
    n = x.shape[0]
    hop = max(1, round(0.5 * LOCAL_WINDOW / step))
    m = 4 * hop
    n_win = -(-(n - 1) // hop) + 1
    pad = 2 * hop + m
    freq = rfftfreq(m, step)
    var = sigma**2
    ext = np.pad(x, ((pad, pad), (0, 0)), mode="symmetric")
    if channel is not None:
        noise_a = channel.noise(freq)
        d_ext = np.pad(channel.rates - x, ((pad, pad), (0, 0)), mode="symmetric")
    t = np.arange(ext.shape[0]) - pad
    omega = np.zeros_like(ext)
    alpha = np.zeros_like(ext)
    taper = _hann(m)
    half = 0.5 * np.maximum(LOCAL_BAND_RATIO * freq, LOCAL_BAND_BINS * freq[1])
    inband = np.abs(freq[:, None] - freq[None, :]) <= half[:, None] * (1 + 1e-9)
    cnt = inband.sum(1)
    pfa = LOCAL_FALSE_ALARM / np.sum(1.0 / cnt)
    lags = np.arange(-hop + 1, hop)
    lw = np.cos(0.5 * np.pi * lags / hop) ** 2
    dlw = -np.pi / (2 * hop * step) * np.sin(np.pi * lags / hop)
    for j in range(n_win):
        c = j * hop
        block = np.arange(c - 2 * hop, c + 2 * hop)
        own = np.sum(taper[(block >= 0) & (block < n)] ** 2) / np.sum(taper**2)
        shape = cnt * own / _HANN_BAND_VARIANCE
        level = gammaincinv(shape, 1.0 - pfa) / shape
        sel = block + pad
        u = (t - c) / (2.0 * hop)
        w = np.where(np.abs(u) < 0.5, np.cos(np.pi * u) ** 2, 0.0)
        dw = np.where(np.abs(u) < 0.5, -np.pi / (2 * hop * step) * np.sin(2 * np.pi * u), 0.0)
        for ax in range(3):
            obs = np.fft.rfft(ext[sel, ax] * taper)
            if channel is None:
                nz = np.full(freq.size, var)
            else:
                ds = np.fft.rfft(d_ext[sel, ax] * taper)
                pd = np.abs(ds) ** 2 / float(taper @ taper)
                na = np.maximum(noise_a[ax], (inband * pd[None, :]).sum(1) / cnt - var)
                sh = var / (var + na)
                nz = na * sh
                obs = obs + sh * ds
            p = np.abs(obs) ** 2 / float(taper @ taper)
            mean = (inband * p[None, :]).sum(1) / cnt
            sig = np.where(mean > nz * level, mean - nz, 0.0)
            g = sig / (sig + nz)
            g[freq <= 1.0 / (hop * step)] = 1.0
            h0 = np.fft.irfft(g, m)[lags % m]
            h1 = np.fft.irfft(g * 2j * np.pi * freq, m)[lags % m]
            scale = 1.0 / (h0 * lw).sum()
            y = np.convolve(ext[:, ax], h0 * lw * scale, mode="same")
            ya = np.convolve(ext[:, ax], (h0 * dlw + h1 * lw) * scale, mode="same")
            if channel is not None:
                s0 = np.fft.irfft(g * sh, m)[lags % m]
                s1 = np.fft.irfft(g * sh * 2j * np.pi * freq, m)[lags % m]
                y = y + np.convolve(d_ext[:, ax], s0 * lw, mode="same")
                ya = ya + np.convolve(d_ext[:, ax], s0 * dlw + s1 * lw, mode="same")
            omega[:, ax] += w * y
            alpha[:, ax] += w * ya + dw * y
    return omega[pad : pad + n], alpha[pad : pad + n]


def bursts(seed: int, n: int):
    """A non-stationary motion (N, 3) and its derivative: per axis a 1.5–3.5 Hz oscillation
    of 0.05 rad/s present only in 6–10 s bursts (random times), on a slow sinusoidal
    manoeuvre; and the same plus the gyro's white noise σ = SIGMA. Seeded."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    w = np.zeros((n, 3))
    dw = np.zeros((n, 3))
    for ax in range(3):
        f0 = rng.uniform(0.05, 0.2)
        w[:, ax] = 0.2 * np.sin(2 * np.pi * f0 * t)
        dw[:, ax] = 0.2 * 2 * np.pi * f0 * np.cos(2 * np.pi * f0 * t)
        for _ in range(3):
            c, width, f = rng.uniform(0, t[-1]), rng.uniform(6, 10), rng.uniform(1.5, 3.5)
            env = np.exp(-0.5 * ((t - c) / (0.25 * width)) ** 2)
            d_env = -(t - c) / (0.25 * width) ** 2 * env
            ph = rng.uniform(0, 2 * np.pi)
            w[:, ax] += 0.05 * env * np.sin(2 * np.pi * f * t + ph)
            dw[:, ax] += 0.05 * (
                d_env * np.sin(2 * np.pi * f * t + ph)
                + env * 2 * np.pi * f * np.cos(2 * np.pi * f * t + ph)
            )
    return t, w, dw, w + SIGMA * rng.standard_normal((n, 3))


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("n", [2500, 12000])
def test_fast_path_equals_the_oracle(n, compiled):
    """The batched path (blocks of 4 hops, circular FFTs; its numba kernels and its numpy
    path) against `reference`: the kernels are cut to |τ| < hop, so on each block's middle
    half the circular convolution is the linear one and the two agree to rounding: 1e-9 of
    the output's range (measured 1e-14 for ω, 1e-13 for α). 2500 samples (12.5 s): shorter
    than a block, the mirror repeats."""
    y = bursts(3, n)[3]
    om, al, _, _ = local_wiener(y, DT, SIGMA, compiled=compiled)
    om_ref, al_ref = reference(y, DT, SIGMA)
    assert np.abs(om - om_ref).max() < 1e-9 * np.ptp(om_ref)
    assert np.abs(al - al_ref).max() < 1e-9 * np.ptp(al_ref)


@pytest.mark.parametrize("compiled", [True, False])
def test_fast_path_equals_the_oracle_with_an_attitude_channel(compiled):
    """The same with the second ω channel (its difference a − x filtered by H·W_a): 1e-9
    of the range (measured ~1e-13)."""
    t, _, _, y, src = motion(0)
    channel = attitude_channel(t, y, DT, SIGMA, src)
    assert channel is not None
    om, al, _, _ = local_wiener(y, DT, SIGMA, channel, compiled=compiled)
    om_ref, al_ref = reference(y, DT, SIGMA, channel)
    assert np.abs(om - om_ref).max() < 1e-9 * np.ptp(om_ref)
    assert np.abs(al - al_ref).max() < 1e-9 * np.ptp(al_ref)


@pytest.mark.parametrize("n", [900, 2500, 6001, 40000])
@pytest.mark.parametrize("with_channel", [False, True])
def test_compiled_kernels_equal_the_numpy_path(n, with_channel):
    """The numba kernels between the FFTs (`fusion.smoother._rates_kernels`) against the numpy
    path (``compiled=False``, their oracle): ω, α and both variances. The two differ by
    rounding only (the taper by its three taps instead of a product and an FFT, ω's and α's
    responses and kernel spectra as the even / odd and real / imaginary parts of one FFT,
    sequential sums), on lengths shorter than a block, of one batch and of several: per
    output, max |Δ| ≤ 1e-12 of its largest magnitude for the gyro alone (measured 2e-16 to
    5e-15), 1e-11 with a channel (measured 1.5e-15 to 2.5e-13; the numpy path itself moves
    by as much, 2.5e-13 of α at 6001 samples, when the rates are perturbed by one ulp: with
    this channel the outputs amplify rounding, and the paths differ by rounding). The
    channel's rates are the signal plus an independent error (a random walk and white
    noise: its error spectrum above σ² at low frequencies, the per-piece N_a exercised)."""
    rng = np.random.default_rng(n)
    y = bursts(7, n)[3]
    channel = None
    if with_channel:
        err = np.cumsum(rng.standard_normal((n, 3)), axis=0) * 2e-4
        channel = AttitudeChannel(
            rates=y + err + SIGMA * rng.standard_normal((n, 3)),
            knots=np.geomspace(0.05, 90.0, 30),
            excess=np.tile(np.geomspace(1e-3, 1e-7, 30), (3, 1)),
            floor_level=SIGMA**2 * DT**2,
            phase=0.0,
            step=DT,
        )
    got = local_wiener(y, DT, SIGMA, channel)
    want = local_wiener(y, DT, SIGMA, channel, compiled=False)
    tolerance = 1e-11 if with_channel else 1e-12
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape == (n, 3)
        assert np.abs(g - w).max() <= tolerance * np.abs(w).max()


def test_steady_rate_and_ramp_pass_exactly():
    """Without noise, a constant rate comes out as it went in everywhere, and a linear one
    (constant α) wherever the kernels (|τ| < ½ LOCAL_WINDOW) do not reach the mirror's kink
    at the ends: ω's kernels sum to 1 and are even (to rounding: 1e-12 rad/s; α's kernel, the
    derivative of ω's sampled on the grid, sums τ·k'(τ) to −1 only to 1e-7 relative: measured
    1.4e-9 rad/s² on a 0.02 rad/s² ramp, asserted at 1e-8).
    """
    n = 6000
    t = np.arange(n) * DT
    x = np.column_stack([np.full(n, 0.3), 0.02 * t - 0.5, np.full(n, -1.0)])
    om, al, _, _ = local_wiener(x, DT, SIGMA)
    reach = round(0.5 * LOCAL_WINDOW / DT)
    inner = slice(reach, -reach)
    assert np.abs(om[:, [0, 2]] - x[:, [0, 2]]).max() < 1e-12
    assert np.abs(al[:, [0, 2]]).max() < 1e-10
    assert np.abs(om[inner] - x[inner]).max() < 1e-12
    assert np.abs(al[inner] - [0.0, 0.02, 0.0]).max() < 1e-8


def test_alpha_is_the_derivative_of_omega():
    """α is the exact derivative of the smoothed ω (each piece's kernel's derivative plus the
    weights' derivative): against fourth-order central differences of ω, to their own error
    (h⁴/30·ω⁽⁵⁾: measured 2e-6 of α's range; asserted at 2e-5. Second-order differences
    differ by their h²/6·ω‴ term, 1e-3 of the range, which is their own error)."""
    _, _, _, y = bursts(4, 12000)
    om, al, _, _ = local_wiener(y, DT, SIGMA)
    diff = (-om[4:] + 8 * om[3:-1] - 8 * om[1:-3] + om[:-4]) / (12 * DT)
    assert np.abs(diff - al[2:-2]).max() < 2e-5 * np.ptp(al)


def test_noise_alone_is_suppressed():
    """White noise alone: the bands pass only where noise alone exceeds the detection level
    (probability LOCAL_FALSE_ALARM per piece and axis), so ω keeps a small share of the noise
    variance: below 2 % (the passed band below 1/(hop·step) = 0.125 Hz holds 0.125 % of
    it; measured 0.1–0.2 % on these seeds)."""
    for seed in (0, 1, 2):
        y = SIGMA * np.random.default_rng(seed).standard_normal((12000, 3))
        om, _, _, _ = local_wiener(y, DT, SIGMA)
        assert np.mean(om**2) < 0.02 * SIGMA**2


def test_gains_over_the_stationary_fit_on_bursts():
    """On bursts of oscillation (non-stationary: the band is there for a few seconds at a
    time), ω's and α's errors are below 0.75 × the stationary fit's
    (`refine_rates(local=False)`): measured ω 0.42, 0.44, 0.59 × and α 0.35, 0.35, 0.50 × on
    seeds 0–2 (the stationary gain passes the noise of the whole band all the time, the local
    one only during the bursts)."""
    for seed in (0, 1, 2):
        t, w, dw, y = bursts(seed, 12000)
        (loc,) = refine_rates(t, y, SIGMA)
        (sta,) = refine_rates(t, y, SIGMA, local=False)
        inner = slice(400, -400)  # away from the mirror-extended ends
        e_loc = np.sqrt(np.mean((loc.omega - w)[inner] ** 2))
        e_sta = np.sqrt(np.mean((sta.omega - w)[inner] ** 2))
        a_loc = np.sqrt(np.mean((loc.alpha - dw)[inner] ** 2))
        a_sta = np.sqrt(np.mean((sta.alpha - dw)[inner] ** 2))
        print(f"seed {seed}: ω {e_sta:.5f} → {e_loc:.5f}, α {a_sta:.4f} → {a_loc:.4f}")
        assert e_loc < 0.75 * e_sta
        assert a_loc < 0.75 * a_sta


def test_sigma_matches_the_error_on_a_stationary_motion():
    """On the stationary Gaussian motion of test_rates.py the per-sample posterior σ of ω,
    averaged over the segment, matches the realised RMS error within 25 % per axis (the
    band estimate's S is below the truth in the bands it does not detect: their signal is an
    error the N·H of the σ does not count; measured σ 2–6 % below the error)."""
    cols = [gaussian_motion(20 + k, 12000, TRUE_Q) for k in range(3)]
    w, _, y = (np.column_stack([c[i] for c in cols]) for i in range(3))
    om, _, var_w, _ = local_wiener(y, DT, SIGMA)
    inner = slice(400, -400)
    err = np.sqrt(np.mean((om - w)[inner] ** 2, axis=0))
    sig = np.sqrt(np.mean(var_w[inner], axis=0))
    print("error", err, "σ", sig)
    np.testing.assert_allclose(sig, err, rtol=0.25)


def test_segments_carry_the_per_sample_sigma():
    """`RateSegment.sigma_omega_at` interpolates the per-sample σ of the local smoother (and
    returns the stationary σ on every row for the stationary one); `sigma_omega` is its RMS
    over the segment."""
    t, _, _, y = bursts(5, 6000)
    (loc,) = refine_rates(t, y, SIGMA)
    (sta,) = refine_rates(t, y, SIGMA, local=False)
    assert loc.coefficients is None and sta.coefficients is not None
    assert loc.sigma_omega_samples.shape == (t.size, 3)
    np.testing.assert_allclose(loc.sigma_omega, np.sqrt(np.mean(loc.sigma_omega_samples**2, 0)))
    mid = 0.5 * (t[10:20] + t[11:21])
    np.testing.assert_allclose(
        loc.sigma_omega_at(mid),
        0.5 * (loc.sigma_omega_samples[10:20] + loc.sigma_omega_samples[11:21]),
    )
    np.testing.assert_array_equal(sta.sigma_omega_at(mid), np.tile(sta.sigma_omega, (10, 1)))


@pytest.mark.parametrize("batch", [1, 3])
def test_batches_of_pieces_equal_one_batch(monkeypatch, batch):
    """The pieces are filtered in batches of LOCAL_BATCH (memory): any batch size gives the
    same ω and α (pieces overlap across a batch's end; the sums differ in order only:
    1e-12 of the range)."""
    from fusion.smoother import _rates

    y = bursts(6, 12000)[3]
    monkeypatch.setattr(_rates, "LOCAL_BATCH", 10**6)
    om, al, vw, _ = local_wiener(y, DT, SIGMA)
    monkeypatch.setattr(_rates, "LOCAL_BATCH", batch)
    om_b, al_b, vw_b, _ = local_wiener(y, DT, SIGMA)
    assert np.abs(om_b - om).max() < 1e-12 * np.ptp(om)
    assert np.abs(al_b - al).max() < 1e-12 * np.ptp(al)
    np.testing.assert_array_equal(vw_b, vw)


def test_rejects_bad_arguments():
    y = np.zeros((100, 3))
    with pytest.raises(ValueError, match=r"Expected `x` of shape \(N ≥ 2, 3\), got \(100, 2\)"):
        local_wiener(y[:, :2], DT, SIGMA)
    with pytest.raises(ValueError, match=r"Expected `step` > 0, got 0.0"):
        local_wiener(y, 0.0, SIGMA)
    with pytest.raises(ValueError, match=r"Expected `sigma` > 0, got -1"):
        local_wiener(y, DT, -1)


def test_cost_on_a_stationary_spectrum_of_the_rational_family():
    """Where the stationary fit is right (test_rates.py's Gaussian motion, a spectrum in its
    rational family), the band spectra cost a little: ω's error within 10 % and α's within
    20 % of the oracle Wiener smoother that knows the true spectrum (measured ω 2–6 % and
    α 7–14 % above it on seeds 0–2; the stationary fit is within 0–2 %)."""
    for seed in (0, 1, 2):
        cols = [gaussian_motion(seed * 10 + k, 12000, TRUE_Q) for k in range(3)]
        w, dw, y = (np.column_stack([c[i] for c in cols]) for i in range(3))
        om, al, _, _ = local_wiener(y, DT, SIGMA)
        ref = [wiener_rates(y[:, k], DT, SIGMA, TRUE_Q) for k in range(3)]
        om_o = np.column_stack([r[0] for r in ref])
        al_o = np.column_stack([r[1] for r in ref])
        assert _inner_rms(om - w) < 1.10 * _inner_rms(om_o - w)
        assert _inner_rms(al - dw) < 1.20 * _inner_rms(al_o - dw)


def _inner_rms(e: np.ndarray) -> float:
    """RMS of `e` (N, 3) away from the mirror-extended ends (400 samples, 2 s)."""
    return float(np.sqrt(np.mean(e[400:-400] ** 2)))


def test_rate_kernels_are_cached():
    # cache=True on every kernel: a fresh process loads machine code instead of compiling
    from fusion.smoother import _rates_kernels

    for name in _rates_kernels.__all__:
        kernel = getattr(_rates_kernels, name)
        assert kernel._cache.__class__.__name__ != "NullCache", name
