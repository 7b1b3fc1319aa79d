"""Gauss–Legendre quadrature of the energy J = ∫ |acceleration|² dt, interval by interval."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["GAUSS_NODES", "segment_energy"]

#: Nodes per interval. 16 Gauss nodes integrate polynomials of degree 31 exactly; on nearly
#: cubic splines (smooth, slowly varying integrands) they agree with adaptive quadrature to
#: 1e-9 (tests/test_nearly_cubic.py). Chart-based baselines can have nearby poles (the Cayley
#: chart near a half-turn) and refine adaptively on top of this (`fusion.baselines`).
GAUSS_NODES = 16


def segment_energy(
    knots: np.ndarray,
    acceleration: Callable[[np.ndarray], np.ndarray],
    nodes: int = GAUSS_NODES,
) -> np.ndarray:
    """Integrate ``|acceleration(t)|²`` over each interval of `knots`.

    Parameters
    ----------
    knots : ndarray, shape (n + 1,)
        Strictly increasing interval ends.
    acceleration : callable
        Maps times (M,) to accelerations (M, d): the covariant acceleration of the curve
        (for SO(3) the body angular acceleration, whose norm equals the world one).
    nodes : int
        Gauss–Legendre nodes per interval.

    Returns
    -------
    ndarray, shape (n,)
        Energy of each interval; their sum is J.
    """
    x, w = np.polynomial.legendre.leggauss(nodes)
    t0, t1 = knots[:-1], knots[1:]
    half = 0.5 * (t1 - t0)
    # Nodes just inside each interval, so a piecewise evaluator picks that interval's piece.
    t = (t0 + t1)[:, None] * 0.5 + half[:, None] * x[None, :]
    acc = np.asarray(acceleration(t.ravel()), dtype=float).reshape((*t.shape, -1))
    return (np.einsum("ijk,ijk->ij", acc, acc) * w[None, :]).sum(axis=1) * half
