"""Rate refinement with an attitude source as a second ω channel
(`fusion.smoother._rates.attitude_channel`, the two-channel Wiener smoother): the kernel path
against its numpy oracle, the gain over the gyro alone, the estimated error spectrum, and the
sources that do not qualify."""

from __future__ import annotations

import numpy as np
import pytest
from test_rates import DT, SIGMA, TRUE_Q, gaussian_motion

from fusion._quat import qexp, qmul
from fusion.smoother._rates import (
    MAX_SPACING_DEVIATION,
    _wiener_kernels,
    attitude_channel,
    filter_rates,
    fit_rate_spectrum,
    refine_rates,
    wiener_rates,
)

SIGMA_A = np.deg2rad(0.1)  # the drifting suites' AHRS white σ per axis and sample (rad)
N = 12000  # 60 s at 200 Hz


def motion(seed: int):
    """Three axes of the test module's Gaussian motion: truth ω (N, 3), α (N, 3), gyro (N, 3)
    (white σ = SIGMA), and an attitude source's samples at the gyro samples' interval edges
    (k − ½)·DT, k = 0 … N, whose increments over [k − ½, k + ½]·DT are exactly ω_k·DT in the
    body frame, with white noise SIGMA_A per axis (independent of the gyro's)."""
    cols = [gaussian_motion(seed * 10 + k, N, TRUE_Q) for k in range(3)]
    w, dw, y = (np.column_stack([c[i] for c in cols]) for i in range(3))
    step = qexp(w * DT)
    q = np.empty((N + 1, 4))
    q[0] = [0.0, 0.0, 0.0, 1.0]
    for k in range(N):  # a test-side integration: exact increments by construction
        q[k + 1] = qmul(q[k], step[k])
    rng = np.random.default_rng(1000 + seed)
    meas = qmul(q, qexp(SIGMA_A * rng.standard_normal((N + 1, 3))))
    t = np.arange(N) * DT
    ta = (np.arange(N + 1) - 0.5) * DT
    return t, w, dw, y, (ta, meas, SIGMA_A)


@pytest.fixture(scope="module")
def drive():
    return motion(0)


def test_two_channel_kernel_path_equals_the_fft_oracle(drive):
    """`_wiener_kernels` with a channel + `filter_rates` of x and of a − x against the
    two-channel `wiener_rates` (one FFT of the mirror-extended samples): the gyro's part
    alone is cut as in test_rates.py (1e-6 of the range), but the difference's kernel
    H_eff·W_a, from a band-wise estimated spectrum (kinks where the band interpolation meets
    the white floor), still holds more than `KERNEL_TAIL` beyond ±`KERNEL_MAX_HALF` and is
    cut there: the sum departs from the oracle by up to 4.3e-5 of the range on this drive
    (0.0025 °/s, ~1 % of the refined ω's error); the bound is 1e-4 of the range. The σ's
    agree to 1 % (two frequency grids of the same gain and N_eff)."""
    t, _, _, y, src = drive
    ch = attitude_channel(t, y, DT, SIGMA, src)
    assert ch is not None
    coef = fit_rate_spectrum(y, DT, SIGMA)
    for k, (h_w, h_a, s_w, s_a, d_w, d_a) in enumerate(_wiener_kernels(DT, SIGMA, coef, ch)):
        om, al, sw, sa = wiener_rates(y[:, k], DT, SIGMA, coef[k], (ch.rates[:, k], ch, k))
        w, a = filter_rates(y[:, k], h_w, h_a)
        w2, a2 = filter_rates(ch.rates[:, k] - y[:, k], d_w, d_a)
        assert np.abs(w + w2 - om).max() < 1e-4 * np.ptp(om)
        assert np.abs(a + a2 - al).max() < 1e-4 * np.ptp(al)
        assert s_w == pytest.approx(sw, rel=0.01) and s_a == pytest.approx(sa, rel=0.01)


def test_channel_error_spectrum_is_the_white_floor_without_drift(drive):
    """A source with white noise only: the estimated error spectrum (a − x's periodogram less
    the gyro's σ², band means) is its white floor through the difference quotient. Over the
    bands from 3 to 50 Hz (where the floor is ≥ 12× the gyro's σ², so subtracting σ² does not
    amplify the scatter; 14 bands of ≥ 36 bins, ~17 % scatter each) the mean ratio is within
    10 % of 1 and no band is 1.6× off (measured 0.75–1.31 on this drive)."""
    t, _, _, y, src = drive
    ch = attitude_channel(t, y, DT, SIGMA, src)
    sel = (ch.knots > 3.0) & (ch.knots < 50.0)
    floor = ch.noise(ch.knots[sel])  # max(estimate, floor): compare the estimate itself
    w = 2 * np.pi * ch.knots[sel] * DT
    white = SIGMA_A**2 * (1 - 2 * ch.phase * (1 - np.cos(w))) * (2 - 2 * np.cos(w)) / DT**2
    ratio = ch.excess[:, sel] / white
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.1)
    assert np.all((ratio > 1 / 1.6) & (ratio < 1.6))
    assert np.all(floor >= white * (1 - 1e-12))


def test_two_channels_beat_the_gyro_alone(drive):
    """The stationary smoother (`refine_rates(local=False)`): the attitude channel's white
    noise (0.1°) lies below the gyro's (0.01 rad/s) up to ~1 Hz: refined ω's error falls by
    more than 10 % (measured 21–26 % per axis on seeds 0–1 of this motion), α's by more
    than 2 % (measured 8–14 %), and the stationary σ under N_eff matches the realised RMS
    error within 20 % (as the gyro-only σ in test_rates.py; measured within 10 %)."""
    t, w, dw, y, src = drive
    inner = slice(400, -400)  # away from the mirror-extended ends
    (one,) = refine_rates(t, y, SIGMA, local=False)
    (two,) = refine_rates(t, y, SIGMA, [src], local=False)
    assert one.attitude_source is None and two.attitude_source == 0
    e1 = np.sqrt(np.mean((one.omega - w)[inner] ** 2, axis=0))
    e2 = np.sqrt(np.mean((two.omega - w)[inner] ** 2, axis=0))
    a1 = np.sqrt(np.mean((one.alpha - dw)[inner] ** 2, axis=0))
    a2 = np.sqrt(np.mean((two.alpha - dw)[inner] ** 2, axis=0))
    assert np.all(e2 < 0.9 * e1)
    assert np.all(a2 < 0.98 * a1)
    np.testing.assert_allclose(e2, two.sigma_omega, rtol=0.2)


def test_sources_that_do_not_qualify_leave_the_gyro_alone(drive):
    """A 30 Hz source (not the gyro grid's rate), one with a dropout of 3 samples, one that
    starts 1 s into the segment, and one integrated from the gyro itself: no channel, and
    `refine_rates` returns exactly the gyro-only result (bit-identical: the gyro-only code
    path)."""
    t, _, _, y, (ta, qa, s) = drive
    slow = (ta[::7], qa[::7], s)  # 35 ms spacing, beyond MAX_SPACING_DEVIATION of DT
    assert 7 * DT > (1 + MAX_SPACING_DEVIATION) * DT
    hole = (np.delete(ta, np.r_[5000:5003]), np.delete(qa, np.r_[5000:5003], axis=0), s)
    late = (ta[200:], qa[200:], s)
    (ref,) = refine_rates(t, y, SIGMA)
    for src in (slow, hole, late):
        assert attitude_channel(t, y, DT, SIGMA, src) is None
        (seg,) = refine_rates(t, y, SIGMA, [src])
        assert seg.attitude_source is None
        np.testing.assert_array_equal(seg.omega, ref.omega)
        np.testing.assert_array_equal(seg.alpha, ref.alpha)
        np.testing.assert_array_equal(seg.sigma_omega, ref.sigma_omega)
    # an attitude integrated from this very gyro (an AHRS fed by it): not independent
    step = qexp(y * DT)
    q = np.empty((N + 1, 4))
    q[0] = [0.0, 0.0, 0.0, 1.0]
    for k in range(N):
        q[k + 1] = qmul(q[k], step[k])
    assert attitude_channel(t, y, DT, SIGMA, (ta, q, s)) is None
    # the first source that qualifies is taken
    (seg,) = refine_rates(t, y, SIGMA, [slow, (ta, qa, s)])
    assert seg.attitude_source == 1


def test_two_channels_beat_the_gyro_alone_in_the_local_smoother(drive):
    """The same with the locally stationary smoother (the default): refined ω's error falls
    by more than 10 % (measured 16–22 % per axis), α's by more than 2 % (measured 4–12 %).
    Its σ (N·H of the detected bands) is below the realised error here by up to 35 %
    (measured 0.79–0.90 ×: on this smooth Gaussian spectrum the bands near the noise level
    hold signal below the detection level, an error N·H does not count; on the accuracy
    table's held-out drives its coverage is 0.64–0.74, see docs/notes/ns.md): asserted
    between 0.6 and 1.1 ×."""
    t, w, dw, y, src = drive
    inner = slice(400, -400)
    (one,) = refine_rates(t, y, SIGMA)
    (two,) = refine_rates(t, y, SIGMA, [src])
    assert one.attitude_source is None and two.attitude_source == 0
    e1 = np.sqrt(np.mean((one.omega - w)[inner] ** 2, axis=0))
    e2 = np.sqrt(np.mean((two.omega - w)[inner] ** 2, axis=0))
    a1 = np.sqrt(np.mean((one.alpha - dw)[inner] ** 2, axis=0))
    a2 = np.sqrt(np.mean((two.alpha - dw)[inner] ** 2, axis=0))
    print("ω", e1, e2, "α", a1, a2, "σ/err", two.sigma_omega / e2)
    assert np.all(e2 < 0.9 * e1)
    assert np.all(a2 < 0.98 * a1)
    assert np.all((two.sigma_omega > 0.6 * e2) & (two.sigma_omega < 1.1 * e2))
