"""Smooth scalar signals with exact closed-form time derivatives.

A `Signal` is a C^∞ function of time that returns its value *and* its first `order` time
derivatives, evaluated in closed form (no finite differences). Signals add (``a + b``), scale
(``2.0 * a``), multiply (``a * b``, Leibniz rule) and differentiate (``a.derivative(n)``), which
is all the truth generator needs to build Euler angles such as
``roll = gain * speed * yaw.derivative(1) + road_noise``.

The building blocks are

* `Constant` — a constant value;
* `Sinusoid` — ``A sin(2π f t + φ)``;
* `TanhTrain` — a sum of logistic smooth steps ``A (1 + tanh u) / 2`` and bumps
  ``A sech² u`` with ``u = (t − c) / τ``. Every derivative of ``tanh`` is a polynomial in
  ``s = tanh u`` (``d/du P(s) = P'(s) (1 − s²)``), so the derivatives are evaluated from exact
  polynomials. Each term is only evaluated where ``|u| ≤ TANH_CUTOFF``: beyond that,
  ``tanh u`` rounds to ±1 in double precision, so the term equals its asymptote to machine
  precision. This keeps an hour-long drive with hundreds of turns linear in the sample count.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import comb

import numpy as np
from numpy.polynomial import Polynomial

__all__ = ["Constant", "Signal", "Sinusoid", "TanhTrain"]

#: |u| beyond which ``1 − |tanh u| < 2.2e-16``: the term is at its asymptote in double precision.
TANH_CUTOFF = 19.0


def _as_time_array(t: object) -> np.ndarray:
    arr = np.asarray(t, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"Expected `t` to have shape (M,), got {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"Expected `t` to be finite, got {arr[bad[0]]} at index {bad[0]}")
    return arr


def _check_order(order: int) -> int:
    if int(order) != order or order < 0:
        raise ValueError(f"Expected `order` to be a non-negative integer, got {order!r}")
    return int(order)


class Signal:
    """Abstract smooth scalar signal of time with exact derivatives.

    Subclasses implement `_derivatives` for 1-D float arrays.
    """

    def derivatives(self, t: object, order: int = 0) -> np.ndarray:
        """Value and time derivatives up to `order`.

        Parameters
        ----------
        t : array_like, shape (M,)
            Times in seconds (any order).
        order : int
            Highest derivative returned.

        Returns
        -------
        ndarray, shape (order + 1, M)
            Row ``k`` is the ``k``-th time derivative (row 0 the value).
        """
        return self._eval(_as_time_array(t), _check_order(order), {})

    def _eval(self, t: np.ndarray, order: int, cache: dict[int, np.ndarray]) -> np.ndarray:
        """`_derivatives` memoised per evaluation: a signal shared by several expressions
        (the yaw inside the roll lean, the speed inside pitch and roll) is computed once.

        `cache` maps ``id(signal)`` to its derivatives at `t`; it lives for one evaluation of
        one time array only, while all signals are alive, so ids cannot be reused.
        """
        hit = cache.get(id(self))
        if hit is not None and hit.shape[0] > order:
            return hit[: order + 1]
        out = self._derivatives(t, order, cache)
        cache[id(self)] = out
        return out

    def __call__(self, t: object) -> np.ndarray:
        """Value at times `t`, shape (M,)."""
        return self.derivatives(t, 0)[0]

    def _derivatives(
        self, t: np.ndarray, order: int, cache: dict[int, np.ndarray]
    ) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def derivative(self, n: int = 1) -> Signal:
        """The `n`-th time derivative as a signal."""
        return _Derivative(self, _check_order(n)) if n else self

    def __add__(self, other: Signal) -> Signal:
        if not isinstance(other, Signal):
            return NotImplemented
        return _Sum((self, other))

    def __mul__(self, other: Signal | float) -> Signal:
        if isinstance(other, Signal):
            return _Product(self, other)
        if np.isscalar(other):
            return _Scaled(self, float(other))
        return NotImplemented

    __rmul__ = __mul__


@dataclass(frozen=True)
class Constant(Signal):
    """Constant signal ``value`` (all derivatives zero)."""

    value: float = 0.0

    def _derivatives(self, t: np.ndarray, order: int, cache: dict) -> np.ndarray:
        out = np.zeros((order + 1, t.size))
        out[0] = self.value
        return out


@dataclass(frozen=True, eq=False)
class Sinusoid(Signal):
    """Sum of sinusoids ``Σ_i A_i sin(2π f_i t + φ_i)``.

    Parameters
    ----------
    amplitudes, frequencies, phases : array_like, shape (K,)
        Amplitudes (signal units), frequencies (Hz) and phases (rad).
    """

    amplitudes: np.ndarray
    frequencies: np.ndarray
    phases: np.ndarray

    def __post_init__(self) -> None:
        raw = (self.amplitudes, self.frequencies, self.phases)
        arrs = [np.atleast_1d(np.asarray(a, dtype=float)) for a in raw]
        shapes = {a.shape for a in arrs}
        if len(shapes) != 1 or arrs[0].ndim != 1:
            raise ValueError(
                "Expected `amplitudes`, `frequencies`, `phases` to share one shape (K,), got "
                f"{[a.shape for a in arrs]}"
            )
        for name, a in zip(("amplitudes", "frequencies", "phases"), arrs, strict=True):
            object.__setattr__(self, name, a)

    def _derivatives(self, t: np.ndarray, order: int, cache: dict) -> np.ndarray:
        out = np.zeros((order + 1, t.size))
        for a, f, p in zip(self.amplitudes, self.frequencies, self.phases, strict=True):
            w = 2.0 * np.pi * f
            arg = w * t + p
            s = np.sin(arg)
            c = np.cos(arg) if order else s
            # d^k/dt^k sin(arg) cycles through sin, cos, −sin, −cos, scaled by w^k.
            for k in range(order + 1):
                base = s if k % 2 == 0 else c
                sign = 1.0 if k % 4 < 2 else -1.0
                out[k] += (sign * a * w**k) * base
        return out


def _tanh_polys(shape: Polynomial, order: int) -> list[Polynomial]:
    """Polynomials ``P_k(s)`` with ``d^k/du^k shape(tanh u) = P_k(tanh u)``."""
    sech2 = Polynomial([1.0, 0.0, -1.0])  # d tanh / du = 1 − tanh²
    polys = [shape]
    for _ in range(order):
        polys.append(polys[-1].deriv() * sech2)
    return polys


def _horner(coef: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``Σ_k coef[k] s^k`` by Horner's rule with in-place updates (no domain mapping)."""
    acc = np.full_like(s, coef[-1])
    for c in coef[-2::-1]:
        acc *= s
        acc += c
    return acc


#: ``(1 + s) / 2``: logistic smooth step from 0 to 1.
_STEP = Polynomial([0.5, 0.5])
#: ``1 − s² = sech² u``: bump of height 1 returning to 0.
_BUMP = Polynomial([1.0, 0.0, -1.0])


@dataclass(frozen=True, eq=False)
class TanhTrain(Signal):
    """Sum of logistic smooth steps and sech² bumps, ``u_i = (t − c_i) / τ_i``.

    ``Σ_i A_i (1 + tanh u_i)/2  +  Σ_j B_j sech² u_j``. A step rises by ``A_i`` (10 %–90 % in
    ``2.2 τ_i``) with peak slope ``A_i / (2 τ_i)``; a bump returns to zero.

    Parameters
    ----------
    step_centers, step_widths, step_amplitudes : array_like, shape (K,)
        Centres ``c_i`` (s), widths ``τ_i`` (s, > 0) and heights ``A_i`` of the steps.
    bump_centers, bump_widths, bump_amplitudes : array_like, shape (L,)
        Same for the bumps.
    """

    step_centers: np.ndarray = field(default_factory=lambda: np.zeros(0))
    step_widths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    step_amplitudes: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bump_centers: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bump_widths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bump_amplitudes: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        for kind in ("step", "bump"):
            names = [f"{kind}_centers", f"{kind}_widths", f"{kind}_amplitudes"]
            arrs = [np.atleast_1d(np.asarray(getattr(self, n), dtype=float)) for n in names]
            if len({a.shape for a in arrs}) != 1 or arrs[0].ndim != 1:
                raise ValueError(
                    f"Expected {', '.join(f'`{n}`' for n in names)} to share one shape (K,), "
                    f"got {[a.shape for a in arrs]}"
                )
            for n, a in zip(names, arrs, strict=True):
                bad = np.flatnonzero(~np.isfinite(a))
                if bad.size:
                    raise ValueError(
                        f"Expected `{n}` to be finite, got {a[bad[0]]} at index {bad[0]}"
                    )
                object.__setattr__(self, n, a)
            w = arrs[1]
            bad = np.flatnonzero(w <= 0)
            if bad.size:
                raise ValueError(
                    f"Expected `{kind}_widths` to be positive, got {w[bad[0]]} at index {bad[0]}"
                )

    def _derivatives(self, t: np.ndarray, order: int, cache: dict) -> np.ndarray:
        # Work on sorted times so each term's window is one contiguous slice.
        if t.size > 1 and np.any(np.diff(t) < 0):
            perm = np.argsort(t, kind="stable")
            out_sorted = self._derivatives_sorted(t[perm], order)
            out = np.empty_like(out_sorted)
            out[:, perm] = out_sorted
            return out
        return self._derivatives_sorted(t, order)

    def _derivatives_sorted(self, t: np.ndarray, order: int) -> np.ndarray:
        out = np.zeros((order + 1, t.size))
        # Steps that have fully risen before t contribute their height; sum them all at once
        # with a cumulative sum over window ends instead of adding per term to every sample.
        ends = self.step_centers + TANH_CUTOFF * self.step_widths
        by_end = np.argsort(ends)
        cum = np.concatenate(([0.0], np.cumsum(self.step_amplitudes[by_end])))
        out[0] += cum[np.searchsorted(ends[by_end], t, side="right")]
        for shape, centers, widths, amps in (
            (_STEP, self.step_centers, self.step_widths, self.step_amplitudes),
            (_BUMP, self.bump_centers, self.bump_widths, self.bump_amplitudes),
        ):
            coefs = [p.coef for p in _tanh_polys(shape, order)]
            lo = np.searchsorted(t, centers - TANH_CUTOFF * widths, side="left")
            # Window [start, end): samples at t ≥ end are in the risen-steps offset above.
            hi = np.searchsorted(t, centers + TANH_CUTOFF * widths, side="left")
            # One Python iteration per term (turn, lane change), never per sample.
            for i in np.flatnonzero(hi > lo):
                sl = slice(lo[i], hi[i])
                s = np.tanh((t[sl] - centers[i]) / widths[i])
                for k, coef in enumerate(coefs):
                    out[k, sl] += _horner(coef * (amps[i] / widths[i] ** k), s)
        return out


@dataclass(frozen=True)
class _Sum(Signal):
    terms: tuple[Signal, ...]

    def _derivatives(self, t: np.ndarray, order: int, cache: dict) -> np.ndarray:
        out = self.terms[0]._eval(t, order, cache).copy()  # cached arrays are read-only here
        for term in self.terms[1:]:
            out += term._eval(t, order, cache)
        return out


@dataclass(frozen=True)
class _Scaled(Signal):
    inner: Signal
    factor: float

    def _derivatives(self, t: np.ndarray, order: int, cache: dict) -> np.ndarray:
        return self.factor * self.inner._eval(t, order, cache)


@dataclass(frozen=True)
class _Product(Signal):
    a: Signal
    b: Signal

    def _derivatives(self, t: np.ndarray, order: int, cache: dict) -> np.ndarray:
        da = self.a._eval(t, order, cache)
        db = self.b._eval(t, order, cache)
        out = np.zeros_like(da)
        # Leibniz rule: (ab)^(k) = Σ_j C(k, j) a^(j) b^(k−j).
        for k in range(order + 1):
            for j in range(k + 1):
                out[k] += comb(k, j) * da[j] * db[k - j]
        return out


@dataclass(frozen=True)
class _Derivative(Signal):
    inner: Signal
    n: int

    def _derivatives(self, t: np.ndarray, order: int, cache: dict) -> np.ndarray:
        return self.inner._eval(t, order + self.n, cache)[self.n :]
