"""Geodesics of bi-invariant SO(3) and of the unit sphere Sᵐ, with least-squares fits."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from . import _kernels
from ._quat import qangle, qconj, qexp, qlog, qmul
from ._so3 import as_rotation, as_times

__all__ = ["Geodesic", "SphereGeodesic", "parallel_frame", "parallel_frames"]

#: `Geodesic.fit` iterates Gauss–Newton until the step (rad: max(|δc|, |δr|·max|t − t_ref|))
#: is below this. γ is only the linearisation point (the spline through the data is exact
#: for any γ), so 1e-10 rad is far below anything that matters.
FIT_TOLERANCE = 1e-10
FIT_MAX_PASSES = 20
#: The Gauss–Newton passes run on at most this many evenly spaced samples; then one pass on
#: all of them. The result differs from the all-sample fixed point by a second-order amount
#: (≪ 1e-10 rad on the benchmarks), and a fit of 10⁶ samples costs ~2 passes over them.
FIT_SUBSAMPLE = 4096
#: Below this θ = ω|s| the left-Jacobian weights (1 − cos θ)/θ² and (θ − sin θ)/θ³ use their
#: Taylor series (4 terms: truncation θ⁸/10! < 1e-14 relative at 0.1) instead of the
#: cancelling closed forms (relative error ≈ 1e-16/θ³ there).
JACOBIAN_SERIES_THRESHOLD = 0.1


def parallel_frame(axis: np.ndarray) -> np.ndarray:
    """P = [n, e₂, e₃] ∈ SO(3) with first column the unit vector `axis`, shape (3, 3)."""
    n = axis / np.linalg.norm(axis)
    # Complete with the coordinate axis least aligned with n, for a well-conditioned cross.
    helper = np.eye(3)[np.argmin(np.abs(n))]
    e2 = np.cross(n, helper)
    e2 /= np.linalg.norm(e2)
    return np.column_stack([n, e2, np.cross(n, e2)])


def parallel_frames(axes: np.ndarray) -> np.ndarray:
    """`parallel_frame` of each row of `axes` (B, 3) at once, (B, 3, 3).

    The same construction (helper axis, two cross products) on rows: it equals the per-row
    function to rounding (~1e-16; numpy's reductions along an axis sum in another order).
    """
    n = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    helper = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    e2 = np.cross(n, helper)
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    return np.stack([n, e2, np.cross(n, e2)], axis=2)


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
        self._start = start
        self._start_quat = start.as_quat()
        self.rate = rate
        self.omega = float(np.linalg.norm(rate))
        # With ω = 0 every direction is parallel; e₁ is as good as any.
        axis = rate if self.omega > 0 else np.array([1.0, 0.0, 0.0])
        self.frame = parallel_frame(axis)

    @classmethod
    def _many(
        cls,
        t_ref: np.ndarray,
        quat: np.ndarray,
        rate: np.ndarray,
        frames: np.ndarray | None = None,
        omega: np.ndarray | None = None,
    ) -> list[Geodesic]:
        """Geodesics (t_ref_b, quat_b, rate_b) of B blocks at once, from finite arrays (B,),
        (B, 4), (B, 3) (callers' own fits: not validated again).

        One vectorised pass for the rotations and the parallel frames (`parallel_frames`)
        instead of B constructors (~0.2 ms each, of which the frames' small cross products
        are most). A caller that has computed the frames (B, 3, 3) and ω = |rate| (B,) the
        same way passes them.
        """
        rot = Rotation.from_quat(quat)
        start_quat = rot.as_quat()
        if frames is None or omega is None:
            omega = np.linalg.norm(rate, axis=1)
            axes = np.where((omega > 0)[:, None], rate, np.array([1.0, 0.0, 0.0]))
            frames = parallel_frames(axes)
        out = []
        for b in range(t_ref.size):
            g = cls.__new__(cls)
            g.t_ref = float(t_ref[b])
            g._start = None  # a Rotation on first use of `start`
            g._start_quat = start_quat[b]
            g.rate = rate[b].copy()
            g.omega = float(omega[b])
            g.frame = frames[b]
            out.append(g)
        return out

    @property
    def start(self) -> Rotation:
        """γ(t_ref), a single Rotation."""
        if self._start is None:
            self._start = Rotation.from_quat(self._start_quat)
        return self._start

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
        """Least-squares geodesic through samples, any total turn.

        Method: an initial rate r₀ is the least-squares slope of the accumulated consecutive
        relative rotations Σ log(x_{j}⁻¹ x_{j+1}) against time: each step is small even when
        the data turn many times, so the sum unwraps the motion (exact on a geodesic, where
        every step is h·r). The centre starts at C₀ = x_k·exp(−s_k r₀), k the sample nearest
        `t_ref` (default: the mean time). Then Gauss–Newton on the residuals in the moving
        chart at γ(t_i), w_i = log(C⁻¹ x_i exp(−s_i r)) (= Ad·log(γ(t_i)⁻¹ x_i), same norm),
        linearised through the left Jacobian of exp: γ ← C·exp(δc)·exp(s (r + δr)). The
        fixed point minimises Σ d(x_i, γ(t_i))² to first order in the residuals and is
        exact for data on a geodesic of any length. Passes run on at most `FIT_SUBSAMPLE`
        evenly spaced samples until the step is below `FIT_TOLERANCE`, then one pass uses
        all of them: cost O(N) (compiled kernels, `fusion._kernels`).

        Parameters
        ----------
        times : array_like, shape (N,)
        rotations : Rotation of length N, or ndarray (N, 3, 3)
        t_ref : float, optional

        Notes
        -----
        Consecutive samples must be less than a half-turn apart (as for any interpolation of
        rotations, scipy's `RotationSpline` included): the steps are taken as the shortest.
        """
        t = as_times(times, minimum=1)
        rot = as_rotation(rotations, t.size)
        return cls._fit_quat(t, np.ascontiguousarray(rot.as_quat()), t_ref)

    @classmethod
    def _fit_quat(cls, t: np.ndarray, quat: np.ndarray, t_ref: float | None = None) -> Geodesic:
        """`fit` on validated times (N,) and C-contiguous unit quaternions (N, 4)."""
        t_ref = float(np.mean(t)) if t_ref is None else float(t_ref)
        if not np.isfinite(t_ref):
            raise ValueError(f"Expected `t_ref` to be finite, got {t_ref}")
        s = t - t_ref
        if t.size == 1:  # no rate to fit: the constant geodesic through the sample
            return cls(t_ref, Rotation.from_quat(quat[0]), np.zeros(3))
        rate = _kernels.accumulated_rate(t, quat)
        k = int(np.argmin(np.abs(s)))
        centre = qmul(quat[k], qexp(-s[k] * rate))
        # evenly spaced indices, distinct as long as there are more samples than FIT_SUBSAMPLE
        sub = np.linspace(0, t.size - 1, min(t.size, FIT_SUBSAMPLE)).astype(int)
        s_sub, quat_sub = s[sub], np.ascontiguousarray(quat[sub])
        span = float(np.abs(s).max())
        for _ in range(FIT_MAX_PASSES):
            centre, rate, step_c, step_r = _gauss_newton(s_sub, quat_sub, centre, rate)
            if max(step_c, step_r * span) < FIT_TOLERANCE:
                break
        if sub.size < t.size:
            centre, rate, _, _ = _gauss_newton(s, quat, centre, rate)
        return cls(t_ref, Rotation.from_quat(centre), rate)


def _gauss_newton(
    s: np.ndarray, quat: np.ndarray, centre: np.ndarray, rate: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """One Gauss–Newton pass: new centre, new rate, |δc| (rad) and |δr| (rad/s)."""
    sums = _kernels.geodesic_normal_sums(s, quat, centre, rate, JACOBIAN_SERIES_THRESHOLD)
    step_c, step_r = _gauss_newton_step(s.size, rate, *sums)
    return (
        qmul(centre, qexp(step_c)),
        rate + step_r,
        float(np.linalg.norm(step_c)),
        float(np.linalg.norm(step_r)),
    )


def _jacobian_weights(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 − cos θ)/θ² and (θ − sin θ)/θ³ of the left Jacobian of exp, stable at θ → 0."""
    t2 = theta * theta
    small = theta < JACOBIAN_SERIES_THRESHOLD
    safe = np.where(small, 1.0, theta)
    p = np.where(small, 0.5 - t2 / 24 + t2**2 / 720 - t2**3 / 40320, (1 - np.cos(safe)) / safe**2)
    q = np.where(
        small, 1 / 6 - t2 / 120 + t2**2 / 5040 - t2**3 / 362880, (safe - np.sin(safe)) / safe**3
    )
    return p, q


def _normal_sums(
    s: np.ndarray, quat: np.ndarray, centre: np.ndarray, rate: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Numpy reference of `_kernels.geodesic_normal_sums` (the sums of one Gauss–Newton step).

    With γ(t) = C exp(s r), the step γ ← C exp(δc) exp(s (r + δr)) changes the residual
    w_i = log(C⁻¹ x_i exp(−s_i r)) by −(δc + B_i δr) to first order, B_i = s_i J_l(s_i r) =
    s_i I + β_i K + γ_i K² with K = hat(r), θ_i = ω|s_i|, β_i = s_i² (1 − cos θ_i)/θ_i² and
    γ_i = s_i³ (θ_i − sin θ_i)/θ_i³. The normal equations need only the returned sums.
    """
    omega = float(np.linalg.norm(rate))
    w = qlog(qmul(qmul(qconj(centre), quat), qexp(-s[:, None] * rate)))
    p, q = _jacobian_weights(np.abs(s) * omega)
    beta, gamma = s * s * p, s**3 * q
    scalars = np.array(
        [
            s.sum(),
            beta.sum(),
            gamma.sum(),
            (s * s).sum(),
            (2 * s * gamma - beta**2 - omega**2 * gamma**2).sum(),
        ]
    )
    vectors = np.stack([w.sum(axis=0), s @ w, beta @ w, gamma @ w])
    return scalars, vectors


def _hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _gauss_newton_step(
    n: int, rate: np.ndarray, scalars: np.ndarray, vectors: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(δc, δr) minimising Σ |w_i − δc − B_i δr|² from the sums of `_normal_sums`.

    Σ B_i = (Σs) I + (Σβ) K + (Σγ) K² and, as Kᵀ = −K and K⁴ = −ω² K²,
    Σ B_iᵀ B_i = (Σs²) I + Σ(2sγ − β² − ω²γ²) K². Nonsingular for two or more distinct
    times (`Geodesic.fit` treats one sample apart).
    """
    s_sum, beta_sum, gamma_sum, ss_sum, quad_sum = scalars
    w_sum, sw_sum, betaw_sum, gammaw_sum = vectors
    k = _hat(rate)
    k2 = k @ k
    normal = np.zeros((6, 6))
    normal[:3, :3] = n * _EYE
    normal[:3, 3:] = s_sum * _EYE + beta_sum * k + gamma_sum * k2
    normal[3:, :3] = normal[:3, 3:].T
    normal[3:, 3:] = ss_sum * _EYE + quad_sum * k2
    rhs = np.empty(6)
    rhs[:3] = w_sum
    rhs[3:] = sw_sum - k @ betaw_sum + k2 @ gammaw_sum
    step = np.linalg.solve(normal, rhs)
    return step[:3], step[3:]


_EYE = np.eye(3)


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
