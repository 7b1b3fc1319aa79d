"""Dense, literal test oracle for Noakes' nearly cubic splines (and the paper's chart splines).

This module transcribes L. Noakes, *Approximating near-geodesic natural cubic splines*,
equation by equation, into small dense numpy systems. It is deliberately independent of
`fusion` (it imports nothing from the project) so that the fast O(n) solver can be checked
against it. Speed is irrelevant; keep n ≲ 60.

Contents
--------
`SphereOracle`
    Sᵐ ⊂ Eᵐ⁺¹, m ≥ 2: the 4mn-unknown system (5.1)–(5.7) in the paper's basis B_1 … B_4m,
    the curve ``x = (γ + B y)/|γ + B y|`` and its energy ``J = ∫ |x'' − ⟨x'', x⟩ x|² dt``.
`SO3Oracle`
    Bi-invariant SO(3): the 12n-unknown system (6.1), (6.4) with the paper's B̃ and C(t),
    the curve (6.5), body angular velocity and acceleration, ``J = ∫ |ω̇_body|² dt``.
`StereographicChartSpline`, `NormalisedEuclideanSpline`
    The S² reference interpolants of Example 1.1.
`CayleyChartSpline`
    The SO(3) reference interpolant of Example 6.1 (Cayley chart around the identity).

How derivatives and energies are computed
-----------------------------------------
Every curve here is an explicit rational function of trigonometric polynomials (or of
scipy's cubic splines), so first and second time derivatives are computed *analytically*
by the product and quotient rules (for the Cayley map by differentiating
``Q = (I + A/2)(I − A/2)⁻¹`` as a matrix function), not by finite differences and not with
the frame-decoupled closed forms of the fast solver. Energies integrate the squared
acceleration with `QUAD_NODES`-point Gauss–Legendre quadrature on each interval; the
integrands are analytic on each closed interval, so the rule converges geometrically
(tests/test_paper_oracle.py checks 24 vs 48 nodes agree to ~1e-12 relative).

Reduction of a general geodesic to the paper's
----------------------------------------------
Sᵐ: the paper assumes ``γ(t) = (cos ωt, sin ωt, 0, …)``. For ``γ(t) = cos(ωs) p + sin(ωs) q``
(``s = t − t_ref``, ``q = γ'(t_ref)/ω``) we pick an orthogonal ``U`` with ``U e1 = p``,
``U e2 = q``, work with the points ``Uᵀ x_i`` and time ``s``, and map curves back by ``U``.

SO(3): the paper assumes ``γ(0) = 1`` and rotation about e1. For
``γ(t) = start · exp(s·hat(rate))`` with ``rate = ω n`` pick ``P = [n, ·, ·] ∈ SO(3)``
(``P e1 = n``). Since ``exp(s ω hat(P e1)) = P exp(s ω hat(e1)) Pᵀ`` we have
``γ(t) = G γ₀(s) Pᵀ`` with ``G = start · P`` and ``γ₀`` the paper's geodesic. So the data are
left-multiplied by ``G⁻¹ = Pᵀ start⁻¹``, right-multiplied by ``P`` (conjugating the axis to
e1), the time is shifted by ``t_ref``, and the paper's system is solved for
``x̂_i = Gᵀ x_i P``. The curve is ``x(t) = G x̂(s) Pᵀ`` and its body angular velocity is
``P ω̂_body``; the bi-invariant energy is unchanged. The y vectors refer to the paper's basis
in this reduced problem.

Conventions: ``hat(v) w = v × w``; `vee` is its inverse (of the skew part).
"""

from __future__ import annotations

from math import comb

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

__all__ = [
    "QUAD_NODES",
    "CayleyChartSpline",
    "NormalisedEuclideanSpline",
    "SO3Oracle",
    "SphereOracle",
    "StereographicChartSpline",
    "cayley",
    "cayley_inverse",
    "hat",
    "vee",
]

#: Gauss–Legendre nodes per interval for the energies (see module docstring).
QUAD_NODES = 48

#: Below this angular speed (rad/s) the SO(3) geodesic is treated as constant: every
#: component of the bi-Jacobi field is then a cubic (the ω → 0 limit of the paper's basis,
#: whose columns 3–6 become dependent at ω = 0).
STATIC_OMEGA = 1e-12

#: Tolerance on |p| = 1 and ⟨p, v⟩ = 0 for a sphere geodesic given by point and velocity.
GEODESIC_TOLERANCE = 1e-9

#: Smallest allowed ⟨γ(t_i), x_i⟩ on Sᵐ and 1 + cos(angle) on SO(3) before F / cay⁻¹ blow up.
HALF_TURN_MARGIN = 1e-9


# ------------------------------------------------------------------------------------------
# Small helpers
# ------------------------------------------------------------------------------------------


def hat(v: np.ndarray) -> np.ndarray:
    """Skew matrices of vectors: shape (..., 3) → (..., 3, 3), ``hat(v) w = v × w``."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            np.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def vee(m: np.ndarray) -> np.ndarray:
    """Vector of the skew part of matrices: shape (..., 3, 3) → (..., 3)."""
    m = np.asarray(m, dtype=float)
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )


def cayley(v: np.ndarray) -> np.ndarray:
    """The paper's ψ(v) = (1 + v/2)(1 − v/2)⁻¹ with v = hat(v): (..., 3) → (..., 3, 3)."""
    a = hat(v)
    eye = np.eye(3)
    return (eye + a / 2) @ np.linalg.inv(eye - a / 2)


def cayley_inverse(q: np.ndarray) -> np.ndarray:
    """Inverse Cayley map ``vee(−2 (1 + Q)⁻¹ (1 − Q))`` (Example 4.2): (..., 3, 3) → (..., 3).

    Raises
    ------
    ValueError
        If some Q is (within `HALF_TURN_MARGIN`) a half-turn, where the map is undefined.
    """
    q = np.asarray(q, dtype=float)
    eye = np.eye(3)
    # 1 + trace(Q) = 2 (1 + cos angle): zero exactly at a half-turn.
    margin = 1.0 + np.trace(q, axis1=-2, axis2=-1)
    bad = np.flatnonzero(np.atleast_1d(margin) < HALF_TURN_MARGIN)
    if bad.size:
        raise ValueError(
            f"Expected rotations closer than a half-turn, got 1 + trace = "
            f"{np.atleast_1d(margin)[bad[0]]} at index {bad[0]}"
        )
    return vee(-2.0 * np.linalg.solve(eye + q, eye - q))


def _gauss_segments(knots: np.ndarray, nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes (n, nodes) and weights (n, nodes) on each interval of `knots`."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    a, b = knots[:-1, None], knots[1:, None]
    t = 0.5 * (a + b) + 0.5 * (b - a) * x[None, :]
    return t, 0.5 * (b - a) * w[None, :]


def _quotient_derivatives(
    u: np.ndarray, u1: np.ndarray, u2: np.ndarray, r: np.ndarray, r1: np.ndarray, r2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x = u / r`` and its first two derivatives from those of u (M, d) and r (M,).

    From ``u = x r``: ``u' = x' r + x r'`` and ``u'' = x'' r + 2 x' r' + x r''``.
    """
    r, r1, r2 = r[:, None], r1[:, None], r2[:, None]
    x = u / r
    x1 = (u1 - x * r1) / r
    x2 = (u2 - 2.0 * x1 * r1 - x * r2) / r
    return x, x1, x2


def _normalised_derivatives(
    u: np.ndarray, u1: np.ndarray, u2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x = u/|u|`` and its first two derivatives from those of u, shape (M, d)."""
    r = np.linalg.norm(u, axis=1)
    r1 = np.einsum("ij,ij->i", u, u1) / r
    r2 = (np.einsum("ij,ij->i", u1, u1) + np.einsum("ij,ij->i", u, u2) - r1**2) / r
    return _quotient_derivatives(u, u1, u2, r, r1, r2)


def _tangential(x: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Covariant acceleration on the unit sphere: ``x'' − ⟨x'', x⟩ x``, shape (M, d)."""
    return x2 - np.einsum("ij,ij->i", x2, x)[:, None] * x


def _cayley_derivatives(
    v: np.ndarray, v1: np.ndarray, v2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Q = cay(v)`` and ``Q'``, ``Q''`` for a curve v(t), all (M, 3) → (M, 3, 3).

    With ``A = hat(v)`` and ``K = (I − A/2)⁻¹``: ``K' = K (A'/2) K``,
    ``K'' = K' (A'/2) K + K (A''/2) K + K (A'/2) K'``, ``Q = (I + A/2) K``,
    ``Q' = (A'/2) K + (I + A/2) K'``, ``Q'' = (A''/2) K + A' K' + (I + A/2) K''``.
    """
    eye = np.eye(3)
    a, a1, a2 = hat(v), hat(v1), hat(v2)
    k = np.linalg.inv(eye - a / 2)
    k1 = k @ (a1 / 2) @ k
    k2 = k1 @ (a1 / 2) @ k + k @ (a2 / 2) @ k + k @ (a1 / 2) @ k1
    q = (eye + a / 2) @ k
    q1 = (a1 / 2) @ k + (eye + a / 2) @ k1
    q2 = (a2 / 2) @ k + a1 @ k1 + (eye + a / 2) @ k2
    return q, q1, q2


def _body_rates(x: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body angular velocity ``vee(xᵀx')`` and acceleration ``vee(x'ᵀx' + xᵀx'')``."""
    xt = np.swapaxes(x, -1, -2)
    w = vee(xt @ x1)
    dw = vee(np.swapaxes(x1, -1, -2) @ x1 + xt @ x2)
    return w, dw


def _check_times(times: np.ndarray, n_data: int) -> np.ndarray:
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"Expected `times` to have shape (N,) with N ≥ 2, got {t.shape}")
    if t.size != n_data:
        raise ValueError(f"Expected {t.size} data samples (as `times`), got {n_data}")
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        i = bad[0] + 1
        raise ValueError(
            f"Expected `times` to be strictly increasing, got {t[i]} after {t[i - 1]} at index {i}"
        )
    return t


class _Piecewise:
    """Piece lookup shared by the interpolants: piece i covers [t_i, t_{i+1})."""

    times: np.ndarray

    @property
    def n(self) -> int:
        """Number of intervals."""
        return self.times.size - 1

    def _pieces(self, t: np.ndarray, piece: int | None) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if piece is not None:
            if not 0 <= piece < self.n:
                raise ValueError(f"Expected `piece` in [0, {self.n}), got {piece}")
            return t, np.full(t.shape, piece)
        out = np.flatnonzero((t < self.times[0]) | (t > self.times[-1]))
        if out.size:
            raise ValueError(
                f"Expected `t` in [{self.times[0]}, {self.times[-1]}], got {t[out[0]]} "
                f"at index {out[0]} (pass `piece` to extrapolate one piece)"
            )
        return t, np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.n - 1)

    def _segment_energy(self, acceleration, nodes: int) -> np.ndarray:
        t, w = _gauss_segments(self.times, nodes)
        acc = np.stack([acceleration(t[i], int(i)) for i in range(self.n)])
        return np.einsum("ijk,ijk,ij->i", acc, acc, w)


# ------------------------------------------------------------------------------------------
# Sᵐ: Section 5, equations (5.1)–(5.7)
# ------------------------------------------------------------------------------------------


def _orthonormal_completion(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Orthogonal U (d, d) with U e1 = p, U e2 = q (Gram–Schmidt over p, q, e1, …, e_d)."""
    d = p.size
    cols = [p, q]
    for e in np.eye(d):
        r = e - sum(np.dot(c, e) * c for c in cols)
        nr = np.linalg.norm(r)
        if nr > 1e-6 and len(cols) < d:
            cols.append(r / nr)
    return np.stack(cols, axis=1)


class SphereOracle(_Piecewise):
    """Nearly cubic interpolant on Sᵐ from the dense literal system (5.1)–(5.7).

    Parameters
    ----------
    times : array_like, shape (n + 1,)
        Strictly increasing sample times t_0 … t_n, n ≥ 1.
    points : array_like, shape (n + 1, m + 1)
        Data x_i (need not be unit: F(t, x) = x/⟨γ, x⟩ − γ is scale invariant). m ≥ 2.
    start_point : array_like, shape (m + 1,)
        ``p = γ(t_ref)``, a unit vector.
    start_velocity : array_like, shape (m + 1,)
        ``v = γ'(t_ref)``, orthogonal to p, nonzero; ``ω = |v|``. So
        ``γ(t) = cos(ω s) p + sin(ω s) v/ω`` with ``s = t − t_ref``.
    t_ref : float
        Time at which γ passes through `start_point`; the paper's t = 0.
    xi : {"orthonormal", "last"}
        The isomorphisms ξ_i : T Sᵐ → Eᵐ. "orthonormal": coordinates in the orthonormal basis
        ``γ'/ω, e_3, …, e_{m+1}`` of the tangent space at γ(t_i) (reduced frame); "last":
        the last m coordinates, as in the paper's footnote to Example 1.1. The solution does
        not depend on the choice as long as each ξ_i is an isomorphism.

    Attributes
    ----------
    y : ndarray, shape (n, 4m)
        y¹ … yⁿ, coefficients in the paper's basis B_1 … B_4m (reduced frame, time s).
    matrix, rhs : ndarray, shapes (4mn, 4mn), (4mn,)
        The dense system, rows in the order (5.1), (5.2), (5.3) per interior knot, (5.4),
        (5.5), (5.6), (5.7).
    condition_number : float
        2-norm condition number of `matrix`.
    omega : float
    mu : float
        ``max_i d(x_i, γ(t_i))`` (the paper's µ_γ(D)), radians.
    frame : ndarray, shape (m + 1, m + 1)
        U: reduced coordinates → input coordinates.
    """

    def __init__(
        self,
        times: np.ndarray,
        points: np.ndarray,
        start_point: np.ndarray,
        start_velocity: np.ndarray,
        t_ref: float = 0.0,
        xi: str = "orthonormal",
    ) -> None:
        x = np.asarray(points, dtype=float)
        if x.ndim != 2 or x.shape[1] < 3:
            raise ValueError(f"Expected `points` to have shape (N, m + 1), m ≥ 2, got {x.shape}")
        self.times = _check_times(times, x.shape[0])
        p = np.asarray(start_point, dtype=float)
        v = np.asarray(start_velocity, dtype=float)
        if p.shape != (x.shape[1],) or v.shape != (x.shape[1],):
            raise ValueError(
                f"Expected `start_point` and `start_velocity` of shape ({x.shape[1]},), "
                f"got {p.shape} and {v.shape}"
            )
        if abs(np.linalg.norm(p) - 1.0) > GEODESIC_TOLERANCE:
            raise ValueError(
                f"Expected `start_point` to be a unit vector, got |p| = {np.linalg.norm(p)}"
            )
        self.omega = float(np.linalg.norm(v))
        if self.omega == 0.0:
            raise ValueError("Expected a nonconstant geodesic, got `start_velocity` = 0")
        if abs(np.dot(p, v)) > GEODESIC_TOLERANCE * self.omega:
            raise ValueError(
                f"Expected `start_velocity` ⟂ `start_point`, got ⟨p, v⟩ = {np.dot(p, v)}"
            )
        if xi not in ("orthonormal", "last"):
            raise ValueError(f"Expected `xi` to be 'orthonormal' or 'last', got {xi!r}")
        self.dim = x.shape[1] - 1  # m
        self.t_ref = float(t_ref)
        self.frame = _orthonormal_completion(p, v / self.omega)
        self.points = x
        self._x = x @ self.frame  # rows: Uᵀ x_i
        s = self.times - self.t_ref
        g = self._gamma(s, 0)
        dots = np.einsum("ij,ij->i", g, self._x)
        bad = np.flatnonzero(dots <= HALF_TURN_MARGIN * np.linalg.norm(self._x, axis=1))
        if bad.size:
            raise ValueError(
                f"Expected every point within π/2 of γ(t_i), got ⟨γ(t_i), x_i⟩ = {dots[bad[0]]} "
                f"at index {bad[0]}"
            )
        self.mu = float(np.max(np.arccos(np.clip(dots / np.linalg.norm(self._x, axis=1), -1, 1))))
        self.matrix, self.rhs = self._assemble(s, xi)
        self.condition_number = float(np.linalg.cond(self.matrix))
        self.y = np.linalg.solve(self.matrix, self.rhs).reshape(self.n, 4 * self.dim)

    # --- the paper's ingredients (reduced frame, time s) ---------------------------------

    def _gamma(self, s: np.ndarray, k: int) -> np.ndarray:
        """k-th derivative of γ(s) = (cos ωs, sin ωs, 0, …), shape (M, m + 1)."""
        w = self.omega
        out = np.zeros((s.size, self.dim + 1))
        out[:, 0] = w**k * np.cos(w * s + k * np.pi / 2)
        out[:, 1] = w**k * np.sin(w * s + k * np.pi / 2)
        return out

    def _basis(self, s: np.ndarray, k: int) -> np.ndarray:
        """k-th ordinary derivative (k ≤ 2) of B(s) = [B_1 … B_4m], shape (M, m + 1, 4m).

        B_1 … B_4 = γ', sγ', s²γ', s³γ'; for 3 ≤ j ≤ m + 1: B_{2+j} = e_j cos ωs,
        B_{m+1+j} = e_j sin ωs, B_{2m+j} = e_j s cos ωs, B_{3m+j−1} = e_j s sin ωs.
        """
        m, w = self.dim, self.omega
        out = np.zeros((s.size, m + 1, 4 * m))
        g = [self._gamma(s, 1 + j) for j in range(k + 1)]  # γ', γ'', γ'''
        for p in range(4):
            # (s^p γ')^(k) by Leibniz.
            term = np.zeros((s.size, m + 1))
            for j in range(k + 1):
                if p >= j:
                    coeff = comb(k, j) * _falling(p, j)
                    term += coeff * (s ** (p - j))[:, None] * g[k - j]
            out[:, :, p] = term

        def trig(fn: str, order: int) -> np.ndarray:
            phase = order * np.pi / 2
            return w**order * (np.cos(w * s + phase) if fn == "cos" else np.sin(w * s + phase))

        def s_trig(fn: str, order: int) -> np.ndarray:
            # (s f)^(k) = s f^(k) + k f^(k−1).
            val = s * trig(fn, order)
            if order > 0:
                val = val + order * trig(fn, order - 1)
            return val

        for j in range(3, m + 2):  # 1-based paper indices
            row = j - 1
            out[:, row, 2 + j - 1] = trig("cos", k)
            out[:, row, m + 1 + j - 1] = trig("sin", k)
            out[:, row, 2 * m + j - 1] = s_trig("cos", k)
            out[:, row, 3 * m + j - 2] = s_trig("sin", k)
        return out

    def _covariant_matrices(self, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """B, C = ∇B, D = ∇²B, HB at times s, each (M, m + 1, 4m).

        ∇_t X = π X' for a field X along γ (π projects orthogonally to γ), so
        C = π B' and D = π (π B')' = π B'' − γ' (γᵀ B'). H X = ∇²X + S_t X with
        S_t X = R(X, γ')γ' = ⟨γ', γ'⟩ X − ⟨X, γ'⟩ γ' (R(X, Y)Z = ⟨Y, Z⟩X − ⟨X, Z⟩Y).
        """
        g, g1 = self._gamma(s, 0), self._gamma(s, 1)
        b, b1, b2 = (self._basis(s, k) for k in range(3))
        eye = np.eye(self.dim + 1)
        proj = eye[None] - g[:, :, None] * g[:, None, :]
        c = proj @ b1
        d = proj @ b2 - g1[:, :, None] * np.einsum("ij,ijk->ik", g, b1)[:, None, :]
        sb = (
            np.einsum("ij,ij->i", g1, g1)[:, None, None] * b
            - g1[:, :, None] * np.einsum("ij,ijk->ik", g1, b)[:, None, :]
        )
        return b, c, d, d + sb

    def _xi(self, s: np.ndarray, xi: str) -> np.ndarray:
        """ξ_i as (M, m, m + 1) matrices acting on tangent vectors at γ(s_i)."""
        m = self.dim
        if xi == "last":
            return np.broadcast_to(np.eye(m + 1)[1:], (s.size, m, m + 1))
        out = np.zeros((s.size, m, m + 1))
        out[:, 0, :] = self._gamma(s, 1) / self.omega
        out[:, 1:, 2:] = np.eye(m - 1)
        return out

    def _assemble(self, s: np.ndarray, xi_kind: str) -> tuple[np.ndarray, np.ndarray]:
        n, m = self.n, self.dim
        size = 4 * m * n
        b, c, d, hb = self._covariant_matrices(s)
        xi = self._xi(s, xi_kind)
        mat = np.zeros((size, size))
        rhs = np.zeros(size)
        row = 0

        def block(i: int) -> slice:  # columns of y^{i+1} (0-based piece i)
            return slice(4 * m * i, 4 * m * (i + 1))

        # (5.1)–(5.3): ξ_i ∘ {B, C, D}(t_i)(y^{i+1} − y^i) = 0 for 1 ≤ i ≤ n − 1.
        for i in range(1, n):
            for mats in (b, c, d):
                e = xi[i] @ mats[i]
                mat[row : row + m, block(i)] = e
                mat[row : row + m, block(i - 1)] = -e
                row += m
        # (5.4), (5.5): ξ_0 ∘ HB(0) y¹ = 0, ξ_n ∘ HB(T) yⁿ = 0.
        mat[row : row + m, block(0)] = xi[0] @ hb[0]
        row += m
        mat[row : row + m, block(n - 1)] = xi[n] @ hb[n]
        row += m
        # (5.6), (5.7): ξ_i ∘ B(t_i) y^i = ξ_i F(t_i, x_i), y⁰ := y¹.
        g = self._gamma(s, 0)
        f = self._x / np.einsum("ij,ij->i", g, self._x)[:, None] - g
        for i in range(n + 1):
            mat[row : row + m, block(max(i - 1, 0))] = xi[i] @ b[i]
            rhs[row : row + m] = xi[i] @ f[i]
            row += m
        assert row == size
        return mat, rhs

    # --- the curve ----------------------------------------------------------------------

    def field(self, t: np.ndarray, piece: int | None = None) -> np.ndarray:
        """The bi-Jacobi track-sum Ỹ(t) = B(t) y^i in input coordinates, shape (M, m + 1)."""
        t, idx = self._pieces(t, piece)
        b = self._basis(t - self.t_ref, 0)
        return np.einsum("ijk,ik->ij", b, self.y[idx]) @ self.frame.T

    def jacobi_operator(self, t: np.ndarray, piece: int | None = None) -> np.ndarray:
        """``HỸ(t) = HB(t) y^i`` in input coordinates, shape (M, m + 1)."""
        t, idx = self._pieces(t, piece)
        hb = self._covariant_matrices(t - self.t_ref)[3]
        return np.einsum("ijk,ik->ij", hb, self.y[idx]) @ self.frame.T

    def derivatives(
        self, t: np.ndarray, piece: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x(t), x'(t), x''(t) (ordinary derivatives in Eᵐ⁺¹), each (M, m + 1)."""
        t, idx = self._pieces(t, piece)
        s = t - self.t_ref
        y = self.y[idx]
        u, u1, u2 = (
            self._gamma(s, k) + np.einsum("ijk,ik->ij", self._basis(s, k), y) for k in range(3)
        )
        return tuple(a @ self.frame.T for a in _normalised_derivatives(u, u1, u2))

    def __call__(self, t: np.ndarray, piece: int | None = None) -> np.ndarray:
        """``x(t) = E(γ, B y) = (γ + B y)/|γ + B y|``, shape (M, m + 1)."""
        return self.derivatives(t, piece)[0]

    def geodesic(self, t: np.ndarray) -> np.ndarray:
        """γ(t) in input coordinates, shape (M, m + 1)."""
        s = np.atleast_1d(np.asarray(t, dtype=float)) - self.t_ref
        return self._gamma(s, 0) @ self.frame.T

    def covariant_acceleration(self, t: np.ndarray, piece: int | None = None) -> np.ndarray:
        """``∇_t x' = x'' − ⟨x'', x⟩ x``, shape (M, m + 1)."""
        x, _, x2 = self.derivatives(t, piece)
        return _tangential(x, x2)

    def segment_energy(self, nodes: int = QUAD_NODES) -> np.ndarray:
        """``∫ |∇_t x'|² dt`` over each interval, shape (n,)."""
        return self._segment_energy(lambda t, i: self.covariant_acceleration(t, i), nodes)

    @property
    def energy(self) -> float:
        """J = total of `segment_energy`."""
        return float(self.segment_energy().sum())


def _falling(p: int, j: int) -> int:
    """p (p − 1) … (p − j + 1): the j-th derivative coefficient of s^p."""
    out = 1
    for r in range(j):
        out *= p - r
    return out


# ------------------------------------------------------------------------------------------
# SO(3): Section 6, equations (6.1), (6.4), (6.5)
# ------------------------------------------------------------------------------------------


def _trig(fn: str, a: float, s: np.ndarray, k: int) -> np.ndarray:
    """k-th derivative of cos(a s) or sin(a s)."""
    phase = k * np.pi / 2
    return a**k * (np.cos(a * s + phase) if fn == "cos" else np.sin(a * s + phase))


def _times_s(f, s: np.ndarray, k: int) -> np.ndarray:
    """k-th derivative of s·f(s) given f's derivatives as f(order): s f^(k) + k f^(k−1)."""
    out = s * f(k)
    if k > 0:
        out = out + k * f(k - 1)
    return out


def _power(s: np.ndarray, p: int, k: int) -> np.ndarray:
    """k-th derivative of s^p."""
    if k > p:
        return np.zeros_like(s)
    return _falling(p, k) * s ** (p - k)


def _b_tilde(omega: float, s: np.ndarray, k: int) -> np.ndarray:
    """k-th derivative of the paper's B̃(s) (Section 6), shape (M, 3, 12).

    Columns 1, 2, 7, 8: (1, s, s², s³)·e1; columns 3–6 with a = ω/2:
    (0, cos, sin), (0, −sin, cos), (0, sin, cos), (0, −cos, sin) of a s; columns 9–12 are
    s times columns 3–6.
    """
    a = omega / 2
    out = np.zeros((s.size, 3, 12))
    for col, p in ((0, 0), (1, 1), (6, 2), (7, 3)):
        out[:, 0, col] = _power(s, p, k)
    pairs = (
        ("cos", 1, "sin", 1),
        ("sin", -1, "cos", 1),
        ("sin", 1, "cos", 1),
        ("cos", -1, "sin", 1),
    )
    for j, (f2, sg2, f3, sg3) in enumerate(pairs):
        out[:, 1, 2 + j] = sg2 * _trig(f2, a, s, k)
        out[:, 2, 2 + j] = sg3 * _trig(f3, a, s, k)
        out[:, 1, 8 + j] = sg2 * _times_s(lambda o, f=f2: _trig(f, a, s, o), s, k)
        out[:, 2, 8 + j] = sg3 * _times_s(lambda o, f=f3: _trig(f, a, s, o), s, k)
    return out


def _c_matrix(omega: float, s: np.ndarray, k: int) -> np.ndarray:
    """k-th derivative of the 3×12 matrix in (6.3) (C(t) = E(0)·that; E(0) v = hat(v)).

    Columns: (1,0,0), (s,0,0), (0,1,0), (0,0,1), (0, sin ωs, cos ωs), (0, −cos ωs, sin ωs),
    (s²,0,0), (s³,0,0), (0,s,0), (0,0,s), s·(0, sin ωs, cos ωs), s·(0, −cos ωs, sin ωs).
    """
    out = np.zeros((s.size, 3, 12))
    for col, p in ((0, 0), (1, 1), (6, 2), (7, 3)):
        out[:, 0, col] = _power(s, p, k)
    out[:, 1, 2] = _power(s, 0, k)
    out[:, 2, 3] = _power(s, 0, k)
    out[:, 1, 8] = _power(s, 1, k)
    out[:, 2, 9] = _power(s, 1, k)
    for col, (f2, sg2, f3) in ((4, ("sin", 1, "cos")), (5, ("cos", -1, "sin"))):
        out[:, 1, col] = sg2 * _trig(f2, omega, s, k)
        out[:, 2, col] = _trig(f3, omega, s, k)
        out[:, 1, col + 6] = sg2 * _times_s(lambda o, f=f2: _trig(f, omega, s, o), s, k)
        out[:, 2, col + 6] = _times_s(lambda o, f=f3: _trig(f, omega, s, o), s, k)
    return out


def _static_basis(s: np.ndarray, k: int) -> np.ndarray:
    """ω = 0 limit: every component a cubic, columns e_c s^p (c = 0..2, p = 0..3)."""
    out = np.zeros((s.size, 3, 12))
    for c in range(3):
        for p in range(4):
            out[:, c, 4 * c + p] = _power(s, p, k)
    return out


def _lemma_6_1_rotation(omega: float, s: np.ndarray) -> np.ndarray:
    """The matrix of Lemma 6.1: E(t) = γ(t) E(0) R(t), R = [[1,0,0],[0,c,s],[0,−s,c]], θ = ωt/2."""
    th = omega * s / 2
    out = np.zeros((s.size, 3, 3))
    out[:, 0, 0] = 1.0
    out[:, 1, 1] = out[:, 2, 2] = np.cos(th)
    out[:, 1, 2] = np.sin(th)
    out[:, 2, 1] = -np.sin(th)
    return out


def _axis_frame(n: np.ndarray) -> np.ndarray:
    """P ∈ SO(3) with P e1 = n (unit)."""
    trial = np.eye(3)[np.argmin(np.abs(n))]
    e2 = trial - np.dot(trial, n) * n
    e2 /= np.linalg.norm(e2)
    return np.stack([n, e2, np.cross(n, e2)], axis=1)


class SO3Oracle(_Piecewise):
    """Nearly cubic interpolant on bi-invariant SO(3) from the dense system (6.1), (6.4).

    Parameters
    ----------
    times : array_like, shape (n + 1,)
        Strictly increasing sample times, n ≥ 1.
    matrices : array_like, shape (n + 1, 3, 3)
        Data rotation matrices x_i (orthogonal; project printed data first).
    start : Rotation
        ``γ(t_ref)``.
    rate : array_like, shape (3,)
        Body-frame angular velocity of γ: ``γ(t) = start · exp((t − t_ref)·hat(rate))``.
        ``|rate| < STATIC_OMEGA`` uses the all-cubic ω → 0 basis instead of the paper's.
    t_ref : float
        Time of `start`; the paper's t = 0.

    Attributes
    ----------
    y : ndarray, shape (n, 12)
        y¹ … yⁿ in the paper's basis B̃ (reduced problem, see module docstring).
    matrix, rhs : ndarray, shapes (12n, 12n), (12n,)
        Rows: for each interior knot B̃, B̃', B̃'' continuity (6.1), then the two natural end
        conditions (6.1), then (6.4) for i = 0 … n.
    condition_number : float
        2-norm condition number of `matrix`.
    omega : float
    mu : float
        ``max_i`` angle of ``γ(t_i)ᵀ x_i`` (the paper's µ_γ(D)), radians.
    axis_frame : ndarray, shape (3, 3)
        P with ``P e1 = rate/|rate|`` (identity when rate ∥ e1 with positive sign).
    """

    def __init__(
        self,
        times: np.ndarray,
        matrices: np.ndarray,
        start: Rotation,
        rate: np.ndarray,
        t_ref: float = 0.0,
    ) -> None:
        x = np.asarray(matrices, dtype=float)
        if x.ndim != 3 or x.shape[1:] != (3, 3):
            raise ValueError(f"Expected `matrices` to have shape (N, 3, 3), got {x.shape}")
        self.times = _check_times(times, x.shape[0])
        if not isinstance(start, Rotation) or not start.single:
            raise TypeError(f"Expected `start` to be a single scipy Rotation, got {start!r}")
        r = np.asarray(rate, dtype=float)
        if r.shape != (3,):
            raise ValueError(f"Expected `rate` to have shape (3,), got {r.shape}")
        self.t_ref = float(t_ref)
        self.omega = float(np.linalg.norm(r))
        self.static = self.omega < STATIC_OMEGA
        self.axis_frame = np.eye(3) if self.static else _axis_frame(r / self.omega)
        self._g = start.as_matrix() @ self.axis_frame  # G = start · P
        self.matrices = x
        self._x = np.swapaxes(self._g, 0, 1)[None] @ x @ self.axis_frame  # Gᵀ x_i P
        s = self.times - self.t_ref
        q = np.swapaxes(self._gamma0(s), 1, 2) @ self._x
        angles = np.arccos(np.clip((np.trace(q, axis1=1, axis2=2) - 1) / 2, -1, 1))
        self.mu = float(angles.max())
        self._targets = cayley_inverse(q)  # vee(−2(1 + γ⁻¹x)⁻¹(1 − γ⁻¹x)), (n + 1, 3)
        self.matrix, self.rhs = self._assemble(s)
        self.condition_number = float(np.linalg.cond(self.matrix))
        self.y = np.linalg.solve(self.matrix, self.rhs).reshape(self.n, 12)

    def _gamma0(self, s: np.ndarray, k: int = 0) -> np.ndarray:
        """k-th derivative of the paper's γ(s) = exp(s ω hat(e1)), shape (M, 3, 3)."""
        w = self.omega
        out = np.zeros((s.size, 3, 3))
        out[:, 0, 0] = 1.0 if k == 0 else 0.0
        c, sn = _trig("cos", w, s, k), _trig("sin", w, s, k)
        out[:, 1, 1], out[:, 1, 2] = c, -sn
        out[:, 2, 1], out[:, 2, 2] = sn, c
        return out

    def _btilde(self, s: np.ndarray, k: int) -> np.ndarray:
        return _static_basis(s, k) if self.static else _b_tilde(self.omega, s, k)

    def _cmat(self, s: np.ndarray, k: int) -> np.ndarray:
        return _static_basis(s, k) if self.static else _c_matrix(self.omega, s, k)

    def _assemble(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        size = 12 * n
        bt = [self._btilde(s, k) for k in range(3)]
        dmat = np.diag([0.0, 1.0, 1.0])
        hb = bt[2] + self.omega**2 / 4 * dmat[None] @ bt[0]
        cm = self._cmat(s, 0)
        mat = np.zeros((size, size))
        rhs = np.zeros(size)
        row = 0

        def block(i: int) -> slice:
            return slice(12 * i, 12 * (i + 1))

        # (6.1): B̃^(k)(t_i) y^i = B̃^(k)(t_i) y^{i+1}, k = 0, 1, 2, 1 ≤ i ≤ n − 1.
        for i in range(1, n):
            for k in range(3):
                mat[row : row + 3, block(i - 1)] = bt[k][i]
                mat[row : row + 3, block(i)] = -bt[k][i]
                row += 3
        # (6.1): (B̃'' + ω²/4 D B̃)(0) y¹ = 0 and at T for yⁿ.
        mat[row : row + 3, block(0)] = hb[0]
        row += 3
        mat[row : row + 3, block(n - 1)] = hb[n]
        row += 3
        # (6.4): C(t_i) y^i = −2(1 + γ(t_i)⁻¹x_i)⁻¹(1 − γ(t_i)⁻¹x_i), y⁰ := y¹, as vectors.
        for i in range(n + 1):
            mat[row : row + 3, block(max(i - 1, 0))] = cm[i]
            rhs[row : row + 3] = self._targets[i]
            row += 3
        assert row == size
        return mat, rhs

    # --- the curve ----------------------------------------------------------------------

    def reduced_field(self, t: np.ndarray, piece: int | None = None, k: int = 0) -> np.ndarray:
        """k-th derivative of ``V(s) = vee(C(s) y^i)`` in the reduced problem, shape (M, 3).

        V is the left-reduced bi-Jacobi field, ``γ₀⁻¹ E(t) B̃(t) y^i`` (Lemma 6.1, (6.3)).
        """
        t, idx = self._pieces(t, piece)
        return np.einsum("ijk,ik->ij", self._cmat(t - self.t_ref, k), self.y[idx])

    def parallel_coordinates(
        self, t: np.ndarray, piece: int | None = None, k: int = 0
    ) -> np.ndarray:
        """k-th derivative of ``B̃(s) y^i``: the field's coordinates in E1, E2, E3, (M, 3)."""
        t, idx = self._pieces(t, piece)
        return np.einsum("ijk,ik->ij", self._btilde(t - self.t_ref, k), self.y[idx])

    def derivatives(
        self, t: np.ndarray, piece: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x(t), x'(t), x''(t) as matrices, each (M, 3, 3), from (6.5) by matrix calculus."""
        t, idx = self._pieces(t, piece)
        s = t - self.t_ref
        v = [np.einsum("ijk,ik->ij", self._cmat(s, k), self.y[idx]) for k in range(3)]
        q, q1, q2 = _cayley_derivatives(*v)
        g0, g1, g2 = (self._gamma0(s, k) for k in range(3))
        xs = (g0 @ q, g1 @ q + g0 @ q1, g2 @ q + 2 * g1 @ q1 + g0 @ q2)
        pt = self.axis_frame.T
        return tuple(self._g @ a @ pt for a in xs)

    def __call__(self, t: np.ndarray, piece: int | None = None) -> np.ndarray:
        """(6.5): ``x(t) = γ(t)(1 + C y/2)(1 − C y/2)⁻¹``, shape (M, 3, 3)."""
        return self.derivatives(t, piece)[0]

    def geodesic(self, t: np.ndarray) -> np.ndarray:
        """γ(t) as matrices, shape (M, 3, 3)."""
        s = np.atleast_1d(np.asarray(t, dtype=float)) - self.t_ref
        return self._g @ self._gamma0(s) @ self.axis_frame.T

    def angular_velocity(self, t: np.ndarray, piece: int | None = None) -> np.ndarray:
        """Body angular velocity ``vee(xᵀ x')``, shape (M, 3)."""
        return _body_rates(*self.derivatives(t, piece))[0]

    def angular_acceleration(self, t: np.ndarray, piece: int | None = None) -> np.ndarray:
        """Body angular acceleration ``d/dt vee(xᵀ x')``, shape (M, 3); |·| equals the world one."""
        return _body_rates(*self.derivatives(t, piece))[1]

    def segment_energy(self, nodes: int = QUAD_NODES) -> np.ndarray:
        """``∫ |ω̇_body|² dt`` over each interval, shape (n,)."""
        return self._segment_energy(lambda t, i: self.angular_acceleration(t, i), nodes)

    @property
    def energy(self) -> float:
        """J = total of `segment_energy`."""
        return float(self.segment_energy().sum())


# ------------------------------------------------------------------------------------------
# Chart-based reference interpolants (Examples 1.1 and 6.1)
# ------------------------------------------------------------------------------------------


class _SplineCurve(_Piecewise):
    """A natural cubic spline (scipy, independent of `fusion`) in some Euclidean space."""

    def __init__(self, times: np.ndarray, values: np.ndarray) -> None:
        self.times = _check_times(times, values.shape[0])
        self._spline = CubicSpline(self.times, values, bc_type="natural", axis=0)

    def _raw(self, t: np.ndarray, piece: int | None) -> list[np.ndarray]:
        t, _ = self._pieces(t, piece)
        return [self._spline(t, k) for k in range(3)]


class StereographicChartSpline(_SplineCurve):
    """Example 1.1's x_ch: natural cubic spline in the stereographic chart from (0, 0, 1).

    ``φ(x) = (x₁, x₂)/(1 − x₃)``; ``φ⁻¹(w) = (2w, |w|² − 1)/(|w|² + 1)``.

    Parameters
    ----------
    times : array_like, shape (n + 1,)
    points : array_like, shape (n + 1, 3)
        Unit vectors, none equal to the pole (0, 0, 1).
    """

    def __init__(self, times: np.ndarray, points: np.ndarray) -> None:
        x = np.asarray(points, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"Expected `points` to have shape (N, 3), got {x.shape}")
        super().__init__(times, x[:, :2] / (1.0 - x[:, 2:3]))

    def derivatives(self, t, piece=None):
        """x, x', x'' in E³, each (M, 3)."""
        w, w1, w2 = self._raw(t, piece)
        nn = np.concatenate([2 * w, (w * w).sum(1, keepdims=True) - 1], axis=1)
        d1 = 2 * (w * w1).sum(1)
        d2 = 2 * ((w1 * w1).sum(1) + (w * w2).sum(1))
        n1 = np.concatenate([2 * w1, d1[:, None]], axis=1)
        n2 = np.concatenate([2 * w2, d2[:, None]], axis=1)
        return _quotient_derivatives(nn, n1, n2, (w * w).sum(1) + 1, d1, d2)

    def __call__(self, t, piece=None):
        """Points on S², shape (M, 3)."""
        return self.derivatives(t, piece)[0]

    def covariant_acceleration(self, t, piece=None):
        """``x'' − ⟨x'', x⟩ x``, shape (M, 3)."""
        x, _, x2 = self.derivatives(t, piece)
        return _tangential(x, x2)

    def segment_energy(self, nodes: int = QUAD_NODES) -> np.ndarray:
        """Per-interval ``∫ |∇_t x'|² dt``, shape (n,)."""
        return self._segment_energy(lambda t, i: self.covariant_acceleration(t, i), nodes)


class NormalisedEuclideanSpline(_SplineCurve):
    """Example 1.1's x_norm: natural cubic spline u in Eᵐ⁺¹ through the points, ``u/|u|``.

    Parameters
    ----------
    times : array_like, shape (n + 1,)
    points : array_like, shape (n + 1, m + 1)
    """

    def __init__(self, times: np.ndarray, points: np.ndarray) -> None:
        x = np.asarray(points, dtype=float)
        if x.ndim != 2:
            raise ValueError(f"Expected `points` to have shape (N, m + 1), got {x.shape}")
        super().__init__(times, x)

    def euclidean_derivatives(self, t, piece=None):
        """u, u', u'' of the unnormalised spline, each (M, m + 1)."""
        return self._raw(t, piece)

    def derivatives(self, t, piece=None):
        """x, x', x'' of ``x = u/|u|``, each (M, m + 1)."""
        return _normalised_derivatives(*self._raw(t, piece))

    def __call__(self, t, piece=None):
        """Points on Sᵐ, shape (M, m + 1)."""
        return self.derivatives(t, piece)[0]

    def covariant_acceleration(self, t, piece=None):
        """``x'' − ⟨x'', x⟩ x``, shape (M, m + 1)."""
        x, _, x2 = self.derivatives(t, piece)
        return _tangential(x, x2)

    def segment_energy(self, nodes: int = QUAD_NODES) -> np.ndarray:
        """Per-interval ``∫ |∇_t x'|² dt``, shape (n,)."""
        return self._segment_energy(lambda t, i: self.covariant_acceleration(t, i), nodes)


class CayleyChartSpline(_SplineCurve):
    """Example 6.1's x_ch: natural cubic splines of ``v = ψ⁻¹(x)``, ``ψ(v) = cay(v)``.

    ψ is the Cayley map around the identity; each of the three chart coordinates is an
    independent natural cubic spline.

    Parameters
    ----------
    times : array_like, shape (n + 1,)
    matrices : array_like, shape (n + 1, 3, 3)
        Rotation matrices, none a half-turn.
    """

    def __init__(self, times: np.ndarray, matrices: np.ndarray) -> None:
        x = np.asarray(matrices, dtype=float)
        if x.ndim != 3 or x.shape[1:] != (3, 3):
            raise ValueError(f"Expected `matrices` to have shape (N, 3, 3), got {x.shape}")
        self.chart_points = cayley_inverse(x)
        super().__init__(times, self.chart_points)

    def derivatives(self, t, piece=None):
        """x, x', x'' as matrices, each (M, 3, 3)."""
        return _cayley_derivatives(*self._raw(t, piece))

    def __call__(self, t, piece=None):
        """Rotation matrices, shape (M, 3, 3)."""
        return self.derivatives(t, piece)[0]

    def angular_velocity(self, t, piece=None):
        """Body angular velocity, shape (M, 3)."""
        return _body_rates(*self.derivatives(t, piece))[0]

    def angular_acceleration(self, t, piece=None):
        """Body angular acceleration, shape (M, 3)."""
        return _body_rates(*self.derivatives(t, piece))[1]

    def segment_energy(self, nodes: int = QUAD_NODES) -> np.ndarray:
        """Per-interval ``∫ |ω̇_body|² dt``, shape (n,)."""
        return self._segment_energy(lambda t, i: self.angular_acceleration(t, i), nodes)
