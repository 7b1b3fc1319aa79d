"""Compiled (numba) kernels of the rate spectrum fit (`fusion.smoother._rates`).

Fisher scoring evaluates −log L at every proposal and builds a weighted least-squares system
at every accepted one, each a chain of ~10 numpy passes over the ~10³ band terms: in numpy
the passes' call overhead, not their arithmetic, is the cost (~40 µs of the ~70 µs an
iteration takes on the bench stream). Each kernel is one loop over the terms without
temporaries. The numpy expressions in `_rates` (``compiled=False``) are the oracle:
``tests/test_rates.py`` asserts both agree (sums run in term order here, pairwise or BLAS
order there: equal to rounding). ``cache=True``: machine code is cached on disk (see
`fusion._kernels`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["scoring_system", "whittle_value"]


@njit(cache=True)
def whittle_value(design, count, power, noise, b):
    """−log Whittle likelihood Σ_k w_k (log T_k + P_k / T_k) at coefficients b (D,), with
    q = V·b, S = 1/q, T = S + σ² (L,) each; ∞ (and q, S, T unset past the first q ≤ 0) where
    some q_k ≤ 0.

    Parameters
    ----------
    design : ndarray (L, D)
        V, the terms' powers of x.
    count, power : ndarray (L,)
        Band counts w and mean powers P.
    noise : float
        σ².
    b : ndarray (D,)

    Returns
    -------
    value : float
    q, s, tot : ndarray (L,)
    """
    n, d = design.shape
    q = np.empty(n)
    s = np.empty(n)
    tot = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(d):
            acc += design[i, j] * b[j]
        if acc <= 0.0:
            return math.inf, q, s, tot
        q[i] = acc
    value = 0.0
    for i in range(n):
        si = 1.0 / q[i]
        ti = si + noise
        s[i] = si
        tot[i] = ti
        value += count[i] * (math.log(ti) + power[i] / ti)
    return value, q, s, tot


@njit(cache=True)
def scoring_system(design, root_count, power, q, s, tot):
    """The scoring step's least-squares system at q, S, T (L,) of `whittle_value`: rows
    √(w_k) S_k² / T_k, target q_k + (T_k − P_k) / S_k², columns scaled to unit norm.

    Parameters
    ----------
    design : ndarray (L, D)
    root_count, power : ndarray (L,)
        √w and P.
    q, s, tot : ndarray (L,)

    Returns
    -------
    a : ndarray (L, D)
        The weighted design, each column divided by its norm.
    y : ndarray (L,)
        The weighted target.
    scale : ndarray (D,)
        The column norms (1 where 0).
    """
    n, d = design.shape
    root_w = np.empty(n)
    y = np.empty(n)
    for i in range(n):
        s2 = s[i] * s[i]
        rw = root_count[i] * s2 / tot[i]
        root_w[i] = rw
        y[i] = (q[i] + (tot[i] - power[i]) / s2) * rw
    inv = np.empty(d)
    scale = np.empty(d)
    for j in range(d):
        acc = 0.0
        for i in range(n):
            v = design[i, j] * root_w[i]
            acc += v * v
        scale[j] = math.sqrt(acc) if acc > 0.0 else 1.0
        inv[j] = 1.0 / scale[j]
    a = np.empty((n, d))
    for i in range(n):
        rw = root_w[i]
        for j in range(d):
            a[i, j] = design[i, j] * (rw * inv[j])
    return a, y, scale
