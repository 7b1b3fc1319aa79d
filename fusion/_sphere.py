"""Nearly cubic splines (Noakes) on the unit sphere Sᵐ ⊂ Eᵐ⁺¹, m ≥ 2, solved in O(n)."""

from __future__ import annotations

import warnings

import numpy as np

from ._exceptions import FarFromGeodesicError, PoorApproximationWarning
from ._geodesic import SphereGeodesic
from ._lspline import NaturalLSpline
from ._quadrature import segment_energy
from ._so3 import as_times
from ._spline import POOR_APPROXIMATION_MU, check_eval_times, check_order

__all__ = ["SphereNearlyCubicSpline", "UNIT_NORM_TOLERANCE"]

#: Largest | |x| − 1 | accepted for a point given on the sphere (float32 round-off is 6e-8).
UNIT_NORM_TOLERANCE = 1e-6


class SphereNearlyCubicSpline:
    """Interpolating nearly cubic spline on Sᵐ (the paper's Section 5).

    x(t) = (γ(t) + Y(t)) / |γ(t) + Y(t)| with Y a C² track-sum of bi-Jacobi fields along the
    great circle γ. In the parallel frame (E₁ = γ'/ω and fixed normals e₃…e_{m+1}) the
    along-track coordinate is a natural cubic spline and each normal one a natural L-spline
    with L = D² + ω²: m independent tridiagonal solves.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing, N ≥ 2.
    points : array_like, shape (N, m + 1)
        Unit vectors, m ≥ 2.
    geodesic : SphereGeodesic, optional
        Default `SphereGeodesic.fit(times, points)`.
    """

    def __init__(
        self, times: np.ndarray, points: np.ndarray, geodesic: SphereGeodesic | None = None
    ) -> None:
        t = as_times(times)
        x = np.asarray(points, dtype=float)
        if x.ndim != 2 or x.shape[0] != t.size or x.shape[1] < 3:
            raise ValueError(
                f"Expected `points` to have shape ({t.size}, m + 1), m ≥ 2, got {x.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
        if bad.size:
            raise ValueError(f"Expected `points` to be finite, got {x[bad[0]]} at index {bad[0]}")
        norm_err = np.abs(np.linalg.norm(x, axis=1) - 1)
        bad = np.flatnonzero(norm_err > UNIT_NORM_TOLERANCE)
        if bad.size:
            i = bad[0]
            raise ValueError(
                f"Expected `points` to be unit vectors, got norm {1 + norm_err[i]:.9g} at index {i}"
            )
        if geodesic is None:
            geodesic = SphereGeodesic.fit(t, x)
        if geodesic.dim != x.shape[1] - 1:
            raise ValueError(
                f"Expected `geodesic` in S^{x.shape[1] - 1}, got one in S^{geodesic.dim}"
            )
        self.times, self.points, self.geodesic = t, x, geodesic
        g = geodesic(t)
        cos_d = np.einsum("ij,ij->i", g, x)
        bad = np.flatnonzero(cos_d <= 0)
        if bad.size:
            i = bad[0]
            raise FarFromGeodesicError(
                f"Expected every point to be less than a quarter-turn from the geodesic, got "
                f"{np.degrees(np.arccos(np.clip(cos_d[i], -1, 1))):.4f}° at index {i}"
            )
        self.offsets = np.arccos(np.clip(cos_d, -1.0, 1.0))
        mu = float(self.offsets.max())
        if mu > POOR_APPROXIMATION_MU:
            warnings.warn(
                f"Points lie up to µ = {mu:.3g} rad from the geodesic (> {POOR_APPROXIMATION_MU} "
                "rad): the nearly cubic approximation is poor there",
                PoorApproximationWarning,
                stacklevel=2,
            )
        # F(t, x) = x/⟨γ, x⟩ − γ, the inverse of the quasi-exponential (z + w)/|z + w|.
        field = x / cos_d[:, None] - g
        f = np.column_stack(
            [np.einsum("ij,ij->i", field, geodesic.tangent(t)), field @ geodesic.basis[:, 2:]]
        )
        a = np.full(f.shape[1], geodesic.omega)
        a[0] = 0.0  # along γ the Jacobi operator is D²
        self._lspline = NaturalLSpline(t, f, a)

    def distance_to_geodesic(self) -> float:
        """µ_γ(D) = max_i d(x_i, γ(t_i)) in radians."""
        return float(self.offsets.max())

    def __call__(self, times: np.ndarray, order: int = 0) -> np.ndarray:
        """Points (order 0), velocities (1) or covariant accelerations (2), shape (M, m + 1).

        A scalar `times` gives shape (m + 1,).
        """
        order = check_order(order)
        if np.ndim(times) == 0:
            return self(np.atleast_1d(times), order)[0]
        t = check_eval_times(times, self.times[0], self.times[-1])
        geo = self.geodesic
        w = geo.omega
        z = self._lspline(t, order)
        gam, e1, normals = geo(t), geo.tangent(t), geo.basis[:, 2:]
        # Y and derivatives, using E₁' = −ω γ and γ' = ω E₁ (normals are constant).
        p = [gam + z[0][:, :1] * e1 + z[0][:, 1:] @ normals.T]
        if order >= 1:
            dy = z[1][:, :1] * e1 - w * z[0][:, :1] * gam + z[1][:, 1:] @ normals.T
            p.append(w * e1 + dy)
        if order >= 2:
            d2y = (
                (z[2][:, :1] - w * w * z[0][:, :1]) * e1
                - 2 * w * z[1][:, :1] * gam
                + z[2][:, 1:] @ normals.T
            )
            p.append(-w * w * gam + d2y)
        r = np.linalg.norm(p[0], axis=1)[:, None]
        x = p[0] / r
        if order == 0:
            return x
        dr = np.einsum("ij,ij->i", x, p[1])[:, None]
        dx = (p[1] - dr * x) / r
        if order == 1:
            return dx
        d2r = (np.einsum("ij,ij->i", dx, p[1]) + np.einsum("ij,ij->i", x, p[2]))[:, None]
        d2x = (p[2] - d2r * x - 2 * dr * dx) / r
        return d2x - np.einsum("ij,ij->i", d2x, x)[:, None] * x

    def energy(self, per_segment: bool = False) -> float | np.ndarray:
        """J = ∫ |x'' − ⟨x'', x⟩x|² dt by Gauss quadrature per interval."""
        parts = segment_energy(self.times, lambda t: self(t, 2))
        return parts if per_segment else float(parts.sum())
