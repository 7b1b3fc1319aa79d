"""One block of the attitude smoother: the penalised nearly cubic problem, banded, O(n).

Within a block the attitude is x(t) = γ(t)·cay(V(t)), V = P·R₁(θ)·z (MATH.md §3), and z, the
offset in γ's parallel frame, is a uniform cubic B-spline (C² by construction) minimising::

    Σ_i w_i |z(t_i) − f_i|²  +  Σ_j w^g |z'(t_j) + a e₁ × z(t_j) + M_j b − g_j|²
        + λ Σ_c ∫ (z_c'' + a_c² z_c)² dt,        a = (0, ω/2, ω/2)

with f_i the samples' frame coordinates, g_j = R₁(θ_j)ᵀPᵀ ω_meas,j − ω e₁ the gyro rates in
frame coordinates, M_j = R₁(θ_j)ᵀPᵀ and b the block's constant gyro bias (body frame).
Coefficients are interleaved per knot (3 per knot), so the normal matrix is banded with 11
super-diagonals; the bias adds a border of 3 dense columns, removed by a Schur complement.

Non-linearity: orientation residuals are exact in the Cayley chart; the gyro model is linear
in z, and each iteration adds the exact-minus-linear rate of the current estimate to the gyro
target (a fixed point that makes the model exact at convergence), together with the IRLS
weights of the robust loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded
from scipy.spatial.transform import Rotation

from ._geodesic import Geodesic
from ._quat import qapply_inv, qconj, qexp, qlog, qmul
from ._spline import _rotate_normal_plane

__all__ = ["BlockData", "BlockFit", "fit_block", "fit_geodesic"]

#: Upper bandwidth of the interleaved normal matrix: a cubic B-spline overlaps 3 neighbours on
#: each side, 3 components per knot, so rows 3j + c and 3(j + 3) + c' are ≤ 11 apart.
BANDWIDTH = 11

#: Gauss–Legendre nodes and weights on [0, 1], 4 points: exact for the degree-6 integrands of
#: the penalty (products of two cubics).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W

#: Weighted chart fit of the geodesic: passes and tolerance (rad), as `Geodesic.fit`.
GEODESIC_PASSES = 20
GEODESIC_TOLERANCE = 1e-12

#: Samples farther than this (rad, 17°) from the first geodesic fit are gross outliers for
#: the geodesic (e.g. a half-turn camera flip, where the Cayley chart does not even exist):
#: they get weight 0 and are flagged. Real manoeuvres this far from γ make µ large instead
#: and split the block (`OUTLIER_GATE_FRACTION`).
OUTLIER_GATE = 0.3
#: If more than this fraction of a block's orientation weight lies beyond `OUTLIER_GATE` it is
#: motion, not outliers: the block is split instead of gating.
OUTLIER_GATE_FRACTION = 0.2

#: Prior σ (rad/s) on the block's gyro bias: keeps the bordered system regular when a block
#: has almost no orientation data; 1 rad/s is far above any MEMS bias, so it does not bias.
BIAS_PRIOR_SIGMA = 1.0

#: IRLS / gyro re-linearisation: at most this many solves; stop once the coefficients move
#: less than `IRLS_TOLERANCE` (rad; 1e-6 rad is 3e-4 of the best sensor's σ = 0.2°).
IRLS_MAX_ITER = 8
IRLS_TOLERANCE = 1e-6

#: Standardised residual |r|/σ (a 3-vector norm) above which a sample is flagged as an
#: outlier. For Gaussian noise |r|/σ is χ₃-distributed: P(χ₃ > 5) ≈ 1.5e-5.
OUTLIER_FLAG_SIGMA = 5.0


def _basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform cubic B-spline weights and u-derivatives, each (M, 4), at u ∈ [0, 1]."""
    u2 = u * u
    u3 = u2 * u
    w = 1.0 - u
    b = np.stack([w * w * w, 3 * u3 - 6 * u2 + 4, -3 * u3 + 3 * u2 + 3 * u + 1, u3], 1) / 6
    d = np.stack([-w * w, 3 * u2 - 4 * u, -3 * u2 + 2 * u + 1, u2], 1) / 2
    dd = np.stack([w, 3 * u - 2, 1 - 3 * u, u], 1)
    return b, d, dd


def geodesic_quat(geo: Geodesic, t: np.ndarray) -> np.ndarray:
    """γ(t) as quaternions (M, 4)."""
    return qmul(geo.start.as_quat(), qexp((t - geo.t_ref)[:, None] * geo.rate))


def _angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in [0, π] of unit quaternions (M, 4)."""
    return 2.0 * np.arctan2(np.linalg.norm(q[:, :3], axis=1), np.abs(q[:, 3]))


def fit_geodesic(t: np.ndarray, quat: np.ndarray, weight: np.ndarray, t_ref: float) -> Geodesic:
    """Weighted least-squares geodesic: `Geodesic.fit` with per-sample weights.

    Chart at centre C: φ_i = log(C⁻¹x_i), weighted line φ_i ≈ c + (t_i − t_ref) r, move the
    centre to C·exp(c) and repeat until c vanishes. Times need not be distinct (several
    sources); zero weights exclude samples.
    """
    s = t - t_ref
    wsum = weight.sum()
    s_mean = (weight @ s) / wsum
    s_c = s - s_mean
    ss = float(weight @ (s_c * s_c))
    live = np.flatnonzero(weight > 0)
    centre = quat[int(live[np.argmin(np.abs(s[live]))])]
    rate = np.zeros(3)
    for _ in range(GEODESIC_PASSES):
        phi = qlog(qmul(qconj(centre), quat))
        phi_mean = (weight @ phi) / wsum
        rate = ((weight * s_c) @ phi) / ss if ss > 0 else np.zeros(3)
        intercept = phi_mean - s_mean * rate
        centre = qmul(centre, qexp(intercept))
        centre /= np.linalg.norm(centre)
        if np.linalg.norm(intercept) < GEODESIC_TOLERANCE:
            break
    return Geodesic(t_ref, Rotation.from_quat(centre), rate)


@dataclass
class BlockData:
    """Samples of one block, sorted by time (orientation sources merged).

    t, quat, sigma, index : orientation times (N,), quaternions (N, 4), σ per sample (N,) and
    the position of each sample in the caller's arrays (N,) (for residual reporting).
    gyro_t, gyro_w : gyro times (G,) and body rates (G, 3); G may be 0.
    """

    t: np.ndarray
    quat: np.ndarray
    sigma: np.ndarray
    index: np.ndarray
    gyro_t: np.ndarray
    gyro_w: np.ndarray
    source: np.ndarray  # (N,) source index of each orientation sample


@dataclass
class BlockFit:
    """The solved block: x(t) = γ(t)·cay(P·R₁·z(t)), z a cubic B-spline on uniform knots."""

    start: float
    end: float
    t0: float  # first knot
    h: float  # knot spacing
    coef: np.ndarray  # (K + 3, 3)
    geodesic: Geodesic
    lam: float
    bias: np.ndarray  # (3,) body-frame gyro bias, zeros if not estimated
    bias_estimated: bool
    mu: float  # max distance (rad) of inlier samples from γ
    n_orientation: int
    n_gyro: int
    iterations: int
    outlier: np.ndarray = field(repr=False)  # (N,) bool, flagged samples
    gated: np.ndarray = field(repr=False)  # (N,) bool, beyond OUTLIER_GATE (weight 0)
    index: np.ndarray = field(repr=False)  # (N,) caller positions of the samples
    source: np.ndarray = field(repr=False)  # (N,) source index of the samples

    def z(self, t: np.ndarray, max_order: int = 2) -> list[np.ndarray]:
        """z and derivatives at `t` (M,), each (M, 3)."""
        k = self.coef.shape[0] - 3
        x = (t - self.t0) / self.h
        j = np.clip(np.floor(x).astype(np.intp), 0, k - 1)
        b, d, dd = _basis(x - j)
        idx = j[:, None] + np.arange(4)
        c = self.coef[idx]  # (M, 4, 3)
        out = [np.einsum("mr,mrc->mc", b, c)]
        if max_order >= 1:
            out.append(np.einsum("mr,mrc->mc", d, c) / self.h)
        if max_order >= 2:
            out.append(np.einsum("mr,mrc->mc", dd, c) / (self.h * self.h))
        return out

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Quaternions (M, 4), body ω (M, 3) and body α (M, 3) at `t` (M,)."""
        return evaluate_offset(self.geodesic, t, self.z(t, 2))


def evaluate_offset(
    geo: Geodesic, t: np.ndarray, z: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x = γ·cay(V), body ω and α from z, z', z'' (the formulas of `NearlyCubicSpline`)."""
    a = 0.5 * geo.omega
    y = _rotate_normal_plane(z, a, a * (t - geo.t_ref))
    v = [yk @ geo.frame.T for yk in y]
    q = np.concatenate([0.5 * v[0], np.ones((t.size, 1))], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x = qmul(geodesic_quat(geo, t), q)
    denominator = 1.0 + 0.25 * np.einsum("ij,ij->i", v[0], v[0])
    numerator = v[1] - 0.5 * np.cross(v[0], v[1])
    rate_q = numerator / denominator[:, None]
    carried = qapply_inv(q, np.broadcast_to(geo.rate, v[0].shape))
    d_numerator = v[2] - 0.5 * np.cross(v[0], v[2])
    d_denominator = 0.5 * np.einsum("ij,ij->i", v[0], v[1])
    d_rate_q = (
        d_numerator / denominator[:, None] - numerator * (d_denominator / denominator**2)[:, None]
    )
    return x, carried + rate_q, np.cross(carried, rate_q) + d_rate_q


def _frame_coordinates(geo: Geodesic, t: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """R₁(θ)ᵀ Pᵀ vec, row-wise, θ = (ω/2)(t − t_ref); shape (M, 3)."""
    w = vec @ geo.frame
    theta = 0.5 * geo.omega * (t - geo.t_ref)
    c, s = np.cos(theta), np.sin(theta)
    return np.column_stack([w[:, 0], c * w[:, 1] - s * w[:, 2], s * w[:, 1] + c * w[:, 2]])


def _frame_matrices(geo: Geodesic, t: np.ndarray) -> np.ndarray:
    """M(t) = R₁(θ)ᵀ Pᵀ, shape (M, 3, 3)."""
    theta = 0.5 * geo.omega * (t - geo.t_ref)
    c, s = np.cos(theta), np.sin(theta)
    r1t = np.zeros((t.size, 3, 3))
    r1t[:, 0, 0] = 1.0
    r1t[:, 1, 1] = c
    r1t[:, 1, 2] = -s
    r1t[:, 2, 1] = s
    r1t[:, 2, 2] = c
    return r1t @ geo.frame.T


class _Band:
    """Upper banded storage (scipy's `solveh_banded` layout) of an n×n symmetric matrix."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.ab = np.zeros((BANDWIDTH + 1, n))


def _interval_gram(
    j: np.ndarray, n_int: int, left: np.ndarray, right: np.ndarray, w: np.ndarray
) -> np.ndarray:
    """G[k, r, q] = Σ_{i: j_i = k} w_i left[i, r] right[i, q], shape (n_int, 4, 4)."""
    prod = (w[:, None, None] * left[:, :, None] * right[:, None, :]).reshape(-1, 16)
    out = np.empty((n_int, 16))
    for m in range(16):
        out[:, m] = np.bincount(j, prod[:, m], minlength=n_int)
    return out.reshape(n_int, 4, 4)


def _scatter_rhs(j: np.ndarray, basis: np.ndarray, values: np.ndarray, n_coef: int) -> np.ndarray:
    """Σ_i basis[i, r] values[i] into coefficient j_i + r, shape (n_coef,)."""
    return np.bincount((j[:, None] + np.arange(4)).ravel(), (basis * values[:, None]).ravel(),
                       minlength=n_coef)  # fmt: skip


_INDEX_CACHE: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = {}


def _band_index(n_int: int, comp_r: int, comp_q: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat band positions and (r, q) selector of a per-interval 4×4 gram (upper part only)."""
    key = (n_int, comp_r, comp_q)
    hit = _INDEX_CACHE.get(key)
    if hit is None:
        n = 3 * (n_int + 3)
        r, q = np.divmod(np.arange(16), 4)
        keep = 3 * r + comp_r <= 3 * q + comp_q  # the same for every interval
        ints = np.arange(n_int)[:, None]
        row = 3 * (ints + r[keep]) + comp_r
        col = 3 * (ints + q[keep]) + comp_q
        hit = ((BANDWIDTH + row - col) * n + col).ravel(), np.flatnonzero(keep)
        if len(_INDEX_CACHE) > 256:
            _INDEX_CACHE.clear()
        _INDEX_CACHE[key] = hit
    return hit


def _add_grams(ab: np.ndarray, items: list[tuple[np.ndarray, int, int]]) -> None:
    """ab += Σ grams g (n_int, 4, 4) placed at components (comp_r, comp_q): one bincount."""
    idx, val = [], []
    for g, comp_r, comp_q in items:
        flat, sel = _band_index(g.shape[0], comp_r, comp_q)
        idx.append(flat)
        val.append(g.reshape(g.shape[0], 16)[:, sel].ravel())
    ab += np.bincount(np.concatenate(idx), np.concatenate(val), minlength=ab.size).reshape(ab.shape)


@dataclass
class _Prepared:
    """Everything about a block that does not change between IRLS iterations."""

    j_o: np.ndarray
    b_o: np.ndarray
    f: np.ndarray
    base: np.ndarray  # penalty + gyro part of the band
    rhs_base: np.ndarray
    border: np.ndarray | None  # (n, 3)
    d_bias: np.ndarray | None  # (3, 3)
    gyro: dict | None


def fit_block(
    data: BlockData,
    start: float,
    end: float,
    knot_spacing: float,
    lam: float,
    gyro_sigma: float,
    robust: str | None,
    robust_scale: float,
    estimate_bias: bool,
) -> BlockFit:
    """Solve one block. See the module docstring for the problem.

    Parameters
    ----------
    data : BlockData
        Samples with ``start ≤ t ≤ end``; at least 2 distinct orientation times.
    start, end : float
        Block interval; the knots cover it on the grid ``start + k·h``.
    knot_spacing : float
        Target spacing; the block is divided into ceil((end − start)/spacing) equal intervals.
    lam : float
        Penalty weight λ > 0.
    """
    n_int = max(int(np.ceil((end - start) / knot_spacing - 1e-9)), 1)
    h = (end - start) / n_int
    n_coef = n_int + 3
    n = 3 * n_coef
    w0 = 1.0 / data.sigma**2
    t_ref = 0.5 * (start + end)

    geo = fit_geodesic(data.t, data.quat, w0, t_ref)
    rel = qmul(qconj(geodesic_quat(geo, data.t)), data.quat)
    dist = _angle(rel)
    gated = dist > OUTLIER_GATE
    if gated.any():
        live = np.where(gated, 0.0, w0)
        if live.sum() > 0:
            geo = fit_geodesic(data.t, data.quat, live, t_ref)
            rel = qmul(qconj(geodesic_quat(geo, data.t)), data.quat)
            dist = _angle(rel)
            gated = dist > OUTLIER_GATE
    w_base = np.where(gated, 0.0, w0)
    mu = float(dist[~gated].max()) if (~gated).any() else float("nan")
    qr = rel.copy()
    qr[gated] = (0.0, 0.0, 0.0, 1.0)  # gated samples: chart value unused (weight 0)
    qr *= np.sign(qr[:, 3:4]) + (qr[:, 3:4] == 0)
    v = 2.0 * qr[:, :3] / qr[:, 3:]
    f = _frame_coordinates(geo, data.t, v)
    a = 0.5 * geo.omega

    # Orientation sample positions in the knot grid.
    xo = (data.t - start) / h
    j_o = np.clip(np.floor(xo).astype(np.intp), 0, n_int - 1)
    b_o = _basis(xo - j_o)[0]

    # Penalty λ Σ_c ∫ (z_c'' + a_c² z_c)² dt: one local 4×4 matrix per component (uniform).
    band = _Band(n)
    bg, _, ddg = _basis(_GL_X)
    items = []
    for comp, ac in enumerate((0.0, a, a)):
        op = ddg / (h * h) + ac * ac * bg  # (4 nodes, 4 basis)
        local = lam * h * np.einsum("g,gr,gq->rq", _GL_W, op, op)
        items.append((np.broadcast_to(local, (n_int, 4, 4)), comp, comp))
    rhs = np.zeros(n)

    gyro = None
    border = d_bias = None
    n_g = data.gyro_t.size
    with_bias = estimate_bias and n_g > 0
    if n_g:
        wg = np.full(n_g, 1.0 / gyro_sigma**2)
        xg = (data.gyro_t - start) / h
        j_g = np.clip(np.floor(xg).astype(np.intp), 0, n_int - 1)
        b_g, d_g, _ = _basis(xg - j_g)
        d_g = d_g / h
        g_meas = _frame_coordinates(geo, data.gyro_t, data.gyro_w)
        g_meas[:, 0] -= geo.omega
        gdd = _interval_gram(j_g, n_int, d_g, d_g, wg)
        gbb = _interval_gram(j_g, n_int, b_g, b_g, wg)
        gbd = _interval_gram(j_g, n_int, b_g, d_g, wg)
        # comp 2 row r, comp 3 col q: a (b_r d_q − d_r b_q); and its transpose (3 row, 2 col).
        cross = a * (gbd - gbd.transpose(0, 2, 1))
        items += [(gdd, 0, 0), (gdd + a * a * gbb, 1, 1), (gdd + a * a * gbb, 2, 2),
                  (cross, 1, 2), (cross.transpose(0, 2, 1), 2, 1)]  # fmt: skip
        gyro = {"j": j_g, "b": b_g, "d": d_g, "w": wg, "g": g_meas}
        if with_bias:
            m = _frame_matrices(geo, data.gyro_t)  # (G, 3, 3)
            # ∂r/∂b = M_j: rows per residual component; border rows per coefficient.
            border = np.zeros((n, 3))
            idx = j_g[:, None] + np.arange(4)
            wm = wg[:, None, None] * m
            e1 = d_g[:, :, None] * wm[:, None, 0, :]
            e2 = d_g[:, :, None] * wm[:, None, 1, :] + a * b_g[:, :, None] * wm[:, None, 2, :]
            e3 = d_g[:, :, None] * wm[:, None, 2, :] - a * b_g[:, :, None] * wm[:, None, 1, :]
            for comp, e in enumerate((e1, e2, e3)):
                for k in range(3):
                    border[:, k] += np.bincount(
                        (3 * idx + comp).ravel(), e[:, :, k].ravel(), minlength=n
                    )
            d_bias = np.eye(3) * (wg.sum() + 1.0 / BIAS_PRIOR_SIGMA**2)
            gyro["m"] = m

    _add_grams(band.ab, items)
    prep = _Prepared(j_o, b_o, f, band.ab.copy(), rhs, border, d_bias, gyro)

    irls = np.ones(data.t.size)
    coef = np.zeros((n_coef, 3))
    bias = np.zeros(3)
    correction = np.zeros((n_g, 3))
    iterations = 0
    for iterations in range(1, IRLS_MAX_ITER + 1):
        new_coef, new_bias = _solve(prep, w_base * irls, correction, n_int, n_coef, a)
        step = np.abs(new_coef - coef).max() if iterations > 1 else np.inf
        coef, bias = new_coef, new_bias
        fit = BlockFit(
            start, end, start, h, coef, geo, lam, bias, with_bias, mu, data.t.size, n_g,
            iterations, np.zeros(data.t.size, bool), gated, data.index, data.source,
        )  # fmt: skip
        if step < IRLS_TOLERANCE or (robust is None and n_g == 0):
            break
        if robust is not None:
            resid = np.linalg.norm(_orientation_residual(fit, data), axis=1) / data.sigma
            irls = _robust_weight(resid, robust, robust_scale)
        if n_g:
            correction = _gyro_correction(fit, data)
    resid = np.linalg.norm(_orientation_residual(fit, data), axis=1) / data.sigma
    fit.outlier = gated | (resid > OUTLIER_FLAG_SIGMA)
    # µ over the samples kept as data: a flagged outlier says nothing about the geodesic.
    keep = ~fit.outlier
    fit.mu = float(dist[keep].max()) if keep.any() else float("nan")
    return fit


def _orientation_residual(fit: BlockFit, data: BlockData) -> np.ndarray:
    """Rotation vectors log(x̂(t_i)ᵀ x_i), shape (N, 3) (exact, on the manifold)."""
    q = fit.evaluate(data.t)[0]
    return qlog(qmul(qconj(q), data.quat))


def _gyro_correction(fit: BlockFit, data: BlockData) -> np.ndarray:
    """(ω_exact − ω_lin) of the current estimate at the gyro times, in frame coordinates."""
    t = data.gyro_t
    z = fit.z(t, 1)
    exact = evaluate_offset(fit.geodesic, t, [*z, np.zeros_like(z[0])])[1]
    exact_f = _frame_coordinates(fit.geodesic, t, exact)
    exact_f[:, 0] -= fit.geodesic.omega
    a = 0.5 * fit.geodesic.omega
    lin = z[1] + a * np.column_stack([np.zeros(t.size), -z[0][:, 2], z[0][:, 1]])
    return exact_f - lin


def _robust_weight(r: np.ndarray, kind: str, scale: float) -> np.ndarray:
    """IRLS weights ψ(r)/r for standardised residual norms r."""
    if kind == "huber":
        return np.minimum(1.0, scale / np.maximum(r, 1e-300))
    return 1.0 / (1.0 + (r / scale) ** 2)  # cauchy


def _solve(
    prep: _Prepared, w: np.ndarray, correction: np.ndarray, n_int: int, n_coef: int, a: float
) -> tuple[np.ndarray, np.ndarray]:
    """Assemble the orientation part for weights `w` and solve the bordered banded system."""
    n = 3 * n_coef
    band = _Band(n)
    band.ab[:] = prep.base
    goo = _interval_gram(prep.j_o, n_int, prep.b_o, prep.b_o, w)
    _add_grams(band.ab, [(goo, 0, 0), (goo, 1, 1), (goo, 2, 2)])
    rhs = prep.rhs_base.copy()
    for comp in range(3):
        rhs[comp::3] += _scatter_rhs(prep.j_o, prep.b_o, w * prep.f[:, comp], n_coef)
    rhs_bias = None
    if prep.gyro is not None:
        gy = prep.gyro
        g = gy["g"] - correction
        wg = gy["w"]
        j, b, d = gy["j"], gy["b"], gy["d"]
        rhs[0::3] += _scatter_rhs(j, d, wg * g[:, 0], n_coef)
        rhs[1::3] += _scatter_rhs(j, d, wg * g[:, 1], n_coef) + _scatter_rhs(
            j, b, a * wg * g[:, 2], n_coef
        )
        rhs[2::3] += _scatter_rhs(j, d, wg * g[:, 2], n_coef) - _scatter_rhs(
            j, b, a * wg * g[:, 1], n_coef
        )
        if prep.border is not None:
            rhs_bias = np.einsum("g,gck,gc->k", wg, gy["m"], g)
    chol = cholesky_banded(band.ab, lower=False, check_finite=False)
    if prep.border is None:
        x = cho_solve_banded((chol, False), rhs, check_finite=False)
        return x.reshape(n_coef, 3), np.zeros(3)
    sol = cho_solve_banded((chol, False), np.column_stack([rhs, prep.border]), check_finite=False)
    x0, ainv_b = sol[:, 0], sol[:, 1:]
    schur = prep.d_bias - prep.border.T @ ainv_b
    bias = np.linalg.solve(schur, rhs_bias - prep.border.T @ x0)
    x = x0 - ainv_b @ bias
    return x.reshape(n_coef, 3), bias
