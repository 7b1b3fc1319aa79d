"""Nearly cubic splines (Noakes) in bi-invariant SO(3), solved in O(n)."""

from __future__ import annotations

import warnings
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from . import _kernels
from ._exceptions import PoorApproximationWarning
from ._geodesic import Geodesic
from ._lspline import (
    _ALPHA,
    _BETA,
    _PHI_ODD,
    _PHI_V_EVEN,
    _TERM_LIMITS,
    SERIES_THRESHOLD,
    NaturalLSpline,
    conjugacy_error,
)
from ._quadrature import segment_energy
from ._quat import cross, matvec, qangle, qapply, qapply_inv, qconj, qmul
from ._so3 import (
    HALF_TURN_MARGIN,
    as_rotation,
    as_times,
    cayley_inverse_quat,
    cayley_quat,
    half_turn_error,
)

__all__ = [
    "POOR_APPROXIMATION_MU",
    "NearlyCubicSpline",
    "check_eval_times",
    "check_order",
    "curve_from_offset",
    "frame_coordinates",
    "offset_coordinates_numpy",
]

#: µ_γ(D) (rad) past which we warn. The spline solves the problem linearised about γ: it
#: satisfies the Riemannian cubic equation up to O(µ²) while the accelerations it models are
#: O(µ). At µ ≈ 0.5 rad (29°) the Cayley chart's own distortion (tan(φ/2) vs φ/2) reaches 8 %
#: and the neglected terms are no longer small beside the kept ones; the paper's Example 6.1
#: (µ = 0.106) is comfortably inside.
POOR_APPROXIMATION_MU = 0.5


def check_eval_times(times: object, t0: float, t1: float) -> np.ndarray:
    """Evaluation times as a finite (M,) array inside [t0, t1] (no extrapolation)."""
    t = np.atleast_1d(np.asarray(times, dtype=float))
    if t.ndim != 1:
        raise ValueError(f"Expected `times` to have shape (M,), got {t.shape}")
    # two reductions on the good path (NaN propagates through min/max and fails both tests)
    if t.size and t.min() >= t0 and t.max() <= t1:
        return t
    bad = np.flatnonzero(~np.isfinite(t) | (t < t0) | (t > t1))
    if bad.size:
        raise ValueError(
            f"Expected `times` within the knots [{t0}, {t1}], got {t[bad[0]]} at index {bad[0]}"
        )
    return t


def check_order(order: object) -> int:
    """`order` as an int in {0, 1, 2}: `TypeError` if not an integer (1.0, True)."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise TypeError(
            f"Expected `order` to be an int (0, 1 or 2), got {order!r} of type "
            f"{type(order).__name__}"
        )
    if order not in (0, 1, 2):
        raise ValueError(f"Expected `order` to be 0, 1 or 2, got {order!r}")
    return int(order)


def offset_coordinates_numpy(
    geodesic: Geodesic, t: np.ndarray, quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Numpy reference of `_kernels.offset_coordinates`: d(x_i, γ(t_i)) (N,), z (N, 3)."""
    relative = qmul(qconj(geodesic.quat(t)), quat)
    return qangle(relative), frame_coordinates(geodesic, t, cayley_inverse_quat(relative))


def _rotate_normal_plane(z: list[np.ndarray], a: float, theta: np.ndarray) -> list[np.ndarray]:
    """y = R₁(θ) z and its derivatives, θ = a (t − t_ref), from z and its derivatives.

    R₁ turns components 2, 3 by −θ: with ζ = z₂ + i z₃, y₂ + i y₃ = e^{−iθ} ζ, so the k-th
    derivative is e^{−iθ} (D − i a)^k ζ.
    """
    rot = np.exp(-1j * theta)
    zeta = [zk[:, 1] + 1j * zk[:, 2] for zk in z]
    out = []
    for k in range(len(z)):
        # (D − i a)^k ζ = Σ_j C(k, j) (−i a)^{k−j} ζ^{(j)}
        acc = np.zeros_like(zeta[0])
        coeff = 1.0
        for j in range(k, -1, -1):
            acc = acc + coeff * (-1j * a) ** (k - j) * zeta[j]
            coeff = coeff * j / (k - j + 1)
        eta = rot * acc
        out.append(np.column_stack([z[k][:, 0], eta.real, eta.imag]))
    return out


def frame_coordinates(geodesic: Geodesic, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Parallel-frame coordinates z = R₁(θ)ᵀ Pᵀ V of offsets V (M, 3) at times t (M,)."""
    w = matvec(geodesic.frame.T, v)  # Pᵀ V, row-wise
    theta = 0.5 * geodesic.omega * (t - geodesic.t_ref)
    c, s = np.cos(theta), np.sin(theta)
    return np.column_stack([w[:, 0], c * w[:, 1] - s * w[:, 2], s * w[:, 1] + c * w[:, 2]])


def curve_from_offset(geodesic: Geodesic, t: np.ndarray, z: list[np.ndarray]) -> list[np.ndarray]:
    """x = γ·cay(V) and its body rate and acceleration from frame coordinates z, z', z''.

    Parameters
    ----------
    geodesic : Geodesic
    t : ndarray, shape (M,)
    z : list of ndarray, each (M, 3)
        z and its first derivatives (1 to 3 entries).

    Returns
    -------
    list of ndarray
        Quaternions of x (M, 4), then (as many as `z` allows) ω_body (M, 3), ω̇_body (M, 3).
    """
    a = 0.5 * geodesic.omega  # normal-plane rotation rate of the parallel frame (Lemma 6.1)
    y = _rotate_normal_plane(z, a, a * (t - geodesic.t_ref))
    v = [matvec(geodesic.frame, yk) for yk in y]
    q = cayley_quat(v[0])
    out = [qmul(geodesic.quat(t), q)]
    if len(v) == 1:
        return out
    denominator = 1.0 + 0.25 * np.einsum("ij,ij->i", v[0], v[0])
    numerator = v[1] - 0.5 * cross(v[0], v[1])
    rate_q = numerator / denominator[:, None]  # body rate of cay(V)
    carried = qapply_inv(q, geodesic.rate)  # Qᵀ (ω n)
    out.append(carried + rate_q)
    if len(v) >= 3:
        d_numerator = v[2] - 0.5 * cross(v[0], v[2])
        d_denominator = 0.5 * np.einsum("ij,ij->i", v[0], v[1])
        d_rate_q = (
            d_numerator / denominator[:, None]
            - numerator * (d_denominator / denominator**2)[:, None]
        )
        out.append(cross(carried, rate_q) + d_rate_q)
    return out


class NearlyCubicSpline:
    """Interpolating nearly cubic spline in bi-invariant SO(3) (L. Noakes).

    Near a geodesic γ, the natural Riemannian cubic spline through the samples is replaced by
    x(t) = γ(t)·cay(V(t)) with V a C² track-sum of bi-Jacobi fields along γ that interpolates
    the data and satisfies the natural end conditions. In γ's parallel frame this is three
    independent scalar natural L-splines (one cubic along the axis, two with L = D² + ω²/4
    across it), each one symmetric tridiagonal solve: O(n) time and memory.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing knot times, N ≥ 2.
    rotations : Rotation of length N, or ndarray, shape (N, 3, 3)
        Samples x_i (vehicle-to-world). Matrices must be rotations (not projected).
    geodesic : Geodesic, optional
        The geodesic to linearise about; default `Geodesic.fit(times, rotations)`.

    Notes
    -----
    The fitted geodesic is unwrapped (`Geodesic.fit`), so data turning many times about a
    steady axis are near it: validity is about µ, the distance to γ, not the angle turned.

    Fitting and evaluation run in compiled kernels (`fusion._kernels`, numba, cached on
    disk); the numpy implementation (`_evaluate_numpy`) is their test oracle.

    Frame convention, as scipy's `RotationSpline`: angular rate and acceleration are in the
    **body** frame by default, ω_body with x' = x·hat(ω_body); ``frame="world"`` gives
    ω_world = x·ω_body (x' = hat(ω_world)·x) and d/dt ω_world = x·ω̇_body.

    Raises
    ------
    ValueError
        Bad times or rotations (named argument and index).
    ConjugateIntervalError
        An interval with ω·h ≥ 2π, where the bi-Jacobi system is singular.
    FarFromGeodesicError
        A sample a half-turn or more from γ(t_i).

    Warns
    -----
    PoorApproximationWarning
        If µ_γ(D) > `POOR_APPROXIMATION_MU`.
    """

    def __init__(
        self,
        times: np.ndarray,
        rotations: Rotation | np.ndarray,
        geodesic: Geodesic | None = None,
    ) -> None:
        t = as_times(times)
        rot = as_rotation(rotations, t.size)
        quat = np.ascontiguousarray(rot.as_quat())
        if geodesic is None:
            geodesic = Geodesic._fit_quat(t, quat)
        self.times = t
        self.rotations = rot
        self.geodesic = geodesic
        # Normal-plane rotation rate of the parallel frame (Lemma 6.1): a = ω/2.
        self._a = 0.5 * geodesic.omega
        self._offsets: np.ndarray | None = None
        frame = (geodesic.t_ref, geodesic._start_quat, geodesic.rate, geodesic.frame)
        conjugacy = conjugacy_error(t, self._a)
        if conjugacy is None:  # offsets and both tridiagonal solves in one compiled sweep
            self._tan_half_offsets, f, moments, bad, bad_angle = _kernels.nearly_cubic_fit(
                t, quat, *frame, HALF_TURN_MARGIN, self._a, _ALPHA, _BETA, SERIES_THRESHOLD
            )
        else:  # errors in the order of the checks: half-turn, warning, then conjugacy
            self._tan_half_offsets, f, bad, bad_angle = _kernels.offset_coordinates(
                t, quat, *frame, HALF_TURN_MARGIN
            )
            moments = None
        if bad >= 0:
            raise half_turn_error(bad_angle, bad)
        mu = self.distance_to_geodesic()
        if mu > POOR_APPROXIMATION_MU:
            warnings.warn(
                f"Samples lie up to µ = {mu:.3g} rad from the geodesic (> "
                f"{POOR_APPROXIMATION_MU} rad): the nearly cubic approximation is poor there; "
                "fit shorter windows",
                PoorApproximationWarning,
                stacklevel=2,
            )
        if conjugacy is not None:
            raise conjugacy
        self._lspline = NaturalLSpline(t, f, np.array([0.0, self._a, self._a]), moments=moments)

    @property
    def offsets(self) -> np.ndarray:
        """d(x_i, γ(t_i)) (rad) of each sample, shape (N,)."""
        if self._offsets is None:
            self._offsets = 2.0 * np.arctan(self._tan_half_offsets)
        return self._offsets

    def distance_to_geodesic(self) -> float:
        """µ_γ(D) = max_i d(x_i, γ(t_i)) in radians (the paper's Section 2)."""
        return 2.0 * float(np.arctan(self._tan_half_offsets.max()))

    def offset_field(self, times: np.ndarray, max_order: int = 0) -> list[np.ndarray]:
        """V(t) = γ(t)ᵀ Y(t) as vectors and its derivatives, each (M, 3) (left-reduced)."""
        z = self._lspline(times, max_order)
        y = _rotate_normal_plane(z, self._a, self._a * (times - self.geodesic.t_ref))
        return [yk @ self.geodesic.frame.T for yk in y]

    def __call__(
        self, times: np.ndarray, order: int = 0, frame: Literal["body", "world"] = "body"
    ) -> Rotation | np.ndarray:
        """Attitude (order 0), angular rate (1) or angular acceleration (2) at `times`.

        Parameters
        ----------
        times : float or array_like, shape (M,)
            Within [times[0], times[-1]].
        order : {0, 1, 2}
        frame : {"body", "world"}
            Frame of the rate and acceleration (ignored for order 0).

        Returns
        -------
        Rotation of length M, or ndarray, shape (M, 3)
            A single Rotation, or shape (3,), for a scalar `times` (as `RotationSpline`).
        """
        order = check_order(order)
        if frame not in ("body", "world"):
            raise ValueError(f'Expected `frame` to be "body" or "world", got {frame!r}')
        t = np.ascontiguousarray(check_eval_times(times, self.times[0], self.times[-1]))
        geodesic = self.geodesic
        if order == 0:
            quat = _kernels.evaluate_attitude(
                t, self.times, self._lspline.values, self._lspline.m, self._a, geodesic.t_ref,
                geodesic._start_quat, geodesic.rate, geodesic.frame, _PHI_ODD, _TERM_LIMITS,
                SERIES_THRESHOLD,
            )  # fmt: skip
            return Rotation.from_quat(quat[0] if np.ndim(times) == 0 else quat)
        value = _kernels.evaluate_rates(
            t, self.times, self._lspline.values, self._lspline.m, self._a, geodesic.t_ref,
            geodesic._start_quat, geodesic.rate, geodesic.frame, order, frame == "world",
            _PHI_ODD, _PHI_V_EVEN, _TERM_LIMITS, SERIES_THRESHOLD,
        )  # fmt: skip
        # as scipy: a scalar time gives a single result
        return value[0] if np.ndim(times) == 0 else value

    def _evaluate_numpy(
        self, times: np.ndarray, order: int = 0, frame: Literal["body", "world"] = "body"
    ) -> np.ndarray:
        """Numpy reference of `__call__` (the oracle of the compiled kernel in the tests).

        Returns quaternions (M, 4) for order 0, else (M, 3).
        """
        t = check_eval_times(times, self.times[0], self.times[-1])
        out = curve_from_offset(self.geodesic, t, self._lspline(t, order))
        if order == 0:
            return out[0]
        return qapply(out[0], out[order]) if frame == "world" else out[order]

    def energy(self, per_segment: bool = False) -> float | np.ndarray:
        """The paper's J = ∫ |∇ₜx′|² dt = ∫ |ω̇|² dt, by Gauss quadrature per interval.

        Returns the total, or the (N − 1,) contributions of each interval.
        """
        parts = segment_energy(self.times, lambda t: self(t, 2))
        return parts if per_segment else float(parts.sum())
