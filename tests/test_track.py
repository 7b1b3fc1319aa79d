"""Track-level slow states (`fusion.smoother._track`): dense oracle, drift recovery,
calibration, gyro bridging, bad input, fixed lag. All data seeded (tests/track_oracle.py)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from track_oracle import DEG, attitude_error, body_rate, dense_system, make_drive

from fusion._quat import qexp, qmul
from fusion.smoother import _track as T
from fusion.smoother._track import (
    DEFAULT_GYRO_MODEL,
    DEFAULT_SOURCE_MODELS,
    DriftModel,
    GyroGapError,
    GyroModel,
    SourceModel,
    UnobservableHeadingWarning,
    solve_track,
)
from fusion.smoother._track_kernels import solve_block_tridiagonal

SOURCES = [DEFAULT_SOURCE_MODELS["camera"], DEFAULT_SOURCE_MODELS["imu"]]
NAMES = ["camera", "imu"]


def rms_deg(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))) / DEG)


def solve(drive, camera=True, imu=True, sources=SOURCES, **kw):
    t, q, s = drive.merged(camera=camera, imu=imu)
    return solve_track(
        drive.gyro_times, drive.gyro_rates, t, q, s, sources, source_names=NAMES, **kw
    ), (t, q, s)


# --------------------------------------------------------------------------------------
# 1. dense oracle


@pytest.mark.parametrize("spacing", [0.25, 0.1])
def test_banded_solve_equals_dense_least_squares(spacing):
    """The assembled block-tridiagonal normal equations, their solve and the selected inverse
    equal a literal dense least-squares problem built factor by factor with scipy rotations.

    Linearisation point: the initial guess with random offsets, biases and robust weights, so
    every Jacobian block is exercised away from zero. Tolerances: the normal equations are
    sums of the same products in a different order (rounding ~1e-15 relative); the solve and
    the inverse are both backward stable, so they agree to ~cond(H)·eps relative — cond(H)
    is printed and about 1e5 here, 1e-9 leaves three orders of margin.
    """
    drive = make_drive(3, 2.0, gyro_rate=100, imu_rate=50, cam_rate=30, visible_on=10)
    t, q, s = drive.merged()
    problem, state = solve_track(
        drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES,
        node_spacing=spacing, _build_only=True,
    )  # fmt: skip
    rng = np.random.default_rng(0)
    state.offset[0] = rng.normal(0, 0.05, state.offset[0].shape)
    state.bias = rng.normal(0, 0.01, state.bias.shape)
    state.heading_ref[0] = 0.7  # an AHRS heading reference far from zero (rad)
    weight = rng.uniform(0.2, 1.0, t.size)
    dR, bias_int = T._interval_products(problem.gyro, state, problem.tau.size)
    r, e = problem.reference(state, dR, bias_int)
    diag, upper, grad = problem.assemble(state, dR, r, e, weight)

    J, r0, _ = dense_system(problem, state, weight)
    K, n = problem.tau.size, problem.n
    H, g = J.T @ J, J.T @ r0
    banded = np.zeros_like(H)
    for k in range(K):
        banded[k * n : (k + 1) * n, k * n : (k + 1) * n] = diag[k]
        if k < K - 1:
            banded[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = upper[k]
            banded[(k + 1) * n : (k + 2) * n, k * n : (k + 1) * n] = upper[k].T
    print("cond(H) =", np.linalg.cond(H))
    assert np.abs(banded - H).max() <= 1e-12 * np.abs(H).max()
    assert np.abs(grad.ravel() - g).max() <= 1e-12 * np.abs(g).max()

    status, dz, cov, cov_next, _, _ = solve_block_tridiagonal(diag, upper, -grad, True)
    assert status == -1
    step = np.linalg.lstsq(J, -r0, rcond=None)[0]
    assert np.abs(dz.ravel() - step).max() <= 1e-9 * np.abs(step).max()
    inv = np.linalg.inv(H)
    for k in range(K):
        blk = inv[k * n : (k + 1) * n, k * n : (k + 1) * n]
        assert np.abs(cov[k] - blk).max() <= 1e-9 * np.abs(blk).max()
        if k < K - 1:
            nxt = inv[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n]
            assert np.abs(cov_next[k] - nxt).max() <= 1e-9 * np.abs(blk).max()


def test_block_tridiagonal_reports_singular_block():
    diag = np.stack([np.eye(2), np.zeros((2, 2))])
    upper = np.zeros((1, 2, 2))
    status, *_ = solve_block_tridiagonal(diag, upper, np.ones((2, 2)), False)
    assert status == 1


# --------------------------------------------------------------------------------------
# 2. drift recovery


@pytest.mark.parametrize("seed", [0, 1])
def test_drifting_imu_is_corrected_by_the_intermittent_camera(seed):
    drive = make_drive(seed, 60.0)
    sol, (t, _, s) = solve(drive)
    inside = (drive.imu_times >= t[0]) & (drive.imu_times <= t[-1])
    ti = drive.imu_times[inside]
    truth = drive.truth.attitude(ti)
    ours = rms_deg(attitude_error(sol.attitude(ti), truth))
    imu = rms_deg(attitude_error(drive.imu_quats[inside], truth))
    print(f"seed {seed}: attitude RMS {ours:.3f}° vs IMU {imu:.3f}°")
    # The IMU is several degrees off (heading offset + drift, tilt in turns); the camera
    # (1°, 60 % in view) pins the offset: measured ~0.16° against ~4.5°, i.e. ~25×.
    assert ours * 5 <= imu
    assert ours < 0.3
    # bias: true bias ~0.01–0.015 rad/s per axis; recovered to a few 1e-4 (measured 3–4e-4)
    tg = drive.gyro_times[(drive.gyro_times >= t[0]) & (drive.gyro_times <= t[-1])]
    bias_err = (
        sol.bias(tg) - drive.bias_true[(drive.gyro_times >= t[0]) & (drive.gyro_times <= t[-1])]
    )
    assert np.sqrt(np.mean(bias_err**2)) < 1e-3
    # the offset itself (world frame) is recovered to ~0.1°
    off_err = sol.offset(1, ti) - drive.imu_offset[inside]
    assert rms_deg(off_err) < 0.3
    # outliers: flips (10–40°) all flagged, good camera and IMU samples almost never
    cam = np.flatnonzero(s == 0)
    flip = np.zeros(t.size, bool)
    flip[cam] = drive.cam_flip
    assert flip.sum() > 10
    assert not sol.inlier[flip].any()
    good_cam = (s == 0) & ~flip
    assert (~sol.inlier[good_cam]).mean() < 0.01
    assert (~sol.inlier[s == 1]).mean() < 0.01


def test_gate_widens_for_a_source_whose_sigma_is_stated_too_small(caplog):
    """IMU white noise 0.1°, stated 0.05°: with the model's gate alone ~15 % of the good IMU
    samples would fail χ²(3) at p = 1e-4 (d² ≈ 4·χ²(3)); the gate widens by the observed
    median scale (≈ 2×, logged) and keeps them, while flips (10–40°, 1° camera) still fail."""
    drive = make_drive(0, 30.0)
    imu = SourceModel(0.05 * DEG, SOURCES[1].drift)
    with caplog.at_level("WARNING", logger="fusion.smoother._track"):
        sol, (t, _, s) = solve(drive, sources=[SOURCES[0], imu])
    assert "Orientation residuals of 'imu' are" in caplog.text
    assert 1.6 < sol.gate_scale[1] < 2.4 and sol.gate_scale[0] < 1.2
    assert (~sol.inlier[s == 1]).mean() < 0.01
    flip = np.zeros(t.size, bool)
    flip[np.flatnonzero(s == 0)] = drive.cam_flip
    assert flip.sum() > 5 and not sol.inlier[flip].any()


def test_absolute_sources_only_and_no_gyro():
    drive = make_drive(1, 20.0)
    t, q, s = drive.merged(imu=False)
    sol = solve_track(drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES[:1])
    assert sol.drifting == () and sol.node_offset.shape == (0, sol.node_times.size, 3)
    err = attitude_error(sol.attitude(t), drive.truth.attitude(t))
    assert rms_deg(err) < 0.3  # camera only, gaps bridged by the gyro
    with pytest.raises(GyroGapError, match=r"got 1 gap\(s\), the first from"):
        solve_track(np.empty(0), np.empty((0, 3)), t, q, s, SOURCES[:1])


def test_large_heading_offset_of_an_ahrs_without_magnetometer():
    """A 120° heading offset (heading from the power-on direction): moved into the exact
    heading reference in the warm-up, so GN converges as fast as for a small offset and no
    IMU sample is gated. The recovered offset rotation matches the truth to ~0.1°."""
    drive = make_drive(1, 30.0, heading0_deg=120.0)
    imu = SourceModel(0.1 * DEG, DriftModel(0.5, 180.0, 2.0, 3.0))
    sol, (t, _, s) = solve(drive, sources=[SOURCES[0], imu])
    assert sol.iterations <= 5
    assert sol.inlier[s == 1].all()
    inside = (drive.imu_times >= t[0]) & (drive.imu_times <= t[-1])
    ti = drive.imu_times[inside]
    assert rms_deg(attitude_error(sol.attitude(ti), drive.truth.attitude(ti))) < 0.3
    off = attitude_error(qexp(sol.offset(1, ti)), qexp(drive.imu_offset[inside]))
    assert rms_deg(off) < 0.3


def test_corrected_inputs():
    drive = make_drive(4, 20.0)
    sol, (t, q, s) = solve(drive)
    imu = s == 1
    fixed = sol.correct_orientation(t[imu], q[imu], 1)
    before = rms_deg(attitude_error(q[imu], drive.truth.attitude(t[imu])))
    after = rms_deg(attitude_error(fixed, drive.truth.attitude(t[imu])))
    assert after * 5 < before  # what is left is the 0.1° white noise plus the offset error
    tg = drive.gyro_times[(drive.gyro_times >= t[0]) & (drive.gyro_times <= t[-1])]
    w = sol.correct_gyro(tg, drive.gyro_rates[np.isin(drive.gyro_times, tg)])
    np.testing.assert_allclose(w, drive.gyro_rates[np.isin(drive.gyro_times, tg)] - sol.bias(tg))
    with pytest.raises(ValueError, match=r"Expected `source` to be a drifting source \[1\], got 0"):
        sol.offset(0, t[:3])


# --------------------------------------------------------------------------------------
# 3. calibration


def test_sigma_is_calibrated_in_camera_segments_gaps_and_turns():
    """|error| ≤ 1σ per world axis 68 % ± 10 % of the time, pooled over 6 seeds × 120 s.

    Errors are correlated over seconds, so one seed is ~60 independent looks per axis
    (per-seed fractions range 0.35–0.85); pooling six seeds brings the standard error of the
    fraction to ~0.03, inside the ±0.10 band. Measured (since the levelling model): camera
    0.66–0.67, gap 0.58–0.66, turn 0.62–0.70: the gap's y axis sits at the bound (0.5804, σ
    there slightly optimistic; `docs/notes/att.md`), and the levelling fit's residual density
    moves it non-monotonically (0.25°/√s: 0.570, 0.3°/√s: 0.595), so it is no knob to tune.
    """
    cats: dict[str, list[np.ndarray]] = {"camera": [], "gap": [], "turn": []}
    for seed in range(6):
        drive = make_drive(seed, 120.0)
        sol, (t, _, _) = solve(drive)
        tt = np.arange(t[0], t[-1], 0.01)
        inside = np.abs(attitude_error(sol.attitude(tt), drive.truth.attitude(tt)))
        inside = inside <= sol.attitude_sigma(tt)
        view = drive.in_view(tt)
        cats["camera"].append(inside[view])
        cats["gap"].append(inside[~view])
        cats["turn"].append(inside[np.abs(body_rate(tt)[:, 2]) > 0.3])
    for name, parts in cats.items():
        frac = np.concatenate(parts).mean(axis=0)
        print(name, frac)
        assert np.all(np.abs(frac - 0.68) <= 0.10), (name, frac)


# --------------------------------------------------------------------------------------
# 4. gyro bridging


def test_five_second_gap_is_bridged_by_the_gyro_with_matching_sigma():
    """A 5 s gap in every orientation source, the gyro running throughout.

    A noisier gyro (0.05 rad/s per sample) makes the bridging term dominate the endpoint
    uncertainty. Analytic centre variance of a gap of length T bridged from both ends:
    gyro angle random walk (density σ_g²·h) pinned at both ends, q·T/4; bias random walk
    pinned (the doubly integrated walk, detrended), q_b·T³/48; plus the endpoints'
    attitude variance, ¼(σ_a² + σ_b²) … ¼(σ_a + σ_b)² for correlation 0 … 1. The solved
    σ must lie in that range within 20 % (the endpoints are the nodes next to the gap, σ
    grows over the first/last node interval too), and the error at the centre must lie
    within 2σ in ≥ 20 of 24 (seed, axis) pairs (expected 95 %, i.e. ~23).
    """
    gyro = GyroModel(noise=0.05, bias_random_walk=2e-4, bias_initial=0.02)
    gap = (20.0, 25.0)
    centre = np.array([22.5])
    hits = 0
    for seed in range(8):
        drive = make_drive(seed, 45.0, gyro_noise=0.05, gap=gap)
        sol, (t, _, _) = solve(drive, gyro=gyro)
        a, b = t[t < gap[0]][-1], t[t > gap[1]][0]
        sig = sol.attitude_sigma(centre)[0]
        err = attitude_error(sol.attitude(centre), drive.truth.attitude(centre))[0]
        hits += int(np.sum(np.abs(err) <= 2 * sig))
        T_gap = b - a
        q = gyro.noise**2 * 0.005  # density σ²·h, h = 1/200 s
        growth = q * T_gap / 4 + gyro.bias_random_walk**2 * T_gap**3 / 48
        sa, sb = sol.attitude_sigma([a])[0], sol.attitude_sigma([b])[0]
        low = np.sqrt(growth + (sa**2 + sb**2) / 4)
        high = np.sqrt(growth + (sa + sb) ** 2 / 4)
        assert np.all(sig >= low / 1.2) and np.all(sig <= high * 1.2), (seed, sig, low, high)
        print(f"seed {seed}: σ centre {sig / DEG} deg, analytic [{low / DEG}, {high / DEG}]")
        # heading σ grows inside the gap (tilt may not: an end without the camera nearby
        # carries the IMU's tilt-offset uncertainty, larger than the bridging adds)
        assert sig[2] > max(sa[2], sb[2])
        assert sol.bridge_sigma_exceeded.shape == (0, 2)
    assert hits >= 20


def test_bridge_limit_reports_where_sigma_exceeds_it():
    drive = make_drive(2, 45.0, gyro_noise=0.05, gap=(20.0, 25.0))
    gyro = GyroModel(noise=0.05, bias_random_walk=2e-4, bias_initial=0.02)
    limit = 0.15 * DEG  # the bridging adds ~0.2° at the centre of this gap
    sol, _ = solve(drive, gyro=gyro, max_bridge_sigma=limit)
    ((lo, hi),) = sol.bridge_sigma_exceeded
    assert 20.0 < lo < 22.5 < hi < 25.0
    assert abs((lo + hi) / 2 - 22.5) < 0.5  # two-sided bridge: symmetric about the centre


def test_gyro_gap_ends_the_track():
    drive = make_drive(1, 10.0)
    keep = (drive.gyro_times < 4.0) | (drive.gyro_times > 4.5)
    t, q, s = drive.merged()
    with pytest.raises(GyroGapError, match=r"got 1 gap\(s\), the first from 3\.995 to 4\.505"):
        solve_track(drive.gyro_times[keep], drive.gyro_rates[keep], t, q, s, SOURCES)
    gaps = T.gyro_gaps(drive.gyro_times[keep], t[0], t[-1])
    np.testing.assert_allclose(gaps, [[3.995, 4.505]])
    assert T.gyro_gaps(drive.gyro_times, t[0], t[-1]).shape == (0, 2)


# --------------------------------------------------------------------------------------
# 5. bad input and unobservable heading


def test_unobservable_heading_warns_once_and_sigma_shows_it():
    drive = make_drive(5, 20.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sol, (t, _, _) = solve(drive, camera=False)
    msgs = [w for w in caught if issubclass(w.category, UnobservableHeadingWarning)]
    assert len(msgs) == 1
    assert "'imu'" in str(msgs[0].message)
    assert sol.unobservable_heading == (1,)
    sig = sol.attitude_sigma(t[[0, -1]])
    prior = SOURCES[1].drift.heading_initial
    assert np.all(sig[:, 2] >= 0.95 * prior)  # heading: the initial-offset prior …
    assert sig[1, 2] > sig[0, 2]  # … growing with the random walk
    # tilt stays bounded (its Gauss–Markov prior) and well below the unobservable heading
    assert np.all(sig[:, :2] < SOURCES[1].drift.tilt_sigma)
    assert np.all(sig[:, :2] < 0.5 * prior)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solve(drive)  # with the camera: no warning


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
@pytest.mark.parametrize(
    "name",
    [
        "heading_random_walk_deg_per_sqrt_min",
        "heading_initial_deg",
        "tilt_sigma_deg",
        "tilt_time_constant_s",
    ],
)
def test_drift_priors_are_validated(name, value):
    good = dict(
        heading_random_walk_deg_per_sqrt_min=0.5,
        heading_initial_deg=10.0,
        tilt_sigma_deg=2.0,
        tilt_time_constant_s=3.0,
    )
    good[name] = value
    with pytest.raises(ValueError) as info:
        DriftModel(**good)
    assert str(info.value) == f"Expected `{name}` to be positive and finite, got {value!r}"


@pytest.mark.parametrize("name", ["noise", "bias_random_walk", "bias_initial"])
@pytest.mark.parametrize("value", [0.0, -0.1, math.nan])
def test_gyro_priors_are_validated(name, value):
    good = dict(noise=0.01, bias_random_walk=2e-4, bias_initial=0.02)
    good[name] = value
    with pytest.raises(ValueError) as info:
        GyroModel(**good)
    assert str(info.value) == f"Expected `{name}` to be positive and finite, got {value!r}"


def test_source_sigma_is_validated():
    with pytest.raises(ValueError, match=r"^Expected `sigma` to be positive and finite, got -1$"):
        SourceModel(sigma=-1)
    with pytest.raises(TypeError, match=r"Expected `sigma` to be a number, got 'x'"):
        SourceModel(sigma="x")


def test_no_extrapolation_and_input_errors():
    drive = make_drive(6, 5.0)
    sol, (t, q, s) = solve(drive)
    with pytest.raises(ValueError) as info:
        sol.attitude([t[0], t[-1] + 0.01])
    assert str(info.value) == (
        f"Expected `t` inside the track [{t[0]}, {t[-1]}], got {t[-1] + 0.01} at index 1 "
        "(no extrapolation)"
    )
    for method in (sol.attitude_sigma, sol.bias, sol.bias_sigma):
        with pytest.raises(ValueError, match="no extrapolation"):
            method([t[0] - 1e-6])
    assert sol.attitude([t[0], t[-1]]).shape == (2, 4)
    with pytest.raises(ValueError, match=r"Expected `orientation_source` in \[0, 2\), got 2 at"):
        solve_track(drive.gyro_times, drive.gyro_rates, t, q, np.full(t.size, 2), SOURCES)
    with pytest.raises(ValueError, match=r"Expected `gyro_times` to be strictly increasing"):
        solve_track(drive.gyro_times[::-1], drive.gyro_rates, t, q, s, SOURCES)
    with pytest.raises(ValueError, match=r"Expected `orientation_quats` to be unit quaternions"):
        solve_track(drive.gyro_times, drive.gyro_rates, t, 2 * q, s, SOURCES)
    with pytest.raises(ValueError, match=r"Expected `node_spacing` to be positive and finite"):
        solve_track(drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES, node_spacing=0)


def test_defaults_are_consistent():
    assert DEFAULT_SOURCE_MODELS["camera"].drift is None
    assert DEFAULT_SOURCE_MODELS["imu"].drift is not None
    assert DEFAULT_GYRO_MODEL.noise == 0.01
    # the gate is the χ²(3) quantile at 1 − p: check against the closed-form CDF of χ²(3)
    x = T.GATE_THRESHOLD
    cdf = math.erf(math.sqrt(x / 2)) - math.sqrt(2 * x / math.pi) * math.exp(-x / 2)
    assert abs((1 - cdf) - T.GATE_PROBABILITY) < 1e-10


# --------------------------------------------------------------------------------------
# 6. fixed lag


def _stream(drive, t, q, s, solver, chunk=1.0):
    sizes = []
    for c in np.arange(0.0, drive.truth.duration, chunk):
        g = (drive.gyro_times >= c) & (drive.gyro_times < c + chunk)
        o = (t >= c) & (t < c + chunk)
        solver.push(drive.gyro_times[g], drive.gyro_rates[g], t[o], q[o], s[o])
        sol = solver.solution()
        sizes.append(solver.buffered)
    return sol, sizes


def test_fixed_lag_equals_batch_when_the_lag_covers_the_track():
    """Nothing is marginalised, so the last window solve is the batch solve on the same
    data: equal to rounding (1e-12; the inputs are the same arrays rebuilt by concatenation)."""
    drive = make_drive(7, 20.0)
    t, q, s = drive.merged()
    batch = solve_track(drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES)
    sol, _ = _stream(drive, t, q, s, T.FixedLagTrackSolver(SOURCES, lag=100.0))
    tt = np.linspace(t[0], t[-1], 777)
    assert np.abs(attitude_error(sol.attitude(tt), batch.attitude(tt))).max() < 1e-12
    np.testing.assert_allclose(sol.attitude_sigma(tt), batch.attitude_sigma(tt), rtol=1e-10)
    np.testing.assert_allclose(sol.bias(tt), batch.bias(tt), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sol.inlier, batch.inlier)


def test_fixed_lag_window_equals_batch_with_bounded_memory():
    """A 4 s lag on a 20 s track: marginalisation is exact for a linear problem, so the window
    equals the batch solution on all the data up to the linearisation of the eliminated
    factors (kept at their estimate when eliminated). Measured 8e-6 rad attitude, 3e-5
    relative σ: tolerances 5e-5 rad (≈ σ/30) and 1e-3 relative. Memory: the buffers hold
    the lag + one push (5 s at 200 + 200 + 30 Hz ≈ 2100 samples) however long the stream.
    Without the levelling fit: it is nonlinear, and fitted per window it sees only the
    window (`test_fixed_lag_window_with_levelling` checks that case)."""
    drive = make_drive(7, 20.0, flip_fraction=0.0)
    t, q, s = drive.merged()
    batch = solve_track(
        drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES, robust=None, levelling=False
    )
    solver = T.FixedLagTrackSolver(SOURCES, lag=4.0, robust=None, levelling=False)
    sol, sizes = _stream(drive, t, q, s, solver)
    assert solver.marginalised_nodes > 250 and sol.start > 14.0
    tt = np.linspace(sol.start, sol.end, 500)
    assert np.abs(attitude_error(sol.attitude(tt), batch.attitude(tt))).max() < 5e-5
    np.testing.assert_allclose(sol.attitude_sigma(tt), batch.attitude_sigma(tt), rtol=1e-3)
    np.testing.assert_allclose(sol.offset(1, tt), batch.offset(1, tt), rtol=0, atol=5e-5)
    assert max(sizes[6:]) < 2200
    assert max(sizes[6:]) - min(sizes[6:]) < 200  # flat, not growing
    with pytest.raises(ValueError, match=r"Expected `gyro_times` after the last pushed"):
        solver.push(drive.gyro_times[:2], drive.gyro_rates[:2])


def test_fixed_lag_window_with_levelling():
    """With the levelling fit (default) each 4 s window fits its own levelling model, so the
    window differs from the batch solve, but stays within its uncertainty: measured at most
    0.31 σ apart (σ of the batch solve), σ 0.68–1.0× the batch's. Tolerances 0.5 σ and
    0.6–1.25×."""
    drive = make_drive(7, 20.0, flip_fraction=0.0)
    t, q, s = drive.merged()
    batch = solve_track(drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES, robust=None)
    solver = T.FixedLagTrackSolver(SOURCES, lag=4.0, robust=None)
    sol, _ = _stream(drive, t, q, s, solver)
    assert solver.marginalised_nodes > 250
    tt = np.linspace(sol.start, sol.end, 500)
    sigma = batch.attitude_sigma(tt)
    apart = np.abs(attitude_error(sol.attitude(tt), batch.attitude(tt))) / sigma
    assert apart.max() < 0.5
    ratio = sol.attitude_sigma(tt) / sigma
    assert 0.6 < ratio.min() and ratio.max() < 1.25


def test_covariance_frames_and_offset_sigma():
    drive = make_drive(3, 10.0)
    sol, (t, _, _) = solve(drive)
    tt = np.linspace(t[0], t[-1], 50)
    world = sol.attitude_covariance(tt)
    body = sol.attitude_covariance(tt, frame="body")
    # a rotation of the error frame: same trace and eigenvalues, different axes
    np.testing.assert_allclose(np.trace(body, axis1=1, axis2=2), np.trace(world, axis1=1, axis2=2))
    np.testing.assert_allclose(np.linalg.eigvalsh(body), np.linalg.eigvalsh(world), rtol=1e-9)
    assert np.abs(body - world).max() > 1e-3 * np.abs(world).max()
    with pytest.raises(ValueError, match=r'Expected `frame` to be "world" or "body", got \'x\''):
        sol.attitude_covariance(tt, frame="x")
    # with the camera in the track the offset is pinned far below its priors (10°, 2°)
    sig = sol.offset_sigma(1, tt)
    assert np.all(sig < 0.5 * DEG)


def test_attitude_recomputes_the_gyro_products_it_no_longer_keeps():
    """`attitude` between the nodes equals the formula on the solve's own (S, 4) partial
    products at the final state — which the solution no longer keeps (memory: issue 13) but
    recomputes per query with the same operations in the same order, so the numbers are
    identical (exact equality, no tolerance). Queries at segment starts, node times, the ends
    and in between; a 333 Hz gyro so that node and sample times interleave irregularly."""
    drive = make_drive(4, 6.0, gyro_rate=333, imu_rate=50, cam_rate=30)
    t, q, s = drive.merged()
    args = (drive.gyro_times, drive.gyro_rates, t, q, s, SOURCES)
    sol = solve_track(*args)
    problem, state = solve_track(*args, _build_only=True)
    state.quat, state.bias = sol.node_quat, sol.node_bias
    before, _, bias_int = T._preintegrate(problem.gyro, state, problem.tau.size)
    gy = problem.gyro
    tq = np.concatenate(
        [np.linspace(sol.start, sol.end, 2001), gy.start[::5], sol.node_times, [sol.end]]
    )
    seg = np.clip(np.searchsorted(gy.start, tq, side="right") - 1, 0, gy.start.size - 1)
    part = qmul(
        before[seg],
        qexp((gy.rate[seg] - bias_int[gy.interval[seg]]) * (tq - gy.start[seg])[:, None]),
    )
    _, k, w = sol._locate(tq)
    expect = qmul(qmul(sol.node_quat[k], part), qexp(w[:, None] * sol._gyro_residual[k]))
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    np.testing.assert_array_equal(sol.attitude(tq), expect)
    # nothing (S, 3) or (S, 4) is held; the gyro rates are the caller's array, not a copy
    held = [v for v in vars(sol._gyro).values() if isinstance(v, np.ndarray)]
    assert not any(v.ndim == 2 and v.shape[0] == gy.start.size for v in held)
    assert np.shares_memory(sol._gyro.rates, drive.gyro_rates)
