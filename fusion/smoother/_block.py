"""Blocks of the attitude smoother: the penalised nearly cubic problem, many blocks at once.

Within a block the attitude is x(t) = γ(t)·cay(V(t)), V = P·R₁(θ)·z (docs/maths.md §3), and z, the
offset in γ's parallel frame, is a uniform cubic B-spline (C² by construction) minimising::

    Σ_i w_i |z(t_i) − f_i|²  +  Σ_j w^g |z'(t_j) + a e₁ × z(t_j) + M_j b − g_j|²
        + λ Σ_c ∫ |Dᵐ⁻² L_c z_c|² dt,     L_c = D² + a_c²,  a = (0, ω/2, ω/2)

with f_i the samples' frame coordinates, g_j = R₁(θ_j)ᵀPᵀ ω_meas,j − ω e₁ the gyro rates in
frame coordinates, M_j = R₁(θ_j)ᵀ and b the block's constant gyro bias (in γ's frame P).
m = 2 (``penalty="acceleration"``, ∫|Lz|² ≈ ∫|α|²: a priori α is white noise) or m = 3
(``penalty="jerk"``, ∫|D Lz|² ≈ ∫|α̇|²: α is Brownian). With a gyro measuring ω directly, the
acceleration penalty makes ω a *linear* smoothing spline of the gyro and α = ω' rough; higher
orders are difference (P-spline) penalties Σ|Δᵏc|²/h²ᵏ⁻¹ ≈ ∫|z⁽ᵏ⁾|² on the coefficients:
``"snap"`` (k = 4), ``"crackle"`` (5) and ``"pop"`` (6, the default with a gyro,
`fusion.smoother._config.DEFAULT_PENALTY`).

Many blocks at once
-------------------
Blocks are independent, and independent banded systems stacked along the diagonal are still
one banded system. `fit_blocks` therefore assembles all blocks of a chunk with one
`np.bincount` per term and solves them with one `cholesky_banded` / `cho_solve_banded` call;
geodesic fits, residuals and IRLS weights are segment sums over the concatenated samples.
Each block's arithmetic does not depend on which other blocks share its chunk (converged
blocks are frozen), so streaming and batch give the same numbers.

Parallel frame: every block is solved in its own frame, conjugated by P (x' = Pᵀ x P), where
γ'(t) = Pᵀγ(t)P turns about e₁ and P = I. The shared single-geodesic formulas of
`fusion._spline` (`curve_from_offset`, `frame_coordinates`) then apply entry by entry through
`_EntryGeodesic`, which holds each sample's own block geodesic.

Coefficients are assembled interleaved per knot (3 per knot, `BANDWIDTH` super-diagonals).
z₁ (along γ's axis) is coupled to neither z₂ nor z₃ by any term, so the band is split into a
z₁ system (`BANDWIDTH_1`) and an interleaved (z₂, z₃) system (`BANDWIDTH_23`), factored
separately (log-determinants add). The bias adds a border of 3 columns per block, removed by
a Schur complement (the border columns of different blocks never share rows, so 3 columns
serve all; bias component 0 borders only z₁, components 1, 2 only z₂, z₃). The λ search
stacks its trial λ along the diagonal as well: one factorisation per system for the grid.

Non-linearity: orientation residuals are exact in the Cayley chart; the gyro model is linear
in z, and each iteration adds the exact-minus-linear rate of the current estimate to the gyro
target (a fixed point that makes the model exact at convergence), together with the IRLS
weights of the robust loss.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded
from scipy.spatial.transform import Rotation

from .._geodesic import Geodesic
from .._quat import cross, qangle, qapply_inv, qconj, qexp, qlog, qmul
from .._spline import NearlyCubicSpline, curve_from_offset, frame_coordinates
from . import _block_kernels as kernels
from ._inputs import gyro_groups
from ._posterior import selected_inverse

__all__ = [
    "BlockFit",
    "BlockSpec",
    "InterpolatedBlock",
    "SampleBuffers",
    "SolverSettings",
    "fit_blocks",
    "interpolate_block",
]

#: Difference order k of the B-spline roughness penalties Σ |Δᵏc|² / h²ᵏ⁻¹ ≈ ∫|z⁽ᵏ⁾|² dt
#: (P-splines): "snap" z⁗ ≈ ω‴, "crackle" z⁽⁵⁾ ≈ ω⁗, "pop" z⁽⁶⁾ ≈ ω⁽⁵⁾. Their Bayesian reading
#: is a prior under which z⁽ᵏ⁾ is white: with a gyro the implied filter on ω is
#: 1 / (1 + λσ²(2πf)²ᵏ⁻²), so a higher order has a flatter pass band and a steeper cut-off
#: (a Butterworth of order k − 1).
DIFFERENCE_ORDER = {"snap": 4, "crackle": 5, "pop": 6}
#: ``penalty="auto"`` in blocks with gyro samples (`fusion.smoother._config.DEFAULT_PENALTY`).
AUTO_GYRO_PENALTY = "pop"
MAX_DIFFERENCE_ORDER = max(DIFFERENCE_ORDER.values())

#: Upper bandwidth of the interleaved assembly band: 3 components per knot, and the highest
#: difference penalty couples knots ≤ `MAX_DIFFERENCE_ORDER` apart (a cubic B-spline alone:
#: 3), so rows 3j + c and 3(j + k) + c' are ≤ 3k + 2 apart.
BANDWIDTH = 3 * MAX_DIFFERENCE_ORDER + 2
#: Upper bandwidths of the two systems it splits into (z₁ is coupled to neither z₂ nor z₃,
#: see `_Layout.split_index`): z₁ alone, 1 per knot (k), and (z₂, z₃) interleaved, 2 per
#: knot (2k + 1). Banded Cholesky costs ~n·p²: 20²·n against 6²·n/3 + 13²·2n/3, 3.2×.
BANDWIDTH_1 = MAX_DIFFERENCE_ORDER
BANDWIDTH_23 = 2 * MAX_DIFFERENCE_ORDER + 1

#: Gauss–Legendre nodes and weights on [0, 1], 4 points: exact for the degree-6 integrands of
#: the penalty (products of two cubics).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(4)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W

#: Weighted chart fit of the geodesic: passes and tolerance (rad), as `Geodesic.fit`.
GEODESIC_PASSES = 20
GEODESIC_TOLERANCE = 1e-10  # γ is only the linearisation point (as `Geodesic.fit`)

#: Samples farther than this (rad, 17°) from the first geodesic fit are gross outliers for
#: the geodesic (e.g. a half-turn camera flip, where the Cayley chart does not even exist):
#: they get weight 0 and are flagged. Real manoeuvres this far from γ make µ large instead
#: and split the block (`OUTLIER_GATE_FRACTION`).
OUTLIER_GATE = 0.3
#: The gate on tan(d/2) (the compiled path's distance measure, monotone in d).
TAN_HALF_GATE = math.tan(0.5 * OUTLIER_GATE)

#: If more than this fraction of a block's orientation samples lies beyond `OUTLIER_GATE` it
#: is motion, not outliers: the caller splits the block instead.
OUTLIER_GATE_FRACTION = 0.2

#: Prior σ (rad/s) on the block's gyro bias: keeps the bordered system regular when a block
#: has almost no orientation data; 1 rad/s is far above any MEMS bias, so it does not bias.
BIAS_PRIOR_SIGMA = 1.0

#: IRLS / gyro re-linearisation: at most this many solves; a block stops once its coefficients
#: move less than `IRLS_TOLERANCE` (rad; 1e-6 rad is 3e-4 of the best sensor's σ = 0.2°).
IRLS_MAX_ITER = 8
IRLS_TOLERANCE = 1e-6

#: ``smoothing="auto"``: λ of each block maximises the marginal likelihood (evidence) of its
#: samples over a log₁₀ grid of ±`LAMBDA_GRID_HALF` steps of `LAMBDA_GRID_STEP` decades
#: around the `lam` of the settings (then a parabola refines it), in the first
#: `LAMBDA_SELECT_ITERATIONS` IRLS iterations (later ones keep it, so IRLS converges).
#: Measured: re-selecting in iteration 2 (IRLS weights, gyro re-linearised) changes the α
#: error by < 1e-4 relative on city/highway/aggressive seed 0, so one selection suffices.
#: ±3 decades: the pop penalty's evidence maximisers span 3·10⁷ (city) to 6·10⁹ (aggressive)
#: in q = 1/λ (seeds 10–12); ±2 decades (step 0.5) left aggressive blocks on the grid edge.
LAMBDA_GRID_STEP = 0.75
LAMBDA_GRID_HALF = 4
LAMBDA_SELECT_ITERATIONS = 1
#: The evidence maximiser targets the fitted curve; derivatives want more smoothing (their
#: risk-optimal λ is larger, as for kernel bandwidths, when the motion is smoother than the
#: prior says). Measured with the pop penalty on seeds 10–12 (30 s drives, not the table's
#: 0–2; α error against the truth-tuned Savitzky–Golay): the α-optimal factor is ≈ 1 on
#: highway, 3–4 on city, ≥ 6 on aggressive; 2 is the only one tried (1, 2, 3, 4, 6) that
#: beats the Savitzky–Golay α on every run (1.02–1.19), 3 loses on highway (0.93–1.02).
#: Attitude changes by < 1 % and ω by < 5 % over 1–4.
LAMBDA_DERIVATIVE_FACTOR = 2.0

#: Standardised residual |r|/σ (a 3-vector norm) above which a sample is flagged as an
#: outlier. For Gaussian noise |r|/σ is χ₃-distributed: P(χ₃ > 5) ≈ 1.5e-5.
OUTLIER_FLAG_SIGMA = 5.0

#: A block flagging more than this fraction of its orientation samples as outliers failed:
#: its attitude σ is raised to the RMS angle of its residuals (`fit_blocks`). Gaussian noise
#: flags 1.5e-5, tag flips a few %.
FAILED_BLOCK_FRACTION = 0.2

#: Ridge added to the diagonal of each block's normal matrix, relative to that block's mean
#: diagonal. A block whose samples do not pin down the penalty's null space (two attitude
#: samples and a few gyro samples — a track cut short by lost frames) is otherwise singular, and
#: Cholesky fails or not depending on rounding (it did in the QEMU guest, not on the host);
#: with the ridge such coefficients shrink to the geodesic fitted to the same samples. It
#: moves well-posed blocks by ~1e-10 relative, far below their noise.
RIDGE_RELATIVE = 1e-10

#: `_segsum` of (E, k) arrays: up to this many columns one bincount per column beats one
#: bincount over an (E·k) index (measured 1.3× at k = 3; 0.6× at k = 9).
SEGSUM_COLUMNS = 3

#: Step (rad in z, rad/s in z′) of the forward differences that carry the posterior
#: covariance of (z, z′) to the attitude and ω (`BlockFit.sigma`): z is O(0.1), so 1e-7 keeps
#: the truncation error (~1e-8 relative) and the cancellation error (~1e-9) both negligible.
SIGMA_JACOBIAN_STEP = 1e-7

#: Third derivative of the uniform cubic B-spline basis (per unit u): constant per interval.
_D3 = np.array([-1.0, 3.0, -3.0, 1.0])


#: Power-basis coefficients of the uniform cubic B-spline weights b_r(u) = Σ_k B[r, k] uᵏ and
#: of their u-derivatives (rows r = 0…3).
_B_POLY = np.array([[1, -3, 3, -1], [4, 0, -6, 3], [1, 3, 3, -3], [0, 0, 0, 1]]) / 6.0
_D_POLY = np.array([[-1, 2, -1], [0, -4, 3], [1, 2, -3], [0, 0, 1]]) / 2.0


def _basis(u: np.ndarray, compiled: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform cubic B-spline weights and u-derivatives, each (M, 4), at u ∈ [0, 1] (M,).

    `compiled`: one pass of `kernels.basis` (bit-identical to the numpy expressions below, its
    test oracle, without their ~20 (M,) temporaries and three stacks).
    """
    if compiled:
        u = np.ascontiguousarray(u, dtype=float)
        out = np.empty((3, u.size, 4))
        kernels.basis(u, out[0], out[1], out[2])
        return out[0], out[1], out[2]
    u2 = u * u
    u3 = u2 * u
    w = 1.0 - u
    b = np.stack([w * w * w, 3 * u3 - 6 * u2 + 4, -3 * u3 + 3 * u2 + 3 * u + 1, u3], 1) / 6
    d = np.stack([-w * w, 3 * u2 - 4 * u, -3 * u2 + 2 * u + 1, u2], 1) / 2
    dd = np.stack([w, 3 * u - 2, 1 - 3 * u, u], 1)
    return b, d, dd


@dataclass(frozen=True)
class SolverSettings:
    """Per-block problem settings (see `fusion.AttitudeSmoother`)."""

    knot_spacing: float
    lam: dict  # λ per penalty ("acceleration", "jerk", "snap")
    penalty: str  # "acceleration", "jerk", "snap", "crackle", "pop" or "auto" (pop with a gyro)
    gyro_sigma: float
    robust: str | None
    robust_scale: float
    estimate_bias: bool
    select_lambda: bool = False  # choose λ per block by the evidence (smoothing="auto")


@dataclass
class SampleBuffers:
    """Time-sorted samples a chunk of blocks indexes into (orientation sources merged).

    t, quat, index, source : orientation times (N,), quaternions (N, 4), sample ids (N,) and
    source index (N,); sigma (N,) : σ (rad) per sample. gyro_t, gyro_w : gyro times (G,)
    and body rates (G, 3).
    """

    t: np.ndarray
    quat: np.ndarray
    sigma: np.ndarray
    index: np.ndarray
    source: np.ndarray
    gyro_t: np.ndarray
    gyro_w: np.ndarray


@dataclass(frozen=True)
class BlockSpec:
    """One block to solve: interval [start, end] and its sample slices [i0, i1), [g0, g1)."""

    start: float
    end: float
    i0: int
    i1: int
    g0: int
    g1: int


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
    #: (K + 1, 6) posterior 1σ of the attitude (3, rad) and ω (3, rad/s) at the knots
    #: (`set_knot_sigma`, from `_knot_covariance`)
    knot_sigma: np.ndarray = field(repr=False)
    outlier: np.ndarray = field(repr=False)  # (N,) bool, flagged samples
    # Per-sample data the engine needs while it splits blocks and counts outliers; None after
    # `release_samples` (the result keeps only `outlier`: 1 byte per sample, not 26).
    gated: np.ndarray | None = field(repr=False)  # (N,) bool, beyond OUTLIER_GATE (weight 0)
    index: np.ndarray | None = field(repr=False)  # (N,) sample ids
    source: np.ndarray | None = field(repr=False)  # (N,) source index of the samples
    sample_t: np.ndarray | None = field(repr=False)  # (N,) sample times

    def release_samples(self) -> None:
        """Drop the per-sample ids, sources, times and gate flags (counted already)."""
        self.gated = self.index = self.source = self.sample_t = None

    #: The penalty the block was solved with ("snap", "pop", …; "auto" resolved per block)
    penalty: str = ""

    def z(self, t: np.ndarray, max_order: int = 2) -> list[np.ndarray]:
        """z and derivatives at `t` (M,), each (M, 3)."""
        k = self.coef.shape[0] - 3
        x = (t - self.t0) / self.h
        j = np.clip(np.floor(x).astype(np.intp), 0, k - 1)
        b, d, dd = _basis(x - j)
        c = np.take(self.coef, j[:, None] + np.arange(4), axis=0)  # (M, 4, 3)
        out = [np.einsum("mr,mrc->mc", b, c)]
        if max_order >= 1:
            out.append(np.einsum("mr,mrc->mc", d, c) / self.h)
        if max_order >= 2:
            out.append(np.einsum("mr,mrc->mc", dd, c) / (self.h * self.h))
        return out

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Quaternions (M, 4), body ω (M, 3) and body α (M, 3) at `t` (M,)."""
        q, w, a = curve_from_offset(self.geodesic, t, self.z(t, 2))
        return q, w, a

    def sigma(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior 1σ of the attitude (M, 3, rad, body-frame rotation vector of the error)
        and of body ω (M, 3, rad/s) at `t` (M,): `knot_sigma` interpolated linearly (σ
        varies on the scale of the block, far slower than the knot spacing)."""
        k = self.knot_sigma.shape[0] - 1
        x = np.clip((t - self.t0) / self.h, 0.0, k)
        j = np.minimum(np.floor(x).astype(np.intp), k - 1)
        f = (x - j)[:, None]
        sd = (1 - f) * self.knot_sigma[j] + f * self.knot_sigma[j + 1]
        return sd[:, :3], sd[:, 3:]

    def set_knot_sigma(self, knot_cov: np.ndarray) -> None:
        """`knot_sigma` from the (K + 1, 6, 6) covariance of (z, z′) at the knots.

        Carried to the attitude and ω by the Jacobian of `curve_from_offset` (forward
        differences of step `SIGMA_JACOBIAN_STEP`; the map is smooth, the step's error is
        O(step · |V|)).
        """
        t = self.t0 + self.h * np.arange(knot_cov.shape[0])
        z, z1 = self.z(t, 1)
        jac = _forward_jacobian(lambda tt: self.geodesic, t, z, z1)
        var = np.einsum("nij,njk,nik->ni", jac, knot_cov, jac)
        self.knot_sigma = np.sqrt(np.maximum(var, 0.0))


def _forward_jacobian(geodesic_at, t: np.ndarray, z: np.ndarray, z1: np.ndarray) -> np.ndarray:
    """∂(attitude error, body ω)/∂(z, z′) at times t (n,) by forward differences of step
    `SIGMA_JACOBIAN_STEP`, (n, 6, 6). `geodesic_at(tt)` gives the geodesic (as
    `curve_from_offset` wants it) for the 7 stacked copies tt of t: the estimate and its 6
    perturbations are evaluated in one call."""
    n = t.size
    zz = np.tile(np.concatenate([z, z1], axis=1), (7, 1))
    eps = SIGMA_JACOBIAN_STEP
    for i in range(6):
        zz[(i + 1) * n : (i + 2) * n, i] += eps
    tt = np.tile(t, 7)
    q, w = curve_from_offset(geodesic_at(tt), tt, [zz[:, :3], zz[:, 3:]])
    q0, w0 = q[:n], w[:n]
    jac = np.empty((n, 6, 6))
    for i in range(6):
        sl = slice((i + 1) * n, (i + 2) * n)
        jac[:, :3, i] = qlog(qmul(qconj(q0), q[sl])) / eps
        jac[:, 3:, i] = (w[sl] - w0) / eps
    return jac


def _hat(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices hat(v) (M, 3, 3) of vectors v (M, 3): hat(v) x = v × x."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def _frame_jacobian(
    z: np.ndarray, z1: np.ndarray, omega: np.ndarray, theta: np.ndarray
) -> np.ndarray:
    """∂(attitude error, body ω)/∂(z, z′) (n, 6, 6) of `curve_from_offset` in a block's
    parallel frame (geodesic rate ω e₁, frame I), closed form.

    With R₁ = R₁(θ), V = R₁z, V′ = R₁(z′ − a e₁ × z) (a = ω/2), Q = cay(V), n = 1 + |V|²/4,
    M = (I − ½ hat V)/n (cay(V + δV) = Q exp(M δV) to first order) and the body rate
    ω_b = Qᵀ ω e₁ + u/n, u = V′ − ½ V × V′::

        ∂err/∂z = M R₁,   ∂err/∂z′ = 0,   ∂ω_b/∂z′ = M R₁,
        ∂ω_b/∂z = (hat(Qᵀ ω e₁) M + ½ hat(V′)/n − u Vᵀ/(2n²)) R₁ − a M R₁ hat(e₁).

    `_forward_jacobian` (the per-block path) is its oracle: they agree to its truncation
    (O(SIGMA_JACOBIAN_STEP), ~1e-8 relative in σ).
    """
    c, s = np.cos(theta), np.sin(theta)
    r1 = np.zeros((z.shape[0], 3, 3))
    r1[:, 0, 0] = 1.0
    r1[:, 1, 1], r1[:, 1, 2], r1[:, 2, 1], r1[:, 2, 2] = c, s, -s, c
    a = 0.5 * omega
    zw = z1.copy()
    zw[:, 1] += a * z[:, 2]  # z′ − a e₁ × z
    zw[:, 2] -= a * z[:, 1]
    v = np.einsum("nij,nj->ni", r1, z)
    v1 = np.einsum("nij,nj->ni", r1, zw)
    n = 1.0 + 0.25 * np.einsum("ni,ni->n", v, v)
    hv = _hat(v)
    m = (np.eye(3) - 0.5 * hv) / n[:, None, None]
    mr = m @ r1
    rate = np.zeros_like(v)
    rate[:, 0] = omega
    vr = cross(v, rate)
    carried = rate + (-vr + 0.5 * cross(v, vr)) / n[:, None]  # Qᵀ ω e₁ (Cayley matrix)
    u = v1 - 0.5 * cross(v, v1)
    dv = _hat(carried) @ m + 0.5 * _hat(v1) / n[:, None, None]
    dv -= u[:, :, None] * v[:, None, :] / (2.0 * n * n)[:, None, None]
    e1_hat = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    jac = np.zeros((z.shape[0], 6, 6))
    jac[:, :3, :3] = mr
    jac[:, 3:, 3:] = mr
    jac[:, 3:, :3] = dv @ r1 - a[:, None, None] * (mr @ e1_hat)
    return jac


class _EntryGeodesic:
    """Per-sample view of the chunk's block geodesics, each in its block's parallel frame.

    Quacks like `Geodesic` for `curve_from_offset` / `frame_coordinates`: ``t_ref``, ``omega``
    and ``rate`` are per entry, ``frame`` is I (the block frame conjugated away) and ``quat``
    returns γ' at the entries' own times (precomputed; the argument must be those times).
    """

    frame = np.eye(3)

    def __init__(self, t_ref: np.ndarray, omega: np.ndarray, quat: np.ndarray) -> None:
        self.t_ref = t_ref
        self.omega = omega
        self.rate = np.column_stack([omega, np.zeros((omega.size, 2))])
        self._quat = quat

    def quat(self, times: np.ndarray) -> np.ndarray:
        return self._quat

    def subset(self, sel: np.ndarray) -> _EntryGeodesic:
        return _EntryGeodesic(self.t_ref[sel], self.omega[sel], self._quat[sel])


def _segments(starts: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated ranges [starts_b, stops_b): buffer positions (E,) and block ids (E,)."""
    lens = stops - starts
    blk = np.repeat(np.arange(starts.size), lens)
    offsets = np.cumsum(lens) - lens
    return np.arange(lens.sum()) + np.repeat(starts - offsets, lens), blk


def _segsum(x: np.ndarray, blk: np.ndarray, n: int) -> np.ndarray:
    """Per-block sums of x (E,) or (E, k) (empty blocks sum to 0, unlike `reduceat`)."""
    if x.ndim == 1:
        return np.bincount(blk, x, minlength=n)
    if x.ndim == 2 and x.shape[1] <= SEGSUM_COLUMNS:
        # Column by column: no (E·k) index array (same sums, same order: bit-identical).
        return np.stack([np.bincount(blk, c, minlength=n) for c in x.T], axis=1)
    k = int(np.prod(x.shape[1:]))
    idx = (blk[:, None] * k + np.arange(k)).ravel()
    return np.bincount(idx, x.ravel(), minlength=n * k).reshape((n, *x.shape[1:]))


def _copies(a: np.ndarray, n: int, axis: int = 0) -> np.ndarray:
    """n copies of `a` side by side along `axis` (`np.tile` without its Python overhead,
    ~20 µs a call, 40 calls per chunk); `a` itself when n = 1 (callers only read it)."""
    return a if n == 1 else np.concatenate([a] * n, axis=axis)


def _log_relative(c: np.ndarray, blk: np.ndarray, q: np.ndarray) -> np.ndarray:
    """log(c[blk]⁻¹ q), rotation vectors (E, 3): `qlog(qmul(qconj(c)[blk], q))` fused.

    Component arithmetic on (E,) columns with the same operations in the same order as
    `qmul` / `qlog` (bit-identical), without their (E, 4) temporaries: 2× faster.
    """
    cc = np.take(c, blk, axis=0)
    px, py, pz, pw = cc[:, 0], cc[:, 1], cc[:, 2], cc[:, 3]  # c; its conjugate negates x, y, z
    qx, qy, qz, qw = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    x = pw * qx - px * qw - py * qz + pz * qy
    y = pw * qy + px * qz - py * qw - pz * qx
    z = pw * qz - px * qy + py * qx - pz * qw
    w = pw * qw + px * qx + py * qy + pz * qz
    sgn = np.where(w < 0, -1.0, 1.0)  # angle in [0, π]
    w = w * sgn
    s = np.sqrt(x * x + y * y + z * z)
    small = s <= 1e-12  # as `qlog`: angle/s → 2/w
    ratio = np.where(small, 2.0 / w, 2.0 * np.arctan2(s, w) / np.where(small, 1.0, s)) * sgn
    return np.column_stack([ratio * x, ratio * y, ratio * z])


def _fit_geodesics(
    t: np.ndarray,
    q: np.ndarray,
    w: np.ndarray,
    blk: np.ndarray,
    t_ref: np.ndarray,
    compiled: bool = True,
    start: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares geodesics of all blocks: centres (B, 4) and rates (B, 3).

    `start` (B, 4): the centres to start the chart iteration from (a refit after gating
    starts from the first fit, ~1 pass fewer); default: the live sample nearest t_ref.

    `Geodesic.fit`'s chart iteration with per-sample weights, per block: φ_i = log(C⁻¹x_i),
    weighted line φ_i ≈ c + (t_i − t_ref) r, move C to C·exp(c), until c vanishes (a block
    that has converged is frozen). Zero weights exclude samples; each block needs one live.
    `compiled`: all passes in one kernel (`_block_kernels.geodesic_passes`), else numpy.
    """
    n = t_ref.size
    s = t - t_ref[blk]
    wsum = _segsum(w, blk, n)
    s_mean = _segsum(w * s, blk, n) / wsum
    s_c = s - s_mean[blk]
    ss = _segsum(w * s_c * s_c, blk, n)
    ss_safe = np.where(ss > 0, ss, 1.0)
    # Centre: the live sample nearest t_ref (first in (block, |s|) order).
    if start is not None:
        centre = np.array(start, dtype=float)
    elif compiled:
        key = np.where(w > 0, np.abs(s), np.inf)
        first = np.empty(n, dtype=np.intp)
        kernels.first_minimum(blk, key, n, first)  # one pass, not a sort (10× faster)
        centre = q[first].copy()
    else:
        key = np.where(w > 0, np.abs(s), np.inf)
        order = np.lexsort((key, blk))
        first = order[np.searchsorted(blk[order], np.arange(n))]
        centre = q[first].copy()
    rate = np.zeros((n, 3))
    live = np.ones(n, dtype=bool)
    ws = w * s_c
    if compiled:
        kernels.geodesic_passes(
            blk, q, w, ws, s_mean, wsum, ss, centre, rate, GEODESIC_PASSES, GEODESIC_TOLERANCE
        )
        return centre, rate
    e = slice(None)  # entries of the live blocks (frozen blocks' sums are not needed)
    for _ in range(GEODESIC_PASSES):
        be = blk[e]
        phi = _log_relative(centre, be, q[e])
        phi_mean = _segsum(w[e, None] * phi, be, n) / wsum[:, None]
        r = np.where((ss > 0)[:, None], _segsum(ws[e, None] * phi, be, n), 0.0)
        r /= ss_safe[:, None]
        intercept = phi_mean - s_mean[:, None] * r
        moved = qmul(centre, qexp(intercept))
        moved /= np.linalg.norm(moved, axis=1, keepdims=True)
        rate[live] = r[live]
        centre[live] = moved[live]
        live &= np.linalg.norm(intercept, axis=1) >= GEODESIC_TOLERANCE
        if not live.any():
            break
        e = np.flatnonzero(live[blk])
    return centre, rate


def _interval_gram(
    gi: np.ndarray, n_int: int, u: np.ndarray, w: np.ndarray, left: np.ndarray, right: np.ndarray
) -> np.ndarray:
    """G[k, r·4 + q] = Σ_{i: gi_i = k} w_i l_r(u_i) r_q(u_i), shape (n_int, 16).

    `left`, `right` are power-basis coefficients (4, ·) of the basis polynomials: the product
    l_r r_q is a polynomial in u, so G is a fixed combination of the interval moments
    Σ w uᵖ (one bincount per power instead of 16 products per sample).
    """
    return _interval_grams(gi, n_int, u, w, [(left, right)], False)[0]


def _interval_grams(
    gi: np.ndarray,
    n_int: int,
    u: np.ndarray,
    w: np.ndarray,
    pairs: list[tuple[np.ndarray, np.ndarray]],
    compiled: bool = True,
) -> list[np.ndarray]:
    """`_interval_gram` for several basis pairs of the same entries: the moments Σ w uᵖ are
    computed once up to the highest degree. `compiled`: in one pass of
    `kernels.interval_moments` (the same products and sums in the same order as the
    bincounts: bit-identical)."""
    convs = [_product_poly(a.tobytes(), b.tobytes(), a.shape[1], b.shape[1]) for a, b in pairs]
    deg = max(c.shape[1] for c in convs) - 1
    if compiled:
        moments = np.zeros((n_int, deg + 1))
        kernels.interval_moments(gi, u, w, moments)
    else:
        moments = np.empty((n_int, deg + 1))
        pw = w
        for p in range(deg + 1):
            moments[:, p] = np.bincount(gi, pw, minlength=n_int)
            if p < deg:
                pw = pw * u
    return [moments[:, : c.shape[1]] @ c.T for c in convs]


@functools.lru_cache(maxsize=8)
def _product_poly(left: bytes, right: bytes, n_left: int, n_right: int) -> np.ndarray:
    """Power-basis coefficients (16, deg + 1) of the products l_r r_q of `_interval_gram`
    (cached: the same few basis pairs in every call)."""
    lp = np.frombuffer(left).reshape(4, n_left)
    rp = np.frombuffer(right).reshape(4, n_right)
    conv = np.zeros((4, 4, n_left + n_right - 1))
    for k in range(n_left):
        for m in range(n_right):
            conv[:, :, k + m] += np.outer(lp[:, k], rp[:, m])
    conv = conv.reshape(16, -1)
    conv.flags.writeable = False
    return conv


class _Layout:
    """Index bookkeeping of one chunk: coefficient and interval numbering, band positions."""

    def __init__(self, n_int: np.ndarray) -> None:
        self.n_blocks = n_int.size
        self.n_int = n_int
        n_coef = n_int + 3
        self.cstart = np.cumsum(n_coef) - n_coef  # first coefficient (knot) of each block
        self.istart = np.cumsum(n_int) - n_int  # first interval of each block
        self.n_coef_total = int(n_coef.sum())
        self.n = 3 * self.n_coef_total
        self.n_int_total = int(n_int.sum())
        self.int_blk = np.repeat(np.arange(self.n_blocks), n_int)
        self.int_base = (
            self.cstart[self.int_blk] + np.arange(self.n_int_total) - np.repeat(self.istart, n_int)
        )
        self.coef_blk = np.repeat(np.arange(self.n_blocks), n_coef)
        self._band: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def band_index(self, comp_r: int, comp_q: int) -> tuple[np.ndarray, np.ndarray]:
        """Flat band positions (n_int_total, k) and (r, q) selector of interval grams."""
        key = (comp_r, comp_q)
        if key not in self._band:
            r, q = np.divmod(np.arange(16), 4)
            keep = 3 * r + comp_r <= 3 * q + comp_q  # upper triangle, same for every interval
            base = self.int_base[:, None]
            row = 3 * (base + r[keep]) + comp_r
            col = 3 * (base + q[keep]) + comp_q
            self._band[key] = ((BANDWIDTH + row - col) * self.n + col).ravel(), np.flatnonzero(keep)
        return self._band[key]

    def add(self, items: list[tuple[np.ndarray, int, int]]) -> np.ndarray:
        """Σ interval grams (n_int_total, 16) at component pairs, as an upper band (12, n)."""
        idx, val = [], []
        for g, comp_r, comp_q in items:
            flat, sel = self.band_index(comp_r, comp_q)
            idx.append(flat)
            val.append(g[:, sel].ravel())
        size = (BANDWIDTH + 1) * self.n
        return np.bincount(np.concatenate(idx), np.concatenate(val), minlength=size).reshape(
            BANDWIDTH + 1, self.n
        )

    @functools.cached_property
    def split_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Gather positions of the two decoupled systems in the flat interleaved band.

        Every term couples z₁ (component 0) to nothing else: the orientation grams and the
        penalties are per component (a₁ = 0), the gyro residual's cross terms a e₁ × z mix
        only components 1 and 2, and the bias border pairs component 0 only with bias
        component 0 (M = R₁(θ)ᵀ fixes e₁), whose prior is diagonal. So the normal matrix is
        a permuted block diagonal: z₁ alone, upper band (BANDWIDTH_1 + 1, K), and (z₂, z₃)
        interleaved per knot, (BANDWIDTH_23 + 1, 2K). Returns flat positions into the
        (BANDWIDTH + 1, n) band of each and the masks of positions outside the matrix (the
        unused top-left corner of the band storage).
        """
        k = self.n_coef_total
        out = []
        for rows, bw in ((3 * np.arange(k), BANDWIDTH_1), (self.rows_23, BANDWIDTH_23)):
            m = rows.size
            d = np.arange(bw + 1)[:, None]
            j = np.arange(m)[None, :]
            i = j - (bw - d)  # sub-system row of band entry (d, j): upper storage
            valid = i >= 0
            src_i = rows[np.where(valid, i, 0)]
            src_j = rows[j]
            flat = (BANDWIDTH + src_i - src_j) * self.n + src_j
            out += [np.where(valid, flat, 0), ~valid]
        return tuple(out)

    @functools.cached_property
    def rows_23(self) -> np.ndarray:
        """Interleaved positions 3k + 1, 3k + 2 of components 1 and 2, (2K,)."""
        return (3 * np.arange(self.n_coef_total)[:, None] + np.arange(1, 3)).ravel()

    def split(self, band: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (BANDWIDTH + 1, n) interleaved band as the z₁ and (z₂, z₃) upper bands."""
        idx1, out1, idx23, out23 = self.split_index
        flat = band.ravel()
        b1 = np.take(flat, idx1)
        b1[out1] = 0.0
        b23 = np.take(flat, idx23)
        b23[out23] = 0.0
        return b1, b23


#: Chunk layouts (and their split penalty bands) kept between chunks: a batch fit repeats a
#: few (full chunks, the chunk a buffer compaction flushes early, the last one, split
#: blocks); ~0.4 MB each for 8 blocks of 2 s at 25 ms knots, so the cache stays ≤ 2 MB.
LAYOUT_CACHE_SIZE = 4
#: Distinct (intervals, order) of single blocks whose difference pattern is kept.
DIFFERENCE_CACHE_SIZE = 64


@functools.lru_cache(maxsize=LAYOUT_CACHE_SIZE)
def _layout(n_int: bytes) -> _Layout:
    """The `_Layout` of a chunk with these intervals per block ((B,) intp as bytes), cached:
    consecutive chunks of a stream mostly repeat one layout, and its index arrays (band
    positions, split gathers) are then built once."""
    return _Layout(np.frombuffer(n_int, dtype=np.intp).copy())


@functools.lru_cache(maxsize=DIFFERENCE_CACHE_SIZE)
def _difference_pattern(n_int: int, order: int, compiled: bool) -> tuple[np.ndarray, np.ndarray]:
    """`_difference_band` of one block at h = 1 split into the z₁ and (z₂, z₃) bands
    (read-only; integer entries, exact), cached on its intervals and order: the same
    blocks recur chunk after chunk (in chunks of varying composition), while their knot
    spacings differ in the last bits."""
    lay = _layout(np.array([n_int], dtype=np.intp).tobytes())
    bands = lay.split(_difference_band(lay, np.ones(1), np.array([order], dtype=np.intp), compiled))
    for band in bands:
        band.flags.writeable = False
    return bands


def _difference_split(
    lay: _Layout, n_int: np.ndarray, h: np.ndarray, order: np.ndarray, compiled: bool
) -> tuple[np.ndarray, np.ndarray]:
    """`_difference_band` of a chunk split into the z₁ and (z₂, z₃) bands: its blocks'
    cached patterns at h = 1 (`_difference_pattern`) side by side (blocks do not couple:
    a block's first columns have no entries in the rows before it), each block's columns
    scaled by its 1/h²ᵏ⁻¹."""
    parts = [
        _difference_pattern(int(k), int(o), compiled) for k, o in zip(n_int, order, strict=True)
    ]
    scale = (h ** (1.0 - 2.0 * order))[lay.coef_blk]
    pat_1 = np.concatenate([p[0] for p in parts], axis=1)
    pat_23 = np.concatenate([p[1] for p in parts], axis=1)
    return pat_1 * scale, pat_23 * np.repeat(scale, 2)


def _penalty_grams(
    layout: _Layout, h: np.ndarray, a: np.ndarray, lam: np.ndarray, jerk: np.ndarray
) -> list[tuple[np.ndarray, int, int]]:
    """λ ∫ |Dᵐ⁻² L_c z_c|² dt per interval: one 4×4 local matrix per block and component.

    `lam` (B,) and `jerk` (B,) bool choose each block's weight and penalty (m = 3 or 2).
    """
    bg, dg, ddg = _basis(_GL_X)
    items = []
    for comp in range(3):
        ac2 = (a * a if comp else np.zeros_like(a))[:, None, None]  # (B, 1, 1)
        hb = h[:, None, None]
        op_jerk = _D3[None, None, :] / hb**3 + ac2 * dg[None] / hb  # D(z'' + a² z)
        op_acc = ddg[None] / hb**2 + ac2 * bg[None]  # z'' + a² z
        op = np.where(jerk[:, None, None], op_jerk, op_acc)
        local = (lam * h)[:, None, None] * np.einsum("g,bgr,bgq->brq", _GL_W, op, op)
        items.append((local.reshape(-1, 16)[layout.int_blk], comp, comp))
    return items


def _difference_band(
    layout: _Layout, h: np.ndarray, order: np.ndarray, compiled: bool = True
) -> np.ndarray:
    """Σ |Δᵏc|² / h²ᵏ⁻¹ per component at λ = 1, as an upper band (BANDWIDTH + 1, n).

    `order` (B,) is each block's difference order k (`DIFFERENCE_ORDER`; 0: no entries).
    For k = 4: the third derivative of a cubic B-spline jumps at interior knot j by Δ⁴c/h³
    (c the coefficients of the 5 B-splines around the knot), so Σ_j (Δ⁴c_j)² / h⁷ is the
    discrete ∫|z⁗|² dt ≈ ∫|ω‴|² (the ``"snap"`` prior: α' Brownian); higher k are the same
    P-spline construction one derivative up each. `compiled`: the bincount's sums in
    `kernels.difference_band` (bit-identical).
    """
    size = (BANDWIDTH + 1) * layout.n
    out = np.zeros(size)
    for k in np.unique(order[order > 0]):
        k = int(k)
        d = np.array([(-1.0) ** i * math.comb(k, i) for i in range(k + 1)])
        r, q = np.divmod(np.arange((k + 1) ** 2), k + 1)
        keep = r <= q
        loc = np.outer(d, d).ravel()[keep]
        nk = np.where(order == k, np.maximum(layout.n_int + 3 - k, 0), 0)
        if compiled:  # the same sums in the same order, without the index arrays
            part = np.zeros(size)
            kernels.difference_band(
                part, layout.n, BANDWIDTH, layout.cstart, nk, h ** (1.0 - 2.0 * k), loc,
                r[keep], q[keep],
            )  # fmt: skip
            out += part
            continue
        kb = np.repeat(np.arange(layout.n_blocks), nk)
        base = (
            np.repeat(layout.cstart, nk) + np.arange(nk.sum()) - np.repeat(np.cumsum(nk) - nk, nk)
        )
        vals = (h[kb] ** (1.0 - 2.0 * k))[:, None] * loc
        idx, val = [], []
        for comp in range(3):
            row = 3 * (base[:, None] + r[keep]) + comp
            col = 3 * (base[:, None] + q[keep]) + comp
            idx.append(((BANDWIDTH + row - col) * layout.n + col).ravel())
            val.append(vals.ravel())
        out += np.bincount(np.concatenate(idx), np.concatenate(val), minlength=size)
    return out.reshape(BANDWIDTH + 1, layout.n)


@dataclass
class _GyroEntries:
    """The chunk's gyro entries (a sample in two overlapping blocks is two entries), (G, ·).

    times, weight : t_j and 1/σ_g²; omega : each entry's block geodesic rate |r|;
    basis, dbasis : B-spline weights b_r(u_j) and derivatives d_r(u_j)/h (G, 4); coef0 : first
    coefficient of the entry's interval; a : the block's normal-plane turn rate ω/2;
    target : measured rates in frame coordinates minus ω e₁ (G, 3); rhs_index : flat rhs
    positions of the (r, c) rows; cos_theta, sin_theta : R₁(θ_j) of the bias border.
    """

    times: np.ndarray
    weight: np.ndarray
    omega: np.ndarray
    basis: np.ndarray
    dbasis: np.ndarray
    coef0: np.ndarray
    a: np.ndarray
    target: np.ndarray
    rhs_index: np.ndarray | None  # None in the compiled path
    cos_theta: np.ndarray | None = None
    sin_theta: np.ndarray | None = None


@dataclass
class _System:
    """The λ-independent normal equations of a chunk: data bands of z₁ (BANDWIDTH_1 + 1, K)
    and of (z₂, z₃) (BANDWIDTH_23 + 1, 2K), the rhs (n,) and the bias rhs (B, 3) or None."""

    band_1: np.ndarray
    band_23: np.ndarray
    rhs: np.ndarray
    rhs_bias: np.ndarray | None


def _band_get(z: np.ndarray, p: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Entries Z[i, j] of a symmetric matrix in upper band storage (p + 1, n), |i − j| ≤ p."""
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    return z[p + lo - hi, hi]


def _knot_covariance(factors: dict, lay: _Layout, n_int: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Posterior covariance of (z, z′) at every knot of the chunk, (Σ_b (K_b + 1), 6, 6).

    The coefficients' covariance is A⁻¹ (the selected inverse of the final factors,
    `fusion.smoother._posterior`), plus, with the bias border, the Schur term
    (A⁻¹E) S⁻¹ (A⁻¹E)ᵀ of the bias's own uncertainty. z₁ and (z₂, z₃) are uncorrelated (the
    systems decouple). At knot m of a block, z = Σ_r b_r(u) c_{j+r} and z′ = Σ_r d_r(u) c_{j+r}/h
    with j = min(m, K − 1), u = m − j.
    """
    z1 = selected_inverse(factors["chol_1"])
    z23 = selected_inverse(factors["chol_23"])
    nk = n_int + 1
    kb = np.repeat(np.arange(n_int.size), nk)
    m = np.arange(nk.sum()) - np.repeat(np.cumsum(nk) - nk, nk)
    j = np.minimum(m, n_int[kb] - 1)
    u = (m - j).astype(float)
    b, d, _ = _basis(u)
    d = d / h[kb][:, None]
    g = lay.cstart[kb] + j  # first coefficient of the interval
    r = np.arange(4)
    ci, cj = (g[:, None] + r)[:, :, None], (g[:, None] + r)[:, None, :]  # (N, 4, 1), (N, 1, 4)
    c0 = _band_get(z1, BANDWIDTH_1, ci, cj)  # (N, 4, 4)
    rows = (2 * (g[:, None] + r)[:, :, None] + np.arange(2)).reshape(-1, 8)  # (N, 8): (r, c)
    c23 = _band_get(z23, BANDWIDTH_23, rows[:, :, None], rows[:, None, :])  # (N, 8, 8)
    schur = factors.get("schur")
    if schur is not None:
        blk = lay.coef_blk[g]
        e1 = factors["ainv_1"][g[:, None] + r]  # (N, 4)
        c0 = c0 + e1[:, :, None] * e1[:, None, :] / schur[blk, 0, 0][:, None, None]
        e23 = factors["ainv_23"][rows]  # (N, 8, 2)
        s_inv = np.linalg.inv(schur[blk][:, 1:, 1:])  # (N, 2, 2)
        c23 = c23 + e23 @ s_inv @ e23.transpose(0, 2, 1)
    t0 = np.stack([b, d], axis=1)  # (N, 2, 4): rows z, z′ of one component
    # Stacked matmuls, not 3-operand einsums (those run unoptimised: 5× slower here).
    y0 = t0 @ c0 @ t0.transpose(0, 2, 1)  # (N, 2, 2)
    # (z₂, z₃, z₂′, z₃′) from the 8 (r, c) coefficients.
    t23 = np.zeros((u.size, 4, 8))
    for c in range(2):
        t23[:, c, c::2] = b
        t23[:, 2 + c, c::2] = d
    y23 = t23 @ c23 @ t23.transpose(0, 2, 1)  # (N, 4, 4)
    out = np.zeros((u.size, 6, 6))
    i0, i23 = np.array([0, 3]), np.array([1, 2, 4, 5])
    out[:, i0[:, None], i0[None, :]] = y0
    out[:, i23[:, None], i23[None, :]] = y23
    return out


def _knot_sigma_chunk(
    coef: np.ndarray,
    lay: _Layout,
    start: np.ndarray,
    h: np.ndarray,
    knot_cov: np.ndarray,
    frames: np.ndarray,
    t_ref: np.ndarray,
    omega: np.ndarray,
) -> np.ndarray:
    """`BlockFit.set_knot_sigma` for every block of a chunk at once, (Σ_b (K_b + 1), 6).

    The Jacobian in each block's parallel frame (x' = Pᵀ x P) in closed form
    (`_frame_jacobian`), carried back: the attitude error log(x₀⁻¹ x) and the body rate are
    vectors that conjugation by P turns by P, so J = diag(P, P) J'. The per-block path
    (forward differences) is its oracle: they agree to the differences' truncation and
    rounding (O(SIGMA_JACOBIAN_STEP) + 1e-16 / SIGMA_JACOBIAN_STEP, ~1e-8 relative in σ).
    """
    nk = lay.n_int + 1
    kb = np.repeat(np.arange(nk.size), nk)
    m = np.arange(nk.sum()) - np.repeat(np.cumsum(nk) - nk, nk)
    j = np.minimum(m, lay.n_int[kb] - 1)
    b, d, _ = _basis((m - j).astype(float))
    z, z1 = _gather_z(coef, lay.cstart[kb] + j, b, d / h[kb][:, None])
    t = start[kb] + h[kb] * m  # the knots, as `BlockFit.set_knot_sigma`
    om = omega[kb]
    jac = _frame_jacobian(z, z1, om, 0.5 * om * (t - t_ref[kb]))
    pk = frames[kb]
    jac[:, :3] = pk @ jac[:, :3]
    jac[:, 3:] = pk @ jac[:, 3:]
    var = ((jac @ knot_cov) * jac).sum(axis=2)  # diag(J C Jᵀ)
    return np.sqrt(np.maximum(var, 0.0))


def _gyro_groups(
    buf: SampleBuffers, g0: np.ndarray, g1: np.ndarray, sigma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A chunk's gyro entries (block b: buffer samples g0[b] … g1[b] − 1) as the means of
    `gyro_groups` per block: times (G,), rates (G, 3), block ids (G,) and weights
    count/σ² (the mean of `count` white samples has σ²/count); every sample with 1/σ²
    where nothing is grouped. The blocks' knots are 50 ms apart: a 5 ms mean carries what
    its samples say about them (its low-pass, sinc(π f · 5 ms), is 0.99 at 10 Hz)."""
    groups = gyro_groups(buf.gyro_t, buf.gyro_w, g0, g1)
    if groups is None:
        gpos, gblk = _segments(g0, g1)
        return buf.gyro_t[gpos], buf.gyro_w[gpos], gblk, np.full(gpos.size, 1.0 / sigma**2)
    _, t_g, w_g, size, gblk = groups
    return t_g, w_g, gblk, size / sigma**2


def _block_frames(
    t_ref: np.ndarray, centre: np.ndarray, rate: np.ndarray, compiled: bool = True
) -> tuple[list[Geodesic], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per block (B,): its `Geodesic`, parallel frame P (B, 3, 3) and as a quaternion
    (B, 4), ω = |rate| (B,) and γ'(t_ref) = Pᵀ γ(t_ref) P (B, 4). Row by row: a subset of
    blocks gets the same numbers as in the whole set. `compiled`: in one kernel
    (`kernels.block_frames`, the same numbers: ``tests/test_block_solve_kernels.py``)."""
    if compiled:
        frames, p_quat, omega, c_conj = kernels.block_frames(centre, rate)
        return Geodesic._many(t_ref, centre, rate, frames, omega), frames, p_quat, omega, c_conj
    geos = Geodesic._many(t_ref, centre, rate)
    frames = np.stack([g.frame for g in geos])
    p_quat = Rotation.from_matrix(frames).as_quat()
    omega = np.linalg.norm(rate, axis=1)
    c_conj = qmul(qmul(qconj(p_quat), centre), p_quat)
    return geos, frames, p_quat, omega, c_conj


def _gather_z(coef: np.ndarray, cb: np.ndarray, *bases: np.ndarray) -> list[np.ndarray]:
    """Σ_r basis[:, r] coef[cb + r] for each basis (M, 4): list of (M, 3)."""
    c = np.take(coef, cb[:, None] + np.arange(4), axis=0)  # (M, 4, 3); 2× fancy indexing
    return [np.einsum("mr,mrc->mc", b, c) for b in bases]


def _grid_search(evaluate, n_grid: int, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-block minimum of a function on a grid of `n_grid` ≥ 3 points, by descent.

    `evaluate(k, skip)` returns the values (S, B) at grid indices k (S, B) (blocks with
    ``skip`` may return anything); only blocks `sel` (B,) are searched. First the grid's
    centre and its two neighbours (one call of three rows); then, while a block's smallest
    value is at the end of the points it has, the next point beyond that end (one call of
    one row per step, only for the blocks still descending). For values unimodal along the
    grid this finds the grid's minimum, and the values at its neighbours are then known (the
    parabola refinement needs them): 3 evaluations where the minimum is next to the centre,
    one more per grid step it lies beyond (the staged even-points search it replaces took
    6–7 of 9 everywhere).

    Returns the index of the minimum (B,) and the values (n_grid, B), inf where not
    evaluated.
    """
    nb = sel.size
    cols = np.arange(nb)
    nll = np.full((n_grid, nb), np.inf)
    centre = np.full(nb, n_grid // 2)
    k3 = centre[None, :] + np.arange(-1, 2)[:, None]  # (3, B)
    nll[k3, cols] = evaluate(k3, np.tile(~sel, (3, 1)))
    lo, hi = centre - 1, centre + 1  # the evaluated range of each block
    best_k = k3[np.argmin(nll[k3, cols], axis=0), cols]
    while True:
        down = sel & (best_k == lo) & (lo > 0)
        up = sel & (best_k == hi) & (hi < n_grid - 1)
        need = down | up
        if not need.any():
            break
        k = np.where(down, lo - 1, np.where(up, hi + 1, best_k))
        val = evaluate(k[None], ~need[None])[0]
        nll[k[need], cols[need]] = val[need]
        lo = np.where(down, lo - 1, lo)
        hi = np.where(up, hi + 1, hi)
        best_k = np.where(need & (val < nll[best_k, cols]), k, best_k)
    return best_k, nll


def fit_blocks(
    buf: SampleBuffers, specs: list[BlockSpec], cfg: SolverSettings, compiled: bool = True
) -> list[BlockFit]:
    """Solve a chunk of blocks at once (see the module docstring for the problem).

    Parameters
    ----------
    buf : SampleBuffers
        Samples; block b uses orientation [i0, i1) (≥ 2 distinct times) and gyro [g0, g1).
    specs : list of BlockSpec
        Blocks in any order; each is divided into ceil((end − start)/knot_spacing) equal
        knot intervals starting at its `start`.
    cfg : SolverSettings
    compiled : bool
        Run the per-sample passes in the compiled kernels of `_block_kernels` (default);
        False runs the numpy implementation, their test oracle (equal to ~1e-15 relative).

    Returns
    -------
    list of BlockFit, in the order of `specs`.
    """
    nb = len(specs)
    start = np.array([s.start for s in specs])
    end = np.array([s.end for s in specs])
    n_int = np.maximum(np.ceil((end - start) / cfg.knot_spacing - 1e-9).astype(np.intp), 1)
    h = (end - start) / n_int
    t_ref = 0.5 * (start + end)
    lay = _layout(n_int.tobytes())

    # Orientation entries (a sample in two overlapping blocks is two entries).
    pos, blk = _segments(np.array([s.i0 for s in specs]), np.array([s.i1 for s in specs]))
    t = buf.t[pos]
    quat = buf.quat[pos]
    sigma = buf.sigma[pos]
    w0 = 1.0 / sigma**2
    n_o = np.bincount(blk, minlength=nb)

    # Geodesics; samples beyond OUTLIER_GATE of the first fit are excluded and the fit redone
    # (only in blocks that keep some live weight).
    centre, rate = _fit_geodesics(t, quat, w0, blk, t_ref, compiled)

    def distances(centre: np.ndarray, rate: np.ndarray, e: np.ndarray | None = None):
        """Angles (rad) of samples `e` (default all) to their block's geodesic (numpy path;
        the compiled one measures tan(d/2) in `kernels.chart_and_distance`)."""
        e = slice(None) if e is None else e
        b = blk[e]
        g = qmul(centre[b], qexp((t[e] - t_ref[b])[:, None] * rate[b]))
        return qangle(qmul(qconj(g), quat[e]))

    if compiled:
        # The chart coordinates of every sample, and from the same relative quaternion the
        # tangent of half its distance to the geodesic (`kernels.chart_and_distance`).
        geos, frames, p_quat, omega, c_conj = _block_frames(t_ref, centre, rate)
        f, tan_half = np.empty((t.size, 3)), np.empty(t.size)
        kernels.chart_and_distance(
            t, quat, blk, t_ref, omega, p_quat, c_conj, np.arange(t.size), f, tan_half
        )
        gated = tan_half > TAN_HALF_GATE
    else:
        dist = distances(centre, rate)
        gated = dist > OUTLIER_GATE
    if gated.any():
        keeps_live = _segsum((~gated).astype(float), blk, nb) > 0
        gated &= keeps_live[blk]
        redo = _segsum(gated.astype(float), blk, nb) > 0
        if redo.any():
            # Refit only the blocks with gated samples (each block's fit is its own).
            e = np.flatnonzero(redo[blk])
            sub_blk = (np.cumsum(redo) - 1)[blk[e]]
            w_e = np.where(gated[e], 0.0, w0[e])
            c2, r2 = _fit_geodesics(
                t[e], quat[e], w_e, sub_blk, t_ref[redo], compiled, centre[redo]
            )
            centre[redo], rate[redo] = c2, r2
            if compiled:
                g2, frames[redo], p_quat[redo], omega[redo], c_conj[redo] = _block_frames(
                    t_ref[redo], c2, r2
                )
                for b, g in zip(np.flatnonzero(redo), g2, strict=True):
                    geos[b] = g
                kernels.chart_and_distance(
                    t, quat, blk, t_ref, omega, p_quat, c_conj, e, f, tan_half
                )
                gated = (tan_half > TAN_HALF_GATE) & keeps_live[blk]
            else:
                dist[e] = distances(centre, rate, e)
                gated = (dist > OUTLIER_GATE) & keeps_live[blk]
    w_base = np.where(gated, 0.0, w0)
    if not compiled:
        geos, frames, p_quat, omega, c_conj = _block_frames(t_ref, centre, rate, False)
    a = 0.5 * omega  # normal-plane turn rate of the parallel frame (Lemma 6.1)

    def entry_geodesic(tt: np.ndarray, bb: np.ndarray) -> _EntryGeodesic:
        half = 0.5 * (tt - t_ref[bb]) * omega[bb]
        turn = np.column_stack([np.sin(half), np.zeros((tt.size, 2)), np.cos(half)])
        return _EntryGeodesic(t_ref[bb], omega[bb], qmul(c_conj[bb], turn))

    def data_in_frame(sel: np.ndarray | slice) -> np.ndarray:
        """Samples `sel` in their block frame, Pᵀ x P."""
        pq = p_quat[blk[sel]]
        return qmul(qmul(qconj(pq), quat[sel]), pq)

    if compiled:
        f[gated] = 0.0  # gated samples: chart value unused (weight 0)
    else:
        geo_o = entry_geodesic(t, blk)
        rel = qmul(qconj(geo_o.quat(t)), data_in_frame(slice(None)))
        rel[gated] = (0.0, 0.0, 0.0, 1.0)  # gated samples: chart value unused (weight 0)
        rel *= np.where(rel[:, 3:] < 0, -1.0, 1.0)
        f = frame_coordinates(geo_o, t, 2.0 * rel[:, :3] / rel[:, 3:])
    xo = (t - start[blk]) / h[blk]
    j_o = np.clip(np.floor(xo).astype(np.intp), 0, n_int[blk] - 1)
    u_o = xo - j_o
    b_o = _basis(u_o, compiled)[0]
    gi_o = lay.istart[blk] + j_o
    cb_o = lay.cstart[blk] + j_o
    if not compiled:
        rhs_idx_o = (3 * (cb_o[:, None] + np.arange(4))[:, :, None] + np.arange(3)).ravel()

    # Gyro entries.
    g0 = np.array([s.g0 for s in specs], dtype=np.intp)
    g1 = np.array([s.g1 for s in specs], dtype=np.intp)
    n_g = np.maximum(g1 - g0, 0)  # gyro samples per block
    n_gyro = int(n_g.sum())
    gblk = np.empty(0, dtype=np.intp)  # each gyro entry's block (a group's where grouped)
    if cfg.penalty == "auto":
        kind = np.where(n_g > 0, AUTO_GYRO_PENALTY, "acceleration")
    else:
        kind = np.full(nb, cfg.penalty)
    jerk = kind == "jerk"
    order = np.array([DIFFERENCE_ORDER.get(k, 0) for k in kind], dtype=np.intp)
    diff = order > 0
    lam = np.array([cfg.lam[k] for k in kind], dtype=float)
    # Penalty band at λ = 1 (scaled per block by its λ in `solve`); the integral penalties'
    # grams only where a block uses one (with a gyro every block has a difference penalty).
    pen_split = None
    if diff.all():  # the layout's pattern is cached across chunks, scaled per block
        pen_split = _difference_split(lay, n_int, h, order, compiled)
    else:
        pen_band = lay.add(_penalty_grams(lay, h, a, (~diff).astype(float), jerk))
        if diff.any():
            pen_band += _difference_band(lay, h, order, compiled)
    # Rank of each block's penalty (for the marginal likelihood): the null space of
    # Dᵐ⁻² L per component is {1, t, t²} (jerk) or {1, t} (acceleration) for the along-track
    # component and nearly so across it (a = ω/2 is small), so 3 or 2 per component; Δᵏ
    # annihilates coefficient sequences of degree < k, k per component.
    pen_rank = 3.0 * np.maximum(n_int + 3 - np.where(diff, order, np.where(jerk, 3, 2)), 0)
    items = []
    with_bias = cfg.estimate_bias and n_gyro > 0
    gyro = None
    border = d_bias = None
    if n_gyro:
        # Gyros faster than 1 / `GYRO_GROUP_SPACING` enter as means of consecutive samples
        # (`_gyro_groups`; weight count / σ²): the blocks' knots are 20× coarser.
        tg, w_meas_body, gblk, wg = _gyro_groups(buf, g0, g1, cfg.gyro_sigma)
        xg = (tg - start[gblk]) / h[gblk]
        j_g = np.clip(np.floor(xg).astype(np.intp), 0, n_int[gblk] - 1)
        u_g = xg - j_g
        b_g, d_g, _ = _basis(u_g, compiled)
        d_g = d_g / h[gblk][:, None]
        gi_g = lay.istart[gblk] + j_g
        cb_g = lay.cstart[gblk] + j_g
        ag = a[gblk]
        if compiled:
            g_meas, cs, sn = kernels.gyro_targets(tg, w_meas_body, gblk, t_ref, omega, p_quat)
        else:
            w_meas = qapply_inv(p_quat[gblk], w_meas_body)  # Pᵀ ω_meas
            g_meas = frame_coordinates(entry_geodesic(tg, gblk), tg, w_meas)
            g_meas[:, 0] -= omega[gblk]
        hi_ = h[lay.int_blk][:, None]  # d_g carries 1/h; the polynomial grams do not
        gdd, gbb, gbd = _interval_grams(
            gi_g, lay.n_int_total, u_g, wg,
            [(_D_POLY, _D_POLY), (_B_POLY, _B_POLY), (_B_POLY, _D_POLY)], compiled,
        )  # fmt: skip
        gdd = gdd / hi_**2
        gbd = gbd / hi_
        gbd = gbd.reshape(-1, 4, 4)
        ai = a[lay.int_blk][:, None]
        # comp 2 row r, comp 3 col q: a (b_r d_q − d_r b_q); and its transpose (3 row, 2 col).
        cross_g = (gbd - gbd.transpose(0, 2, 1)).reshape(-1, 16) * ai
        diag = gdd + ai * ai * gbb
        cross_t = cross_g.reshape(-1, 4, 4).transpose(0, 2, 1).reshape(-1, 16)
        items += [(gdd, 0, 0), (diag, 1, 1), (diag, 2, 2), (cross_g, 1, 2), (cross_t, 2, 1)]
        rhs_idx_g = None
        if not compiled:
            rhs_idx_g = (3 * (cb_g[:, None] + np.arange(4))[:, :, None] + np.arange(3)).ravel()
        gyro = _GyroEntries(tg, wg, omega[gblk], b_g, d_g, cb_g, ag, g_meas, rhs_idx_g)
        if with_bias:
            # ∂r/∂b = M_j = R₁(θ_j)ᵀ; border row (r, c) = Σ_j w_j (∂r_j/∂coef_{r,c})ᵀ M_j.
            if not compiled:
                theta = ag * (tg - t_ref[gblk])
                cs, sn = np.cos(theta), np.sin(theta)
            # M = [[1, 0, 0], [0, c, −s], [0, s, c]]: of the 3×3 (comp, k) entries per basis
            # function only five are non-zero, two of them twice (up to sign).
            if compiled:  # the same products and sums in the same order (bit-identical)
                border = kernels.bias_border(d_g, b_g, ag, wg, cs, sn, cb_g, lay.n)
            else:
                wc, wsn = wg * cs, wg * sn
                dd = d_g
                ab_ = ag[:, None] * b_g
                pp = dd * wc[:, None] + ab_ * wsn[:, None]
                qq = ab_ * wc[:, None] - dd * wsn[:, None]
                rows = 3 * (cb_g[:, None] + np.arange(4))  # (G, 4): row of component 0
                parts = ((0, 0, dd * wg[:, None]), (1, 1, pp), (1, 2, qq), (2, 1, -qq), (2, 2, pp))
                bidx = np.concatenate([((rows + c) * 3 + k).ravel() for c, k, _ in parts])
                bval = np.concatenate([v.ravel() for _, _, v in parts])
                border = np.bincount(bidx, bval, minlength=3 * lay.n).reshape(lay.n, 3)
            d_bias = np.eye(3) * (_segsum(wg, gblk, nb) + 1.0 / BIAS_PRIOR_SIGMA**2)[:, None, None]
            gyro.cos_theta, gyro.sin_theta = cs, sn
    if compiled:  # straight into the split bands (the orientation terms come per iteration)
        base_1 = np.zeros((BANDWIDTH_1 + 1, lay.n_coef_total))
        base_23 = np.zeros((BANDWIDTH_23 + 1, 2 * lay.n_coef_total))
        if items:
            kernels.interval_bands(
                base_1, base_23, BANDWIDTH_1, BANDWIDTH_23, lay.int_base,
                np.stack([g for g, _, _ in items]), np.array([c[1:] for c in items]),
            )  # fmt: skip
    else:
        base = lay.add(items) if items else np.zeros(((BANDWIDTH + 1), lay.n))
    # The two decoupled systems (`_Layout.split_index`): z₁ rows 3k, (z₂, z₃) rows 3k + 1, 2.
    rows_1, rows_23 = 3 * np.arange(lay.n_coef_total), lay.rows_23
    blk_1, blk_23 = lay.coef_blk, np.repeat(lay.coef_blk, 2)
    pen_1, pen_23 = lay.split(pen_band) if pen_split is None else pen_split
    n_rows = np.maximum(3 * np.bincount(lay.coef_blk, minlength=nb), 1)  # per block, all comps
    if border is not None:
        border_1, border_23 = border[rows_1, 0], border[rows_23, 1:]

    # Per-entry products that do not change between IRLS iterations.
    if compiled:
        conv_bb = _product_poly(_B_POLY.tobytes(), _B_POLY.tobytes(), 4, 4)
    else:
        bf_o = (b_o[:, :, None] * f[:, None, :]).reshape(-1, 12)  # b_r(u_i) f_i,c
    if gyro is not None:
        wd_g = wg[:, None] * d_g
        wab_g = (wg * ag)[:, None] * b_g
        if border is not None or compiled:
            cs_g, sn_g = cs, sn

    def gyro_rhs(g: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Gyro terms of the rhs (n,) and bias rhs (B, 3) for targets g (G, 3) (linear in g).

        Row (r, c): w (d_r g_c + a b_r τ_c) with τ = (0, g₃, −g₂); bias row: w Mᵀ g,
        M = R₁(θ)ᵀ. The measured part is computed once, the correction part per iteration.
        """
        if compiled:
            rhs, rhs_b = kernels.gyro_rhs(
                g, wd_g, wab_g, cb_g, wg, cs_g, sn_g, gblk, lay.n, nb, border is not None
            )
            return rhs, (rhs_b if border is not None else None)
        vals = wd_g[:, :, None] * g[:, None, :]
        vals[:, :, 1] += wab_g * g[:, None, 2]
        vals[:, :, 2] -= wab_g * g[:, None, 1]
        rhs = np.bincount(rhs_idx_g, vals.ravel(), minlength=lay.n)
        if border is None:
            return rhs, None
        mg = np.column_stack(
            [g[:, 0], cs_g * g[:, 1] + sn_g * g[:, 2], cs_g * g[:, 2] - sn_g * g[:, 1]]
        )
        return rhs, _segsum(wg[:, None] * mg, gblk, nb)

    if gyro is not None:
        rhs_meas, rhs_bias_meas = gyro_rhs(g_meas)

    def assemble(w: np.ndarray, correction: np.ndarray | None) -> tuple:
        """The λ-independent parts: data bands of z₁ (BANDWIDTH_1 + 1, K) and (z₂, z₃)
        (BANDWIDTH_23 + 1, 2K), rhs (n,), bias rhs (B, 3) or None.

        `correction` (G, 3) is subtracted from the gyro targets (None: no correction yet).
        """
        if compiled:
            band_1, band_23, rhs = base_1.copy(), base_23.copy(), np.zeros(lay.n)
            kernels.orientation_bands(
                band_1, band_23, rhs, BANDWIDTH_1, BANDWIDTH_23, cb_o, gi_o, lay.int_base, u_o,
                b_o, w, f, conv_bb,
            )  # fmt: skip
        else:
            goo = _interval_gram(gi_o, lay.n_int_total, u_o, w, _B_POLY, _B_POLY)
            ab = base + lay.add([(goo, 0, 0), (goo, 1, 1), (goo, 2, 2)])
            band_1, band_23 = lay.split(ab)
            rhs = np.bincount(rhs_idx_o, (w[:, None] * bf_o).ravel(), minlength=lay.n)
        rhs_bias = None
        if gyro is not None:
            rhs += rhs_meas
            rhs_bias = rhs_bias_meas
            if correction is not None:
                rhs_c, rhs_bias_c = gyro_rhs(correction)
                rhs -= rhs_c
                if rhs_bias_c is not None:
                    rhs_bias = rhs_bias - rhs_bias_c
        return _System(band_1, band_23, rhs, rhs_bias)

    factors: dict = {}  # the last solve's factors (S = 1), for the posterior covariance

    def solve(
        system: _System, lam: np.ndarray, skip: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coefficients (S, K, 3), biases (S, B, 3) and −2 log marginal likelihoods (S, B)
        up to a λ-independent constant, at per-block weights `lam` (S, B): S trial λ at once.

        With Gaussian noise of the stated σ and the penalty as a (partially improper)
        Gaussian prior of precision λ·Ω on the coefficients c (and the bias prior), the
        evidence of the data y is, with A = HᵀWH + λΩ and b = HᵀWy::

            −2 log p(y | λ) = yᵀWy − bᵀA⁻¹b + log|A| − rank(Ω)·log λ + const

        log|A| = 2 Σ log diag(chol A) (+ log|Schur| of the bias border) per block.

        A is block diagonal in (z₁ | z₂, z₃) (`_Layout.split_index`): each part is factored
        on its own and the log-determinants add. The bias border is block diagonal too (z₁
        rows touch only bias component 0, z₂/z₃ rows only components 1, 2), so the Schur
        complement is diag(s₀, S₁₂) and no cross term between the systems arises.

        The S systems are independent copies of the chunk with other λ, so they are stacked
        along the diagonal and factored in one call per part, as the blocks of a chunk are
        (the λ search costs one call instead of S; each copy's arithmetic is its own).
        `compiled`: the copies are factored one after the other in `kernels.factor_solve`
        (same matrices; the factors equal LAPACK's to rounding); blocks with ``skip[s, b]``
        (S, B) are not factored there, their results are garbage (the LAPACK path ignores
        `skip` and solves them).
        """
        ab_1, ab_23, rhs, rhs_bias = system.band_1, system.band_23, system.rhs, system.rhs_bias
        n_s = lam.shape[0]
        nbs = n_s * nb
        lam_f = lam.ravel()  # (S·B,): copy s, block b at s·B + b
        shift = nb * np.arange(n_s)[:, None]
        sb_1 = (blk_1 + shift).ravel()  # stacked block ids of the rows
        sb_23 = (blk_23 + shift).ravel()
        r_1, r_23 = _copies(rhs[rows_1], n_s), _copies(rhs[rows_23], n_s)
        x = np.empty((n_s, lay.n_coef_total, 3))
        penalty_term = _copies(pen_rank, n_s) * np.log(lam_f)
        if compiled:
            # One copy at a time in `kernels.factor_solve` (no stacked bands; blocks in
            # `skip` are not factored). The ridge from the diagonals alone.
            skip = np.zeros(lam.shape, dtype=bool) if skip is None else skip
            d_1 = ab_1[BANDWIDTH_1] + pen_1[BANDWIDTH_1] * lam[:, blk_1]  # (S, K)
            d_23 = ab_23[BANDWIDTH_23] + pen_23[BANDWIDTH_23] * lam[:, blk_23]
            mean_diag = (
                _segsum(d_1.ravel(), sb_1, nbs) + _segsum(d_23.ravel(), sb_23, nbs)
            ) / _copies(n_rows, n_s)
            ridge = (RIDGE_RELATIVE * mean_diag).reshape(n_s, nb)
            e_1 = rhs[rows_1, None] if border is None else np.column_stack([rhs[rows_1], border_1])
            e_23 = (
                rhs[rows_23, None] if border is None else np.column_stack([rhs[rows_23], border_23])
            )
            st_1, ld_1, s_1, chol_1 = kernels.factor_solve(
                ab_1, pen_1, lam, ridge, blk_1, e_1, skip
            )
            st_23, ld_23, s_23, chol_23 = kernels.factor_solve(
                ab_23, pen_23, lam, ridge, blk_23, e_23, skip
            )
            if st_1 >= 0 or st_23 >= 0:
                raise np.linalg.LinAlgError("block system not positive definite")
            logdet = (ld_1 + ld_23).ravel()
            s_1 = s_1.reshape(n_s * lay.n_coef_total, -1)
            s_23 = s_23.reshape(2 * n_s * lay.n_coef_total, -1)
        else:
            m_1 = _copies(ab_1, n_s, 1) + _copies(pen_1, n_s, 1) * lam_f[sb_1]
            m_23 = _copies(ab_23, n_s, 1) + _copies(pen_23, n_s, 1) * lam_f[sb_23]
            d_1, d_23 = m_1[BANDWIDTH_1], m_23[BANDWIDTH_23]
            mean_diag = (_segsum(d_1, sb_1, nbs) + _segsum(d_23, sb_23, nbs)) / _copies(n_rows, n_s)
            m_1[BANDWIDTH_1] = d_1 + RIDGE_RELATIVE * mean_diag[sb_1]
            m_23[BANDWIDTH_23] = d_23 + RIDGE_RELATIVE * mean_diag[sb_23]
            chol_1 = cholesky_banded(m_1, lower=False, check_finite=False)
            chol_23 = cholesky_banded(m_23, lower=False, check_finite=False)
            logdet = 2.0 * (
                _segsum(np.log(chol_1[BANDWIDTH_1]), sb_1, nbs)
                + _segsum(np.log(chol_23[BANDWIDTH_23]), sb_23, nbs)
            )
        if border is None:
            if compiled:
                x_1, x_23 = s_1[:, 0], s_23[:, 0]
            else:
                x_1 = cho_solve_banded((chol_1, False), r_1, check_finite=False)
                x_23 = cho_solve_banded((chol_23, False), r_23, check_finite=False)
            fit = _segsum(r_1 * x_1, sb_1, nbs) + _segsum(r_23 * x_23, sb_23, nbs)
            nll = logdet - fit - penalty_term
            x[:, :, 0], x[:, :, 1:] = x_1.reshape(n_s, -1), x_23.reshape(n_s, -1, 2)
            if n_s == 1:
                factors.update(chol_1=chol_1, chol_23=chol_23, schur=None)
            return x, np.zeros((n_s, nb, 3)), nll.reshape(n_s, nb)
        # The border's other entries are 0 (z₁ rows × bias 1, 2 and z₂, z₃ rows × bias 0).
        e_1, e_23 = _copies(border_1, n_s), _copies(border_23, n_s)
        if not compiled:
            s_1 = cho_solve_banded((chol_1, False), np.column_stack([r_1, e_1]), check_finite=False)
            s_23 = cho_solve_banded(
                (chol_23, False), np.column_stack([r_23, e_23]), check_finite=False
            )
        x0_1, ainv_1 = s_1[:, 0], s_1[:, 1]
        x0_23, ainv_23 = s_23[:, 0], s_23[:, 1:]
        schur = _copies(d_bias, n_s).copy()  # updated in place
        schur[:, 0, 0] -= _segsum(e_1 * ainv_1, sb_1, nbs)
        schur[:, 1:, 1:] -= _segsum(e_23[:, :, None] * ainv_23[:, None, :], sb_23, nbs)
        rb_s = _copies(rhs_bias, n_s)
        rb = rb_s.copy()
        rb[:, 0] -= _segsum(e_1 * x0_1, sb_1, nbs)
        rb[:, 1:] -= _segsum(e_23 * x0_23[:, None], sb_23, nbs)
        bias = np.linalg.solve(schur, rb[:, :, None])[:, :, 0]
        x_1 = x0_1 - ainv_1 * bias[sb_1, 0]
        x_23 = x0_23 - np.einsum("nk,nk->n", ainv_23, bias[sb_23, 1:])
        logdet += np.linalg.slogdet(schur)[1]
        fit = (
            _segsum(r_1 * x_1, sb_1, nbs)
            + _segsum(r_23 * x_23, sb_23, nbs)
            + np.einsum("bk,bk->b", rb_s, bias)
        )
        nll = logdet - fit - penalty_term
        x[:, :, 0], x[:, :, 1:] = x_1.reshape(n_s, -1), x_23.reshape(n_s, -1, 2)
        if n_s == 1:
            factors.update(
                chol_1=chol_1, chol_23=chol_23, schur=schur, ainv_1=ainv_1, ainv_23=ainv_23
            )
        return x, bias.reshape(n_s, nb, 3), nll.reshape(n_s, nb)

    lam_prior = lam.copy()  # grid centre: the settings' λ

    def select(system: _System, lam: np.ndarray, sel: np.ndarray) -> np.ndarray:
        """λ of blocks `sel` (bool, B): the evidence maximiser on a log grid around the
        settings' λ (`_grid_search`: 3 of its 9 solves near the centre, one more per step
        beyond), refined by a parabola through the
        best grid point and its neighbours, times `LAMBDA_DERIVATIVE_FACTOR`; other blocks
        keep `lam`."""
        steps = np.arange(-LAMBDA_GRID_HALF, LAMBDA_GRID_HALF + 1) * LAMBDA_GRID_STEP
        grid = lam_prior * 10.0 ** steps[:, None]  # (G, B)
        cols = np.arange(nb)

        def evaluate(k: np.ndarray, skip: np.ndarray) -> np.ndarray:
            return solve(system, grid[k, cols], skip)[2]

        best_k, nll = _grid_search(evaluate, steps.size, sel)
        k = np.clip(best_k, 1, steps.size - 2)
        f0, f1, f2 = nll[k - 1, cols], nll[k, cols], nll[k + 1, cols]
        curv = f0 - 2 * f1 + f2
        with np.errstate(invalid="ignore"):  # blocks outside `sel` (inf) are not used
            shift = np.where(curv > 0, 0.5 * (f0 - f2) / np.where(curv > 0, curv, 1.0), 0.0)
        best = steps[k] + np.clip(shift, -1.0, 1.0) * LAMBDA_GRID_STEP
        return np.where(sel, lam_prior * 10.0**best * LAMBDA_DERIVATIVE_FACTOR, lam)

    def chart_residual(coef: np.ndarray, sel: np.ndarray) -> np.ndarray:
        """|z(t_i) − f_i|/σ_i: the Cayley-chart residual, for IRLS weights (it equals the
        manifold residual to O(|V|²) relative, 0.2 % at |V| = 0.1 rad)."""
        if compiled:
            return kernels.chart_residual(coef, sel, cb_o, b_o, f, sigma)
        z = _gather_z(coef, cb_o[sel], b_o[sel])[0]
        return np.linalg.norm(z - f[sel], axis=1) / sigma[sel]

    def orientation_residual(coef: np.ndarray) -> np.ndarray:
        """d(x(t_i), sample_i)/σ_i on the manifold.

        x = γ'·cay(R₁z) and the sample is γ'·cay(R₁f), so conjugating by γ'R₁ (which keeps
        angles) leaves cay(z)⁻¹·cay(f) ∝ ((f − z)/2 − z × f/4, 1 + z·f/4): no quaternions
        of γ, and no cancellation in f − z. Gated samples (f unset) take the general path.
        Every sample (N,).
        """
        if compiled:
            out = kernels.orientation_residual(coef, cb_o, b_o, f, sigma)
        else:
            z = _gather_z(coef, cb_o, b_o)[0]
            vec = 0.5 * (f - z) - 0.25 * cross(z, f)
            scalar = 1.0 + 0.25 * np.einsum("ij,ij->i", z, f)
            out = 2.0 * np.arctan2(np.linalg.norm(vec, axis=1), np.abs(scalar)) / sigma
        far = np.flatnonzero(gated)
        if far.size and compiled:
            kernels.gated_residual(
                coef, far, cb_o, b_o, t, quat, blk, t_ref, omega, p_quat, c_conj, sigma, out
            )
        elif far.size:
            zf = _gather_z(coef, cb_o[far], b_o[far])
            q = curve_from_offset(entry_geodesic(t[far], blk[far]), t[far], zf)[0]
            out[far] = qangle(qmul(qconj(q), data_in_frame(far))) / sigma[far]
        return out

    def gyro_correction(coef: np.ndarray, sel: np.ndarray) -> np.ndarray | None:
        """(ω_exact − ω_lin) of the current estimate at gyro entries `sel`, frame coordinates
        (G_sel, 3); the compiled path writes them into `correction` and returns None.

        Closed form of `curve_from_offset`'s body rate minus the linear model, in γ's
        rotating frame (conjugating by R₁(θ), which fixes e₁, turns V into z and R₁ᵀV' into
        w₁ = z' − a e₁ × z). With Q = cay(z), n = 1 + |z|²/4 and the linear rate
        z' + a e₁ × z = w₁ + ω e₁ × z (ω = 2a)::

            Qᵀ ω e₁ − ω e₁ − ω e₁ × z = −ω/n · (¼ |z|² e₁ × z + ½ z × (e₁ × z))
            (w₁ − ½ z × w₁)/n − w₁ = −(½ z × w₁ + ¼ |z|² w₁)/n

        Both are O(|z|²): no trigonometry, and no cancellation against ω e₁ (the results
        agree with the general formula to 1e-17 rad/s).
        """
        b_g, d_g, cb_g, ag = gyro.basis, gyro.dbasis, gyro.coef0, gyro.a
        if compiled:  # in place: no (G, 3) gather and scatter back
            kernels.gyro_correction(coef, sel, cb_g, b_g, d_g, ag, gyro.omega, correction)
            return None
        z, z1 = _gather_z(coef, cb_g[sel], b_g[sel], d_g[sel])
        p, q, r = z[:, 0], z[:, 1], z[:, 2]
        a_s = ag[sel]
        w1 = z1.copy()
        w1[:, 1] += a_s * r
        w1[:, 2] -= a_s * q
        zz = p * p + q * q + r * r
        inv_n = 1.0 / (1.0 + 0.25 * zz)
        om = gyro.omega[sel] * inv_n
        zw = cross(z, w1)
        out = -(0.5 * zw + (0.25 * zz)[:, None] * w1) * inv_n[:, None]
        out[:, 0] -= 0.5 * om * (q * q + r * r)
        out[:, 1] += om * (0.5 * p * q + 0.25 * zz * r)
        out[:, 2] += om * (0.5 * p * r - 0.25 * zz * q)
        return out

    irls = np.ones(t.size)
    coef = np.zeros((lay.n_coef_total, 3))
    bias = np.zeros((nb, 3))
    correction = np.zeros((gblk.size, 3))
    iterations = np.zeros(nb, dtype=np.intp)
    active = np.ones(nb, dtype=bool)
    for it in range(1, IRLS_MAX_ITER + 1):
        system = assemble(w_base * irls, correction if it > 1 else None)
        if cfg.select_lambda and it <= LAMBDA_SELECT_ITERATIONS:
            lam = select(system, lam, active)
        new_coef, new_bias, _ = (v[0] for v in solve(system, lam[None]))
        step = np.abs(new_coef - coef).max(axis=1)
        step = np.maximum.reduceat(step, lay.cstart) if it > 1 else np.full(nb, np.inf)
        take = active[lay.coef_blk]
        coef[take] = new_coef[take]
        bias[active] = new_bias[active]
        iterations[active] = it
        active &= step >= IRLS_TOLERANCE
        if cfg.robust is None:
            active &= n_g > 0  # linear problem: one solve is exact
        if it == IRLS_MAX_ITER or not active.any():
            break
        if cfg.robust is not None:
            sel = np.flatnonzero(active[blk])
            irls[sel] = _robust_weight(chart_residual(coef, sel), cfg.robust, cfg.robust_scale)
        if gyro is not None:
            sel = np.flatnonzero(active[gblk])
            out = gyro_correction(coef, sel)
            if out is not None:
                correction[sel] = out

    if (iterations < iterations.max()).any():
        # Blocks that froze early were last solved with the system they still have; the
        # factors of the last solve are the other blocks'. One more solve gives every block
        # its own (same coefficients; only the factors are kept).
        solve(system, lam[None])
    if compiled:  # the covariance and its Jacobian per knot in one kernel
        schur = factors.get("schur")
        with_schur = schur is not None
        knot_sigma = kernels.knot_sigma(
            selected_inverse(factors["chol_1"]), selected_inverse(factors["chol_23"]),
            n_int, lay.cstart, h, start, t_ref, omega, frames, coef, with_schur,
            schur if with_schur else np.zeros((nb, 3, 3)),
            factors["ainv_1"] if with_schur else np.zeros(1),
            factors["ainv_23"] if with_schur else np.zeros((1, 2)),
        )  # fmt: skip
    else:
        knot_cov = _knot_covariance(factors, lay, n_int, h)
    resid = orientation_residual(coef)
    outlier = gated | (resid > OUTLIER_FLAG_SIGMA)
    # µ over the samples kept as data: a flagged outlier says nothing about the geodesic.
    mu = np.full(nb, -np.inf)
    np.maximum.at(mu, blk[~outlier], (tan_half if compiled else dist)[~outlier])
    if compiled:  # tan(d/2) → d (monotone: the maximum carries over)
        mu = np.where(mu == -np.inf, -np.inf, 2.0 * np.arctan(mu))
    mu[~np.isfinite(mu)] = np.nan
    bias_body = np.einsum("bij,bj->bi", frames, bias)  # P b'
    o_off = np.cumsum(n_o) - n_o
    fits = []
    for b, s in enumerate(specs):
        sl = slice(o_off[b], o_off[b] + n_o[b])
        c0 = lay.cstart[b]
        fits.append(
            BlockFit(
                s.start,
                s.end,
                s.start,
                float(h[b]),
                coef[c0 : c0 + n_int[b] + 3].copy(),
                geos[b],
                float(lam[b]),
                bias_body[b] if with_bias and n_g[b] else np.zeros(3),
                bool(with_bias and n_g[b]),
                float(mu[b]),
                int(n_o[b]),
                int(n_g[b]),
                int(iterations[b]),
                np.empty((0, 6)),  # set below
                outlier[sl],
                gated[sl],
                buf.index[pos[sl]],
                buf.source[pos[sl]],
                t[sl],
                penalty=str(kind[b]),
            )
        )
    # A block that flags a large part of its own samples failed (its chart does not fit the
    # motion): its σ is at least the RMS angle of its residuals (a per-sample quality flag).
    n_flag = np.bincount(blk, outlier, minlength=nb)
    angle2 = np.bincount(blk, (resid * sigma) ** 2, minlength=nb)
    for b, fit in enumerate(fits):
        k0 = lay.cstart[b] - 2 * b  # the chunk's knot arrays hold K_b + 1 entries per block
        if compiled:
            fit.knot_sigma = knot_sigma[k0 : k0 + n_int[b] + 1]
        else:
            fit.set_knot_sigma(knot_cov[k0 : k0 + n_int[b] + 1])
        if n_o[b] and n_flag[b] > FAILED_BLOCK_FRACTION * n_o[b]:
            floor = np.sqrt(angle2[b] / n_o[b] / 3.0)  # per axis
            fit.knot_sigma[:, :3] = np.maximum(fit.knot_sigma[:, :3], floor)
    return fits


def _robust_weight(r: np.ndarray, kind: str, scale: float) -> np.ndarray:
    """IRLS weights ψ(r)/r for standardised residual norms r."""
    if kind == "huber":
        return np.minimum(1.0, scale / np.maximum(r, 1e-300))
    return 1.0 / (1.0 + (r / scale) ** 2)  # cauchy


@dataclass
class InterpolatedBlock:
    """``smoothing=None``: Noakes' nearly cubic spline through a block's samples.

    ``start``/``end`` are the first and last sample times (the spline does not extrapolate).
    The remaining attributes mirror `BlockFit` (nothing is fitted, nothing is flagged).
    """

    start: float
    end: float
    spline: NearlyCubicSpline = field(repr=False)
    index: np.ndarray = field(repr=False)
    source: np.ndarray = field(repr=False)
    bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias_estimated: bool = False
    lam: float = 0.0
    iterations: int = 0
    n_gyro: int = 0

    @property
    def geodesic(self) -> Geodesic:
        return self.spline.geodesic

    @property
    def mu(self) -> float:
        return self.spline.distance_to_geodesic()

    @property
    def n_orientation(self) -> int:
        return self.spline.times.size

    @property
    def outlier(self) -> np.ndarray:
        return np.zeros(self.index.size, dtype=bool)

    def sigma(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """NaN (M, 3) twice: interpolation has no noise model, hence no σ."""
        nan = np.full((t.size, 3), np.nan)
        return nan, nan.copy()

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Quaternions (M, 4), body ω (M, 3) and body α (M, 3) at `t` (M,)."""
        q = self.spline(t).as_quat()
        return q, self.spline(t, 1), self.spline(t, 2)


def interpolate_block(buf: SampleBuffers, spec: BlockSpec) -> InterpolatedBlock:
    """The nearly cubic interpolating spline through samples [i0, i1) (distinct times)."""
    sl = slice(spec.i0, spec.i1)
    t = buf.t[sl]
    spline = NearlyCubicSpline(t, Rotation.from_quat(buf.quat[sl]))
    return InterpolatedBlock(float(t[0]), float(t[-1]), spline, buf.index[sl], buf.source[sl])
