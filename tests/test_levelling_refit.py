"""The second levelling fit with a speed input (`fusion.smoother._track._level_and_solve`):
the fit made again on the second solve's tilt offsets, at the first fit's τ and with its σ,
and a third solve around the new prediction.

Data: `replay.synth` drives and suites on seeds 20–25 (not the accuracy table's 0–2 or the
held-out 10–12 the change was measured on), with the suites' wheel speed.
"""

import numpy as np
import pytest

from fusion import AttitudeSmoother
from fusion.smoother import _track
from replay.synth import SUITES
from replay.synth import make_drive as synth_drive

SEEDS = range(20, 26)
DURATION = 30.0  # s: the camera's first sample is a larger part of a short drive


def _first_fit_only(monkeypatch):
    first = _track._relevel

    def relevel(problem, state, sol, refit=False):
        return False if refit else first(problem, state, sol)

    monkeypatch.setattr(_track, "_relevel", relevel)


def _fits(monkeypatch, profile, suite_name, seed, speed=True):
    """(result without the second fit, result with it, drive)."""
    suite = SUITES[suite_name]()
    drive = synth_drive(DURATION, seed=seed, profile=profile)
    rec = suite.sample(drive, seed=seed + 100)
    smoother = AttitudeSmoother(**suite.smoother_settings())
    out = []
    for refit in (False, True):
        if not refit:
            _first_fit_only(monkeypatch)
        else:
            monkeypatch.undo()
        out.append(smoother.fit(rec.orientations, rec.rates, speed=rec.speed if speed else None))
    return out[0], out[1], drive


def _rms(res, drive):
    t = np.arange(1.0, DURATION - 1.0, 0.01)
    return np.sqrt(np.mean((res.attitude(t) * drive.evaluate(t).rotations.inv()).magnitude() ** 2))


@pytest.mark.parametrize("profile", ["city", "aggressive"])
def test_second_levelling_fit_lowers_the_attitude_error(monkeypatch, profile):
    """Attitude RMS with / without the second fit on drifting_severe: measured on seeds
    20–25, city 0.874–1.003 (mean 0.971), aggressive 0.945–1.017 (mean 0.982). The bounds
    (mean ≤ 0.99, no drive worse by more than 3 %) leave room for a platform's rounding (the
    figures are deterministic), not for a lost effect."""
    ratios = []
    for seed in SEEDS:
        before, after, drive = _fits(monkeypatch, profile, "drifting_severe", seed)
        ratios.append(_rms(after, drive) / _rms(before, drive))
    print(profile, np.round(ratios, 4))
    assert np.mean(ratios) <= 0.99, ratios
    assert max(ratios) <= 1.03, ratios


def test_second_fit_keeps_the_first_fits_time_constant_and_sigma(monkeypatch):
    """One summary per source, from the second fit: its τ and tilt σ are the first fit's,
    its gain is fitted again (and moves)."""
    before, after, _ = _fits(monkeypatch, "aggressive", "drifting_severe", 21)
    (first,) = before.slow_states[0].solution.levelling
    (second,) = after.slow_states[0].solution.levelling
    assert second.time_constant == first.time_constant
    np.testing.assert_array_equal(second.tilt_sigma, first.tilt_sigma)
    assert second.gain != first.gain


def test_no_second_fit_without_speed(monkeypatch):
    """Without a speed input the pitch prediction repeats the offsets it is fitted to: the
    fit is made once, and the result is the same to the bit."""
    before, after, _ = _fits(monkeypatch, "city", "drifting_mild", 22, speed=False)
    t = np.arange(1.0, DURATION - 1.0, 0.01)
    np.testing.assert_array_equal(before.attitude(t).as_quat(), after.attitude(t).as_quat())
