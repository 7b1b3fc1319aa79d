"""The test that takes a default-drifting source as clean (`fusion.smoother._prepass.consistent`).

Its limit on the mean squared normalised residual tightens with the sample count: the mean of
n χ²₃ values has standard error √(6/n), so a fixed limit lets a systematic offset through in
a long span (a drifting AHRS taken as clean gave 0.74° attitude error, see
`CONSISTENT_STANDARD_ERRORS`).
"""

from types import SimpleNamespace

import numpy as np

from fusion.smoother._prepass import CONSISTENT_CHI2, CONSISTENT_STANDARD_ERRORS, consistent


def solution(d2_per_source: list[np.ndarray]) -> tuple[SimpleNamespace, np.ndarray]:
    src = np.concatenate([np.full(d.size, k) for k, d in enumerate(d2_per_source)])
    d2 = np.concatenate(d2_per_source)
    sol = SimpleNamespace(inlier=np.ones(d2.size, dtype=bool), normalised_residual=np.sqrt(d2))
    return sol, src


def chi2_3(rng: np.random.Generator, n: int, offset: float = 0.0) -> np.ndarray:
    """Squared norms of n 3-vectors of N(0, 1) noise plus a constant offset (σ units)."""
    x = rng.normal(0.0, 1.0, (n, 3))
    x[:, 0] += offset
    return np.sum(x * x, axis=1)


def test_clean_sources_pass_and_an_offset_fails_in_a_long_span():
    rng = np.random.default_rng(0)
    clean = [chi2_3(rng, 12000), chi2_3(rng, 1800)]
    assert consistent(*solution(clean), testable=[0])
    # An offset of 0.7σ on the camera adds 0.49 to its mean χ²: below the old fixed 3.6,
    # but > 10 standard errors over 1800 samples.
    offset = [chi2_3(rng, 12000), chi2_3(rng, 1800, offset=0.7)]
    mean = float(np.mean(offset[1]))
    assert 3.0 + CONSISTENT_STANDARD_ERRORS * np.sqrt(6.0 / 1800) < mean < CONSISTENT_CHI2
    assert not consistent(*solution(offset), testable=[0])


def test_short_spans_keep_the_fixed_limit():
    # With 40 samples the standard error is 0.39: the limit is CONSISTENT_CHI2, not 4.5.
    rng = np.random.default_rng(1)
    d2 = chi2_3(rng, 40)
    d2 *= 3.4 / d2.mean()  # mean 3.4: below the fixed limit
    assert consistent(*solution([d2]), testable=[0])
    d2 *= 3.8 / 3.4  # mean 3.8: above it
    assert not consistent(*solution([d2]), testable=[0])


def test_clean_sources_pass_at_the_stated_rate():
    # 4 standard errors: a clean source fails with probability ≈ 3e-5; 200 clean spans of
    # 1000 samples must all pass (a limit at 1–2 standard errors would fail ~5–30 of them).
    rng = np.random.default_rng(2)
    fails = sum(not consistent(*solution([chi2_3(rng, 1000)]), testable=[0]) for _ in range(200))
    assert fails == 0
