"""Compiled (numba) kernels of the levelling fit (`fusion.smoother._levelling`).

The Levenberg–Marquardt loop of `fit_levelling` runs here in one call: the per-node
residuals and Jacobians of its factors, their normal equations (written straight into the
7×7 blocks of the block-tridiagonal system, structural zeros skipped), the Jacobi-scaled
block-tridiagonal solve (`_track_kernels.solve_block_tridiagonal`, as `_track._solve` scales
it) and the mechanism's prediction (the first-order recursion `_levelling._predict` runs
through `scipy.signal.lfilter`). The numpy loop calls ~40 array operations per iteration on
(K, 7, 7) arrays of a few hundred nodes; here each iteration is two passes over the nodes
and the solve.

The numpy path of `fit_levelling` (``compiled=False``) is the oracle:
``tests/test_levelling_kernels.py`` asserts both paths agree (tolerances explained there).
Every sum adds the same terms in the same order as the numpy path (per node and entry: the
data factor, then per factor type the interval to the right, then the one to the left, as
``diag[:-1] +=`` then ``diag[1:] +=`` do; products of two factors grouped as there), so the
two paths differ only where numpy's own kernels round differently: its SIMD arctan, and the
pairwise summation of the costs.
``cache=True``: machine code is cached on disk (see `fusion._kernels`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._track_kernels import solve_block_tridiagonal, solve_scaled

__all__ = ["levenberg_marquardt", "normal_equations", "predict", "scaled_solve"]

# state layout per node, as `_levelling`: e_roll, e_pitch, c, ċ, m_roll, m_pitch, k
_C, _CD, _K = 2, 3, 6
_N = 7


@njit(cache=True)
def normal_equations(
    x, tilt, w_data, yaw_rate, a, w_e, irw_info, dt, w_const, prior_index, prior_mean, prior_var,
    speed_c, speed_w,
):  # fmt: skip
    """diag (K, 7, 7), upper (K-1, 7, 7), grad (K, 7), cost and the nonlinear factors'
    diagonal (K, 7) of the levelling fit at `x`.

    The factors of `_levelling._normal_equations` (see there; the same arguments as its
    `_Factors` fields): data e + m − h, dynamics e_{k+1} − a e_k − (1 − a) u(x_k), the
    measured speed c − v/g, the integrated random walk of (c, ċ), the near-constant m and k,
    priors on the first node.
    """
    K = x.shape[0]
    curvature = np.empty((K, _N))
    s_speed = 0.0
    diag = np.zeros((K, _N, _N))
    upper = np.zeros((max(K - 1, 0), _N, _N))
    grad = np.zeros((K, _N))
    s_data, s_dyn, s_irw = 0.0, 0.0, 0.0
    s_const = np.zeros(3)
    # the left interval's contributions to node k (the J1 parts, added after the J0 parts)
    l_w, l_wr0, l_wr1 = 0.0, 0.0, 0.0
    l_W00, l_W01, l_W10, l_W11, l_Wr0, l_Wr1 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    l_wc = 0.0
    l_wrc = np.zeros(3)
    w = wr0 = wr1 = W00 = W01 = W10 = W11 = Wr0 = Wr1 = wrc = 0.0  # set before they are read
    for k in range(K):
        d = diag[k]
        gk = grad[k]
        # data: e + m − h, information w_data on each axis
        w = w_data[k]
        for ax in range(2):
            r = x[k, ax] + x[k, 4 + ax] - tilt[k, ax]
            s_data += w * (r * r)
            gk[ax] += w * r
            gk[4 + ax] += w * r
            d[ax, ax] += w
            d[ax, 4 + ax] += w
            d[4 + ax, ax] += w
            d[4 + ax, 4 + ax] += w
        last = k == K - 1
        # dynamics of interval k (J0 part on node k), then interval k − 1's J1 part
        if not last:
            ak = a[k]
            b = 1.0 - ak
            w = w_e[k]
            c, cd, gain, yr = x[k, _C], x[k, _CD], x[k, _K], yaw_rate[k]
            a_lat = c * yr
            at_lat, at_cd = math.atan(a_lat), math.atan(cd)
            u0 = gain * at_lat
            u1 = -gain * at_cd
            j_e = -ak
            j0c = -b * (gain * yr / (1.0 + a_lat**2))
            j0k = -b * at_lat
            j1cd = -b * (-gain / (1.0 + cd**2))
            j1k = -b * -at_cd
            r0 = x[k + 1, 0] - ak * x[k, 0] - b * u0
            r1 = x[k + 1, 1] - ak * x[k, 1] - b * u1
            wr0, wr1 = w * r0, w * r1
            s_dyn += r0 * wr0
            s_dyn += r1 * wr1
            # row 0 touches e_roll, c, k; row 1 e_pitch, ċ, k: only (k, k) has both
            d[0, 0] += j_e * (w * j_e)
            d[0, _C] += j_e * (w * j0c)
            d[0, _K] += j_e * (w * j0k)
            d[_C, 0] += j0c * (w * j_e)
            d[_C, _C] += j0c * (w * j0c)
            d[_C, _K] += j0c * (w * j0k)
            d[_K, 0] += j0k * (w * j_e)
            d[_K, _C] += j0k * (w * j0c)
            d[_K, _K] += j0k * (w * j0k) + j1k * (w * j1k)
            d[1, 1] += j_e * (w * j_e)
            d[1, _CD] += j_e * (w * j1cd)
            d[1, _K] += j_e * (w * j1k)
            d[_CD, 1] += j1cd * (w * j_e)
            d[_CD, _CD] += j1cd * (w * j1cd)
            d[_CD, _K] += j1cd * (w * j1k)
            d[_K, 1] += j1k * (w * j_e)
            d[_K, _CD] += j1k * (w * j1cd)
            u = upper[k]
            u[0, 0] += j_e * w
            u[_C, 0] += j0c * w
            u[_K, 0] += j0k * w
            u[1, 1] += j_e * w
            u[_CD, 1] += j1cd * w
            u[_K, 1] += j1k * w
            gk[0] += j_e * wr0
            gk[_C] += j0c * wr0
            gk[_K] += j0k * wr0 + j1k * wr1
            gk[1] += j_e * wr1
            gk[_CD] += j1cd * wr1
        if k > 0:
            d[0, 0] += l_w
            d[1, 1] += l_w
            gk[0] += l_wr0
            gk[1] += l_wr1
        if not last:
            l_w, l_wr0, l_wr1 = w, wr0, wr1
        for i in range(_N):  # node k's data and dynamics are complete here
            curvature[k, i] = d[i, i]
        # measured speed: c − v/g, information speed_w
        r = x[k, _C] - speed_c[k]
        s_speed += speed_w[k] * r**2
        d[_C, _C] += speed_w[k]
        gk[_C] += speed_w[k] * r
        # (c, ċ): integrated random walk, information W (2×2)
        if not last:
            h = dt[k]
            W00, W01 = irw_info[k, 0, 0], irw_info[k, 0, 1]
            W10, W11 = irw_info[k, 1, 0], irw_info[k, 1, 1]
            r0 = x[k + 1, _C] - x[k, _C] - h * x[k, _CD]
            r1 = x[k + 1, _CD] - x[k, _CD]
            # W J0 with J0 = [[-1, -h], [0, -1]] on (c, ċ)
            a0c, a0d = -W00, W00 * -h + W01 * -1.0
            a1c, a1d = -W10, W10 * -h + W11 * -1.0
            Wr0 = W00 * r0 + W01 * r1
            Wr1 = W10 * r0 + W11 * r1
            s_irw += r0 * Wr0
            s_irw += r1 * Wr1
            d[_C, _C] += -1.0 * a0c
            d[_C, _CD] += -1.0 * a0d
            d[_CD, _C] += -h * a0c + -1.0 * a1c
            d[_CD, _CD] += -h * a0d + -1.0 * a1d
            u = upper[k]
            u[_C, _C] += -1.0 * W00
            u[_C, _CD] += -1.0 * W01
            u[_CD, _C] += -h * W00 + -1.0 * W10
            u[_CD, _CD] += -h * W01 + -1.0 * W11
            gk[_C] += -1.0 * Wr0
            gk[_CD] += -h * Wr0 + -1.0 * Wr1
        if k > 0:
            d[_C, _C] += l_W00
            d[_C, _CD] += l_W01
            d[_CD, _C] += l_W10
            d[_CD, _CD] += l_W11
            gk[_C] += l_Wr0
            gk[_CD] += l_Wr1
        if not last:
            l_W00, l_W01, l_W10, l_W11, l_Wr0, l_Wr1 = W00, W01, W10, W11, Wr0, Wr1
        # m, k constant: x_{k+1,i} − x_{k,i}, information w_const
        for j in range(3):
            i = 4 + j
            if not last:
                wc = w_const[k]
                r = x[k + 1, i] - x[k, i]
                wrc = wc * r
                s_const[j] += r * wrc
                d[i, i] += -1.0 * -wc
                upper[k, i, i] += -1.0 * wc
                gk[i] += -1.0 * wrc
            if k > 0:
                d[i, i] += l_wc
                gk[i] += l_wrc[j]
            if not last:
                l_wrc[j] = wrc
        if not last:
            l_wc = w_const[k]
    cost = 0.0
    cost += 0.5 * s_data
    cost += 0.5 * s_dyn
    cost += 0.5 * s_speed
    cost += 0.5 * s_irw
    for j in range(3):
        cost += 0.5 * s_const[j]
    for p in range(prior_index.shape[0]):
        i = prior_index[p]
        dev = x[0, i] - prior_mean[p]
        diag[0, i, i] += 1.0 / prior_var[p]
        grad[0, i] += dev / prior_var[p]
        cost += 0.5 * dev**2 / prior_var[p]
    return diag, upper, grad, cost, curvature


@njit(cache=True)
def predict(x, yaw_rate, a):
    """m + the filter's response to û alone from ê₀ (K, 2), as `_levelling._predict`: the
    recursion e_{k+1} = a₀ e_k + (1 − a₀) û_k with a₀ = a[0] (uniform grid) but for the last
    step, which uses a[-1]."""
    K = x.shape[0]
    out = np.empty((K, 2))
    e0, e1 = x[0, 0], x[0, 1]
    a0 = a[0] if K > 1 else 0.0
    b0 = 1.0 - a0
    for k in range(K):
        out[k, 0] = x[k, 4] + e0
        out[k, 1] = x[k, 5] + e1
        if k == K - 1:
            break
        gain = x[k, _K]
        u0 = gain * math.atan(x[k, _C] * yaw_rate[k])
        u1 = -gain * math.atan(x[k, _CD])
        if k < K - 2:  # lfilter's direct form: z = a₀ y, y' = z + b₀ u
            e0, e1 = a0 * e0 + b0 * u0, a0 * e1 + b0 * u1
        else:
            al = a[K - 2]
            e0, e1 = al * e0 + (1.0 - al) * u0, al * e1 + (1.0 - al) * u1
    return out


@njit(cache=True)
def _scale_system(diag, upper, rhs, damped, d_s, u_s, r_s, scale):
    """The Jacobi-scaled system of `_track._solve` into `d_s`, `u_s`, `r_s` (and the scale),
    with the diagonal of `diag` replaced by `damped` (K, n) first: the operations of
    ``d = diag.copy(); d[:, i, i] = damped`` then ``d * sᵢ * sⱼ``."""
    K, n = rhs.shape
    for k in range(K):
        for i in range(n):
            scale[k, i] = 1.0 / np.sqrt(damped[k, i])
    for k in range(K):
        for i in range(n):
            r_s[k, i] = rhs[k, i] * scale[k, i]
            for j in range(n):
                v = damped[k, i] if i == j else diag[k, i, j]
                d_s[k, i, j] = v * scale[k, i] * scale[k, j]
    for k in range(K - 1):
        for i in range(n):
            for j in range(n):
                u_s[k, i, j] = upper[k, i, j] * scale[k, i] * scale[k + 1, j]


@njit(cache=True)
def scaled_solve(diag, upper, rhs, want_cov):
    """`_track_kernels.solve_scaled` (the Jacobi-scaled solve of `_track._solve`) in the
    ``(status, x (K, n), cov (K, n, n))`` form of the levelling fit's ``solve``."""
    status, x, cov = solve_scaled(diag, upper, rhs, want_cov)[:3]
    return status, x, cov


@njit(cache=True)
def levenberg_marquardt(
    x, tilt, w_data, yaw_rate, a, w_e, irw_info, dt, w_const, prior_index, prior_mean,
    prior_var, speed_c, speed_w, damp_nonlinear, iterations, tolerance, damping, floor,
):  # fmt: skip
    """The Levenberg–Marquardt loop of `_levelling._levenberg_marquardt` from `x` (K, 7).

    `damp_nonlinear`: the damping adds ``damping (curvature + floor · diag)`` to the
    diagonal (with speed) instead of multiplying it by ``1 + damping``.

    Returns the accepted state, its normal equations (diag, upper, grad, cost), the number
    of iterations made and the status (-1, or the node whose pivot lost definiteness).
    """
    K = x.shape[0]
    diag, upper, grad, cost, curv = normal_equations(
        x, tilt, w_data, yaw_rate, a, w_e, irw_info, dt, w_const, prior_index, prior_mean,
        prior_var, speed_c, speed_w,
    )  # fmt: skip
    prev = np.zeros((K, 2))
    have_prev = False
    # the scaled system's buffers, reused by every iteration
    scale = np.empty((K, _N))
    d_s = np.empty_like(diag)
    u_s = np.empty_like(upper)
    r_s = np.empty_like(grad)
    neg = np.empty_like(grad)
    damped = np.empty_like(grad)
    it = 0
    for it in range(iterations):
        for k in range(K):
            for i in range(_N):
                neg[k, i] = -grad[k, i]
        factor = 1.0 + damping
        for k in range(K):
            for i in range(_N):
                if damp_nonlinear:
                    damped[k, i] = diag[k, i, i] + damping * (curv[k, i] + floor * diag[k, i, i])
                else:
                    damped[k, i] = diag[k, i, i] * factor
        _scale_system(diag, upper, neg, damped, d_s, u_s, r_s, scale)
        status, dx = solve_block_tridiagonal(d_s, u_s, r_s, False)[:2]
        if status >= 0:
            return x, diag, upper, grad, cost, it + 1, status
        trial = np.empty_like(x)
        for k in range(K):
            for i in range(_N):
                trial[k, i] = x[k, i] + dx[k, i] * scale[k, i]
        t_diag, t_upper, t_grad, t_cost, t_curv = normal_equations(
            trial, tilt, w_data, yaw_rate, a, w_e, irw_info, dt, w_const, prior_index,
            prior_mean, prior_var, speed_c, speed_w,
        )  # fmt: skip
        if t_cost <= cost:
            pred_new = predict(trial, yaw_rate, a)
            done = False
            if have_prev:
                change = 0.0
                for k in range(K):
                    for j in range(2):
                        change = max(change, abs(pred_new[k, j] - prev[k, j]))
                done = change <= tolerance
            prev = pred_new
            have_prev = True
            x, diag, upper, grad, cost, curv = trial, t_diag, t_upper, t_grad, t_cost, t_curv
            damping *= 0.1
            if done:
                break
        else:
            damping *= 10.0
    return x, diag, upper, grad, cost, it + 1, -1
