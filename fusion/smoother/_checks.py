"""Argument checks shared by the smoother's modules (a leaf: imports nothing of the package)."""

from __future__ import annotations

import math

__all__ = ["positive", "within"]


def within(name: str, value: object, bounds: tuple[float, float], why: str) -> float:
    """`positive`, and inside `bounds` (inclusive), else a ValueError naming `name`."""
    v = positive(name, value)
    lo, hi = bounds
    if not lo <= v <= hi:
        raise ValueError(f"Expected `{name}` between {lo:g} and {hi:g} ({why}), got {value!r}")
    return v


def positive(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TypeError(f"Expected `{name}` to be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"Expected `{name}` to be positive and finite, got {value!r}")
    return v
