"""Comparison interpolants from Noakes' paper, behind one scipy-``RotationSpline``-like interface.

These are the *baselines* the nearly cubic spline is measured against (tests, benchmarks,
reports). Every class has

``__init__(times, data, ...)``
    Build the interpolant through ``(times[i], data[i])``.
``__call__(times, order=0)``
    Evaluate at `times` (scalar or shape (M,)): order 0 the curve, 1 its velocity, 2 its
    (covariant) acceleration. All derivatives are closed forms (chain rule through the chart
    or the normalisation, on the exact derivatives of the underlying `CubicSpline`); no
    finite differences anywhere.
``energy(per_segment=False)``
    ``J = ∫ |covariant acceleration|² dt`` by Gauss–Legendre quadrature on each interval
    (`fusion._quadrature.segment_energy`, intervals halved until the value settles).

Classes
-------
`CayleyChartSpline`
    SO(3): natural cubic spline in the Cayley chart around a base rotation (paper, Section 6).
`RotationSplineBaseline`
    SO(3): scipy's `RotationSpline` (cubic rotation vectors per interval; its end condition
    fixes the end rates to the chord rates, so it is *not* a natural spline).
`StereographicSplineS2`
    S²: natural cubic spline in the stereographic chart from (0, 0, 1) (paper, Example 1.1).
`NormalisedEuclideanSplineS2`
    S²: natural cubic spline in E³ through the points, normalised (paper, Example 1.1).

Frame convention (SO(3))
------------------------
Verified from scipy's source (``scipy/spatial/transform/_rotation_spline.py``, scipy 1.17) and
numerically. ``RotationSpline`` writes ``R(t) = R_i · exp(hat(φ(t)))`` with φ a cubic and
returns, for ``order=1``, ``J_r(φ) φ'`` where ``J_r = I − k₁ hat(φ) + k₂ hat(φ)²`` is the
*right* Jacobian of exp, which is the **body-frame** angular velocity

    ω_body = vee(Rᵀ R'),      R = rotation.as_matrix()  (body → world, active),

and for ``order=2`` its time derivative ``dω_body/dt`` (also body frame). A central-difference
check of ``Rᵀ R'`` matches scipy's ``order=1`` to 4e-10 while ``R' Rᵀ`` (world frame) differs by
O(1); a central difference of scipy's ``order=1`` matches its ``order=2`` to 8e-8.
The world-frame quantities are ``ω_world = R ω_body`` and ``dω_world/dt = R dω_body/dt`` (the
extra term ``R' ω_body = R (ω_body × ω_body)`` vanishes), so ``|dω/dt|`` and hence the energy
are frame-independent. The SO(3) classes here default to ``frame="body"`` like scipy and
accept ``frame="world"``.

Evaluation is restricted to ``[times[0], times[-1]]``: outside it a natural spline would be
extrapolated, which is inventing data, so it raises `ValueError`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Literal

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from ._quadrature import segment_energy
from ._so3 import as_times, cayley, cayley_inverse

__all__ = [
    "CayleyChartSpline",
    "NormalisedEuclideanSplineS2",
    "RotationSplineBaseline",
    "StereographicSplineS2",
]

logger = logging.getLogger(__name__)

#: Accepted deviation of ``|x_i|`` from 1 for points on S². Printed data (the paper's, six
#: significant digits) is off by up to ~1e-6; anything further is not a unit vector. Accepted
#: points are then normalised so the curve lies exactly on S².
UNIT_NORM_TOL = 1e-5

# Samples a half-turn from the base are rejected by `fusion._so3.cayley_inverse`
# (`HALF_TURN_MARGIN`): the chart vector 2 tan(θ/2) n is meaningless there.

#: Smallest accepted ``1 − x₃`` (distance of a point from the projection pole (0,0,1) along the
#: axis); at 1e-12 the stereographic coordinates are ~1e6 and rounding dominates.
POLE_TOL = 1e-12

#: Smallest ``|y(t)|`` of the Euclidean spline accepted when normalising: below it the
#: direction ``y/|y|`` is rounding noise.
ZERO_NORM_TOL = 1e-12

#: Relative agreement of two successive quadrature refinements at which an interval's energy
#: is accepted. The Gauss error falls by orders of magnitude per halving on these smooth
#: integrands, so the accepted (finer) value is far more accurate than this.
ENERGY_RTOL = 1e-10

#: Intervals are converged relative to at least this fraction of the total energy.
ENERGY_FLOOR_FRACTION = 1e-6

#: Absolute energy change always accepted. Zero-acceleration curves (geodesic data) give
#: rounding-noise energies ~1e-26 (rad²/s³) that never settle relatively; any real energy of
#: a vehicle trajectory is many orders above this.
ENERGY_ATOL = 1e-20

#: Maximum number of interval halvings in the energy quadrature (2¹⁰ pieces per interval).
ENERGY_MAX_LEVELS = 10

Frame = Literal["body", "world"]


# --------------------------------------------------------------------------- validation


def _check_rotations(rotations: object, n: int, name: str = "rotations") -> Rotation:
    if not isinstance(rotations, Rotation):
        raise TypeError(f"Expected `{name}` to be a scipy Rotation, got {type(rotations).__name__}")
    if rotations.single:
        raise ValueError(f"Expected `{name}` to be a sequence of {n} rotations, got a single one")
    q = rotations.as_quat()
    if q.ndim != 2:
        raise ValueError(f"Expected `{name}` to be 1-dimensional, got shape {q.shape[:-1]}")
    if q.shape[0] != n:
        raise ValueError(f"Expected `{name}` to have length {n} (as `times`), got {q.shape[0]}")
    bad = np.flatnonzero(~np.isfinite(q).all(axis=1))
    if bad.size:
        raise ValueError(f"Expected `{name}` to be finite, got {q[bad[0]]} at index {bad[0]}")
    return rotations


def _check_points(points: object, n: int) -> np.ndarray:
    x = np.asarray(points, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"Expected `points` to have shape (N, 3), got {x.shape}")
    if x.shape[0] != n:
        raise ValueError(f"Expected `points` to have length {n} (as `times`), got {x.shape[0]}")
    bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
    if bad.size:
        raise ValueError(f"Expected `points` to be finite, got {x[bad[0]]} at index {bad[0]}")
    norm = np.linalg.norm(x, axis=1)
    off = np.flatnonzero(np.abs(norm - 1.0) > UNIT_NORM_TOL)
    if off.size:
        i = off[0]
        raise ValueError(
            f"Expected `points` to be unit vectors (|x| within {UNIT_NORM_TOL} of 1), "
            f"got |x| = {norm[i]} at index {i}"
        )
    return x / norm[:, None]


def _check_frame(frame: str) -> Frame:
    if frame not in ("body", "world"):
        raise ValueError(f"Expected `frame` to be 'body' or 'world', got {frame!r}")
    return frame  # type: ignore[return-value]


class _Baseline:
    """Shared evaluation plumbing: argument checks, scalar handling, energy."""

    times: np.ndarray

    def _eval_times(self, times: object, order: int) -> tuple[np.ndarray, bool]:
        if order not in (0, 1, 2):
            raise ValueError(f"Expected `order` to be 0, 1 or 2, got {order!r}")
        t = np.asarray(times, dtype=float)
        if t.ndim > 1:
            raise ValueError(f"Expected `times` to be a scalar or shape (M,), got {t.shape}")
        single = t.ndim == 0
        t = np.atleast_1d(t)
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise ValueError(f"Expected `times` to be finite, got {t[bad[0]]} at index {bad[0]}")
        out = np.flatnonzero((t < self.times[0]) | (t > self.times[-1]))
        if out.size:
            raise ValueError(
                f"Expected `times` within [{self.times[0]}, {self.times[-1]}] (no "
                f"extrapolation), got {t[out[0]]} at index {out[0]}"
            )
        return t, single

    def _acceleration(self, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def energy(self, per_segment: bool = False) -> float | np.ndarray:
        """Energy ``J = ∫ |covariant acceleration|² dt`` over ``[times[0], times[-1]]``.

        Parameters
        ----------
        per_segment : bool
            Return the contribution of each interval ``[times[i-1], times[i]]`` instead of
            the total.

        Returns
        -------
        float or ndarray, shape (N - 1,)
            Total energy, or energy per interval.
        """
        e = _adaptive_energy(self.times, self._acceleration)
        return e if per_segment else float(e.sum())


def _adaptive_energy(
    knots: np.ndarray, acceleration: Callable[[np.ndarray], np.ndarray]
) -> np.ndarray:
    """Per-interval energy by `segment_energy`, halving sub-intervals until it settles.

    Chart-based curves can have integrands with nearby complex poles (the Cayley chart near a
    half-turn: ``1 + |v|²/4`` large): on the paper's Example 6.1 detour interval one 16-node
    Gauss rule is 0.18 % off, so each interval is split into 2, 4, 8, ... equal pieces (only
    the intervals not yet converged) until two successive estimates agree to `ENERGY_RTOL`.
    """
    n = knots.size - 1
    e = segment_energy(knots, acceleration)
    active = np.arange(n)
    pieces = 1
    for _ in range(ENERGY_MAX_LEVELS):
        pieces *= 2
        lo, hi = knots[active], knots[active + 1]
        sub = lo[:, None] + (hi - lo)[:, None] * (np.arange(pieces + 1) / pieces)
        # Union of the sub-knots of the unconverged intervals: pieces spanning the gaps
        # between them belong to converged intervals and are ignored below.
        fine = np.unique(sub.ravel())
        e_fine = segment_energy(fine, acceleration)
        owner = np.searchsorted(knots, 0.5 * (fine[:-1] + fine[1:])) - 1
        e_new = np.bincount(owner, weights=e_fine, minlength=n)[active]
        change = np.abs(e_new - e[active])
        e[active] = e_new
        # Relative to the interval, but not below a fraction of the total: an interval
        # carrying 1e-11 of J (a nearly straight stretch) is rounding-limited at ~1e-9 of
        # itself and needs no more. ENERGY_ATOL covers curves with J = 0 up to rounding.
        scale = np.maximum(e_new, ENERGY_FLOOR_FRACTION * e.sum())
        settled = change <= ENERGY_RTOL * scale + ENERGY_ATOL
        active = active[~settled]
        if not active.size:
            return e
    logger.warning(
        "Energy quadrature did not settle to %g on intervals %s after %d halvings",
        ENERGY_RTOL,
        active.tolist(),
        ENERGY_MAX_LEVELS,
    )
    return e


# --------------------------------------------------------------------------- SO(3)


class CayleyChartSpline(_Baseline):
    """Natural cubic spline in the Cayley chart of SO(3) (the paper's Section 6 baseline).

    ``x(t) = base · ψ(v(t))`` with ``ψ(v) = (I + hat(v)/2)(I − hat(v)/2)⁻¹`` and ``v`` the natural
    Euclidean cubic spline through ``v_i = ψ⁻¹(baseᵀ x_i)``.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing sample times, N ≥ 2.
    rotations : Rotation, length N
        Samples ``x_i``.
    base : Rotation, optional
        Centre of the chart. Default ``rotations[0]``. The paper's Example 6.1 uses the
        identity. Every sample must be less than a half-turn from `base`.
    frame : {"body", "world"}
        Frame of the angular rate and acceleration; "body" (default) matches scipy's
        `RotationSpline`: ``ω = vee(xᵀ x')``; "world": ``ω = vee(x' xᵀ)``.

    Notes
    -----
    With ``Q = ψ(v)``, ``s = 1 + |v|²/4``: ``ω_body = (v' − ½ v×v') / s`` and
    ``dω_body/dt = (v'' − ½ v×v'') / s − ω_body (v·v') / (2s)``; world-frame values are
    ``x ω_body`` and ``x dω_body/dt``.
    """

    def __init__(
        self,
        times: object,
        rotations: Rotation,
        base: Rotation | None = None,
        frame: Frame = "body",
    ) -> None:
        self.times = as_times(times)
        self.rotations = _check_rotations(rotations, self.times.size)
        self.frame = _check_frame(frame)
        if base is None:
            base = rotations[0]
        if not isinstance(base, Rotation) or not base.single:
            raise ValueError(f"Expected `base` to be a single scipy Rotation, got {base!r}")
        self.base = base
        self.chart_points = cayley_inverse(base.inv() * rotations, relative_to="the Cayley base")
        #: The natural cubic spline v(t) in the chart, shape (N, 3) values.
        self.chart_spline = CubicSpline(self.times, self.chart_points, bc_type="natural")

    def _rates(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v = self.chart_spline(t)
        v1 = self.chart_spline(t, 1)
        v2 = self.chart_spline(t, 2)
        s = 1.0 + 0.25 * np.einsum("ij,ij->i", v, v)
        omega = (v1 - 0.5 * np.cross(v, v1)) / s[:, None]
        # d/dt (v × v') = v × v''; ds/dt = v·v'/2.
        omega_dot = (v2 - 0.5 * np.cross(v, v2)) / s[:, None] - omega * (
            0.5 * np.einsum("ij,ij->i", v, v1) / s
        )[:, None]
        return v, omega, omega_dot

    def _acceleration(self, t: np.ndarray) -> np.ndarray:
        # Body frame: |dω/dt| is frame-independent, so the energy needs no rotation.
        return self._rates(t)[2]

    def __call__(self, times: object, order: int = 0) -> Rotation | np.ndarray:
        """Rotation (order 0), angular rate (1, rad/s) or acceleration (2, rad/s²).

        Parameters
        ----------
        times : float or array_like, shape (M,)
        order : {0, 1, 2}

        Returns
        -------
        Rotation of length M, or ndarray of shape (M, 3) in ``self.frame`` (single
        Rotation / shape (3,) for scalar `times`).
        """
        t, single = self._eval_times(times, order)
        v, omega, omega_dot = self._rates(t)
        x = self.base * cayley(v)
        if order == 0:
            result = x
        else:
            result = omega if order == 1 else omega_dot
            if self.frame == "world":
                result = x.apply(result)
        return result[0] if single else result


class RotationSplineBaseline(_Baseline):
    """scipy's `RotationSpline` behind the baseline interface.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing sample times, N ≥ 2.
    rotations : Rotation, length N
        Samples.
    frame : {"body", "world"}
        Frame of rate and acceleration; "body" (default) is scipy's own output.

    Notes
    -----
    Not a natural spline: scipy fixes the end rates to the chord rates of the end intervals.
    """

    def __init__(self, times: object, rotations: Rotation, frame: Frame = "body") -> None:
        self.times = as_times(times)
        self.rotations = _check_rotations(rotations, self.times.size)
        self.frame = _check_frame(frame)
        self.spline = RotationSpline(self.times, rotations)

    def _acceleration(self, t: np.ndarray) -> np.ndarray:
        return self.spline(t, 2)

    def __call__(self, times: object, order: int = 0) -> Rotation | np.ndarray:
        """Rotation (order 0), angular rate (1) or acceleration (2); see `CayleyChartSpline`."""
        t, single = self._eval_times(times, order)
        result = self.spline(t, order)
        if order and self.frame == "world":
            result = self.spline(t).apply(result)
        return result[0] if single else result


# --------------------------------------------------------------------------- S²


def _tangential(x: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Covariant acceleration on S²: the part ``a − ⟨a,x⟩x`` of ``x''`` tangent at x."""
    return a - np.einsum("ij,ij->i", a, x)[:, None] * x


class _SphereBaseline(_Baseline):
    def _derivatives(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _acceleration(self, t: np.ndarray) -> np.ndarray:
        x, _, x2 = self._derivatives(t)
        return _tangential(x, x2)

    def __call__(self, times: object, order: int = 0) -> np.ndarray:
        """Point (order 0), velocity (1) or covariant acceleration (2) on S².

        Parameters
        ----------
        times : float or array_like, shape (M,)
        order : {0, 1, 2}

        Returns
        -------
        ndarray, shape (M, 3), or (3,) for scalar `times`.
            Order 2 is the tangential part ``x'' − ⟨x'',x⟩x`` of the ambient acceleration.
        """
        t, single = self._eval_times(times, order)
        x, x1, x2 = self._derivatives(t)
        result = (x, x1, _tangential(x, x2))[order]
        return result[0] if single else result


class StereographicSplineS2(_SphereBaseline):
    """Natural cubic spline in the stereographic chart of S² from the pole (0, 0, 1).

    ``φ(x) = (x₁, x₂)/(1 − x₃)``; ``x(t) = φ⁻¹(u(t))`` with ``u`` the natural cubic spline in
    E² through ``φ(x_i)`` (the paper's ``x_ch`` of Example 1.1).

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing sample times, N ≥ 2.
    points : array_like, shape (N, 3)
        Unit vectors (within `UNIT_NORM_TOL`, then normalised), none at the pole.

    Notes
    -----
    ``φ⁻¹(u) = N + g·(u₁, u₂, −1)`` with ``N = (0,0,1)``, ``g = 2/(1 + |u|²)``, so
    ``x' = g' w + g w'`` and ``x'' = g'' w + 2g' w' + g w''`` with ``w = (u, −1)``.
    """

    def __init__(self, times: object, points: object) -> None:
        self.times = as_times(times)
        self.points = _check_points(points, self.times.size)
        gap = 1.0 - self.points[:, 2]
        bad = np.flatnonzero(gap < POLE_TOL)
        if bad.size:
            raise ValueError(
                f"Expected `points` away from the projection pole (0, 0, 1), got "
                f"{self.points[bad[0]]} at index {bad[0]}"
            )
        self.chart_points = self.points[:, :2] / gap[:, None]
        self.chart_spline = CubicSpline(self.times, self.chart_points, bc_type="natural")

    def _derivatives(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = self.chart_spline(t)
        u1 = self.chart_spline(t, 1)
        u2 = self.chart_spline(t, 2)
        d = 1.0 + np.einsum("ij,ij->i", u, u)
        d1 = 2.0 * np.einsum("ij,ij->i", u, u1)
        d2 = 2.0 * (np.einsum("ij,ij->i", u1, u1) + np.einsum("ij,ij->i", u, u2))
        g = (2.0 / d)[:, None]
        g1 = (-2.0 * d1 / d**2)[:, None]
        g2 = (-2.0 * d2 / d**2 + 4.0 * d1**2 / d**3)[:, None]
        zeros = np.zeros((len(t), 1))
        w = np.concatenate([u, -np.ones((len(t), 1))], axis=1)
        w1 = np.concatenate([u1, zeros], axis=1)
        w2 = np.concatenate([u2, zeros], axis=1)
        x = g * w
        x[:, 2] += 1.0
        return x, g1 * w + g * w1, g2 * w + 2.0 * g1 * w1 + g * w2


class NormalisedEuclideanSplineS2(_SphereBaseline):
    """Natural cubic spline in E³ through points of S², normalised: ``x = y/|y|``.

    The paper's ``x_norm`` of Example 1.1.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing sample times, N ≥ 2.
    points : array_like, shape (N, 3)
        Unit vectors (within `UNIT_NORM_TOL`, then normalised).

    Notes
    -----
    With ``n = |y|``: ``n' = x·y'``, ``x' = (y' − n' x)/n``, ``n'' = x'·y' + x·y''``,
    ``x'' = (y'' − n'' x − 2n' x')/n``. Evaluation raises `ValueError` where ``y(t)`` passes
    through the origin (``|y| < ZERO_NORM_TOL``).
    """

    def __init__(self, times: object, points: object) -> None:
        self.times = as_times(times)
        self.points = _check_points(points, self.times.size)
        self.euclidean_spline = CubicSpline(self.times, self.points, bc_type="natural")

    def _derivatives(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        y = self.euclidean_spline(t)
        y1 = self.euclidean_spline(t, 1)
        y2 = self.euclidean_spline(t, 2)
        n = np.linalg.norm(y, axis=1)
        bad = np.flatnonzero(n < ZERO_NORM_TOL)
        if bad.size:
            raise ValueError(
                f"The Euclidean spline passes through the origin at `times` = {t[bad[0]]}; "
                "its normalisation is undefined there"
            )
        n = n[:, None]
        x = y / n
        n1 = np.einsum("ij,ij->i", x, y1)[:, None]
        x1 = (y1 - n1 * x) / n
        n2 = (np.einsum("ij,ij->i", x1, y1) + np.einsum("ij,ij->i", x, y2))[:, None]
        x2 = (y2 - n2 * x - 2.0 * n1 * x1) / n
        return x, x1, x2
