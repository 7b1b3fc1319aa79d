"""Difference (P-spline) penalties of the block problem and the default penalty with a gyro.

`fusion.smoother._block._difference_band` is checked against a literal dense DᵀD built with
`numpy.diff` on the identity; `penalty="auto"` must resolve to pop with a gyro and to
acceleration without; and on a drive with road-noise sinusoids the pop penalty must give a
clearly lower α error than snap (the reason it is the default: `_config.DEFAULT_PENALTY`).
"""

import numpy as np
import pytest

from fusion import AttitudeSmoother
from fusion.smoother._block import (
    AUTO_GYRO_PENALTY,
    BANDWIDTH,
    DIFFERENCE_ORDER,
    MAX_DIFFERENCE_ORDER,
    _difference_band,
    _Layout,
)
from replay.synth import SUITES, make_drive

DEG = np.pi / 180


def dense_from_band(band: np.ndarray) -> np.ndarray:
    """The symmetric matrix of an upper band (BANDWIDTH + 1, n) (scipy upper storage)."""
    n = band.shape[1]
    out = np.zeros((n, n))
    for d in range(BANDWIDTH + 1):
        off = BANDWIDTH - d
        j = np.arange(off, n)
        out[j - off, j] = band[d, off:]
    return out + np.triu(out, 1).T


@pytest.mark.parametrize("name", sorted(DIFFERENCE_ORDER))
def test_difference_band_equals_dense_difference_matrix(name):
    k = DIFFERENCE_ORDER[name]
    n_int = np.array([7, 11])  # two blocks of one chunk, 10 and 14 coefficients per component
    h = np.array([0.025, 0.04])
    lay = _Layout(n_int)
    dense = dense_from_band(_difference_band(lay, h, np.full(2, k)))
    expected = np.zeros_like(dense)
    for b in range(2):
        m = n_int[b] + 3
        d = np.diff(np.eye(m), n=k, axis=0)  # (m − k, m): the k-th differences
        omega = d.T @ d / h[b] ** (2 * k - 1)
        for c in range(3):  # coefficients interleaved per knot: row 3·(cstart + j) + c
            rows = 3 * (lay.cstart[b] + np.arange(m)) + c
            expected[np.ix_(rows, rows)] = omega
    # Entries are O(h^(1−2k)) ≈ 1e19 at most; the band is assembled by bincount sums of the
    # same products, so they agree to a few ulps relative.
    assert np.allclose(dense, expected, rtol=1e-12, atol=0.0)
    # A block given order 0 gets no entries; a mixed chunk is the sum of its blocks' parts.
    mixed = dense_from_band(_difference_band(lay, h, np.array([k, 0])))
    rows0 = np.arange(3 * (n_int[0] + 3))
    assert np.allclose(mixed[np.ix_(rows0, rows0)], expected[np.ix_(rows0, rows0)], rtol=1e-12)
    assert not mixed[3 * (n_int[0] + 3) :].any()


def test_bandwidth_covers_the_highest_order():
    # Δᵏ couples coefficients k apart: interleaved rows 3j + c and 3(j + k) + c' ≤ 3k + 2 apart.
    assert BANDWIDTH == 3 * MAX_DIFFERENCE_ORDER + 2
    assert max(DIFFERENCE_ORDER.values()) == MAX_DIFFERENCE_ORDER


def drive_samples(seconds: float, seed: int):
    suite = SUITES["standard"]()
    drive = make_drive(seconds, seed=seed, profile="aggressive")
    rec = suite.sample(drive, seed=100 + seed)
    return drive, rec.samples["imu"], rec.samples["camera"], rec.samples["gyro"]


def test_auto_penalty_is_pop_with_gyro_and_acceleration_without():
    _drive, imu, cam, gyro = drive_samples(6.0, 3)
    noise = {"imu": 0.2 * DEG, "camera": 1.0 * DEG}
    with_gyro = AttitudeSmoother(orientation_noise=noise).fit([imu, cam], gyro)
    assert {b.penalty for b in with_gyro.blocks} == {AUTO_GYRO_PENALTY} == {"pop"}
    without = AttitudeSmoother(orientation_noise=noise).fit([imu, cam])
    assert {b.penalty for b in without.blocks} == {"acceleration"}


def test_pop_beats_snap_on_alpha_with_road_noise():
    # The aggressive profile's road noise (sinusoids of 0.05–0.4° at 1–4 Hz) dominates α;
    # the gyro's white noise grows as f² in α. Pop's steeper cut-off passes less of it.
    # Measured on 30 s drives, seeds 10–12: α RMS pop/snap 0.62–0.65; on this 12 s drive 0.6
    # (see the test's output on failure). 0.85 leaves room for other seeds of the synth.
    seconds = 12.0
    drive, imu, cam, gyro = drive_samples(seconds, 4)
    grid = np.arange(1.0, seconds - 1.0, 0.01)
    truth = drive.evaluate(grid).angular_acceleration
    noise = {"imu": 0.2 * DEG, "camera": 1.0 * DEG}
    errors = {}
    for penalty in ("snap", "pop"):
        # the blocks' α (the batch rate refinement would replace it on this 12 s track)
        res = AttitudeSmoother(orientation_noise=noise, penalty=penalty, rate_refinement=False).fit(
            [imu, cam], gyro
        )
        e = res.angular_acceleration(grid) - truth
        errors[penalty] = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    assert errors["pop"] < 0.85 * errors["snap"], errors
