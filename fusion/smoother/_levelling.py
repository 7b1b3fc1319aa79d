"""Accelerometer-levelling model of a drifting source's tilt error (roll and pitch offsets).

An AHRS levels itself with its accelerometer, which reads the specific force: in a vehicle
that accelerates, part of the horizontal acceleration is taken for gravity. With a levelling
gain k (0: perfect, 1: pure accelerometer levelling) and the filter's time constant τ, the
roll and pitch errors in the vehicle's heading frame follow

    ė = (u − e) / τ,   u = k · (atan(a_lat / g), −atan(a_lon / g)),

with ``a_lat = v ψ'`` (speed times yaw rate) and ``a_lon = v'``. ``c = v / g`` (s) is a
state: ``u = k (atan(c ψ'), −atan(ċ))``. Plus a constant mounting misalignment m (the tilt
part, heading frame). The yaw rate ψ' comes from the track's gyro-propagated attitude.
Without a speed input c is only held by what the tilt offsets say of it in turns; with one
(wheel speed, `fusion.SpeedSamples`) each node's mean speed is a measurement of c, and the
mechanism predicts the pitch offset (ċ) between turns too.

`fit_levelling` fits this model to the tilt offsets a first track-level solve estimated (the
Gauss–Markov model of `DriftModel`): a Levenberg–Marquardt smoother over the node grid with
the per-node state ``(e_roll, e_pitch, c, ċ, m_roll, m_pitch, k)``, ċ a random walk (c
integrated), m and k constant, e driven by u plus a white residual. It returns the tilt the
mechanism predicts (m + e driven by û alone, not the smoothed e that follows the first
solve), what it leaves unexplained and the prediction's own variance; `rank_time_constants`
screens τ, `fit_levelling_strided` fits long tracks on a coarser grid. The second track-level
solve centres the tilt process on the prediction with that σ (`fusion.smoother._track`).
The maths is in ``docs/track.md``.

The Levenberg–Marquardt loop runs compiled (`fusion.smoother._levelling_kernels`: the
normal equations, the prediction and the Jacobi-scaled block-tridiagonal solve, 20
iterations in one call); the numpy implementation here (``compiled=False``) is its oracle,
bit-identical to it but for numpy's SIMD arctan (``tests/test_levelling_kernels.py``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from .._quat import euler_zyx, from_euler_zyx, qconj, qexp, qlog, qmul
from . import _levelling_kernels as kernels

logger = logging.getLogger(__name__)

__all__ = [
    "EULER_PITCH_LIMIT",
    "LEVELLING_FIT_SPACING",
    "LEVELLING_INFORMATIVE",
    "LEVELLING_ITERATIONS",
    "LEVELLING_MIN_NODES",
    "LEVELLING_STRIDE_MIN_NODES",
    "LEVELLING_TIME_CONSTANTS",
    "LEVELLING_TIME_CONSTANT_TRIALS",
    "LEVELLING_TOLERANCE",
    "LM_DAMPING_FLOOR",
    "MIN_RESIDUAL_SIGMA",
    "MOUNT_HEADING_STEP",
    "LevellingFit",
    "euler_offset",
    "euler_tilt",
    "fit_levelling",
    "fit_levelling_strided",
    "heading_frame",
    "mount_heading_step",
    "node_speed",
    "rank_time_constants",
]

_DEG = math.pi / 180.0
#: Standard gravity (m/s²): c = v / g.
G_STANDARD = 9.80665

#: Levenberg–Marquardt iterations of the levelling fit at most.
LEVELLING_ITERATIONS = 20
#: Convergence: largest change (rad) of the predicted tilt in an accepted step (0.0006°,
#: two orders below the tilt σ's of interest).
LEVELLING_TOLERANCE = 1e-5
#: Initial Marquardt damping (fraction of the diagonal).
LM_INITIAL_DAMPING = 1e-3
#: With a speed input the damping scales the curvature of the nonlinear factors only (data
#: and dynamics; the random-walk links and priors are exactly quadratic and need none), plus
#: this fraction of the whole diagonal to keep the damped system definite. Marquardt's
#: scaling of the whole diagonal includes the near-constant k's links (1/(CONSTANT_DENSITY²
#: Δt) ≈ 10¹¹ per node): it froze k at its prior (0.500) and stopped the loop after 2–3
#: accepted steps on city:drifting_mild seed 1 (true k 0.2), where scaling the nonlinear
#: curvature alone reached k = 0.195 in 5. Without speed the fit keeps Marquardt's scaling
#: (its calibrated σ's were measured with it).
LM_DAMPING_FLOOR = 1e-12
#: Density (rad/√s) of the tilt error the mechanism does not explain (e's white drive in
#: the fit): how closely e follows the first solve's offsets where they disagree with the
#: mechanism. Measured on held-out drives (tests/bench/accuracy_table.py's, 60 s, seeds
#: 10–12, not the table's 0–2), mean attitude RMS of city:drifting_mild,
#: city:drifting_severe and aggressive:drifting_severe: 0.2 → 0.117, 0.178, 0.179°;
#: 0.1 → 0.111, 0.177, 0.179°; 0.05 → 0.109, 0.178, 0.180°. 0.1 and below made the σ in
#: camera gaps optimistic (56–58 % within 1σ on the calibration tests, bound 58 %): 0.2.
RESIDUAL_DENSITY = 0.2 * _DEG
#: Density (1/√s) of the random walk of ċ = a_lon / g: longitudinal acceleration changes by
#: ~0.2 g within a second in city driving.
ACCELERATION_DENSITY = 0.2
#: Priors: c = v/g ~ N(1 s, (2 s)²) (0–70 km/h within 1σ), ċ ~ N(0, 0.3²), k ~ N(0.5, 0.5²),
#: m ~ N(0, (3°)²). Wide: the data decide.
PRIOR_C = (1.0, 2.0)
PRIOR_CDOT = (0.0, 0.3)
PRIOR_GAIN = (0.5, 0.5)
PRIOR_MISALIGNMENT = 3.0 * _DEG
#: m and k are constant over a track: random walks this small (per √s: 0.03° of m in an
#: hour) only keep the chain positive definite; 1e-7 made its pivots lose positivity in
#: rounding (links 1e15 times stiffer than the first node's prior).
CONSTANT_DENSITY = 1e-5
#: The residual σ handed to the second solve is at least this (rad): the first solve's
#: offsets are themselves uncertain, and a σ far below them would make the prediction exact.
MIN_RESIDUAL_SIGMA = 0.02 * _DEG

#: Nodes whose first-solve tilt σ is below this fraction of the drift model's stationary σ
#: (an absolute source in view, or recently) give the residual σ; fewer than
#: `LEVELLING_MIN_NODES` of them (2 s at the default node spacing) and the fit is not made.
LEVELLING_INFORMATIVE = 0.25
LEVELLING_MIN_NODES = 40

#: Node stride of the levelling fit (0.2 s at the default 0.05 s nodes): its states change
#: over seconds, and the fit costs per node.
LEVELLING_FIT_SPACING = 0.2

#: Tracks (or fixed-lag windows) shorter than this many strided nodes (60 s at 0.2 s) are
#: fitted on every node: a 4 s window strided to 20 nodes moved the fixed-lag solution from
#: 0.32 σ to 0.6–0.8 σ of the batch's.
LEVELLING_STRIDE_MIN_NODES = 300

#: Levelling filter time constants (s) tried (`rank_time_constants`); the best-fitting one
#: is used. Measured on city:drifting_mild/severe seeds 0–2 (suite τ 5 s and 3 s): the
#: misfit has its minimum at the suite's τ, and a fixed τ = 3 s on the τ = 5 s suite made
#: the attitude 20 % worse.
LEVELLING_TIME_CONSTANTS = (0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 13.0)
#: The full fit is made for this many of them, the screen's best (`rank_time_constants`),
#: and the best-fitting is kept: with 1 the screen alone picked 2 s on a τ = 3 s drive
#: (city:drifting_severe seed 0, attitude ratio 1.16 instead of 1.32).
LEVELLING_TIME_CONSTANT_TRIALS = 3

_E, _C, _CD, _M, _K = slice(0, 2), 2, 3, slice(4, 6), 6
_N = 7


@dataclass(frozen=True)
class LevellingFit:
    """Result of `fit_levelling`.

    Attributes
    ----------
    predicted : ndarray, shape (K, 2)
        Tilt offset (roll, pitch; heading frame, rad) the levelling mechanism predicts at the
        nodes: misalignment plus the filter's response to the fitted acceleration drive.
    residual_sigma : ndarray, shape (2,)
        RMS (rad) per axis of the first solve's tilt offsets about `predicted` beyond their
        own σ (at least `MIN_RESIDUAL_SIGMA`).
    predicted_variance : ndarray, shape (K, 2)
        Variance (rad²) of `predicted` from the fit's own uncertainty (c, ċ, k and m): large
        where the data leave the speed or the acceleration unknown.
    time_constant, misfit : float
        τ used and the mean squared normalised misfit of `predicted`.
    states : ndarray, shape (K, 5)
        The fitted states (c, ċ, k, m_roll, m_pitch) per node.
    iterations : int
        Levenberg–Marquardt iterations made (at most `LEVELLING_ITERATIONS`).
    """

    predicted: np.ndarray
    residual_sigma: np.ndarray
    time_constant: float
    misfit: float
    predicted_variance: np.ndarray
    states: np.ndarray
    iterations: int = 0

    @property
    def gain(self) -> float:
        """Fitted levelling gain k."""
        return float(self.states[0, 2])

    @property
    def misalignment(self) -> np.ndarray:
        """Fitted tilt misalignment m (roll, pitch; rad), shape (2,)."""
        return self.states[0, 3:5]

    @property
    def speed_over_g(self) -> np.ndarray:
        """Fitted c = v / g (s) per node, shape (K,)."""
        return self.states[:, 0]


def heading_frame(yaw: np.ndarray, xy: np.ndarray, inverse: bool = False) -> np.ndarray:
    """Rotate world-frame tilt vectors (K, 2) into the heading frame (roll, pitch) at `yaw`
    (K,), or back with `inverse`: ``δ_world,xy = Rz(ψ) (roll, pitch)``."""
    c, s = np.cos(yaw), np.sin(yaw)
    if inverse:
        return np.column_stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]])
    return np.column_stack([c * xy[:, 0] + s * xy[:, 1], -s * xy[:, 0] + c * xy[:, 1]])


#: Finite-difference step (rad) of the tilt errors' derivative by the mounting heading
#: (`mount_heading_step`): the map is smooth at the scale of degrees, and 0.5° keeps the
#: difference far above the rounding of the Euler angles (1e-16 rad).
MOUNT_HEADING_STEP = 0.5 * _DEG
#: Vehicle pitch (rad) beyond which ZYX Euler angles approach their singularity at ±90°
#: (`euler_tilt` is then not used: the tilt offsets stay in the heading frame).
EULER_PITCH_LIMIT = 60.0 * _DEG


def _rz(angle: float) -> np.ndarray:
    """Quaternion (4,) of a turn by `angle` (rad) about z (scalar last)."""
    return np.array([0.0, 0.0, math.sin(0.5 * angle), math.cos(0.5 * angle)])


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def euler_tilt(
    quat: np.ndarray, offset: np.ndarray, heading_ref: float, mount_heading: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The errors of a drifting source's own Euler angles (ZYX) from its track-level offset.

    An AHRS reports roll, pitch and heading, and its levelling errors are errors of those
    angles: about its own axes, not about world-horizontal ones. With a mounting
    misalignment, whose heading part ``m_z`` turns with those errors, the source reports
    ``R' = Rz(ψ_d) exp(δ) R̂ = Euler(ψ̂ + Δψ, θ̂ + Δθ, φ̂ + Δφ) · Rz(m_z)`` (body frame).

    Parameters
    ----------
    quat : ndarray, shape (K, 4)
        Attitude R̂ at the nodes (scalar last).
    offset : ndarray, shape (K, 3)
        World-frame offset δ (rad) beyond the heading reference.
    heading_ref : float
        The source's constant heading reference ψ_d (rad).
    mount_heading : float
        ``m_z`` (rad), the mounting misalignment's heading part.

    Returns
    -------
    heading : ndarray, shape (K,)
        Δψ (rad), wrapped to [−π, π).
    tilt : ndarray, shape (K, 2)
        (Δφ, Δθ): roll and pitch errors (rad).
    """
    source = qmul(qmul(_rz(heading_ref), qexp(offset)), qmul(quat, _rz(-mount_heading)))
    diff = _wrap(euler_zyx(source) - euler_zyx(quat))
    return diff[:, 0], diff[:, [2, 1]]


def euler_offset(
    quat: np.ndarray,
    heading: np.ndarray,
    tilt: np.ndarray,
    heading_ref: float,
    mount_heading: float = 0.0,
) -> np.ndarray:
    """The world-frame offset δ (K, 3) of given Euler errors: the inverse of `euler_tilt`.

    ``exp(δ) = Rz(−ψ_d) · Euler(ψ̂ + Δψ, θ̂ + Δθ, φ̂ + Δφ) · Rz(m_z) · R̂ᵀ``; `heading` (K,),
    `tilt` (K, 2) (roll, pitch), the rest as `euler_tilt`.
    """
    e = euler_zyx(quat) + np.column_stack([heading, tilt[:, 1], tilt[:, 0]])
    source = qmul(from_euler_zyx(e[:, 0], e[:, 1], e[:, 2]), _rz(mount_heading))
    return qlog(qmul(qmul(_rz(-heading_ref), source), qconj(quat)))


def mount_heading_step(
    quat: np.ndarray,
    offset: np.ndarray,
    heading_ref: float,
    mount_heading: float,
    predicted: np.ndarray,
    weight: np.ndarray,
) -> float:
    """One Gauss–Newton step for the mounting heading ``m_z`` (rad) on a levelling fit.

    ``m_z`` is not seen in the heading (the heading reference takes it) but in the tilt the
    source reports, where it turns with the tilt errors and the vehicle's roll and pitch
    (0.26° of pitch at 10° of roll error and a 1.5° mount). It minimises
    ``Σ w ‖tilt(m_z) − predicted‖²`` (`euler_tilt`'s tilt, the derivative by a finite
    difference of `MOUNT_HEADING_STEP`) with the fit's `PRIOR_MISALIGNMENT` as a prior.

    Parameters
    ----------
    quat, offset, heading_ref
        As `euler_tilt`.
    mount_heading : float
        The current ``m_z`` (rad).
    predicted : ndarray, shape (K, 2)
        A levelling fit's prediction of the tilt errors (roll, pitch; rad).
    weight : ndarray, shape (K,)
        Per-node weight (1/rad²), 0 where the node does not count.

    Returns
    -------
    float
        The stepped ``m_z`` (rad).
    """
    _, tilt = euler_tilt(quat, offset, heading_ref, mount_heading)
    _, moved = euler_tilt(quat, offset, heading_ref, mount_heading + MOUNT_HEADING_STEP)
    jac = (moved - tilt) / MOUNT_HEADING_STEP
    w = weight[:, None]
    num = np.sum(w * jac * (tilt - predicted)) + mount_heading / PRIOR_MISALIGNMENT**2
    den = np.sum(w * jac * jac) + 1.0 / PRIOR_MISALIGNMENT**2
    return float(mount_heading - num / den)


#: The numpy path's arctan. A name of its own so that tests can swap in libm's ``atan`` (the
#: compiled path's): numpy's SIMD arctan differs from it by 1–2 ulp on ~0.3 % of arguments
#: on AVX-512 machines, and the Levenberg–Marquardt iterations amplify that (see
#: ``tests/test_levelling_kernels.py``).
_arctan = np.arctan


def _drive(x: np.ndarray, yaw_rate: np.ndarray):
    """u (K, 2) and its partials du/dc, du/dċ, du/dk at the states `x` (K, 7)."""
    c, cd, k = x[:, _C], x[:, _CD], x[:, _K]
    a_lat = c * yaw_rate
    at_lat, at_cd = _arctan(a_lat), _arctan(cd)
    u = np.column_stack([k * at_lat, -k * at_cd])
    du_dc = np.column_stack([k * yaw_rate / (1.0 + a_lat**2), np.zeros_like(c)])
    du_dcd = np.column_stack([np.zeros_like(c), -k / (1.0 + cd**2)])
    du_dk = np.column_stack([at_lat, -at_cd])
    return u, du_dc, du_dcd, du_dk


def _predict(x: np.ndarray, yaw_rate: np.ndarray, a: np.ndarray) -> np.ndarray:
    """m + the filter's response to û alone from ê₀, (K, 2): e_{k+1} = a_k e_k + (1 − a_k) u_k.

    The node grid is uniform but for its last interval (`_node_grid` stretches it), so the
    recursion is one `lfilter` pass with a₀ and the last step by hand.
    """
    u = _drive(x, yaw_rate)[0]
    K = x.shape[0]
    e = np.empty((K, 2))
    e[0] = x[0, _E]
    if K > 2:
        a0 = float(a[0])
        e[1:-1] = _recursion(e[0], u[:-2], a0)
    if K > 1:
        e[-1] = a[-1] * e[-2] + (1.0 - a[-1]) * u[-2]
    return x[:, _M] + e


def _recursion(e0: np.ndarray, u: np.ndarray, a0: float) -> np.ndarray:
    """e_1 … e_n of e_{k+1} = a0 e_k + (1 − a0) u_k from e_0, u (n, 2)."""
    y, _ = lfilter([1.0 - a0], [1.0, -a0], u, axis=0, zi=(a0 * e0)[None, :])
    return y


@dataclass(frozen=True)
class _Factors:
    """The fit's data and factor weights on a node grid (K nodes), shared by both paths.

    Attributes
    ----------
    tilt : (K, 2) first-solve tilt offsets (heading frame, rad); w_data : (K,) their
        information 1/σ².
    yaw_rate : (K,) ψ' at the nodes (rad/s); a : (K-1,) exp(−Δt/τ); dt : (K-1,) Δt (s).
    w_e : (K-1,) information of e's white drive per interval; irw_info : (K-1, 2, 2) of the
        (c, ċ) integrated random walk; w_const : (K-1,) of the m, k links.
    prior_index, prior_mean, prior_var : (5,) the first node's priors (state, mean, σ²).
    speed_c, speed_w : (K,) measured c = v/g (s) per node and its information (1/s²; 0
        where no speed sample falls in the node's bin, and everywhere without speed).
    damp_nonlinear : damping on the nonlinear factors' curvature (with speed, see
        `LM_DAMPING_FLOOR`) instead of Marquardt's scaling of the whole diagonal.
    """

    tilt: np.ndarray
    w_data: np.ndarray
    yaw_rate: np.ndarray
    a: np.ndarray
    dt: np.ndarray
    w_e: np.ndarray
    irw_info: np.ndarray
    w_const: np.ndarray
    prior_index: np.ndarray
    prior_mean: np.ndarray
    prior_var: np.ndarray
    speed_c: np.ndarray
    speed_w: np.ndarray
    damp_nonlinear: bool

    @classmethod
    def build(cls, times, yaw, tilt, tilt_sigma, time_constant, speed=None) -> _Factors:
        K = times.size
        if speed is None:
            speed_c, speed_w = np.zeros(K), np.zeros(K)
        else:
            speed_c, speed_w = (np.asarray(v, dtype=float) for v in speed)
        dt = np.diff(times)
        yaw_u = np.unwrap(yaw)
        q = ACCELERATION_DENSITY**2
        irw = np.empty((K - 1, 2, 2))
        irw[:, 0, 0] = q * dt**3 / 3
        irw[:, 0, 1] = irw[:, 1, 0] = q * dt**2 / 2
        irw[:, 1, 1] = q * dt
        priors = (
            (_C, PRIOR_C),
            (_CD, PRIOR_CDOT),
            (_K, PRIOR_GAIN),
            (4, (0.0, PRIOR_MISALIGNMENT)),
            (5, (0.0, PRIOR_MISALIGNMENT)),
        )
        return cls(
            tilt=tilt,
            w_data=1.0 / tilt_sigma**2,
            yaw_rate=np.gradient(yaw_u, times) if K > 1 else np.zeros(K),
            a=np.exp(-dt / time_constant),
            dt=dt,
            w_e=1.0 / (RESIDUAL_DENSITY**2 * dt),
            irw_info=np.linalg.inv(irw),
            w_const=1.0 / (CONSTANT_DENSITY**2 * dt),
            prior_index=np.array([i for i, _ in priors], dtype=np.int64),
            prior_mean=np.array([m for _, (m, _) in priors]),
            prior_var=np.array([sd**2 for _, (_, sd) in priors]),
            speed_c=speed_c,
            speed_w=speed_w,
            damp_nonlinear=speed is not None,
        )

    def kernel_args(self) -> tuple:
        """The fields in `_levelling_kernels.normal_equations`' argument order (after x)."""
        return (
            self.tilt, self.w_data, self.yaw_rate, self.a, self.w_e, self.irw_info, self.dt,
            self.w_const, self.prior_index, self.prior_mean, self.prior_var, self.speed_c,
            self.speed_w,
        )  # fmt: skip


def _normal_equations(x: np.ndarray, f: _Factors):
    """diag (K, 7, 7), upper (K-1, 7, 7), grad (K, 7) of the fit at x (K, 7), its cost
    (half the weighted SSR) and the diagonal (K, 7) of the nonlinear factors' part (data and
    dynamics; the damping's scale with speed): the numpy oracle of
    `_levelling_kernels.normal_equations`."""
    K = x.shape[0]
    a, dt, eye2 = f.a, f.dt, np.eye(2)
    diag = np.zeros((K, _N, _N))
    upper = np.zeros((K - 1, _N, _N))
    grad = np.zeros((K, _N))
    cost = 0.0
    # data: e + m − h
    r = x[:, _E] + x[:, _M] - f.tilt
    cost += 0.5 * float(np.sum(f.w_data[:, None] * r**2))
    for ax in range(2):
        for i in (ax, 4 + ax):
            grad[:, i] += f.w_data * r[:, ax]
            for j in (ax, 4 + ax):
                diag[:, i, j] += f.w_data
    # dynamics: e_{k+1} − a e_k − (1 − a) u(x_k)
    u, du_dc, du_dcd, du_dk = _drive(x[:-1], f.yaw_rate[:-1])
    b = 1.0 - a
    r = x[1:, _E] - a[:, None] * x[:-1, _E] - b[:, None] * u
    J0 = np.zeros((K - 1, 2, _N))
    J0[:, :, _E] = -a[:, None, None] * eye2
    J0[:, :, _C] = -b[:, None] * du_dc
    J0[:, :, _CD] = -b[:, None] * du_dcd
    J0[:, :, _K] = -b[:, None] * du_dk
    J1 = np.zeros((K - 1, 2, _N))
    J1[:, :, _E] = eye2
    cost += _add(diag, upper, grad, J0, J1, f.w_e[:, None, None] * eye2, r)
    curvature = np.diagonal(diag, axis1=1, axis2=2).copy()
    # measured speed: c − v/g
    r = x[:, _C] - f.speed_c
    diag[:, _C, _C] += f.speed_w
    grad[:, _C] += f.speed_w * r
    cost += 0.5 * float(np.sum(f.speed_w * r**2))
    # (c, ċ): integrated random walk
    r = np.column_stack([x[1:, _C] - x[:-1, _C] - dt * x[:-1, _CD], x[1:, _CD] - x[:-1, _CD]])
    J0 = np.zeros((K - 1, 2, _N))
    J0[:, 0, _C], J0[:, 0, _CD], J0[:, 1, _CD] = -1.0, -dt, -1.0
    J1 = np.zeros((K - 1, 2, _N))
    J1[:, 0, _C], J1[:, 1, _CD] = 1.0, 1.0
    cost += _add(diag, upper, grad, J0, J1, f.irw_info, r)
    # m, k constant
    for i in (4, 5, 6):
        r = (x[1:, i] - x[:-1, i])[:, None]
        J0 = np.zeros((K - 1, 1, _N))
        J0[:, 0, i] = -1.0
        J1 = np.zeros((K - 1, 1, _N))
        J1[:, 0, i] = 1.0
        cost += _add(diag, upper, grad, J0, J1, f.w_const[:, None, None], r)
    # priors on the first node
    for i, mean, var in zip(f.prior_index, f.prior_mean, f.prior_var, strict=True):
        diag[0, i, i] += 1.0 / var
        grad[0, i] += (x[0, i] - mean) / var
        cost += 0.5 * (x[0, i] - mean) ** 2 / var
    return diag, upper, grad, cost, curvature


def _levenberg_marquardt(x: np.ndarray, f: _Factors, solve):
    """The numpy Levenberg–Marquardt loop (oracle of `_levelling_kernels.levenberg_marquardt`):
    (x, diag, upper, grad, cost, iterations) at the last accepted step.

    Marquardt's diagonal scaling: k · atan(c ψ') is bilinear, and where the data carry no
    levelling (k ≈ 0) c is only held by its priors; plain Gauss–Newton steps then oscillate.
    """
    damping = LM_INITIAL_DAMPING
    diag, upper, grad, cost, curv = _normal_equations(x, f)
    prev = None
    idx = np.arange(_N)
    for it in range(LEVELLING_ITERATIONS):  # noqa: B007 (returned)
        d_lm = diag.copy()
        if f.damp_nonlinear:
            d_lm[:, idx, idx] += damping * (curv + LM_DAMPING_FLOOR * diag[:, idx, idx])
        else:
            d_lm[:, idx, idx] *= 1.0 + damping
        status, dx = solve(d_lm, upper, -grad, False)[:2]
        if status >= 0:
            raise np.linalg.LinAlgError(f"Levelling system not positive definite at node {status}")
        trial = x + dx
        t_diag, t_upper, t_grad, t_cost, t_curv = _normal_equations(trial, f)
        if t_cost <= cost:
            # converged when the prediction (what the fit is for) stops moving: along the
            # k·c valley (only their product is well determined at small angles) the cost
            # keeps creeping down long after
            pred_new = _predict(trial, f.yaw_rate, f.a)
            done = prev is not None and np.abs(pred_new - prev).max() <= LEVELLING_TOLERANCE
            prev = pred_new
            x, diag, upper, grad, curv = trial, t_diag, t_upper, t_grad, t_curv
            cost = t_cost
            damping *= 0.1
            if done:
                break
        else:
            damping *= 10.0
    return x, diag, upper, grad, cost, it + 1


def _compiled_solve(diag, upper, rhs, want_cov):
    """`_levelling_kernels.scaled_solve` in the ``solve(diag, upper, rhs, want_cov)`` form."""
    return kernels.scaled_solve(diag, upper, rhs, want_cov)


def fit_levelling(
    times: np.ndarray,
    yaw: np.ndarray,
    tilt: np.ndarray,
    tilt_sigma: np.ndarray,
    time_constant: float,
    solve=None,
    informative: np.ndarray | None = None,
    *,
    compiled: bool = True,
    speed: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> LevellingFit:
    """Fit the levelling model to first-solve tilt offsets.

    Parameters
    ----------
    times : (K,) node times (s), strictly increasing.
    yaw : (K,) heading ψ of the vehicle at the nodes (rad, unwrapped or not).
    tilt : (K, 2) the first solve's tilt offsets in the heading frame (roll, pitch; rad).
    tilt_sigma : (K,) their σ (rad).
    time_constant : τ (s) of the levelling filter.
    solve : optional
        The numpy path's block-tridiagonal solver ``solve(diag, upper, rhs, want_cov)``
        returning ``(status, x, cov, …)``, e.g. `fusion.smoother._track`'s scaled solve; by
        default `_levelling_kernels.scaled_solve`, the same Jacobi-scaled
        `solve_block_tridiagonal`. The compiled path always runs that one, inside its loop.
    informative : (K,) bool, optional
        Nodes whose offsets give the residual σ and the misfit (default all).
    compiled : bool
        Run the Levenberg–Marquardt loop in `_levelling_kernels` (default); False runs the
        numpy implementation, its oracle (``tests/test_levelling_kernels.py``).
    speed : (times (S,), speed (S,), noise), optional
        Measured forward speed: sample times (s), speed (m/s) and its white σ per sample
        (m/s). Each node's mean (`node_speed`) measures c = v/g; c and ċ start from it, and
        the damping scales the nonlinear curvature only (`LM_DAMPING_FLOOR`).

    Returns
    -------
    LevellingFit

    Raises
    ------
    numpy.linalg.LinAlgError
        If the damped system loses positive definiteness.
    """
    K = times.size
    f = _Factors.build(
        times,
        yaw,
        tilt,
        tilt_sigma,
        time_constant,
        None if speed is None else node_speed(times, *speed),
    )
    x = np.zeros((K, _N))
    x[:, _E] = tilt
    x[:, _C] = PRIOR_C[0]
    x[:, _K] = PRIOR_GAIN[0]
    measured = f.speed_w > 0
    if np.count_nonzero(measured) >= 2:  # start c, ċ from the speed (interpolated over gaps)
        x[:, _C] = np.interp(times, times[measured], f.speed_c[measured])
        x[:, _CD] = np.gradient(x[:, _C], times)
    if compiled:
        solve = _compiled_solve
        x, diag, upper, grad, cost, it, status = kernels.levenberg_marquardt(
            x, *f.kernel_args(), f.damp_nonlinear, LEVELLING_ITERATIONS, LEVELLING_TOLERANCE,
            LM_INITIAL_DAMPING, LM_DAMPING_FLOOR,
        )  # fmt: skip
        if status >= 0:
            raise np.linalg.LinAlgError(f"Levelling system not positive definite at node {status}")
        pred = kernels.predict(x, f.yaw_rate, f.a)
    else:
        solve = _compiled_solve if solve is None else solve
        x, diag, upper, grad, cost, it = _levenberg_marquardt(x, f, solve)
        pred = _predict(x, f.yaw_rate, f.a)
    logger.debug("levelling fit (τ %g s): %d iterations, cost %.6g", time_constant, it, cost)
    status, _, cov = solve(diag, upper, -grad, True)[:3]
    if status >= 0:
        raise np.linalg.LinAlgError(f"Levelling system not positive definite at node {status}")
    _, du_dc, du_dcd, du_dk = _drive(x, f.yaw_rate)
    J = np.zeros((K, 2, _N))  # d(m + u)/dx: how the prediction moves with the slow states
    J[:, :, _C], J[:, :, _CD], J[:, :, _K] = du_dc, du_dcd, du_dk
    J[:, 0, 4] = J[:, 1, 5] = 1.0
    var_pred = np.einsum("kai,kij,kaj->ka", J, cov, J)
    sel = slice(None) if informative is None else informative
    excess = (tilt[sel] - pred[sel]) ** 2 - tilt_sigma[sel, None] ** 2
    sigma = np.sqrt(np.maximum(excess.mean(axis=0), MIN_RESIDUAL_SIGMA**2))  # per axis
    misfit = float(np.mean((tilt[sel] - pred[sel]) ** 2 / tilt_sigma[sel, None] ** 2))
    return LevellingFit(
        pred, sigma, time_constant, misfit, var_pred, x[:, [_C, _CD, _K, 4, 5]], iterations=it
    )


def node_speed(
    times: np.ndarray, speed_times: np.ndarray, speed: np.ndarray, noise: float
) -> tuple[np.ndarray, np.ndarray]:
    """Measured c = v/g per node: the mean of the speed samples nearest each node.

    Parameters
    ----------
    times : (K,) node times (s), strictly increasing.
    speed_times, speed : (S,) sample times (s) and forward speed (m/s).
    noise : white σ (m/s) of one sample.

    Returns
    -------
    c : (K,) mean speed / g (s) of the samples whose nearest node it is (0 where none).
    information : (K,) n g² / σ² (1/s²): 0 where no sample is nearest. Only samples within
        [first node, last node] are used (the track's span: a fixed-lag window and the batch
        pass then see the same ones).
    """
    K = times.size
    edges = np.r_[times[0], 0.5 * (times[1:] + times[:-1])]
    pos = np.searchsorted(edges, speed_times, side="right") - 1
    use = (pos >= 0) & (speed_times <= times[-1])
    n = np.bincount(pos[use], minlength=K).astype(float)
    total = np.bincount(pos[use], weights=speed[use], minlength=K)
    c = np.divide(total, n * G_STANDARD, out=np.zeros(K), where=n > 0)
    return c, n * (G_STANDARD / noise) ** 2


def rank_time_constants(
    times: np.ndarray,
    yaw: np.ndarray,
    roll: np.ndarray,
    roll_sigma: np.ndarray,
    informative: np.ndarray,
    candidates=None,
) -> list[float]:
    """`LEVELLING_TIME_CONSTANTS` ordered by how well their filter explains the roll offset
    by the yaw rate: per τ, a weighted linear fit ``roll ≈ m + s · F_τ[ψ']`` (s a constant
    k·v/g, F_τ the first-order filter) on the informative nodes, best first. Cheap (one
    `lfilter` and a 2-parameter fit per τ); a screen only (the speed is not constant), so
    the full fit is made for the first `LEVELLING_TIME_CONSTANT_TRIALS`. Node grid uniform
    (its last, stretched interval is ignored)."""
    candidates = LEVELLING_TIME_CONSTANTS if candidates is None else candidates
    dt = float(times[1] - times[0])
    yaw_rate = np.gradient(np.unwrap(yaw), times)
    w = informative / roll_sigma**2
    costs = []
    for tc in candidates:
        a = math.exp(-dt / tc)
        x = _recursion(np.array([yaw_rate[0]]), yaw_rate[:-1, None], a)[:, 0]
        x = np.r_[yaw_rate[0], x]
        A = np.column_stack([np.ones_like(x), x]) * np.sqrt(w)[:, None]
        coef, *_ = np.linalg.lstsq(A, roll * np.sqrt(w), rcond=None)
        costs.append(float(np.sum((A @ coef - roll * np.sqrt(w)) ** 2)))
    return [float(candidates[i]) for i in np.argsort(costs, kind="stable")]


def fit_levelling_strided(
    times, yaw, tilt, tilt_sigma, time_constant, solve, informative, stride: int,
    *, compiled: bool = True, speed=None,
) -> LevellingFit:  # fmt: skip
    """`fit_levelling` on every `stride`-th node (the mechanism's states change over
    seconds), with the prediction recomputed and its variance interpolated on all nodes.
    `solve`, `compiled` and `speed` as there."""
    if stride <= 1 or times.size < LEVELLING_STRIDE_MIN_NODES * stride:
        return fit_levelling(
            times, yaw, tilt, tilt_sigma, time_constant, solve, informative, compiled=compiled,
            speed=speed,
        )  # fmt: skip
    sel = np.r_[np.arange(0, times.size - 1, stride), times.size - 1]
    fit = fit_levelling(
        times[sel], yaw[sel], tilt[sel], tilt_sigma[sel], time_constant, solve,
        None if informative is None else informative[sel], compiled=compiled, speed=speed,
    )  # fmt: skip
    states = np.column_stack([np.interp(times, times[sel], fit.states[:, i]) for i in range(5)])
    x = np.zeros((times.size, _N))
    x[:, _C], x[:, _CD], x[:, _K], x[:, 4], x[:, 5] = states.T
    x[0, _E] = fit.predicted[0] - fit.misalignment
    a = np.exp(-np.diff(times) / time_constant)
    yaw_rate = np.gradient(np.unwrap(yaw), times)
    pred = kernels.predict(x, yaw_rate, a) if compiled else _predict(x, yaw_rate, a)
    var = np.column_stack(
        [np.interp(times, times[sel], fit.predicted_variance[:, i]) for i in range(2)]
    )
    return dataclasses.replace(fit, predicted=pred, predicted_variance=var, states=states)


def _add(diag, upper, grad, J0, J1, W, r) -> float:
    """Add a factor between nodes k and k+1 (Jacobians J0, J1 (K−1, r, n), information W
    (K−1, r, r), residual r (K−1, r)) to the normal equations; returns its cost."""
    WJ0 = W @ J0
    WJ1 = W @ J1
    diag[:-1] += np.einsum("kri,krj->kij", J0, WJ0)
    diag[1:] += np.einsum("kri,krj->kij", J1, WJ1)
    upper += np.einsum("kri,krj->kij", J0, WJ1)
    Wr = np.einsum("krs,ks->kr", W, r)
    grad[:-1] += np.einsum("kri,kr->ki", J0, Wr)
    grad[1:] += np.einsum("kri,kr->ki", J1, Wr)
    return 0.5 * float(np.sum(r * Wr))
