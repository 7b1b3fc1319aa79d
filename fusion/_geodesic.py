"""Geodesics of bi-invariant SO(3) and of the unit sphere Sᵐ, with least-squares fits."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ._quat import qangle, qconj, qexp, qlog, qmul
from ._so3 import as_rotation, as_times

__all__ = ["Geodesic", "SphereGeodesic", "parallel_frame"]

#: `Geodesic.fit` re-centres until the chart intercept (rad) is below this; each pass costs
#: O(N) and gains about a factor 10. γ is only the linearisation point (the spline through
#: the data is exact for any γ), so 1e-10 rad is far below anything that matters.
FIT_TOLERANCE = 1e-10
FIT_MAX_PASSES = 20
#: The re-centring passes run on at most this many evenly spaced samples; only the last pass
#: uses all of them. The centre then differs from the all-sample fixed point by a second-order
#: amount (≪ 1e-10 rad on the benchmarks), and a fit of 10⁶ samples costs ~2 passes, not ~7.
FIT_SUBSAMPLE = 4096


def parallel_frame(axis: np.ndarray) -> np.ndarray:
    """P = [n, e₂, e₃] ∈ SO(3) with first column the unit vector `axis`, shape (3, 3)."""
    n = axis / np.linalg.norm(axis)
    # Complete with the coordinate axis least aligned with n, for a well-conditioned cross.
    helper = np.eye(3)[np.argmin(np.abs(n))]
    e2 = np.cross(n, helper)
    e2 /= np.linalg.norm(e2)
    return np.column_stack([n, e2, np.cross(n, e2)])


class Geodesic:
    """A geodesic of bi-invariant SO(3): γ(t) = start · exp((t − t_ref)·hat(rate)).

    Parameters
    ----------
    t_ref : float
        Reference time at which γ equals `start`.
    start : Rotation
        A single rotation, γ(t_ref).
    rate : array_like, shape (3,)
        Constant body-frame angular velocity of γ (rad/s); its norm is ω = |γ'|.
    """

    def __init__(self, t_ref: float, start: Rotation, rate: np.ndarray) -> None:
        rate = np.asarray(rate, dtype=float)
        if rate.shape != (3,) or not np.isfinite(rate).all():
            raise ValueError(f"Expected `rate` to be a finite vector of shape (3,), got {rate!r}")
        if not isinstance(start, Rotation) or not start.single:
            raise ValueError("Expected `start` to be a single scipy Rotation")
        if not np.isfinite(t_ref):
            raise ValueError(f"Expected `t_ref` to be finite, got {t_ref}")
        self.t_ref = float(t_ref)
        self.start = start
        self._start_quat = start.as_quat()
        self.rate = rate
        self.omega = float(np.linalg.norm(rate))
        # With ω = 0 every direction is parallel; e₁ is as good as any.
        axis = rate if self.omega > 0 else np.array([1.0, 0.0, 0.0])
        self.frame = parallel_frame(axis)

    def __repr__(self) -> str:
        return (
            f"Geodesic(t_ref={self.t_ref!r}, start=Rotation.from_quat({self.start.as_quat()!r}),"
            f" rate={self.rate!r})"
        )

    def quat(self, times: np.ndarray) -> np.ndarray:
        """γ at `times` (M,) as unit quaternions (M, 4), scalar last."""
        s = np.asarray(times, dtype=float) - self.t_ref
        return qmul(self._start_quat, qexp(s[:, None] * self.rate))

    def __call__(self, times: np.ndarray) -> Rotation:
        """γ at `times` (M,) as a Rotation of length M."""
        return Rotation.from_quat(self.quat(np.atleast_1d(times)))

    def distance(self, times: np.ndarray, rotations: Rotation) -> np.ndarray:
        """Riemannian distance d(x_i, γ(t_i)) (rad) of each sample, shape (M,)."""
        return qangle(qmul(qconj(self.quat(times)), rotations.as_quat()))

    @classmethod
    def fit(
        cls, times: np.ndarray, rotations: Rotation | np.ndarray, t_ref: float | None = None
    ) -> Geodesic:
        """Least-squares geodesic through samples.

        Method: take the sample nearest `t_ref` (default: the mean time) as chart centre C,
        write every sample in the exponential chart at C, φ_i = log(C⁻¹ x_i), and fit the line
        φ_i ≈ c + (t_i − t_ref)·r by linear least squares; then move the centre to C·exp(c) and
        repeat until the intercept c vanishes. At the fixed point γ(t) = C·exp((t − t_ref) r)
        minimises Σ |log(C⁻¹x_i) − (t_i − t_ref) r|², a first-order stand-in for Σ d(x_i,
        γ(t_i))² that is exact for data on a geodesic. The re-centring passes use at most
        `FIT_SUBSAMPLE` evenly spaced samples, then one line fit uses all: cost O(N).
        Requires the window's samples to lie within a half-turn of the centre.

        Parameters
        ----------
        times : array_like, shape (N,)
        rotations : Rotation of length N, or ndarray (N, 3, 3)
        t_ref : float, optional
        """
        t = as_times(times, minimum=1)
        rot = as_rotation(rotations, t.size)
        t_ref = float(np.mean(t)) if t_ref is None else float(t_ref)
        s = t - t_ref
        quat = rot.as_quat()
        centre = quat[int(np.argmin(np.abs(s)))]
        sub = np.unique(np.linspace(0, t.size - 1, min(t.size, FIT_SUBSAMPLE)).astype(int))
        for _ in range(FIT_MAX_PASSES):
            centre, rate, intercept = _recentre(centre, quat[sub], s[sub])
            if np.linalg.norm(intercept) < FIT_TOLERANCE:
                break
        if sub.size < t.size:
            centre, rate, _ = _recentre(centre, quat, s)
        return cls(t_ref, Rotation.from_quat(centre), rate)


def _recentre(
    centre: np.ndarray, quat: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pass of `Geodesic.fit`: line fit φ ≈ c + s r in the chart at `centre`, move it."""
    phi = qlog(qmul(qconj(centre), quat))
    s_c = s - s.mean()
    ss = float(s_c @ s_c)
    phi_mean = phi.mean(axis=0)
    rate = (s_c @ (phi - phi_mean)) / ss if ss > 0 else np.zeros(3)
    intercept = phi_mean - s.mean() * rate
    return qmul(centre, qexp(intercept)), rate, intercept


class SphereGeodesic:
    """A great circle of Sᵐ ⊂ Eᵐ⁺¹: γ(t) = cos(ω s)·start + sin(ω s)·velocity/ω, s = t − t_ref.

    Parameters
    ----------
    t_ref : float
    start : array_like, shape (m + 1,)
        Unit vector γ(t_ref).
    velocity : array_like, shape (m + 1,)
        γ'(t_ref), orthogonal to `start`; ω = |velocity|.
    """

    #: Tolerance on |start| − 1 and ⟨start, velocity⟩ (relative): inputs are built in floats.
    UNIT_TOLERANCE = 1e-9

    def __init__(self, t_ref: float, start: np.ndarray, velocity: np.ndarray) -> None:
        p = np.asarray(start, dtype=float)
        w = np.asarray(velocity, dtype=float)
        if p.ndim != 1 or p.size < 3 or w.shape != p.shape:
            raise ValueError(
                f"Expected `start` and `velocity` of one shape (m + 1,), m ≥ 2, got "
                f"{p.shape} and {w.shape}"
            )
        if abs(np.linalg.norm(p) - 1) > self.UNIT_TOLERANCE:
            raise ValueError(f"Expected `start` to be a unit vector, got norm {np.linalg.norm(p)}")
        omega = float(np.linalg.norm(w))
        if abs(p @ w) > self.UNIT_TOLERANCE * max(omega, 1.0):
            raise ValueError(f"Expected `velocity` orthogonal to `start`, got ⟨start, v⟩ = {p @ w}")
        self.t_ref = float(t_ref)
        self.start = p
        self.velocity = w
        self.omega = omega
        self.dim = p.size - 1
        # Orthonormal frame [p, q, e_3, …]: q along the velocity (any normal if ω = 0).
        seed = w if omega > 0 else np.eye(p.size)[np.argmin(np.abs(p))]
        basis = np.linalg.qr(np.column_stack([p, seed, np.eye(p.size)]))[0][:, : p.size]
        basis[:, 0] *= np.sign(basis[:, 0] @ p)
        basis[:, 1] *= np.sign(basis[:, 1] @ seed)
        self.basis = basis  # columns: start, unit velocity, then the fixed normals

    def __call__(self, times: np.ndarray, order: int = 0) -> np.ndarray:
        """γ (order 0) or its derivatives at `times` (M,), shape (M, m + 1)."""
        s = np.asarray(times, dtype=float) - self.t_ref
        phase = self.omega * s + order * np.pi / 2
        p, q = self.basis[:, 0], self.basis[:, 1]
        return self.omega**order * (np.cos(phase)[:, None] * p + np.sin(phase)[:, None] * q)

    def tangent(self, times: np.ndarray) -> np.ndarray:
        """Unit tangent E₁(t) = γ'(t)/ω (the direction of motion), shape (M, m + 1)."""
        s = np.asarray(times, dtype=float) - self.t_ref
        phase = self.omega * s
        p, q = self.basis[:, 0], self.basis[:, 1]
        return -np.sin(phase)[:, None] * p + np.cos(phase)[:, None] * q

    def distance(self, times: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Great-circle distance of each point from γ(t_i), shape (M,)."""
        c = np.einsum("ij,ij->i", self(times), points)
        return np.arccos(np.clip(c, -1.0, 1.0))

    @classmethod
    def fit(
        cls, times: np.ndarray, points: np.ndarray, t_ref: float | None = None
    ) -> SphereGeodesic:
        """Least-squares great circle and uniform speed through points.

        Method: the plane of the great circle is spanned by the two leading right singular
        vectors of the (N, m + 1) point matrix (total least squares, O(N m²)); the unwrapped
        angle of each point's projection in that plane is fitted by a line in time (O(N)).
        """
        t = as_times(times, minimum=1)
        x = np.asarray(points, dtype=float)
        if x.shape[0] != t.size or x.ndim != 2 or x.shape[1] < 3:
            raise ValueError(f"Expected `points` to have shape ({t.size}, m + 1), got {x.shape}")
        t_ref = float(np.mean(t)) if t_ref is None else float(t_ref)
        s = t - t_ref
        vt = np.linalg.svd(x, full_matrices=False)[2]
        p, q = vt[0], vt[1]
        p *= np.sign(p @ x[int(np.argmin(np.abs(s)))]) or 1.0
        angle = np.unwrap(np.arctan2(x @ q, x @ p))
        if t.size > 1 and np.ptp(s) > 0:
            omega, phase0 = np.polyfit(s, angle, 1)
        else:
            omega, phase0 = 0.0, float(angle.mean())
        start = np.cos(phase0) * p + np.sin(phase0) * q
        direction = -np.sin(phase0) * p + np.cos(phase0) * q
        return cls(t_ref, start, omega * direction)
