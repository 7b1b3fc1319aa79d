"""Rate refinement (`fusion.smoother._rates`): the Whittle-fitted motion spectrum and the
Wiener smoother of the gyro, against an oracle that knows the true spectrum."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.fft import next_fast_len
from scipy.optimize import nnls
from scipy.signal import get_window, oaconvolve

from fusion import AttitudeSmoother
from fusion.smoother import _rates
from fusion.smoother._rates import (
    EDGE_BLEND,
    FISHER_HALVINGS,
    FISHER_MAX_ITERATIONS,
    FISHER_TOLERANCE,
    MIN_SEGMENT_DURATION,
    SPECTRUM_BAND_RATIO,
    SPECTRUM_DEGREE,
    SPECTRUM_RESOLVED_FREQUENCY,
    RateSegment,
    _block_means,
    _design,
    _hann,
    _median,
    filter_rates,
    fit_rate_spectrum,
    refine_rates,
    uniform_segments,
    wiener_kernels,
    wiener_rates,
)

DT = 0.005  # 200 Hz, the suites' gyro
SIGMA = 0.01  # rad/s per sample, the suites' datasheet σ


def gaussian_motion(seed: int, n: int, coefficients: np.ndarray) -> tuple[np.ndarray, ...]:
    """A stationary Gaussian rate with periodogram level 1/q (per-sample units, the module's
    convention), its exact derivative, and the same plus white noise σ = SIGMA.
    Generated circularly in the frequency domain (so the truth is exactly that process)."""
    rng = np.random.default_rng(seed)
    freq = np.fft.rfftfreq(n, DT)
    q = _design(freq) @ coefficients
    level = np.divide(1.0, q, out=np.zeros_like(q), where=q > 0)  # the f = 0 bin: 0 below
    spec = (rng.standard_normal(freq.size) + 1j * rng.standard_normal(freq.size)) * np.sqrt(
        level * n / 2.0
    )
    spec[0] = 0.0
    x = np.fft.irfft(spec, n)
    dx = np.fft.irfft(spec * 2j * np.pi * freq, n)
    return x, dx, x + SIGMA * rng.standard_normal(n)


# A motion spectrum of the vehicle kind (in the fitted family): 1/f² at the lowest
# frequencies, 50× the noise floor at 1.5 Hz, below it from ~2.5 Hz, falling ever faster.
TRUE_Q = np.array([50.0, 2e3, 0.0, 1e4, 0.0, 0.0, 1e5])


def oracle_mse(x, dx, y):
    om, al, _, _ = wiener_rates(y, DT, SIGMA, TRUE_Q)
    return np.mean((om - x) ** 2), np.mean((al - dx) ** 2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fitted_spectrum_is_nearly_as_good_as_the_true_one(seed):
    """With 60 s of samples the fitted model's ω and α errors are within 10 % of the Wiener
    smoother that knows the true spectrum (the MSE-optimal linear estimate). The tolerance is
    the estimation cost of 8 coefficients from 60 s of data (measured 0–4 % on these seeds)."""
    x, dx, y = gaussian_motion(seed, 12000, TRUE_Q)
    fitted = fit_rate_spectrum(y, DT, SIGMA)
    assert np.all(fitted >= 0) and fitted.any()
    om, al, sig_w, sig_a = wiener_rates(y, DT, SIGMA, fitted)
    mw, ma = oracle_mse(x, dx, y)
    inner = slice(400, -400)  # away from the mirror-extended ends
    assert np.mean((om - x)[inner] ** 2) < 1.1 * mw
    assert np.mean((al - dx)[inner] ** 2) < 1.1 * ma
    # Stationary σ of the fitted model vs the realised RMS error: within 20 % (one 60 s
    # realisation of a correlated error, a few hundred independent looks).
    assert np.sqrt(np.mean((om - x)[inner] ** 2)) == pytest.approx(sig_w, rel=0.2)
    assert np.sqrt(np.mean((al - dx)[inner] ** 2)) == pytest.approx(sig_a, rel=0.2)


def test_wiener_rejects_negative_coefficients():
    bad = np.zeros(TRUE_Q.size)
    bad[0], bad[1] = 1.0, -1.0
    with pytest.raises(ValueError, match=r"Expected `coefficients` ≥ 0, not all 0, got \[ 1. -1."):
        wiener_rates(np.zeros(1000), DT, SIGMA, bad)
    with pytest.raises(ValueError, match=r"Expected `coefficients` ≥ 0, not all 0"):
        wiener_kernels(DT, SIGMA, np.zeros(TRUE_Q.size))


def test_uniform_segments_split_at_dropouts_and_drop_short_ones():
    t = np.arange(0.0, 40.0, DT)
    t = np.delete(t, np.r_[2400:2410, 5000:5001])  # 50 ms dropout at 12 s, one at 25 s
    t[3000] += 0.2 * DT  # jitter within MAX_SPACING_DEVIATION: no cut
    seg = uniform_segments(t)
    assert seg == [(0, 2400), (2400, 4990), (4990, t.size)]
    short = np.arange(0.0, 0.9 * MIN_SEGMENT_DURATION, DT)
    assert uniform_segments(short) == []


def test_segment_weight_and_evaluation():
    _, _, y = gaussian_motion(4, 4000, TRUE_Q)
    t = np.arange(4000) * DT
    rates = np.column_stack([y, y, y])
    (seg,) = refine_rates(t, rates, SIGMA)
    assert isinstance(seg, RateSegment)
    w = seg.weight(np.array([t[0], t[0] + 0.5 * EDGE_BLEND, t[0] + EDGE_BLEND, 10.0, t[-1]]))
    np.testing.assert_allclose(w, [0.0, 0.5, 1.0, 1.0, 0.0], atol=1e-12)
    # At the samples the Hermite evaluation returns the sample values (to rounding).
    om, al = seg.evaluate(t[100:110])
    np.testing.assert_allclose(om, seg.omega[100:110], atol=1e-15)
    np.testing.assert_allclose(al, seg.alpha[100:110], atol=1e-15)
    # Between samples: ω's Hermite interpolant has α as its derivative (finite difference).
    tm = t[200] + 0.37 * DT
    h = 1e-6
    (wp, _), (wm, _) = seg.evaluate(np.array([tm + h])), seg.evaluate(np.array([tm - h]))
    am = seg.evaluate(np.array([tm]))[1]
    # the derivative of the cubic Hermite differs from the linear α by O(DT² α'') at most
    np.testing.assert_allclose((wp - wm) / (2 * h), am, rtol=0.05, atol=0.05)


def fit_with_and_without_refinement(orient, gyro):
    """The default fit and the same with ``rate_refinement=False`` (IMU σ 0.1°, camera 1°,
    the gyro's σ), warnings silenced (these tests check the rates, not the log)."""
    sig = {"orientation_noise": {"imu": 0.1 * np.pi / 180, "camera": np.pi / 180}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        on = AttitudeSmoother(**sig, gyro_noise=SIGMA).fit(orient, gyro)
        off = AttitudeSmoother(**sig, gyro_noise=SIGMA, rate_refinement=False).fit(orient, gyro)
    return on, off


def test_smoother_uses_refined_rates_and_keeps_attitude():
    """In the fit: attitude identical with and without the refinement; α error lower with it
    on a synthetic drive (measured 2.67 → 2.17 °/s² on this drive; asserted with margin)."""
    from replay.synth import SUITES, make_drive

    drive = make_drive(30.0, seed=1, profile="city")
    rec = SUITES["standard"]().sample(drive, seed=101)
    orient, gyro = [rec.samples["imu"], rec.samples["camera"]], rec.samples["gyro"]
    on, off = fit_with_and_without_refinement(orient, gyro)
    assert len(on.rate_segments) == 1 and not off.rate_segments
    grid = np.arange(2.0, 28.0, 0.01)
    truth = drive.evaluate(grid)
    assert np.abs((on.attitude(grid).inv() * off.attitude(grid)).magnitude()).max() == 0.0
    err_on = np.sqrt(np.mean((on.angular_acceleration(grid) - truth.angular_acceleration) ** 2))
    err_off = np.sqrt(np.mean((off.angular_acceleration(grid) - truth.angular_acceleration) ** 2))
    assert err_on < 0.9 * err_off
    # ω's σ is the refined model's (plus the bias σ) inside the segment
    _, sw_on = on.sigma(grid)
    _, sw_off = off.sigma(grid)
    assert not np.allclose(sw_on, sw_off)


@pytest.mark.parametrize("n", [2500, 12000])
def test_cut_kernel_filter_equals_the_fft_oracle(n):
    """`wiener_kernels` + `filter_rates` (cut kernels, overlap-save) against the one-FFT
    reference `wiener_rates`: equal to 1e-6 of the output's range everywhere, ends included
    (the kernels are cut where the tails hold < KERNEL_TAIL = 1e-7 of their absolute sum, so
    the cut moves the output by ≲ 1e-7 × its gain sum × max |rate|)."""
    _, _, y = gaussian_motion(5, n, TRUE_Q)
    coef = fit_rate_spectrum(y, DT, SIGMA)
    om, al, sw, sa = wiener_rates(y, DT, SIGMA, coef)
    h_w, h_a, sw2, sa2 = wiener_kernels(DT, SIGMA, coef)
    w, a = filter_rates(y, h_w, h_a)
    assert np.abs(w - om).max() < 1e-6 * np.ptp(om)
    assert np.abs(a - al).max() < 1e-6 * np.ptp(al)
    # the σ's come from different frequency grids of the same gain: equal to 1 %
    assert sw2 == pytest.approx(sw, rel=0.01) and sa2 == pytest.approx(sa, rel=0.01)


def test_only_long_gyro_segments_are_refined():
    """Two tracks (a 3 s gap in every orientation source and in the gyro): the 16 s one is
    refined, the 8 s one (< MIN_SEGMENT_DURATION) keeps the blocks' ω and α exactly."""
    from replay.synth import SUITES, make_drive

    drive = make_drive(27.0, seed=2, profile="city")
    rec = SUITES["standard"]().sample(drive, seed=102)
    keep = lambda s: s.select((s.times < 16.0) | (s.times > 19.0))  # noqa: E731
    orient = [keep(rec.samples["imu"]), keep(rec.samples["camera"])]
    gyro = keep(rec.samples["gyro"])
    on, off = fit_with_and_without_refinement(orient, gyro)
    assert len(on.tracks) == 2
    (seg,) = on.rate_segments
    assert seg.start < 0.1 and 15.9 < seg.end < 16.0
    short = np.arange(on.tracks[1][0], on.tracks[1][1], 0.01)
    np.testing.assert_array_equal(on.angular_acceleration(short), off.angular_acceleration(short))
    np.testing.assert_array_equal(on.sigma(short)[1], off.sigma(short)[1])
    inside = np.arange(3.0, 13.0, 0.01)
    assert not np.allclose(on.angular_acceleration(inside), off.angular_acceleration(inside))


def test_columns_are_fitted_each_on_its_own():
    """The (N, k) form shares the FFT and the band layout only: each column's coefficients
    equal the 1-D fit's (to 1e-10 relative: the 2-D FFT and mean round in a different order,
    last bits only, measured 5e-16; the fit's iterations carry that, not more)."""
    y = np.column_stack([gaussian_motion(s, 6000, TRUE_Q)[2] for s in (6, 7)])
    both = fit_rate_spectrum(y, DT, SIGMA)
    for k in range(2):
        np.testing.assert_allclose(
            both[k], fit_rate_spectrum(y[:, k].copy(), DT, SIGMA), rtol=1e-10, atol=0
        )


def test_rows_take_their_own_segment():
    """A 50 ms gyro dropout splits one track into two refined segments: rows well inside each
    (weight 1) carry exactly that segment's ω and α, rows near the cut (weight 0 at both
    segments' ends) the blocks'."""
    from replay.synth import SUITES, make_drive

    drive = make_drive(32.0, seed=3, profile="city")
    rec = SUITES["standard"]().sample(drive, seed=103)
    gyro = rec.samples["gyro"]
    gyro = gyro.select((gyro.times < 15.0) | (gyro.times > 15.05))
    orient = [rec.samples["imu"], rec.samples["camera"]]
    on, off = fit_with_and_without_refinement(orient, gyro)
    assert len(on.tracks) == 1
    first, second = on.rate_segments
    assert first.end < 15.0 < 15.05 < second.start
    for seg in (first, second):
        t = np.arange(seg.start + EDGE_BLEND + 0.5, seg.end - EDGE_BLEND - 0.5, 0.013)
        omega, alpha = seg.evaluate(t)
        # the blend w + 1·(ω − w) rounds to ω within an ulp of the block value (~1e-16 here)
        np.testing.assert_allclose(on.angular_velocity(t), omega, rtol=0, atol=1e-15)
        np.testing.assert_allclose(on.angular_acceleration(t), alpha, rtol=0, atol=1e-13)
    cut = np.array([15.02])
    np.testing.assert_array_equal(on.angular_velocity(cut), off.angular_velocity(cut))


def plain_fit(x: np.ndarray, dt: float, sigma: float) -> np.ndarray:
    """The oracle of `fit_rate_spectrum` (k columns): the same fit written plainly, one
    likelihood evaluation per call (the grid's levels one by one, q recomputed at every
    step), scipy's Hann window, the columns' norms by `np.linalg.norm`."""

    def whittle(b, design, count, power, noise):
        q = design @ b
        if np.any(q <= 0.0):
            return np.inf
        tot = 1.0 / q + noise
        return float(count @ (np.log(tot) + power / tot))

    def best_scale(b, *terms):
        values = [whittle(b * c, *terms) for c in _rates._SCALE_GRID]
        i = int(np.argmin(values))
        return b * _rates._SCALE_GRID[i], values[i]

    def scoring(b, design, count, power, noise):
        terms = (design, count, power, noise)
        b, value = best_scale(b, *terms)
        for _ in range(FISHER_MAX_ITERATIONS):
            q = design @ b
            s = 1.0 / q
            tot = s + noise
            root_w = np.sqrt(count) * s**2 / tot
            a = design * root_w[:, None]
            scale = np.linalg.norm(a, axis=0)
            scale[scale == 0.0] = 1.0
            target = (q + (tot - power) / s**2) * root_w
            try:
                u, _ = nnls(a / scale, target, maxiter=50 * SPECTRUM_DEGREE)
            except RuntimeError:
                break
            proposal = u / scale
            if not proposal.any():
                scaled, s_value = best_scale(b, *terms)
                if s_value >= value - FISHER_TOLERANCE:
                    break
                b, value = scaled, s_value
                continue
            for _ in range(FISHER_HALVINGS):
                t_value = whittle(proposal, *terms)
                if t_value < value:
                    break
                proposal = 0.5 * (proposal + b)
            else:
                break
            converged = value - t_value <= FISHER_TOLERANCE
            b, value = proposal, t_value
            if converged:
                break
        return b, value

    n = x.shape[0]
    taper = get_window("hann", n)
    spec = np.fft.rfft((x - x.mean(axis=0)) * taper[:, None], axis=0)
    power = (np.abs(spec) ** 2)[1:] / float(taper @ taper)
    freq = np.fft.rfftfreq(n, dt)[1:]
    resolved = int(np.searchsorted(freq, SPECTRUM_RESOLVED_FREQUENCY))
    rest = np.floor(
        np.log(np.maximum(freq / freq[resolved - 1], 1.0)) / np.log(SPECTRUM_BAND_RATIO)
    ).astype(np.int64)
    band = np.where(np.arange(freq.size) < resolved, np.arange(freq.size), resolved + rest)
    count = np.bincount(band).astype(float)
    keep = count > 0
    count = count[keep]
    design = _design(np.bincount(band, freq)[keep] / count)
    out = []
    for k in range(x.shape[1]):
        p = np.bincount(band, power[:, k])[keep] / count
        level = 1.0 / max(float(np.mean(p[: max(1, p.size // 100)])), sigma**2)
        starts = [
            np.r_[level, np.full(SPECTRUM_DEGREE - 1, level * 10.0**dec)]
            for dec in _rates._START_DECADES
        ]
        fits = [scoring(b, design, count, p, sigma**2) for b in starts]
        out.append(min(fits, key=lambda f: f[1])[0])
    return np.array(out)


@pytest.mark.parametrize("seed", [8, 9])
def test_fit_equals_the_plain_scoring(seed):
    """The fit's shared terms, cached q/S/T, in-place grid and norms from V² reorder the
    arithmetic only: its coefficients equal the plain implementation's to 1e-9 relative to
    each axis' largest (rounding, ~1e-16, carried through ~10 scoring steps that stop on a
    likelihood tolerance: measured ≤ 1e-13 here and on the accuracy table's drives)."""
    rng = np.random.default_rng(seed)
    q_axes = [TRUE_Q, TRUE_Q * np.r_[0.3, 1, 1, 1, 1, 1, 1], TRUE_Q[::-1] + 1.0]
    y = np.column_stack([gaussian_motion(seed + 10 * k, 9000, c)[2] for k, c in enumerate(q_axes)])
    y += rng.standard_normal(3) * 0.1  # an offset: centred away by both
    fitted = fit_rate_spectrum(y, DT, SIGMA)
    oracle = plain_fit(y, DT, SIGMA)
    assert np.all(oracle >= 0) and np.all(oracle.max(axis=1) > 0)
    np.testing.assert_allclose(fitted, oracle, rtol=0, atol=1e-9 * oracle.max())
    for k in range(3):
        assert np.abs(fitted[k] - oracle[k]).max() <= 1e-9 * oracle[k].max()


def test_fit_leaves_its_input_alone():
    """One column reshaped to (N, 1) is contiguous as its transpose: the fit copies it before
    centring in place."""
    _, _, y = gaussian_motion(3, 4000, TRUE_Q)
    kept = y.copy()
    fit_rate_spectrum(y, DT, SIGMA)
    np.testing.assert_array_equal(y, kept)


@pytest.mark.parametrize("block", [None, 2048])
def test_overlap_save_blocks_equal_overlap_add(monkeypatch, block):
    """`filter_rates` in one block (the default at this length) and in many (`FILTER_BLOCK`
    lowered: the kernels' 4 lengths then set the block) against scipy's overlap-add of the
    mirror extension, "valid": the same convolution, equal to 1e-12 of each output's range
    (FFT rounding, ~1e-15 measured)."""
    if block is not None:
        monkeypatch.setattr(_rates, "FILTER_BLOCK", block)
    _, _, y = gaussian_motion(6, 12000, TRUE_Q)
    h_w, h_a, _, _ = wiener_kernels(DT, SIGMA, fit_rate_spectrum(y, DT, SIGMA))
    k = h_w.size // 2
    if block is not None:  # blocks of 4 kernel lengths, each 2k shorter in output: three
        assert 12000 > 2 * (next_fast_len(4 * h_w.size, real=True) - 2 * k)
    ext = np.pad(y, k, mode="symmetric")
    w, a = filter_rates(y, h_w, h_a)
    for got, kernel in ((w, h_w), (a, h_a)):
        ref = oaconvolve(ext, kernel, mode="valid")
        assert got.shape == ref.shape == y.shape
        assert np.abs(got - ref).max() < 1e-12 * np.ptp(ref)


def test_helpers_equal_numpy_and_scipy():
    """The median by one partition is `np.median` exactly (odd and even sizes, ties, NaN);
    the Hann window is scipy's periodic one to 1e-15 (cosines of half the points); the block
    means are the groups' means (sums in the same order: exactly)."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 4, 7, 8, 1001, 1002):
        for v in (rng.standard_normal(n), rng.integers(0, 3, n).astype(float)):
            assert _median(v) == np.median(v)
    assert np.isnan(_median(np.array([1.0, np.nan, 2.0])))
    for n in (2, 3, 10, 11, 23999):
        np.testing.assert_allclose(_hann(n), get_window("hann", n), rtol=0, atol=1e-15)
    t = np.cumsum(rng.uniform(0.9e-3, 1.1e-3, 1003))
    x = rng.standard_normal((1003, 3))
    tm, xm, step, noise = _block_means(t, x, 1e-3, 0.01)
    np.testing.assert_array_equal(tm, t[:1000].reshape(-1, 5).mean(axis=1))
    np.testing.assert_array_equal(xm, x[:1000].reshape(-1, 5, 3).mean(axis=1))
    assert step == pytest.approx(5e-3) and noise == pytest.approx(0.01 / np.sqrt(5))


def test_kernels_of_several_axes_are_each_axis_kernels():
    """`refine_rates` takes the three axes' kernels from one call (one grid, one inverse FFT
    of all): each equals `wiener_kernels` of its row (same cut; values to 1e-13 of the
    kernel's peak, the matrix products' rounding for another shape)."""
    rows = np.array(
        [TRUE_Q, TRUE_Q * np.r_[10.0, 1, 1, 1, 1, 1, 1], np.r_[1.0, 0, 0, 0, 0, 0, 1e3]]
    )
    for row, (h_w, h_a, sw, sa) in zip(rows, _rates._wiener_kernels(DT, SIGMA, rows), strict=True):
        r_w, r_a, rsw, rsa = wiener_kernels(DT, SIGMA, row)
        assert h_w.shape == r_w.shape and h_a.shape == r_a.shape
        np.testing.assert_allclose(h_w, r_w, rtol=0, atol=1e-13 * np.abs(r_w).max())
        np.testing.assert_allclose(h_a, r_a, rtol=0, atol=1e-13 * np.abs(r_a).max())
        assert sw == pytest.approx(rsw, rel=1e-13) and sa == pytest.approx(rsa, rel=1e-13)
    assert len({h[0].size for h in _rates._wiener_kernels(DT, SIGMA, rows)}) > 1  # own cuts
