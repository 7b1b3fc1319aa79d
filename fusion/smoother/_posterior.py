"""Posterior covariance of the block problem: selected inversion of banded Cholesky factors.

With the stated σ's as the noise model and the penalty as a Gaussian prior of precision λΩ
(the Bayesian reading of the smoothing spline, `fusion.smoother._config.AUTO_PSD`), the block
solution is a posterior mean and A⁻¹ (A = HᵀWH + λΩ, the normal matrix) its covariance. The
estimates at a time t depend on the 4 B-spline coefficients of t's knot interval only, so only
the entries of A⁻¹ within the band are needed: the *selected inverse*, from the Cholesky factor
A = UᵀU (U upper, bandwidth p) by the Takahashi recurrence (Takahashi, Fagan & Chen 1973),
from the last row up::

    Z[i, j] = (δ_ij / U[i, i] − Σ_{k=i+1}^{i+p} U[i, k] Z[k, j]) / U[i, i],   i ≤ j ≤ i + p

which only reads entries of Z inside the band. Cost n·p², the same order as the factorisation.
`selected_inverse` runs it compiled (numba); `selected_inverse_reference` is the numpy oracle
of the tests (a dense inverse, small n only).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["selected_inverse", "selected_inverse_reference"]


@numba.njit(cache=True)
def _takahashi(u: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    p = u.shape[0] - 1
    n = u.shape[1]
    z = np.zeros_like(u)  # same upper band storage: z[p + i − j, j] = Z[i, j], i ≤ j
    for i in range(n - 1, -1, -1):
        uii = u[p, i]
        last = min(i + p, n - 1)
        # Off-diagonal entries Z[i, j], j = last … i + 1 (they only need rows k > i).
        for j in range(last, i, -1):
            acc = 0.0
            for k in range(i + 1, last + 1):
                uik = u[p + i - k, k]
                # Z[k, j] from the band, by symmetry.
                if k <= j:
                    zkj = z[p + k - j, j]
                else:
                    zkj = z[p + j - k, k]
                acc += uik * zkj
            z[p + i - j, j] = -acc / uii
        acc = 0.0
        for k in range(i + 1, last + 1):
            acc += u[p + i - k, k] * z[p + i - k, k]
        z[p, i] = (1.0 / uii - acc) / uii
    return z


def selected_inverse(chol: np.ndarray) -> np.ndarray:
    """Entries of A⁻¹ inside the band, from A's upper banded Cholesky factor.

    Parameters
    ----------
    chol : ndarray, shape (p + 1, n)
        U of A = UᵀU in `scipy.linalg.cholesky_banded` upper storage (``chol[p + i − j, j] =
        U[i, j]``).

    Returns
    -------
    ndarray, shape (p + 1, n)
        A⁻¹ in the same storage (its upper band; A⁻¹ is symmetric).
    """
    return _takahashi(np.ascontiguousarray(chol, dtype=np.float64))


def selected_inverse_reference(chol: np.ndarray) -> np.ndarray:
    """`selected_inverse` by a dense inverse (numpy oracle; O(n³))."""
    p1, n = chol.shape
    p = p1 - 1
    u = np.zeros((n, n))
    for d in range(p1):
        j = np.arange(p - d, n)
        u[j - (p - d), j] = chol[d, p - d :]
    a_inv = np.linalg.inv(u.T @ u)
    out = np.zeros_like(chol)
    for d in range(p1):
        j = np.arange(p - d, n)
        out[d, p - d :] = a_inv[j - (p - d), j]
    return out
