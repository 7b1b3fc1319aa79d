"""Settings of the attitude smoother: defaults, validated configuration."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = [
    "AUTO_PSD",
    "DEFAULT_KNOT_SPACING",
    "DEFAULT_PENALTY",
    "MIN_TRACK_SAMPLES",
    "SmootherConfig",
    "positive",
]

#: λ = 1 / q with q the power spectral density of the white noise that drives the penalised
#: derivative in the penalty's Bayesian reading: the smoothing spline is the posterior mean
#: when the penalised derivative is white with PSD q and the samples have their stated σ
#: (residuals are weighted by 1/σ²). q is a property of the vehicle's motion, not of the
#: sensors: z″ ≈ α for ``penalty="acceleration"``, z‴ ≈ α̇ for ``"jerk"``, z⁗ ≈ α̈ for
#: ``"snap"``. With ``smoothing="auto"`` these are only the centres of the per-block evidence
#: search (`fusion.smoother._block.LAMBDA_GRID_STEP`); a number λ is used for every penalty.
AUTO_PSD = {"acceleration": 0.005, "jerk": 0.5, "snap": 1000.0}

#: Default penalty: "auto" = snap in blocks with gyro samples, acceleration in blocks without.
#: Measured (accuracy table, city/highway/aggressive, 3 seeds each, λ by evidence): with the
#: gyro, snap (prior: α' Brownian) beats jerk on α and ω (the synthetic motion, road
#: undulations and smooth manoeuvres, is smoother than a Brownian α) and beats the per-run
#: tuned Savitzky–Golay α; without the gyro, acceleration keeps the lowest attitude error.
DEFAULT_PENALTY = "auto"

#: Blocks solved together as one banded system (measured at 1 kHz: 4…64 give the same speed,
#: peak memory grows ~3 MB per block; any chunking gives the same
#: numbers because blocks are independent).
CHUNK_BLOCKS = 8

#: A block whose inlier samples lie farther than this (rad) from its geodesic is split: the
#: linearisation error of the gyro model and the penalty is O(µ²) (MATH.md §3).
MU_SPLIT = 0.25

#: Default knot spacing (s) of the B-spline offset field. Measured (standard scenario, snap
#: penalty, λ by evidence): 0.05 → 0.025 s lowers the α error on aggressive drives from 11.4
#: to 8.4 °/s² (α is piecewise linear between knots) and changes city/highway by < 7 %;
#: 0.1 s makes the city α error 1.5× worse than 0.05 s.
DEFAULT_KNOT_SPACING = 0.025

#: Minimum orientation samples for a track to be estimated (a B-spline fit needs two
#: distinct times; three keeps a one-off glitch from becoming a track).
MIN_TRACK_SAMPLES = 3


@dataclass(frozen=True)
class SmootherConfig:
    """Validated settings of `AttitudeSmoother` (see there)."""

    window: float
    overlap: float
    smoothing: float | str | None
    orientation_noise: Mapping[str, float]
    gyro_noise: float
    max_gap: float
    robust: str | None
    robust_scale: float
    knot_spacing: float
    estimate_bias: bool
    penalty: str

    @property
    def step(self) -> float:
        return self.window - self.overlap

    @property
    def lam(self) -> dict[str, float]:
        """λ per penalty: 1/`AUTO_PSD` for "auto", else the given number for both."""
        if self.smoothing is None:
            return dict.fromkeys(AUTO_PSD, 0.0)
        if self.smoothing == "auto":
            return {k: 1.0 / q for k, q in AUTO_PSD.items()}
        return dict.fromkeys(AUTO_PSD, float(self.smoothing))  # type: ignore[arg-type]


def positive(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TypeError(f"Expected `{name}` to be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"Expected `{name}` to be positive and finite, got {value!r}")
    return v
