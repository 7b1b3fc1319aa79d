"""Scalar natural L-splines, L = D² + a²: the decoupled core of the nearly cubic spline.

In a geodesic's parallel frame the paper's bi-Jacobi system splits into independent scalar
problems: find z with L²z = 0 on every interval, z ∈ C², z(t_i) = f_i and Lz(t_0) = Lz(t_n) = 0.
With a = 0 this is the classic natural cubic spline; `NaturalLSpline` solves it in the
"second-derivative" form generalised to L, one symmetric tridiagonal solve per distinct `a`.

On an interval of length h with u = t − t_{i−1}, v = u/h, x = a·h and m_i = Lz(t_i)::

    z = f_{i−1} S(1 − v) + f_i S(v) + m_{i−1} G(1 − v) + m_i G(v)
    S(v) = sin(x v) / sin(x)                       (L S = 0)
    G(v) = h² [cos x sin(xv) − v sin x cos(xv)] / (2 x sin² x)   (L G = S, G(0) = G(1) = 0)

and C¹ continuity at the interior knots gives the tridiagonal system for the m_i.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solveh_banded

from . import _kernels
from ._exceptions import ConjugateIntervalError

__all__ = ["SERIES_THRESHOLD", "NaturalLSpline", "conjugacy_error"]

#: Below this x = a·h the closed forms cancel (relative error ≈ 2e-16 / x²) and we use the
#: Taylor series in x² instead. The series converge for |x| < π; with six terms their
#: truncation error at x = 0.1 is below 1e-18, while the closed form there loses only 2e-14.
SERIES_THRESHOLD = 0.1

# Taylor coefficients in x² (rows: x⁰, x², …, x¹⁰) of Φ(x, v) = G / h² and of ∂Φ/∂v, as
# polynomials in v (columns: v⁰, v¹, …); derived with sympy from the closed forms above.
_PHI = np.array(
    [
        [0, -1 / 6, 0, 1 / 6, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
        [0, -7 / 180, 0, 1 / 18, 0, -1 / 60, 0, 0, 0, 0, 0, 0, 0, 0],
        [0, -31 / 5040, 0, 7 / 720, 0, -1 / 240, 0, 1 / 1680, 0, 0, 0, 0, 0, 0],
        [0, -127 / 151200, 0, 31 / 22680, 0, -7 / 10800, 0, 1 / 7560, 0, -1 / 90720, 0, 0, 0, 0],
        [
            0, -73 / 684288, 0, 127 / 725760, 0, -31 / 362880, 0, 1 / 51840,
            0, -1 / 435456, 0, 1 / 7983360, 0, 0,
        ],
        [
            0, -1414477 / 108972864000, 0, 73 / 3421440, 0, -127 / 12096000, 0, 31 / 12700800,
            0, -1 / 3110400, 0, 1 / 39916800, 0, -1 / 1037836800,
        ],
    ]
)  # fmt: skip
# ∂Φ/∂v, term by term.
_PHI_V = (_PHI[:, 1:] * np.arange(1, _PHI.shape[1])).copy()
# The same tables in powers of v² (Φ is odd in v, ∂Φ/∂v even), for the compiled kernel.
_PHI_ODD = np.ascontiguousarray(_PHI[:, 1::2])
_PHI_V_EVEN = np.ascontiguousarray(_PHI_V[:, 0::2])
# Largest x at which K = 1, 2, … terms suffice in `_terms_needed`: x ≤ π·10^(−17 / 2K).
_TERM_LIMITS = np.pi * 10.0 ** (-17.0 / (2.0 * np.arange(1, _PHI.shape[0] + 1)))
# α(h) / h = (x cot x − 1) / (2 x sin x) and β(h) / h = (x / sin x − cos x) / (2 x sin x).
_ALPHA = np.array([-1 / 6, -7 / 180, -31 / 5040, -127 / 151200, -73 / 684288,
                   -1414477 / 108972864000])  # fmt: skip
_BETA = np.array([1 / 3, 2 / 45, 2 / 315, 4 / 4725, 2 / 18711, 2764 / 212837625])


def _series(coeffs: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Σ_k coeffs[k] x^{2k} by Horner's rule."""
    out = np.zeros_like(x2)
    for c in coeffs[::-1]:
        out = out * x2 + c
    return out


def _terms_needed(x_max: float) -> int:
    """Series terms for a truncation error below 1e-17 when every x ≤ `x_max` (< threshold).

    The coefficients shrink roughly like (1/π²)^k (the singularity nearest 0 is at x = π), so
    the first neglected term is about (x_max/π)^{2K}.
    """
    if x_max <= 0:
        return 1
    k = int(np.ceil(17 / (2 * np.log10(np.pi / x_max))))
    return min(max(k, 1), _PHI.shape[0])


def _odd_poly_series(coeffs: np.ndarray, x2: np.ndarray, v: np.ndarray, terms: int) -> np.ndarray:
    """Σ_{k<terms} x^{2k} p_k(v) where row k of `coeffs` holds p_k (low degree first)."""
    out = np.zeros(np.broadcast_shapes(x2.shape, v.shape))
    w = v * v
    for row in coeffs[terms - 1 :: -1]:
        # p_k is odd or even in v (Φ odd, ∂Φ/∂v even): evaluate in w = v² and fix parity.
        degree = np.flatnonzero(row)[-1]
        parity = degree % 2
        q = np.zeros_like(w)
        for c in row[parity : degree + 1 : 2][::-1]:
            q = q * w + c
        out = out * x2 + (q * v if parity else q)
    return out


def _x_over_sin(x: np.ndarray) -> np.ndarray:
    """x / sin x, equal to 1 at x = 0 (np.sinc is sin(πy)/(πy))."""
    return 1.0 / np.sinc(x / np.pi)


def _alpha_beta(h: np.ndarray, a: float) -> tuple[np.ndarray, np.ndarray]:
    """Off-diagonal α(h) and diagonal part β(h) of the C¹ system, stable for small a·h."""
    x = a * h
    small = x < SERIES_THRESHOLD
    x_safe = np.where(small, 1.0, x)
    s = np.sin(x_safe)
    # α = h (x cot x − 1) / (2 x sin x),  β = h (x / sin x − cos x) / (2 x sin x).
    denominator = 2 * x_safe * s
    alpha = h * np.where(
        small, _series(_ALPHA, x * x), (x_safe * np.cos(x_safe) / s - 1) / denominator
    )
    beta = h * np.where(small, _series(_BETA, x * x), (x_safe / s - np.cos(x_safe)) / denominator)
    return alpha, beta


def conjugacy_error(
    knots: np.ndarray, a_max: float, h: np.ndarray | None = None
) -> ConjugateIntervalError | None:
    """The error for the first interval with a·h ≥ π (the system is singular there), or None."""
    if a_max <= 0:
        return None
    h = np.diff(knots) if h is None else h
    bad = np.flatnonzero(a_max * h >= np.pi)
    if not bad.size:
        return None
    i = bad[0]
    return ConjugateIntervalError(
        f"Expected every interval of `times` to satisfy a·h < π (a = {a_max:.6g}), "
        f"got a·h = {a_max * h[i]:.6g} on [{knots[i]}, {knots[i + 1]}] at index {i}: "
        "the interval reaches the conjugacy limit; sample more densely"
    )


class NaturalLSpline:
    """Natural L-spline interpolation of several scalar components at once.

    Parameters
    ----------
    knots : ndarray, shape (n + 1,)
        Strictly increasing times (validated by the caller).
    values : ndarray, shape (n + 1, C)
        Values f_i of each component at the knots.
    a : ndarray, shape (C,)
        L = D² + a² per component, a ≥ 0; a = 0 gives the natural cubic spline.
    compiled : bool, default True
        Solve with the compiled Thomas kernel (`_kernels.lspline_moments`); False uses the
        numpy/LAPACK reference (the tests' oracle).
    moments : ndarray, shape (n + 1, C), optional
        m = Lz at the knots when the caller has solved for them already.

    Raises
    ------
    ConjugateIntervalError
        If some interval has a·h ≥ π: there the tridiagonal system is singular (MATH §2).
    """

    def __init__(
        self,
        knots: np.ndarray,
        values: np.ndarray,
        a: np.ndarray,
        compiled: bool = True,
        moments: np.ndarray | None = None,
    ) -> None:
        self.knots = knots
        self.values = values
        self.a = np.asarray(a, dtype=float)
        h = np.diff(knots)
        self.h = h
        error = conjugacy_error(knots, float(self.a.max(initial=0.0)), h)
        if error is not None:
            raise error
        if moments is not None:  # solved by the caller (`_kernels.nearly_cubic_fit`)
            self.m = moments
            return
        self.m = np.zeros_like(values)
        n = h.size
        if n < 2:
            return  # no interior knot: m_0 = m_n = 0 determine everything
        if compiled and self.a.shape == (3,) and self.a[0] == 0.0 and self.a[1] == self.a[2]:
            # the nearly cubic spline's layout: both systems in one compiled sweep
            self.m = _kernels.nearly_cubic_moments(
                knots, np.ascontiguousarray(values), float(self.a[1]),
                _ALPHA, _BETA, SERIES_THRESHOLD,
            )  # fmt: skip
            return
        for a_value in np.unique(self.a):
            cols = np.flatnonzero(self.a == a_value)
            if compiled:
                self.m[:, cols] = _kernels.lspline_moments(
                    knots, np.ascontiguousarray(values[:, cols]), float(a_value),
                    _ALPHA, _BETA, SERIES_THRESHOLD,
                )  # fmt: skip
            else:  # the numpy reference (LAPACK's banded Cholesky)
                self.m[1:-1, cols] = self._solve(h, values[:, cols], float(a_value))

    @staticmethod
    def _solve(h: np.ndarray, f: np.ndarray, a: float) -> np.ndarray:
        alpha, beta = _alpha_beta(h, a)
        x = a * h
        c = np.cos(x)
        # a / sin(a h), written stably as (x / sin x) / h.
        k = _x_over_sin(x) / h
        rhs = (k[1:, None] * (f[2:] - c[1:, None] * f[1:-1])
               - k[:-1, None] * (c[:-1, None] * f[1:-1] - f[:-2]))  # fmt: skip
        # Symmetric positive definite for a·h < π (β − |α| > 0): upper banded storage.
        ab = np.zeros((2, h.size - 1))
        ab[0, 1:] = -alpha[1:-1]
        ab[1] = beta[:-1] + beta[1:]
        if ab.shape[1] == 1:  # one interior knot: LAPACK's ptsv rejects an empty off-diagonal
            return rhs / ab[1]
        return solveh_banded(ab, rhs, check_finite=False)

    def interval_index(self, t: np.ndarray) -> np.ndarray:
        """Index i of the interval [t_i, t_{i+1}] holding each time (last interval closed)."""
        return np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, self.h.size - 1)

    def __call__(
        self, t: np.ndarray, max_order: int = 0, interval: np.ndarray | None = None
    ) -> list[np.ndarray]:
        """Values and derivatives up to `max_order` (≤ 3) at times `t` (M,): list of (M, C).

        `interval` forces the piece used (e.g. the left piece at a knot, to test continuity).
        """
        i = self.interval_index(t) if interval is None else np.asarray(interval)
        h = self.h[i]
        v = (t - self.knots[i]) / h
        # Basis at v (weights of the right end) and 1 − v (left end), stacked on axis 0.
        vv = np.stack([1.0 - v, v])
        f0, f1 = self.values[i], self.values[i + 1]
        m0, m1 = self.m[i], self.m[i + 1]
        out = [np.empty_like(f0) for _ in range(max_order + 1)]
        # Components sharing `a` share the basis: compute it once per distinct a.
        for a_value in np.unique(self.a):
            cols = np.flatnonzero(self.a == a_value)
            basis_s, basis_g = _basis(float(a_value), h, vv, max_order)
            for order in range(max_order + 1):
                sign = -1.0 if order % 2 else 1.0  # d/du of a function of (1 − v)
                s, g = basis_s[order], basis_g[order]
                out[order][:, cols] = (
                    sign * (f0[:, cols] * s[0][:, None] + m0[:, cols] * g[0][:, None])
                    + f1[:, cols] * s[1][:, None]
                    + m1[:, cols] * g[1][:, None]
                )
        return out


def _basis(
    a: float, h: np.ndarray, vv: np.ndarray, max_order: int
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """S and G (with derivatives in u) at the stacked arguments `vv` (2, M), one value of a."""
    if a == 0.0:
        # The natural cubic spline: S = v, G = h² (v³ − v)/6.
        basis_s = [vv, np.broadcast_to(1.0 / h, vv.shape)]
        basis_g = [h * h * (vv**3 - vv) / 6.0, h * (3.0 * vv * vv - 1.0) / 6.0]
        basis_s += [np.zeros_like(vv)] * 2
        basis_g += [vv, np.broadcast_to(1.0 / h, vv.shape)]
        return basis_s[: max_order + 1], basis_g[: max_order + 1]
    x = a * h  # (M,)
    large = x >= SERIES_THRESHOLD
    # S(v) = sin(xv)/sin(x) and S' are accurate as written for every 0 < x < π.
    inv_sin = 1.0 / np.sin(x)
    xv = x * vv
    sin_xv = np.sin(xv)
    basis_s = [sin_xv * inv_sin]
    x2 = x * x
    terms = _terms_needed(float(np.max(x, where=~large, initial=0.0)))
    phi = _odd_poly_series(_PHI, x2, vv, terms)
    any_large = bool(large.any())
    if any_large or max_order >= 1:
        cos_xv = np.cos(xv)
    if any_large:
        xl, sl, cl = x[large], np.sin(x[large]), np.cos(x[large])
        denominator = 2 * xl * sl * sl
        phi[:, large] = (cl * sin_xv[:, large] - vv[:, large] * sl * cos_xv[:, large]) / denominator
    basis_g = [h * h * phi]
    if max_order >= 1:
        basis_s.append(cos_xv * (a * inv_sin))
        phi_v = _odd_poly_series(_PHI_V, x2, vv, terms)
        if any_large:
            phi_v[:, large] = (
                (xl * cl - sl) * cos_xv[:, large] + vv[:, large] * xl * sl * sin_xv[:, large]
            ) / denominator
        basis_g.append(h * phi_v)
    a2 = a * a
    for order in range(2, max_order + 1):
        # L S = 0 and L G = S give the higher derivatives without new special cases.
        basis_s.append(-a2 * basis_s[order - 2])
        basis_g.append(-a2 * basis_g[order - 2] + basis_s[order - 2])
    return basis_s, basis_g
