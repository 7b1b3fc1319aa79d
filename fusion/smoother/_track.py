"""Track-level slow states: attitude, gyro bias and drifting-source offsets over one track.

An error-state factor graph on a coarse node grid τ₀ < τ₁ < … < τ_{K−1} (spacing
`DEFAULT_NODE_SPACING`), solved by Gauss–Newton as a block-tridiagonal linear least-squares
problem; the maths is written out in ``docs/track.md``. Per node k the state is

- the attitude R_k, perturbed in the world frame: R_k = exp(x_k) R̂_k (x_k ∈ R³),
- the body-frame gyro bias b_k ∈ R³ (rad/s),
- for each drifting source d an offset δ_{d,k} ∈ R³, a world-frame rotation vector:
  R_meas = Rz(ψ_d) exp(δ) R_true exp(n), so δ_z is the heading error (beyond a constant
  heading reference ψ_d, see `_recentre_heading`) and δ_x, δ_y the tilt error.

Factors: gyro preintegration between consecutive nodes (bias = mean of the two node biases),
bias random walk, per-source offset processes (heading random walk, tilt first-order
Gauss–Markov), priors at the first node, and every orientation sample through the attitude
at its time (the reference attitude propagated by the gyro from the node before it, the error
state interpolated linearly between the nodes). Orientation samples are gated relative to the
model (χ²(3) on the residual normalised by its predicted covariance). The solve returns the
marginal covariance of every node (selected inversion), so σ is available at any time.
With ``levelling`` (default) a track with an absolute source is solved twice: the tilt
offsets of the first solve are fitted by the accelerometer-levelling model
(`fusion.smoother._levelling`) and the second solve centres the tilt process on its
prediction (`_relevel`); with a speed input the fit is made again on the second solve's
offsets and the track solved a third time (`_level_and_solve`).

Units at the API: physical units in `DriftModel` (deg, deg/√min, s), SI in `SourceModel` and
`GyroModel` (rad, rad/s, rad/s/√s).
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaincinv

from .._exceptions import GyroGapError, UnobservableHeadingWarning
from .._quat import QLOG_SMALL, euler_zyx, qconj, qexp, qlog, qmul
from ._checks import positive
from ._inputs import gyro_groups
from ._levelling import (
    EULER_PITCH_LIMIT,
    LEVELLING_FIT_SPACING,
    LEVELLING_INFORMATIVE,
    LEVELLING_MIN_NODES,
    LEVELLING_TIME_CONSTANT_TRIALS,
    euler_offset,
    euler_tilt,
    fit_levelling_strided,
    heading_frame,
    mount_heading_step,
    rank_time_constants,
)
from ._track_kernels import (
    accumulate,
    assemble_intervals,
    band_counts,
    gate_mask,
    gyro_segments,
    interval_jacobians,
    interval_products,
    locate_samples,
    node_interpolate,
    normalised_squared,
    orientation_residuals,
    orientation_residuals_normalised,
    predicted_variance,
    preintegrate,
    quat_chain,
    quat_norms,
    segment_index,
    segment_noise,
    segment_products,
    solve_scaled,
)

__all__ = [
    "DEFAULT_GYRO_MODEL",
    "DEFAULT_LAG",
    "DEFAULT_MAX_ITERATIONS",
    "DEFAULT_NODE_SPACING",
    "DEFAULT_SOURCE_MODELS",
    "DEFAULT_SPEED_NOISE",
    "GATE_PROBABILITY",
    "GATE_THRESHOLD",
    "HUBER_THRESHOLD",
    "MAX_BRIDGE_SIGMA",
    "MAX_GYRO_GAP",
    "SOLVE_OPTIONS",
    "DriftModel",
    "FixedLagTrackSolver",
    "GyroModel",
    "LevellingSummary",
    "SourceModel",
    "TrackSolution",
    "gyro_gaps",
    "solve_track",
]

logger = logging.getLogger(__name__)

_DEG = math.pi / 180.0

#: dtype of the per-sample and per-segment index arrays of the solve (half of int64's
#: memory); `solve_track` refuses inputs of 2³¹ samples or more (which would need > 100 GB).
_INDEX = np.int32
_MAX_INDEX = np.iinfo(_INDEX).max

#: Node spacing (s). Measured (tests/bench/bench_track.py --spacing, drifting IMU 200 Hz +
#: camera 30 Hz): 0.02, 0.05 and 0.1 s give the same attitude error within 2 % (the slow
#: states are slow; the attitude between nodes comes from the gyro at full rate), while the
#: cost of the node recursion scales with 1/spacing. 0.05 s keeps the first-order bias
#: Jacobian and the linear interpolation of the error state exact to well below the noise.
DEFAULT_NODE_SPACING = 0.05

#: Longest gap (s) between gyro samples (or between the track's ends and the first/last gyro
#: sample) that the gyro bridges. A longer gap leaves nodes without a motion model: the track
#: must end there (`GyroGapError`), the engine decides where.
MAX_GYRO_GAP = 0.1

#: Default bridge limit (rad): an all-source gap is bridged by the gyro while the attitude
#: σ added by bridging (any world axis) stays below this. Beyond it the engine ends the track.
MAX_BRIDGE_SIGMA = 2.0 * _DEG

#: Tail probability of the outlier gate: a good sample is rejected with this probability.
GATE_PROBABILITY = 1e-4

#: χ²(3) quantile at 1 − `GATE_PROBABILITY` (≈ 21.1, a 4.6σ radius): normalised squared
#: residuals above it are outliers (weight 0) in the gate phase.
GATE_THRESHOLD = float(2.0 * gammaincinv(1.5, 1.0 - GATE_PROBABILITY))

#: Median of χ²(3) (≈ 2.366): the gate's reference for the observed residual scale.
CHI2_3_MEDIAN = float(2.0 * gammaincinv(1.5, 0.5))

#: A source whose median squared normalised residual exceeds this multiple of the χ²(3)
#: median (its residuals are > √2 × its stated σ) is logged as a warning.
GATE_SCALE_WARN = 2.0

#: Huber threshold on the normalised residual norm (σ units) during the warm-up iterations,
#: before the gate: bounds the pull of gross outliers (tag flips) on the first linearisations
#: without discarding samples the initial guess merely fits badly.
HUBER_THRESHOLD = 3.0

#: |‖q‖ − 1| up to which orientation quaternions are taken as unit (a few ulps: what
#: normalising in float64 leaves); the residuals then err by as much (1e-15 rad).
UNIT_ROUNDING = 1e-15

#: Gauss–Newton iterations at most; typical convergence is 3–5 (warm-up + gate).
DEFAULT_MAX_ITERATIONS = 8

#: Warm-up (Huber) iterations at most before the hard gate takes over.
HUBER_ITERATIONS = 2

#: A drifting source's mean heading offset above this (rad) is moved into its exact
#: heading reference during the warm-up (see `_recentre_heading`).
HEADING_RECENTRE = 1.0 * _DEG

#: Convergence: largest attitude correction (rad) of an iteration, with an unchanged mask
#: (1e-5 rad = 0.0006°, two orders below the smallest σ of interest).
STEP_TOLERANCE = 1e-5

#: The warm-up ends early once an iteration moves the attitude less than this (rad).
HUBER_SWITCH_STEP = 1e-4


@dataclass(frozen=True)
class DriftModel:
    """Slowly varying rotation offset of a drifting source (AHRS/INS attitude output).

    Parameters
    ----------
    heading_random_walk_deg_per_sqrt_min : float
        Heading offset random walk (deg/√min): the offset's heading component changes by
        N(0, q²·Δt) over Δt minutes.
    heading_initial_deg : float
        1σ prior on the heading offset at the track start (deg).
    tilt_sigma_deg : float
        Stationary 1σ of the roll/pitch offset (deg), a first-order Gauss–Markov process.
    tilt_time_constant_s : float
        Its correlation time (s). With the levelling model (`solve_track`'s ``levelling``,
        default) this is the first solve's only: the second fits its own τ.
    """

    heading_random_walk_deg_per_sqrt_min: float
    heading_initial_deg: float
    tilt_sigma_deg: float
    tilt_time_constant_s: float

    def __post_init__(self) -> None:
        for name in (
            "heading_random_walk_deg_per_sqrt_min",
            "heading_initial_deg",
            "tilt_sigma_deg",
            "tilt_time_constant_s",
        ):
            object.__setattr__(self, name, positive(name, getattr(self, name)))

    @property
    def heading_psd(self) -> float:
        """Heading random-walk variance rate (rad²/s)."""
        return (self.heading_random_walk_deg_per_sqrt_min * _DEG) ** 2 / 60.0

    @property
    def heading_initial(self) -> float:
        """Heading prior σ (rad)."""
        return self.heading_initial_deg * _DEG

    @property
    def tilt_sigma(self) -> float:
        """Tilt stationary σ (rad)."""
        return self.tilt_sigma_deg * _DEG


@dataclass(frozen=True)
class SourceModel:
    """Error model of one orientation source.

    Parameters
    ----------
    sigma : float
        White noise σ per axis (rad) of the source's rotation-vector error.
    drift : DriftModel or None
        ``None`` for an absolute source (e.g. an AprilTag camera); a `DriftModel` for a source
        whose output carries a slowly varying offset (AHRS/INS attitude).
    """

    sigma: float
    drift: DriftModel | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma", positive("sigma", self.sigma))
        if self.drift is not None and not isinstance(self.drift, DriftModel):
            raise TypeError(f"Expected `drift` to be a DriftModel or None, got {self.drift!r}")


@dataclass(frozen=True)
class GyroModel:
    """Error model of the gyro.

    Parameters
    ----------
    noise : float
        White noise σ per axis (rad/s) of one sample (as `AttitudeSmoother`'s ``gyro_noise``).
        The sample is held until the next one, so the angle noise over a hold h has variance
        σ²·h² and the process has the white-noise density σ²·h (rad²/s).
    bias_random_walk : float
        Bias random walk (rad/s/√s): b changes by N(0, q²·Δt) over Δt seconds.
    bias_initial : float
        1σ prior on the bias at the track start (rad/s).
    """

    noise: float
    bias_random_walk: float
    bias_initial: float

    def __post_init__(self) -> None:
        for name in ("noise", "bias_random_walk", "bias_initial"):
            object.__setattr__(self, name, positive(name, getattr(self, name)))


#: Default source models per source kind (the one place these numbers live).
#:
#: camera: absolute, 1° per axis (AprilTag pose at a few metres; `AttitudeSmoother`'s default).
#: imu: 0.1° white (the datasheet "resolution/noise" line of automotive/industrial AHRS such as
#: Xsens MTi-3, VectorNav VN-100, Bosch BNO055) plus a drift model: heading random walk
#: 2°/√min (datasheet heading accuracy of such units is 1–2° RMS in a clean field and worse
#: near steel and motors, where the error changes over tens of seconds as the vehicle moves:
#: a walk of 2°/√min reaches 1° in 15 s; a prior tighter than the source's real wander makes
#: the track follow the AHRS heading. Measured on tests/bench/accuracy_table.py's drives,
#: 60 s, seeds 10–12 (not the table's 0–2), against 0.5°/√min: drifting_severe 4–27 % lower
#: attitude error (city and aggressive; the heading error halves where the AHRS heading
#: wanders), drifting_mild 4–7 % higher; 3 and 5°/√min are within 2 % of 2), 10° initial
#: heading (magnetic heading near steel and motors is off by degrees to tens of degrees;
#: datasheets quote 1–2° only in a clean field),
#: tilt 4° stationary σ (datasheet dynamic roll/pitch accuracy 0.5–1°, several degrees in
#: sustained vehicle turns where accelerometer levelling takes centripetal acceleration for
#: gravity: a 2° σ made such turns 2–5σ events, and in camera gaps the track then followed
#: the AHRS tilt. Measured on seeds 10–14, not the table's: aggressive:drifting_severe seed 10
#: (30 s) 0.44° → 0.32° attitude error, seed 12 −5 %, seeds 11 and 13 +4 %, the other nine
#: drifting drives within ±1 %) with a 3 s time constant (the AHRS filter's levelling time
#: constant, seconds).
DEFAULT_SOURCE_MODELS: dict[str, SourceModel] = {
    "camera": SourceModel(sigma=1.0 * _DEG, drift=None),
    "imu": SourceModel(
        sigma=0.2 * _DEG,
        drift=DriftModel(
            heading_random_walk_deg_per_sqrt_min=2.0,
            heading_initial_deg=10.0,
            tilt_sigma_deg=4.0,
            tilt_time_constant_s=3.0,
        ),
    ),
}

#: Default gyro model: 0.01 rad/s per sample (`AttitudeSmoother`'s default), bias random walk
#: 2e-4 rad/s/√s (a MEMS gyro's bias wanders by ~0.1°/s over minutes: 2e-4·√100 s ≈ 0.11°/s),
#: initial bias 0.02 rad/s ≈ 1.1°/s (consumer/automotive MEMS turn-on bias, ±1–3°/s).
DEFAULT_GYRO_MODEL = GyroModel(noise=0.01, bias_random_walk=2e-4, bias_initial=0.02)

#: The default white σ (m/s) of one forward-speed sample (`fusion.SpeedSamples`): wheel-speed
#: signals on vehicle CAN buses resolve 0.01–0.06 km/h per bit and jitter by a few cm/s at a
#: steady speed; 0.05 m/s. A constant scale error (tyre radius) is not noise: the levelling
#: gain absorbs it.
DEFAULT_SPEED_NOISE = 0.05


# --------------------------------------------------------------------------------------
# small SO(3) helpers


def _hat(v: np.ndarray) -> np.ndarray:
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


#: Below this angle (rad) `right_jacobian` takes its coefficients' series (exact to
#: rounding there: the next terms are θ⁴/720 and θ⁴/5040).
RIGHT_JACOBIAN_SERIES = 1e-4


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_r(φ) = I − (1 − cos θ)/θ² φ^ + (θ − sin θ)/θ³ φ^², (M, 3) → (M, 3, 3).

    exp(φ + dφ) ≈ exp(φ) exp(J_r(φ) dφ).
    """
    theta2 = np.einsum("...i,...i->...", phi, phi)
    theta = np.sqrt(theta2)
    small = theta < RIGHT_JACOBIAN_SERIES
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / safe**3)
    h = _hat(phi)
    return np.eye(3) - a[..., None, None] * h + b[..., None, None] * (h @ h)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (M, 3, 3) of unit quaternions (M, 4), scalar last."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


# --------------------------------------------------------------------------------------
# input validation and the node grid


def gyro_gaps(
    gyro_times: np.ndarray, start: float, end: float, max_gap: float = MAX_GYRO_GAP
) -> np.ndarray:
    """Stretches of [start, end] the gyro does not cover within `max_gap`, shape (J, 2).

    A gap is two consecutive gyro samples more than `max_gap` apart (overlapping the span),
    or a span end more than `max_gap` from the nearest gyro sample inside the span.
    """
    g = np.asarray(gyro_times, dtype=float)
    if g.size == 0:
        return np.array([[start, end]])
    edges = np.concatenate([[min(start, g[0])], g, [max(end, g[-1])]])
    lo, hi = edges[:-1], edges[1:]
    # the virtual end points only count when they lie outside the sampled range
    long = hi - lo > max_gap
    long &= (hi > start) & (lo < end)
    out = np.stack([np.maximum(lo[long], start), np.minimum(hi[long], end)], axis=1)
    return out[out[:, 1] > out[:, 0]]


def _node_grid(start: float, end: float, spacing: float) -> np.ndarray:
    """Nodes start + k·spacing; the last interval is stretched to end exactly at `end`."""
    intervals = max(1, round((end - start) / spacing))
    tau = start + spacing * np.arange(intervals + 1)
    tau[-1] = end
    return tau


def _as_array(name: str, value: object, shape: tuple[int | None, ...]) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=False)
    ):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"Expected `{name}` to have shape {want}, got {a.shape}")
    finite = np.isfinite(a)
    if finite.all():  # the common case, without the per-row reduction below
        return a
    bad = np.flatnonzero(~finite.all(axis=tuple(range(1, a.ndim))))
    if bad.size:
        raise ValueError(f"Expected `{name}` to be finite, got NaN/inf at index {bad[0]}")
    return a


def _sorted(name: str, t: np.ndarray, strict: bool) -> None:
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0 if strict else step < 0)
    if bad.size:
        i = bad[0] + 1
        how = "strictly increasing" if strict else "sorted"
        raise ValueError(f"Expected `{name}` to be {how}, got {t[i]} after {t[i - 1]} at index {i}")


# --------------------------------------------------------------------------------------
# the problem


@dataclass
class _Gyro:
    """Gyro segments: the gyro held piecewise constant, split at every node time.

    Per segment only its start, the gyro sample it holds and its node interval are kept
    (16 B a segment); its length and rate are recomputed where needed (the kernels read
    ``rates[held]`` and ``start[s + 1] − start[s]``; `length` and `rate` build the arrays,
    for the oracles)."""

    start: np.ndarray  # (S,) segment start times
    held: np.ndarray  # (S,) int32, the gyro sample (index into `times`) of the segment
    interval: np.ndarray  # (S,) int32, node interval of the segment
    end: float  # the last segment's end (the last node time)
    noise_var: np.ndarray  # (K-1,) per-axis variance of the preintegrated angle noise
    times: np.ndarray  # (G,) the gyro samples the segments come from
    rates: np.ndarray  # (G, 3)

    @property
    def length(self) -> np.ndarray:
        """(S,) segment lengths."""
        return np.diff(np.append(self.start, self.end))

    @property
    def rate(self) -> np.ndarray:
        """(S, 3) raw gyro rate of each segment."""
        return self.rates[self.held]


@dataclass(frozen=True)
class _HeldGyro:
    """What `TrackSolution.attitude` needs of the gyro segments: the segment lengths, rates,
    node intervals and partial products are recomputed from these (`segment_products`)."""

    start: np.ndarray  # (S,) segment start times
    times: np.ndarray  # (G,) the gyro samples given (not copied)
    rates: np.ndarray  # (G, 3)
    noise_var: np.ndarray  # (K-1,)


def _gyro_segments(tau: np.ndarray, g: np.ndarray, w: np.ndarray, sigma: float) -> _Gyro:
    # Gyros faster than 1 / GYRO_GROUP_SPACING: the means of consecutive samples
    # (`gyro_groups`), each held from its group's first sample to the next group's: the
    # integral of the held samples over a group of equal spacings, with the noise of a
    # mean (σ²/count, `scale`).
    scale = np.empty(0)
    groups = gyro_groups(g, w, np.zeros(1, dtype=np.intp), np.array([g.size]))
    if groups is not None:
        first, _, w, size, _ = groups
        g = g[first]
        scale = 1.0 / size
    # segments: the node times and the gyro samples inside, merged (`gyro_segments`)
    start, length, j, interval = gyro_segments(tau, g)
    # Held sample: angle noise over a segment of length l of a hold h is l·n, var σ²·l·h
    # summed as a white process (density σ²·h), see GyroModel. The hold of the last gyro
    # sample is the typical one (the median spacing), needed only if a segment holds it.
    typical = 0.0
    if j[-1] == g.size - 1:
        hold = np.diff(g)
        typical = float(np.median(hold)) if hold.size else float(length.max())
    noise_var = sigma**2 * segment_noise(g, j, length, interval, typical, tau.size - 1, scale)
    del length
    return _Gyro(start, j, interval, float(tau[-1]), noise_var, g, w)


@dataclass
class _Orientation:
    """Orientation samples located on the node grid (fixed over the iterations).

    Per sample only its time, quaternion, source (the caller's arrays, not copied when
    they have the dtypes) and gyro segment are kept; its node interval, fraction w, time
    into the segment and variance are recomputed by the kernels from these
    (`locate_samples`' expressions; the properties build the arrays, for the oracles)."""

    quat: np.ndarray  # (N, 4) measured
    source: np.ndarray  # (N,) int32, index into `sources`
    t: np.ndarray  # (N,) sample times, sorted
    segment: np.ndarray  # (N,) int32, gyro segment containing the sample
    gyro: _Gyro
    tau: np.ndarray  # (K,)
    white_var: np.ndarray  # (S,) white σ² per source
    drift_of: np.ndarray  # (S,) per source its offset row: d, or D for absolute sources

    def _located(self) -> tuple:
        gy = self.gyro
        return locate_samples(
            self.t, gy.start, gy.interval, self.tau, gy.noise_var, self.white_var, self.source
        )

    @property
    def interval(self) -> np.ndarray:
        """(N,) node interval k of each sample."""
        return self.gyro.interval[self.segment]

    @property
    def frac(self) -> np.ndarray:
        """(N,) w = (t − τ_k)/Δ_k."""
        return self._located()[2]

    @property
    def into(self) -> np.ndarray:
        """(N,) t − segment start."""
        return self._located()[3]

    @property
    def var(self) -> np.ndarray:
        """(N,) white σ² plus the gyro's within-interval bridge variance."""
        return self._located()[4]

    @property
    def drift(self) -> np.ndarray:
        """(N,) index of the drifting source's offset, D for absolute sources."""
        return self.drift_of[self.source]


@dataclass
class _State:
    quat: np.ndarray  # (K, 4) node attitudes R̂_k
    bias: np.ndarray  # (K, 3)
    offset: np.ndarray  # (D + 1, K, 3); the last row stays zero (absolute sources)
    heading_ref: np.ndarray  # (D + 1,) ψ_d, R_meas = Rz(ψ_d) exp(δ) R_true; last row 0


def _interval_bias(state: _State) -> np.ndarray:
    """Interval bias (K-1, 3): the mean of its two nodes."""
    return 0.5 * (state.bias[:-1] + state.bias[1:])


def _interval_products(gy: _Gyro, state: _State, n_nodes: int):
    """Per-interval ΔR_k with the interval's bias (`interval_products`) and that bias."""
    bias_int = _interval_bias(state)
    dR = interval_products(gy.rates, gy.held, gy.start, gy.end, gy.interval, bias_int, n_nodes - 1)
    return dR, bias_int


def _preintegrate(gy: _Gyro, state: _State, n_nodes: int):
    """Segment-start partial products (S, 4) and per-interval ΔR_k with the interval's bias
    (`preintegrate`): what the solve recomputes on the fly; for the tests' oracles."""
    bias_int = _interval_bias(state)
    before, dR = preintegrate(gy.rate, gy.length, gy.interval, bias_int, n_nodes - 1)
    return before, dR, bias_int


@dataclass
class _Problem:
    tau: np.ndarray
    gyro: _Gyro
    orient: _Orientation
    sources: list[SourceModel]
    drifting: list[int]  # source index of each offset block
    gyro_model: GyroModel
    prior: tuple | None = None  # fixed-lag prior on node 0: (quat, bias, δ, info, grad, ψ)
    present: list[int] = field(default_factory=list)  # sources with samples
    names: list[str] = field(default_factory=list)  # source names for messages
    # Second solve of the levelling pass (`_relevel`): the world-frame tilt (x, y) the
    # levelling model predicts per drifting source and node (D, K, 2), around which the tilt
    # Gauss–Markov process runs; its σ per drifting source, node and heading-frame axis
    # (roll, pitch) (D, K, 2), the fit's residual plus the prediction's own uncertainty; the
    # yaw (K,) of that frame; the fitted τ per drifting source (D,).
    tilt_centre: np.ndarray | None = None
    tilt_sigma: np.ndarray | None = None
    tilt_yaw: np.ndarray | None = None
    tilt_tau: np.ndarray | None = None
    # the part of `tilt_centre` (D, K, 2, world frame) its fit drives by measured signals,
    # for the rate refinement's second channel (`TrackSolution.levelling_tilt`)
    rate_centre: np.ndarray | None = None
    # the last gate's d² median per source (the next one's guess, `_source_medians`)
    median_guess: dict[int, float] = field(default_factory=dict)
    # forward speed for the levelling fit: (times (S,), speed (S,), σ) or None
    speed: tuple | None = None
    # what `_relevel` fitted, one summary per drifting source (`TrackSolution.levelling`)
    levelling: list = field(default_factory=list)
    _counts: np.ndarray | None = field(default=None, repr=False)

    @property
    def source_counts(self) -> np.ndarray:
        """Orientation samples per source (S,)."""
        if self._counts is None:
            self._counts = np.bincount(self.orient.source, minlength=len(self.sources))
        return self._counts

    @property
    def n(self) -> int:
        return 6 + 3 * len(self.drifting)

    def reference(self, state: _State, dR: np.ndarray, bias_int, variance=None):
        """Gyro residuals r_k (K-1, 3) and the orientation residuals e_i (N, 3).

        r_k = log(ΔR_kᵀ R̂_kᵀ R̂_{k+1}) (body frame at τ_{k+1});
        e_i = log(exp(−δ̂(t_i)) Rz(−ψ) R_meas,i R̂(t_i)ᵀ) (world frame), with the reference
        R̂(t_i) = R̂_k P(t_i) exp(w_i r_k), P the partial gyro product from τ_k to t_i.
        With `variance` (the `predicted_variance` parts of a solve) also d²_i of the
        residuals as `normalised_squared`, in the same pass: r, e, d².
        """
        q = state.quat
        r = qlog(qmul(qconj(dR), qmul(qconj(q[:-1]), q[1:])))
        o, gy = self.orient, self.gyro
        args = (
            q, gy.rates, gy.held, gy.start, gy.end, gy.interval, bias_int, r, state.offset,
            state.heading_ref, o.quat, o.t, o.segment, self.tau, o.drift_of, o.source,
        )  # fmt: skip
        if variance is None:
            return r, orientation_residuals(*args)
        e, d2 = orientation_residuals_normalised(*args, gy.noise_var, o.white_var, *variance)
        return r, e, d2

    def assemble(self, state, dR, r, e, weight, upto: int | None = None):
        """Normal equations: diagonal (K, n, n), upper (K-1, n, n), gradient (K, n).

        With `upto` = j, only the factors of intervals < j and the first-node priors, over
        nodes 0…j (the part that marginalising nodes 0…j−1 eliminates, see
        `FixedLagTrackSolver`).
        """
        n, m = self.n, self.tau.size - 1
        upto = m if upto is None else upto
        dt = np.diff(self.tau)
        gm = self.gyro_model
        # gyro: r ≈ r0 + M (x_{k+1} − x_k) − J_b (db_k + db_{k+1})/2, M = R̂_{k+1}ᵀ,
        # J_b = −Δ_k J_r(log ΔR_k) (exact for a constant rate over the interval)
        # (`interval_jacobians` is `_quat_matrix(state.quat[1:]).transpose(0, 2, 1)` and
        # `-dt[:, None, None] * right_jacobian(qlog(dR))` in one loop)
        mt, jb = interval_jacobians(state.quat, dR, dt, QLOG_SMALL, RIGHT_JACOBIAN_SERIES)
        # offset processes per drifting source: δ_{k+1} − c δ_k ~ N(0, var)
        D = len(self.drifting)
        coef = np.ones((D, m, 3))
        info = np.empty((D, m, 3))
        for d, src in enumerate(self.drifting):
            model = self.sources[src].drift
            tc = model.tilt_time_constant_s if self.tilt_tau is None else self.tilt_tau[d]
            coef[d, :, :2] = np.exp(-dt / tc)[:, None]
            tilt = model.tilt_sigma**2 * -np.expm1(-2 * dt / tc)
            # with the levelling centre the tilt information is a full 2×2 block (per-axis σ
            # in the heading frame), added below instead
            info[d, :, :2] = 0.0 if self.tilt_sigma is not None else 1.0 / tilt[:, None]
            info[d, :, 2] = 1.0 / (model.heading_psd * dt)
        off = state.offset[:D]
        res = off[:, 1:] - coef * off[:, :-1]
        if self.tilt_centre is not None:  # the process runs around the levelling prediction
            c = self.tilt_centre
            res[:, :, :2] -= c[:, 1:] - coef[:, :, :2] * c[:, :-1]
        # orientation samples: e − [(1−w) u_k + w u_{k+1}], u = x + dδ_s (see _local_jacobian)
        o = self.orient
        gy = self.gyro
        sums, v0, v1 = accumulate(
            e, weight, o.t, o.segment, gy.start, gy.interval, self.tau, gy.noise_var,
            o.white_var, o.source, m,
        )  # fmt: skip
        source_drift = np.full(len(self.sources), -1, dtype=np.int64)
        source_drift[self.drifting] = np.arange(D)
        diag, upper, grad = assemble_intervals(
            n, upto, mt, jb, r, 1.0 / self.gyro.noise_var,
            state.bias[1:] - state.bias[:-1], 1.0 / (gm.bias_random_walk**2 * dt),
            coef, res, info, sums, v0, v1, source_drift,
        )  # fmt: skip
        if self.tilt_sigma is not None:
            self._add_tilt_blocks(diag, upper, grad, coef, res, upto, state.offset[:D, 0, :2])
        # priors at the first node
        gm = self.gyro_model
        if self.prior is None:
            for a in range(3):
                diag[0, 3 + a, 3 + a] += 1 / gm.bias_initial**2
                grad[0, 3 + a] += state.bias[0, a] / gm.bias_initial**2
            for d, s in enumerate(self.drifting):
                model = self.sources[s].drift
                for a in range(3):
                    if a < 2 and self.tilt_sigma is not None:
                        continue  # `_add_tilt_blocks` has the first node's tilt prior
                    var = model.heading_initial**2 if a == 2 else model.tilt_sigma**2
                    # the prior is on the whole heading offset ψ_d + δ_z
                    total = state.offset[d, 0, a] + (state.heading_ref[d] if a == 2 else 0.0)
                    diag[0, 6 + 3 * d + a, 6 + 3 * d + a] += 1 / var
                    grad[0, 6 + 3 * d + a] += total / var
        else:
            pq, pb, poff, pinfo, pgrad, _ = self.prior
            dz = np.concatenate(
                [qlog(qmul(state.quat[0], qconj(pq))), state.bias[0] - pb]
                + [state.offset[d, 0] - poff[d] for d in range(len(self.drifting))]
            )
            diag[0] += pinfo
            grad[0] += pinfo @ dz - pgrad
        return diag, upper, grad

    def _add_tilt_blocks(self, diag, upper, grad, coef, res, upto, offset0) -> None:
        """The tilt processes around the levelling centre, intervals < `upto`, and (without a
        fixed-lag prior) the first node's stationary prior: per-axis σ in the heading frame
        at the node's yaw ψ, so the information in the world frame is Rz(ψ) diag(1/v) Rz(ψ)ᵀ.
        """
        c, s = np.cos(self.tilt_yaw), np.sin(self.tilt_yaw)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (K, 2, 2)
        for d in range(len(self.drifting)):
            cols = slice(6 + 3 * d, 8 + 3 * d)
            var = self.tilt_sigma[d] ** 2  # (K, 2)
            a = coef[d, :upto, 0]
            v = 0.5 * (var[:-1] + var[1:])[:upto] * (1.0 - a * a)[:, None]
            W = np.einsum("kij,kj,klj->kil", rot[:upto], 1.0 / v, rot[:upto])
            rho = res[d, :upto, :2]
            Wr = np.einsum("kij,kj->ki", W, rho)
            diag[:upto, cols, cols] += (a * a)[:, None, None] * W
            diag[1 : upto + 1, cols, cols] += W
            upper[:upto, cols, cols] -= a[:, None, None] * W
            grad[:upto, cols] -= a[:, None] * Wr
            grad[1 : upto + 1, cols] += Wr
            if self.prior is None:
                # The levelling filter's state at the track's start is not observed: before
                # the first absolute sample the first solve's offsets carry the gyro bias's
                # ambiguity, and the fit's e₀ follows them. Its error decays with τ, as the
                # process's own; the first node keeps the drift model's stationary σ (the
                # first solve's prior), so the second solve finds that transient from data.
                start = np.maximum(var[0], self.sources[self.drifting[d]].drift.tilt_sigma ** 2)
                W0 = rot[0] @ np.diag(1.0 / start) @ rot[0].T
                dev = offset0[d] - self.tilt_centre[d, 0]
                diag[0, cols, cols] += W0
                grad[0, cols] += W0 @ dev

    def _local_jacobian(self, state: _State, s: int):
        """E per interval (K-1, 3, c) and the node-local columns of (x, δ_s): e ≈ E (x, dδ).

        E = [I, I] for a drifting source, not [I, J_r(δ̂)]: with the exact Jacobian,
        Gauss–Newton reads the curvature of the heading null manifold (a world heading turn
        rotates the tilt offsets, which the isotropic tilt prior does not penalise) as
        information — measured on an IMU-only track: heading σ 2.7° instead of the prior's
        10°. The residual itself is exact, so the fixed point moves by O(|δ̂|·|e|/2) only
        (~0.005° at a 3° offset and 0.1° noise).
        """
        m = self.tau.size - 1
        if s not in self.drifting:
            return np.broadcast_to(np.eye(3), (m, 3, 3)), np.arange(3)
        d = self.drifting.index(s)
        emat = np.broadcast_to(np.hstack([np.eye(3), np.eye(3)]), (m, 3, 6))
        return emat, np.r_[0:3, 6 + 3 * d : 9 + 3 * d]

    def normalised_squared(self, state, e, cov, cov_next) -> np.ndarray:
        """d²_i (N,): e_i normalised per axis by its predicted variance σ² + Var(u(t_i)).

        Var(u(t_i)) from E Σ Eᵀ at the interval's nodes (`predicted_variance`; E as
        `_local_jacobian`)."""
        o = self.orient
        parts = self.predicted_variance(cov, cov_next)
        gy = self.gyro
        return normalised_squared(
            e, o.t, o.segment, gy.start, gy.interval, self.tau, gy.noise_var, o.white_var,
            o.source, *parts,
        )  # fmt: skip

    def predicted_variance(self, cov, cov_next) -> np.ndarray:
        """`predicted_variance` parts (3, K-1, S, 3) of a solve's covariances."""
        return predicted_variance(cov, cov_next, self._drift_columns(), self._present_mask())

    def _drift_columns(self) -> np.ndarray:
        """Per source, the first state column of its offset δ (6 + 3d), −1 if absolute."""
        cols = np.full(len(self.sources), -1, dtype=np.int64)
        for d, s in enumerate(self.drifting):
            cols[s] = 6 + 3 * d
        return cols

    def _present_mask(self) -> np.ndarray:
        mask = np.zeros(len(self.sources), dtype=np.bool_)
        mask[self.present] = True
        return mask


# --------------------------------------------------------------------------------------
# the result


@dataclass(frozen=True, eq=False)
class LevellingSummary:
    """What the levelling fit (`fusion.smoother._levelling`) found for one drifting source in
    one track (`TrackSolution.levelling`).

    Attributes
    ----------
    source : index of the source (as `TrackSolution.drifting`'s entries; for
        `AttitudeSmoother` results, into ``config.source_models`` in its order).
    gain : fitted levelling gain k (0: perfect levelling, 1: pure accelerometer levelling).
    time_constant : the levelling filter's τ (s) chosen from `LEVELLING_TIME_CONSTANTS`.
    misalignment : (3,) fitted mounting misalignment (rad): the constant roll and pitch
        errors, and the heading part m_z found through the tilt (NaN where it is not
        estimated: without a speed input, or where the vehicle's pitch exceeds
        `EULER_PITCH_LIMIT`).
    tilt_sigma : (2,) σ (rad) of the tilt process around the prediction in the second solve,
        mean over the nodes (roll, pitch).
    speed_samples : forward-speed samples the fit used (0: the speed was inferred from the
        tilt in turns).
    """

    source: int
    gain: float
    time_constant: float
    misalignment: np.ndarray
    tilt_sigma: np.ndarray
    speed_samples: int


@dataclass(frozen=True)
class TrackSolution:
    """Solved slow states of one track; every method refuses times outside the track.

    Attributes
    ----------
    node_times : (K,) node times τ_k (first and last orientation sample at the ends).
    node_quat : (K, 4) node attitudes, scalar last.
    node_bias : (K, 3) body-frame gyro bias (rad/s).
    node_offset : (D, K, 3) offsets of the drifting sources (world-frame rotation vectors,
        R_meas = exp(offset) R_true), in `drifting` order (rad).
    node_cov : (K, n, n) marginal covariance of the node state [x, b, δ₁, …] (world-frame
        attitude error x, rad; bias, rad/s; offsets, rad).
    node_cov_next : (K-1, n, n) covariance between consecutive nodes.
    drifting : source indices of the offset blocks.
    inlier : (N,) bool, orientation samples that passed the gate.
    normalised_residual : (N,) Mahalanobis norm of each sample's residual (σ units) under
        its predicted covariance (sample σ² + marginal variance of the state at t_i).
    iterations : Gauss–Newton iterations run.
    gate_scale : (S,) per source, the factor (≥ 1) its gate radius was widened by because its
        median residual exceeded the stated σ (1 = the model's gate; see `_gate`).
    bridge_sigma_exceeded : (J, 2) time intervals inside all-source gaps where the attitude
        σ added by gyro bridging exceeds `max_bridge_sigma` on some world axis.
    unobservable_heading : source indices whose heading offset had no absolute reference.
    levelling : one `LevellingSummary` per drifting source whose tilt the levelling model
        described in this track (empty: the Gauss–Markov model alone).

    The gyro samples the solve was given are referenced, not copied (`attitude` integrates
    them between the nodes): modifying them afterwards changes `attitude`.
    """

    node_times: np.ndarray
    node_quat: np.ndarray
    node_bias: np.ndarray
    node_offset: np.ndarray
    node_cov: np.ndarray
    node_cov_next: np.ndarray
    drifting: tuple[int, ...]
    inlier: np.ndarray
    normalised_residual: np.ndarray
    iterations: int
    gate_scale: np.ndarray
    bridge_sigma_exceeded: np.ndarray
    unobservable_heading: tuple[int, ...]
    _gyro: _HeldGyro = field(repr=False)
    _delta: np.ndarray = field(repr=False)  # (D, K, 3) offsets less the heading reference
    _heading_ref: np.ndarray = field(repr=False)  # (D,)
    _gyro_residual: np.ndarray = field(repr=False)
    _bias_interval: np.ndarray = field(repr=False)
    levelling: tuple[LevellingSummary, ...] = ()
    _rate_centre: np.ndarray | None = field(default=None, repr=False)  # (D, K, 2) or None

    @property
    def start(self) -> float:
        return float(self.node_times[0])

    @property
    def end(self) -> float:
        return float(self.node_times[-1])

    def _locate(self, t: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = self._inside(t)
        k = np.clip(
            np.searchsorted(self.node_times, t, side="right") - 1, 0, self.node_times.size - 2
        )
        w = (t - self.node_times[k]) / (self.node_times[k + 1] - self.node_times[k])
        return t, k, w

    def _inside(self, t: object) -> np.ndarray:
        """`t` as a float array (M,), checked to lie inside the track."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"Expected `t` to have shape (M,), got {t.shape}")
        if t.size and t.min() >= self.start and t.max() <= self.end:  # (NaN fails these)
            return t
        bad = np.flatnonzero(~((t >= self.start) & (t <= self.end)))
        if bad.size:
            i = bad[0]
            raise ValueError(
                f"Expected `t` inside the track [{self.start}, {self.end}], got {t[i]} at "
                f"index {i} (no extrapolation)"
            )
        return t

    def attitude(self, t: object) -> np.ndarray:
        """Attitude quaternions (M, 4) at times `t` (M,): gyro-propagated from the node before."""
        t, k, w = self._locate(t)
        gy, tau = self._gyro, self.node_times
        seg = np.clip(np.searchsorted(gy.start, t, side="right") - 1, 0, gy.start.size - 1)
        # as `_gyro_segments`: the node interval of each segment, its first segment
        interval = np.clip(np.searchsorted(tau, gy.start[seg], side="right") - 1, 0, tau.size - 2)
        first = np.searchsorted(gy.start, tau[:-1])
        before = segment_products(
            gy.times, gy.rates, gy.start, tau[-1], first, interval, self._bias_interval, seg
        )
        # the gyro sample held in each segment, as `_gyro_segments`
        held = np.clip(
            np.searchsorted(gy.times, gy.start[seg], side="right") - 1, 0, gy.times.size - 1
        )
        part = qmul(
            before,
            qexp((gy.rates[held] - self._bias_interval[interval]) * (t - gy.start[seg])[:, None]),
        )
        q = qmul(qmul(self.node_quat[k], part), qexp(w[:, None] * self._gyro_residual[k]))
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    def _interp_cov(self, k, w, cols) -> np.ndarray:
        a = self.node_cov[k][:, cols[:, None], cols[None, :]]
        b = self.node_cov[k + 1][:, cols[:, None], cols[None, :]]
        c = self.node_cov_next[k][:, cols[:, None], cols[None, :]]
        w = w[:, None, None]
        return (1 - w) ** 2 * a + w**2 * b + w * (1 - w) * (c + c.transpose(0, 2, 1))

    def attitude_covariance(self, t: object, frame: str = "world") -> np.ndarray:
        """Attitude error covariance (M, 3, 3) at `t`, world frame (x = exp(e) x̂) or body."""
        t, k, w = self._locate(t)
        cov = self._interp_cov(k, w, np.arange(3))
        bridge = self._gyro.noise_var[k] * w * (1 - w)  # gyro noise between the nodes
        cov = cov + bridge[:, None, None] * np.eye(3)
        if frame == "world":
            return cov
        if frame != "body":
            raise ValueError(f'Expected `frame` to be "world" or "body", got {frame!r}')
        r = _quat_matrix(self.attitude(t))
        return r.transpose(0, 2, 1) @ cov @ r

    def attitude_sigma(self, t: object, frame: str = "world") -> np.ndarray:
        """1σ (M, 3) of the attitude error per axis (rad), world frame by default."""
        return np.sqrt(np.diagonal(self.attitude_covariance(t, frame), axis1=1, axis2=2))

    def bias(self, t: object) -> np.ndarray:
        """Gyro bias (M, 3), body frame, rad/s, linear between nodes."""
        return node_interpolate(self._inside(t), self.node_times, self.node_bias)

    def bias_sigma(self, t: object) -> np.ndarray:
        """1σ (M, 3) of the gyro bias (rad/s)."""
        _, k, w = self._locate(t)
        return np.sqrt(np.diagonal(self._interp_cov(k, w, np.arange(3, 6)), axis1=1, axis2=2))

    def _drift_index(self, source: int) -> int:
        if source not in self.drifting:
            raise ValueError(
                f"Expected `source` to be a drifting source {list(self.drifting)}, got {source}"
            )
        return self.drifting.index(source)

    def offset(self, source: int, t: object) -> np.ndarray:
        """Offset (M, 3) of drifting source `source`: the world-frame rotation vector of
        Rz(ψ) exp(δ(t)), R_meas = offset · R_true (rad)."""
        d = self._drift_index(source)
        small = node_interpolate(self._inside(t), self.node_times, self._delta[d])
        return _total_offset(small[None], self._heading_ref[d : d + 1])[0]

    def offset_sigma(self, source: int, t: object) -> np.ndarray:
        """1σ (M, 3) of the offset of drifting source `source` (rad)."""
        d = self._drift_index(source)
        _, k, w = self._locate(t)
        cols = np.arange(6 + 3 * d, 9 + 3 * d)
        return np.sqrt(np.diagonal(self._interp_cov(k, w, cols), axis1=1, axis2=2))

    def levelling_tilt(self, source: int, t: object) -> np.ndarray | None:
        """The tilt part of drifting source `source`'s offset that its levelling fit
        predicts from measured signals (M, 3), as the world-frame rotation vector
        Rz(ψ)·(T_x, T_y, 0) (heading reference ψ applied, linear between nodes), or None
        where the source had no levelling fit in this track.

        With a speed input it is the whole prediction (the second solve's tilt centre);
        without one its roll only (the yaw rate times the speed inferred in turns): the
        pitch prediction there repeats the first solve's pitch offset. It is the mechanism
        alone, not the solved offset: removed from the source's samples it leaves their own
        fast content, which the solved offset (following the gyro-propagated attitude at
        0.1–2 Hz) would replace by the gyro's.
        """
        d = self._drift_index(source)
        if self._rate_centre is None or all(s.source != source for s in self.levelling):
            return None
        tilt = node_interpolate(self._inside(t), self.node_times, self._rate_centre[d])
        world = heading_frame(np.full(len(tilt), self._heading_ref[d]), tilt, inverse=True)
        return np.column_stack([world, np.zeros(len(tilt))])

    def correct_orientation(self, t: object, quats: np.ndarray, source: int) -> np.ndarray:
        """offset(t)⁻¹ R_meas (M, 4): a drifting source's samples with the offset removed."""
        q = np.asarray(quats, dtype=float)
        return qmul(qexp(-self.offset(source, t)), q)

    def correct_gyro(self, t: object, rates: np.ndarray) -> np.ndarray:
        """ω − b̂(t) (M, 3)."""
        out = np.array(rates, dtype=float)  # a copy: ω − b̂ in place below
        out -= self.bias(t)
        return out


# --------------------------------------------------------------------------------------
# the solve


def _initial_state(
    problem: _Problem, t_or: np.ndarray, n_drift: int, anchor: np.ndarray | None = None
) -> _State:
    """Node attitudes from the nearest orientation sample (the densest source preferred),
    gyro-propagated from the previous node where no sample is within half a spacing;
    `anchor` fixes the first node (the fixed-lag prior's mean)."""
    tau = problem.tau
    o = problem.orient
    K = tau.size
    counts = np.bincount(o.source, minlength=len(problem.sources))
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (K, 1))
    have = np.zeros(K, dtype=bool)
    half = 0.5 * np.diff(tau).min()
    if anchor is not None:
        quat[0] = anchor
        have[0] = True
    for s in np.argsort(-counts, kind="stable"):
        if counts[s] == 0:
            continue
        sel = np.flatnonzero(o.source == s)
        ts = t_or[sel]
        j = np.clip(np.searchsorted(ts, tau), 1, ts.size - 1) if ts.size > 1 else np.zeros(K, int)
        if ts.size > 1:
            j = np.where(np.abs(ts[j - 1] - tau) < np.abs(ts[j] - tau), j - 1, j)
        near = (np.abs(ts[j] - tau) <= half) & ~have
        quat[near] = o.quat[sel[j[near]]]
        have |= near
    state = _State(quat, np.zeros((K, 3)), np.zeros((n_drift + 1, K, 3)), np.zeros(n_drift + 1))
    if not have.all():
        dR, _ = _interval_products(problem.gyro, state, K)
        # chain: node k = anchor ⊗ ΔR ⋯ from the last node with a sample
        reset = np.where(have[:-1], np.arange(K - 1), -1)
        _, after = quat_chain(quat, dR, reset)
        fill = np.flatnonzero(~have)
        quat[fill] = after[fill - 1]
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return state


def _bridge_exceeded(tau: np.ndarray, interval: np.ndarray, cov: np.ndarray, limit: float):
    """Stretches (J, 2) inside all-source gaps where bridging adds more than `limit` of σ.

    A node is bridged when neither adjacent interval holds an orientation sample; a run of
    bridged nodes is one gap, its reference variance the smaller of the two nodes bounding
    it (per axis). Vectorised over nodes (sparse sources make many short gaps).
    """
    K = tau.size
    count = np.bincount(interval, minlength=K - 1)
    has = np.zeros(K, dtype=bool)
    has[:-1] |= count > 0
    has[1:] |= count > 0
    bridged = ~has
    if not bridged.any():
        return np.zeros((0, 2))
    edges = np.diff(np.r_[0, bridged.astype(np.int8), 0])
    first, last = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    var = np.diagonal(cov[:, :3, :3], axis1=1, axis2=2)  # (K, 3)
    ref = np.minimum(var[np.maximum(first - 1, 0)], var[np.minimum(last + 1, K - 1)])
    run = np.cumsum(edges[:-1] == 1) - 1  # run index of each node (valid where bridged)
    nodes = np.flatnonzero(bridged)
    added = np.sqrt(np.maximum(var[nodes] - ref[run[nodes]], 0.0)).max(axis=1)
    over = nodes[added > limit]
    if over.size == 0:
        return np.zeros((0, 2))
    _, start = np.unique(run[over], return_index=True)
    stop = np.r_[start[1:], over.size] - 1
    return np.column_stack([tau[over[start]], tau[over[stop]]])


def solve_track(
    gyro_times: np.ndarray,
    gyro_rates: np.ndarray,
    orientation_times: np.ndarray,
    orientation_quats: np.ndarray,
    orientation_source: np.ndarray,
    sources: Sequence[SourceModel],
    gyro: GyroModel = DEFAULT_GYRO_MODEL,
    *,
    node_spacing: float = DEFAULT_NODE_SPACING,
    robust: str | None = "gate",
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    max_gyro_gap: float = MAX_GYRO_GAP,
    max_bridge_sigma: float = MAX_BRIDGE_SIGMA,
    source_names: Sequence[str] | None = None,
    levelling: bool = True,
    speed: tuple[np.ndarray, np.ndarray, float] | None = None,
    _prior: tuple | None = None,
    _build_only: bool = False,
    _start: float | None = None,
    _warn_gate_scale: bool = True,
) -> TrackSolution:
    """Solve the slow states (attitude, gyro bias, drifting-source offsets) of one track.

    Parameters
    ----------
    gyro_times : (G,) sorted, strictly increasing (s).
    gyro_rates : (G, 3) body-frame angular rate (rad/s).
    orientation_times : (N,) sorted (s), N ≥ 2, first < last; the track is their span.
    orientation_quats : (N, 4) measured attitude (body → world), scalar last.
    orientation_source : (N,) int index into `sources`.
    sources : sequence of SourceModel.
    gyro : GyroModel.
    node_spacing : node spacing (s), default `DEFAULT_NODE_SPACING`.
    robust : ``"gate"`` (default: `HUBER_ITERATIONS` Huber warm-up iterations, then the hard
        χ²(3) gate at `GATE_THRESHOLD` relative to the model, iterated to a fixed mask) or
        ``None`` (plain least squares, every sample an inlier).
    max_iterations : Gauss–Newton iterations at most.
    max_gyro_gap : longest gyro gap bridged (s), see `gyro_gaps`; longer raises GyroGapError.
    max_bridge_sigma : bridge limit (rad) reported in `TrackSolution.bridge_sigma_exceeded`.
    source_names : names of the sources for messages (default "source <i>").
    levelling : fit the accelerometer-levelling model of drifting sources' tilt
        (`fusion.smoother._levelling`) after the first solve and solve again with the tilt
        processes centred on its prediction (default); False keeps the Gauss–Markov model.
    speed : (times (S,), speed (S,), noise), optional
        Forward speed samples (s, m/s) and their white σ (m/s) for the levelling fit
        (`fusion.smoother._levelling.fit_levelling`'s ``speed``). With it the second solve's
        tilt σ is the RMS of the first solve's offsets about the prediction: the speed makes
        the mechanism's drive a measurement, not an inference from the tilt offsets
        (``docs/track.md``).

    Returns
    -------
    TrackSolution
        It refers to `gyro_times` and `gyro_rates` (float64 arrays are not copied):
        `TrackSolution.attitude` reads them, so they must not be modified while it is used.

    Warns
    -----
    UnobservableHeadingWarning
        Once, naming the drifting sources, when no absolute source has a sample in the track.
    """
    spacing = positive("node_spacing", node_spacing)
    max_bridge_sigma = positive("max_bridge_sigma", max_bridge_sigma)
    max_gyro_gap = positive("max_gyro_gap", max_gyro_gap)
    if robust not in ("gate", None):
        raise ValueError(f'Expected `robust` to be "gate" or None, got {robust!r}')
    sources = list(sources)
    for i, s in enumerate(sources):
        if not isinstance(s, SourceModel):
            raise TypeError(f"Expected `sources[{i}]` to be a SourceModel, got {s!r}")
    if not isinstance(gyro, GyroModel):
        raise TypeError(f"Expected `gyro` to be a GyroModel, got {gyro!r}")
    names = (
        list(source_names)
        if source_names is not None
        else [f"source {i}" for i in range(len(sources))]
    )
    g = _as_array("gyro_times", gyro_times, (None,))
    w = _as_array("gyro_rates", gyro_rates, (g.size, 3))
    _sorted("gyro_times", g, strict=True)
    t_or = _as_array("orientation_times", orientation_times, (None,))
    q_or = _as_array("orientation_quats", orientation_quats, (t_or.size, 4))
    src = np.asarray(orientation_source)
    if src.shape != t_or.shape or not np.issubdtype(src.dtype, np.integer):
        raise ValueError(
            f"Expected `orientation_source` to be integers of shape {t_or.shape}, got "
            f"{src.dtype} {src.shape}"
        )
    bad = np.flatnonzero((src < 0) | (src >= len(sources)))
    if bad.size:
        raise ValueError(
            f"Expected `orientation_source` in [0, {len(sources)}), got {src[bad[0]]} at index "
            f"{bad[0]}"
        )
    _sorted("orientation_times", t_or, strict=False)
    if t_or.size < 2 or t_or[-1] <= t_or[0]:
        raise ValueError("Expected at least two orientation samples at distinct times in the track")
    norm = quat_norms(q_or)  # np.linalg.norm(q_or, axis=1), bit for bit
    bad = np.flatnonzero(np.abs(norm - 1) > 1e-6)
    if bad.size:
        raise ValueError(
            f"Expected `orientation_quats` to be unit quaternions, got norm {norm[bad[0]]:.9g} at "
            f"index {bad[0]}"
        )
    if g.size + t_or.size >= _MAX_INDEX:  # segments ≤ gyro samples + nodes ≤ this
        raise ValueError(
            f"Expected fewer than {_MAX_INDEX} gyro + orientation samples in one track, got "
            f"{g.size} + {t_or.size}"
        )
    start, end = float(t_or[0]), float(t_or[-1])
    if _start is not None:
        start = float(_start)
    gaps = gyro_gaps(g, start, end, max_gyro_gap)
    if gaps.size:
        raise GyroGapError(
            f"Expected the gyro to cover the track [{start}, {end}] with gaps ≤ {max_gyro_gap} s, "
            f"got {len(gaps)} gap(s), the first from {gaps[0, 0]} to {gaps[0, 1]}"
        )

    drifting = [i for i, s in enumerate(sources) if s.drift is not None]
    present = [int(v) for v in np.flatnonzero(np.bincount(src, minlength=len(sources)))]
    absolute_present = any(sources[s].drift is None for s in present)
    unobservable = tuple(d for d in drifting if not absolute_present and np.any(src == d))
    if unobservable and _prior is None:
        warnings.warn(
            UnobservableHeadingWarning(
                "Heading offset of drifting source(s) "
                + ", ".join(repr(names[d]) for d in unobservable)
                + " is unobservable: no absolute source in the track; its σ is the prior's"
            ),
            stacklevel=2,
        )

    tau = _node_grid(start, end, spacing)
    gy = _gyro_segments(tau, g, w, gyro.noise)
    # per sample its gyro segment; interval, w, time into the segment and variance (white σ²
    # plus the gyro's Brownian bridge between the nodes) are recomputed by the kernels
    drift_of = np.full(len(sources), len(drifting))
    drift_of[drifting] = np.arange(len(drifting))
    orient = _Orientation(
        # Unit to rounding (scipy's Rotation output is): used as given, not copied; the
        # (N, 4) quaternions are the solve's largest per-sample input (0.45× the fit's input).
        quat=q_or if np.abs(norm - 1).max() <= UNIT_ROUNDING else q_or / norm[:, None],
        source=src.astype(_INDEX, copy=False),
        t=t_or,
        segment=segment_index(t_or, gy.start),
        gyro=gy,
        tau=tau,
        white_var=np.square([s.sigma for s in sources]),
        drift_of=drift_of,
    )
    del norm
    problem = _Problem(tau, gy, orient, sources, drifting, gyro, _prior, present, names)
    problem.speed = _speed_input(speed)
    state = _initial_state(problem, t_or, len(drifting), None if _prior is None else _prior[0])
    if _prior is not None:
        state.bias[:] = _prior[1]
        state.offset[: len(drifting)] = _prior[2][:, None, :]
        state.heading_ref[: len(drifting)] = _prior[5]
    if _build_only:
        return problem, state  # type: ignore[return-value]
    sol = _iterate(
        problem, state, robust, max_iterations, max_bridge_sigma, unobservable, t_or,
        _warn_gate_scale,
    )  # fmt: skip
    if levelling:
        sol = _level_and_solve(
            problem, state, sol, robust, max_iterations, max_bridge_sigma, unobservable, t_or,
            _warn_gate_scale,
        )  # fmt: skip
    return sol


def _level_and_solve(problem, state, sol, *iterate_args) -> TrackSolution:
    """The levelling passes after a first solve `sol` (`_relevel`): fit, solve again around
    the prediction, fit again on that solve's offsets and solve a third time (`_iterate`
    with `iterate_args` after the problem and state). Returns the last solution.

    The second fit is one more round of the alternation between the track solve and the
    levelling fit: before the first and after the last absolute sample the first solve's
    tilt offsets carry the gyro bias's ambiguity (the fit's start follows them, e8.md);
    the second solve's are drawn to the mechanism. Measured with speed (60 s, held-out
    seeds 10–12, attitude RMS): city:drifting_mild 0.0846° → 0.0838°, city:drifting_severe
    0.1452° → 0.1413°, aggressive:drifting_severe 0.1542° → 0.1527°; 30 s, seeds 10–11:
    0.1012° → 0.1007°, 0.1392° → 0.1355°, 0.1523° → 0.1239°; more rounds gained nothing.
    """
    for refit in (False, True):
        if not _relevel(problem, state, sol, refit=refit):
            break
        start = _GateStart.of(sol)
        sol = None  # the previous solve's covariances: not alive beside the next
        sol = _iterate(problem, state, *iterate_args, start=start)
    return sol


def _solve(diag, upper, rhs, want_cov: bool, overwrite: bool = False):
    """`solve_block_tridiagonal` on the Jacobi-scaled system D^-½ A D^-½.

    The unknowns span many orders of magnitude of information (at 1 kHz the gyro factor
    gives ~1e11 rad⁻², a tilt prior ~1e4; a bias prior of 1e-9 rad/s, used to switch the bias
    off, 1e18): unscaled, rounding in the Schur complements can push a pivot below zero
    although A is positive definite. The scaling costs O(K n²) and returns the same
    solution, inverse blocks and last pivot in the original variables. With `overwrite`
    `diag` and `upper` are scaled in place and become the covariance blocks (see
    `solve_scaled`): no copies of the system.
    """
    return solve_scaled(diag, upper, rhs, want_cov, overwrite)


def _total_offset(delta: np.ndarray, heading_ref: np.ndarray) -> np.ndarray:
    """Whole offsets log(Rz(ψ_d) exp(δ)) (D, M, 3) from the small parts δ (D, M, 3)."""
    out = np.empty_like(delta)
    for d in range(delta.shape[0]):
        rz = np.array([0.0, 0.0, math.sin(0.5 * heading_ref[d]), math.cos(0.5 * heading_ref[d])])
        out[d] = qlog(qmul(rz, qexp(delta[d])))
    return out


def _recentre_heading(problem: _Problem, state: _State) -> None:
    """Move each drifting source's mean heading offset into its exact reference ψ_d.

    An AHRS without magnetometer reports heading from its power-on direction: offsets of
    tens of degrees or more. Kept in δ they would make the Jacobian I (see
    `_Problem._local_jacobian`) a poor one and GN slow (a 90° offset left 3 % of the IMU
    samples gated after 8 iterations); as an exact rotation Rz(ψ_d) they cost nothing and δ
    stays a few degrees. Done in the warm-up only, so the fixed point has a fixed ψ_d.
    """
    if problem.prior is not None:
        return  # the fixed-lag prior is expressed relative to the inherited ψ_d
    for d in range(len(problem.drifting)):
        c = float(state.offset[d, :, 2].mean())
        if abs(c) > HEADING_RECENTRE:
            state.heading_ref[d] += c
            state.offset[d, :, 2] -= c


def _gate(problem: _Problem, d2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inlier mask (N,) and per-source variance scale (S,) of the χ²(3) gate.

    The threshold is `GATE_THRESHOLD` × max(1, median(d²) / median of χ²(3)) per source: with
    the stated σ right the median term is ≈ 1 and the gate is the model's; a σ stated too
    small (e.g. a datasheet figure for another unit) would otherwise reject good samples
    wholesale (σ half the truth: 15 % at p = 1e-4). The median ignores up to half outliers.
    """
    src = problem.orient.source
    scale = np.ones(len(problem.sources))
    for s, median in _source_medians(problem, d2).items():
        scale[s] = max(1.0, median / CHI2_3_MEDIAN)
    mask = gate_mask(d2, src, GATE_THRESHOLD * scale)  # d2 <= GATE_THRESHOLD * scale[src]
    if not mask.any():
        # nothing would anchor the attitude: say so rather than fail in the factorisation
        raise ValueError(
            f"Every orientation sample of the track [{problem.tau[0]}, {problem.tau[-1]}] "
            f"failed the outlier gate (smallest normalised residual {np.sqrt(d2.min()):.3g}σ)"
        )
    return mask, scale


#: Sources with fewer samples than this get their median by `np.median` directly.
MEDIAN_BAND_MIN = 8192
#: Half-width of the band around a median's guess (relative) that `_source_medians` selects
#: in: about 5 % of χ²(3) samples lie in it.
MEDIAN_BAND = 0.05
#: Stride of the subsample whose median is the first guess.
MEDIAN_GUESS_STRIDE = 16


def _source_medians(problem: _Problem, d2: np.ndarray) -> dict[int, float]:
    """``np.median(d2[source == s])`` per present source, exactly, selecting only in a
    band around a guess (the source's median at the previous gate call, else a subsample's):
    where the band holds the middle order statistic(s) (counted), those are the ones
    `np.median` averages, found by partitioning the band alone; else `np.median` itself."""
    src = problem.orient.source
    counts = problem.source_counts
    guess = problem.median_guess
    big = [s for s in problem.present if counts[s] >= MEDIAN_BAND_MIN]
    out: dict[int, float] = {}
    for s in big:
        if s in guess:
            g = guess[s]
        else:
            sub = d2[::MEDIAN_GUESS_STRIDE][src[::MEDIAN_GUESS_STRIDE] == s]
            g = float(np.median(sub)) if sub.size else math.nan
        if not math.isfinite(g):
            continue
        below, inside, nan, band = band_counts(
            d2, src, s, g * (1.0 - MEDIAN_BAND), g * (1.0 + MEDIAN_BAND)
        )
        n = int(counts[s])
        kth = [n // 2 - 1, n // 2] if n % 2 == 0 else [n // 2]
        first, last = kth[0] - below, kth[-1] - below
        if nan or first < 0 or last >= inside:
            continue  # the band misses the middle (or NaN): np.median below
        part = np.partition(band, [first, last])
        # as np.median: the middle value, or the mean of the two middle ones
        out[s] = float(np.mean(part[first : last + 1]))
    for s in problem.present:
        if s not in out:
            out[s] = float(np.median(d2[src == s]))
    problem.median_guess = {s: out[s] for s in big}
    return out


def _residuals(problem: _Problem, state: _State, variance=None):
    """ΔR_k, interval biases, gyro and orientation residuals at `state` (and with `variance`
    their d², see `_Problem.reference`); the (S, 4) partial products are never stored (the
    residual kernels rebuild them segment by segment; the solution recomputes the few it
    needs)."""
    dR, bias_int = _interval_products(problem.gyro, state, problem.tau.size)
    return dR, bias_int, *problem.reference(state, dR, bias_int, variance)


def _yaw(quat: np.ndarray) -> np.ndarray:
    """Heading ψ (K,) of body → world attitudes (K, 4), scalar last (ZYX yaw)."""
    x, y, z, w = quat.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _speed_input(speed) -> tuple | None:
    """`solve_track`'s ``speed`` checked: (times (S,), speed (S,) finite, σ > 0) or None."""
    if speed is None:
        return None
    times, values, noise = speed
    t = _as_array("speed times", times, (None,))
    v = _as_array("speed", values, (t.size,))
    noise = positive("speed noise", noise)
    if t.size == 0:
        return None
    return t, v, noise


def _relevel(problem: _Problem, state: _State, sol: TrackSolution, refit: bool = False) -> bool:
    """Fit the levelling model (`fusion.smoother._levelling`) to the tilt offsets of the
    first solve and centre the tilt processes on its prediction; True if the track must be
    solved again.

    Only where an absolute source constrains the tilt: the fit's residual σ comes from the
    nodes whose tilt offset σ is below `LEVELLING_INFORMATIVE` of the prior's, and a source
    with fewer than `LEVELLING_MIN_NODES` such nodes keeps its Gauss–Markov model.

    With `refit` (after the second solve, `_level_and_solve`; with a speed input only) the
    fit is made again on the second solve's offsets at the τ the first fit chose, and only
    the centre changes: the tilt σ stay the first fit's, since the spread of offsets drawn
    towards the first prediction by its own prior about the new one understates its error
    (measured: 0.42 of the attitude errors within 1σ in turns, drifting_mild with speed,
    against 0.59–0.66). Without speed the pitch prediction repeats the offsets it is fitted
    to, so a second fit gains ≤ 2 % (30 s, seeds 10–11) and it moved the gap's y axis of
    ``tests/test_track.py``'s calibration test past its bound (0.580 → 0.574).
    """
    if not problem.drifting or (problem.tilt_centre is not None) != refit:
        return False
    if refit and problem.speed is None:
        return False
    if not any(problem.sources[s].drift is None for s in problem.present):
        return False
    D, K = len(problem.drifting), problem.tau.size
    if refit:
        centre, sigma = problem.tilt_centre.copy(), problem.tilt_sigma
        rate_centre, taus = problem.rate_centre.copy(), problem.tilt_tau
        fitted = {s.source for s in problem.levelling}
    else:
        centre = np.zeros((D, K, 2))
        rate_centre = np.zeros((D, K, 2))
        sigma = np.empty((D, K, 2))  # sources without a fit keep their model's σ
        for d, src in enumerate(problem.drifting):
            sigma[d] = problem.sources[src].drift.tilt_sigma
        taus = np.array([problem.sources[s].drift.tilt_time_constant_s for s in problem.drifting])
        fitted = set(problem.drifting)
    yaw = _yaw(state.quat)
    changed = False
    for d, src in enumerate(problem.drifting):
        if src not in problem.present or src not in fitted:
            continue
        model = problem.sources[src].drift
        cols = slice(6 + 3 * d, 8 + 3 * d)
        var = np.diagonal(sol.node_cov[:, cols, cols], axis1=1, axis2=2)
        tilt_sigma = np.sqrt(var.mean(axis=1))
        informative = tilt_sigma < LEVELLING_INFORMATIVE * model.tilt_sigma
        if np.count_nonzero(informative) < LEVELLING_MIN_NODES:
            continue
        # With a speed input the fit runs on the source's own roll and pitch errors
        # (`euler_tilt`): an AHRS's levelling errors turn about its own axes, and at 10° of
        # roll error the heading-frame components of δ differ from them by 0.1–0.3°
        # (aggressive:drifting_severe), which matters where the prediction is trusted to a
        # tenth of a degree. Without speed its σ is degrees and the form made no difference
        # (within ±0.8 % on the accuracy table's drifting drives, seeds 0–2 and 10–12,
        # docs/notes/e8.md); there, and near the Euler angles' singularity, the
        # heading-frame components stand in for them.
        euler = problem.speed is not None and bool(
            np.all(np.abs(euler_zyx(state.quat)[:, 1]) < EULER_PITCH_LIMIT)
        )
        ref = float(state.heading_ref[d])
        if euler:
            heading, tilt = euler_tilt(state.quat, state.offset[d], ref)
        else:
            tilt = heading_frame(yaw, state.offset[d, :, :2])
        # τ of the AHRS's levelling filter is rarely on a datasheet: chosen from the data (the
        # model's τ only serves the first solve): the screen's best few fitted in full, on a
        # coarser grid, the best-fitting kept
        if refit:
            ranked = np.array([taus[d]])
        else:
            ranked = rank_time_constants(problem.tau, yaw, tilt[:, 0], tilt_sigma, informative)
        stride = max(1, round(LEVELLING_FIT_SPACING / (problem.tau[1] - problem.tau[0])))
        fits = []
        for tc in ranked[:LEVELLING_TIME_CONSTANT_TRIALS]:
            try:
                fits.append(
                    fit_levelling_strided(
                        problem.tau,
                        yaw,
                        tilt,
                        tilt_sigma,
                        tc,
                        _solve,
                        informative,
                        stride,
                        speed=problem.speed,
                    )
                )
            except np.linalg.LinAlgError as exc:  # that τ does not fit; the others may
                logger.debug("levelling fit with τ = %g s failed: %s", tc, exc)
        if not fits:
            continue
        fit = min(fits, key=lambda f: f.misfit)
        mount = 0.0
        if euler:
            # The mounting misalignment's heading part m_z turns with the tilt errors and the
            # vehicle's roll and pitch into the tilt the source reports: one Gauss–Newton step
            # on the fit's residual, then the fit again at its τ on the tilt without it.
            # Measured on tests/bench/accuracy_table.py's drives, 60 s, seeds 0–2 and 10–12,
            # with speed: aggressive:drifting_severe 0.1824° → 0.1585° (a second step:
            # 0.1572°, the true m_z: 0.1554°), city:drifting_severe 0.1489° → 0.1469°,
            # city:drifting_mild 0.0984° → 0.0993°.
            weight = informative / tilt_sigma**2
            mount = mount_heading_step(state.quat, state.offset[d], ref, 0.0, fit.predicted, weight)
            heading, tilt_m = euler_tilt(state.quat, state.offset[d], ref, mount)
            try:
                fit = fit_levelling_strided(
                    problem.tau, yaw, tilt_m, tilt_sigma, fit.time_constant, _solve,
                    informative, stride, speed=problem.speed,
                )  # fmt: skip
                tilt = tilt_m
            except np.linalg.LinAlgError as exc:  # keep the fit without the mount
                logger.debug("levelling fit with the mounting heading failed: %s", exc)
                mount = 0.0
                heading, _ = euler_tilt(state.quat, state.offset[d], ref)
            centre[d] = euler_offset(state.quat, heading, fit.predicted, ref, mount)[:, :2]
        else:
            centre[d] = heading_frame(yaw, fit.predicted, inverse=True)
        # With a speed the whole prediction is the mechanism's response to measured signals;
        # without one only its roll is (the yaw rate times the speed inferred in turns): its
        # pitch repeats the first solve's pitch offset, which follows the gyro, and removed
        # from the AHRS it made ω worse (city:drifting_mild, held-out seeds 10–12, 60 s:
        # 0.1281 → 0.1351 °/s with both axes).
        if problem.speed is not None:
            rate_centre[d] = centre[d]
        else:
            roll = np.column_stack([fit.predicted[:, 0], np.zeros(K)])
            rate_centre[d] = heading_frame(yaw, roll, inverse=True)
        # (K, 2): never looser than the Gauss–Markov model it replaces. With a speed input the
        # drive is measured: the σ is the RMS of the first solve's offsets about the
        # prediction on the informative nodes (per axis), an upper bound of the prediction's
        # error (it holds the first solve's own). Not J Σ Jᵀ: that is the variance of the
        # unfiltered drive at one node (1° of pitch from ċ's node-to-node noise), not of its
        # filtered response; not the residual σ: its excess over the first solve's σ sat at
        # its 0.02° floor and made σ optimistic (drifting_mild roll 0.38 within 1σ, seeds
        # 0–11 of the calibration test; 0.61–0.75 with this σ).
        if refit:
            pass  # the first fit's σ (see the docstring)
        elif problem.speed is not None:
            spread = np.sqrt(np.mean((tilt[informative] - fit.predicted[informative]) ** 2, axis=0))
            sigma[d] = np.minimum(np.broadcast_to(spread, (K, 2)), model.tilt_sigma)
        else:
            sigma[d] = np.minimum(
                np.sqrt(fit.residual_sigma**2 + fit.predicted_variance), model.tilt_sigma
            )
        taus[d] = fit.time_constant
        changed = True
        n_speed = 0
        if problem.speed is not None:
            st = problem.speed[0]
            n_speed = int(np.count_nonzero((st >= problem.tau[0]) & (st <= problem.tau[-1])))
        problem.levelling = [s for s in problem.levelling if s.source != src]
        problem.levelling.append(
            LevellingSummary(
                src, fit.gain, fit.time_constant,
                np.r_[fit.misalignment, mount if euler else np.nan],
                sigma[d].mean(axis=0), n_speed,
            )
        )  # fmt: skip
        logger.debug(
            "levelling fit of %s: gain %.3g, misalignment %s°, residual σ %s°, τ %g s",
            problem.names[src], fit.gain, np.round(fit.misalignment / _DEG, 3),
            np.round(fit.residual_sigma / _DEG, 4), fit.time_constant,
        )  # fmt: skip
    if changed:
        problem.tilt_centre, problem.tilt_sigma, problem.tilt_tau = centre, sigma, taus
        problem.rate_centre = rate_centre
        problem.tilt_yaw = yaw
    return changed


@dataclass(frozen=True)
class _GateStart:
    """What a second solve of the same samples takes from the first (`_iterate`'s
    ``start``): its inlier mask and gate scale, not its (K, n, n) covariances."""

    inlier: np.ndarray
    gate_scale: np.ndarray

    @classmethod
    def of(cls, sol: TrackSolution) -> _GateStart:
        return cls(sol.inlier, sol.gate_scale)


def _iterate(
    problem,
    state,
    robust,
    max_iterations,
    max_bridge_sigma,
    unobservable,
    t_or,
    warn=True,
    start: _GateStart | None = None,
):
    """Gauss–Newton from `state`; with `start` (of a converged solve of the same samples)
    the warm-up is skipped: the gate phase starts from its mask and gate scale."""
    N = problem.orient.quat.shape[0]
    names = problem.names
    gate_scale = np.ones(len(problem.sources))
    D = len(problem.drifting)
    weight = np.ones(N)
    inlier = np.ones(N, dtype=bool)
    phase = "huber" if robust == "gate" else "plain"
    if start is not None and robust == "gate":
        phase, inlier = "gate", start.inlier.copy()
        gate_scale = start.gate_scale**2
        weight = inlier.view(np.uint8)
    it = 0
    dR, bias_int, r, e = _residuals(problem, state)
    while True:
        it += 1
        cov = cov_next = None  # the last solve's: not alive beside this one's system
        diag, upper, grad = problem.assemble(state, dR, r, e, weight)
        # the (N, 3) residuals of this linearisation and the last d²: not alive beside the
        # solve and the new ones
        e = d2 = None
        status, dz, cov, cov_next, _, _ = _solve(diag, upper, -grad, True, overwrite=True)
        del diag, upper  # they are `cov`, `cov_next` now
        if status >= 0:
            raise np.linalg.LinAlgError(
                f"Track system not positive definite at node {status} (t = {problem.tau[status]})"
            )
        state.quat = qmul(qexp(dz[:, :3]), state.quat)
        state.quat /= np.linalg.norm(state.quat, axis=1, keepdims=True)
        state.bias = state.bias + dz[:, 3:6]
        state.offset[:D] += dz[:, 6:].reshape(dz.shape[0], D, 3).transpose(1, 0, 2)
        step = float(np.abs(dz[:, :3]).max())
        if phase == "huber" or (phase == "plain" and it <= HUBER_ITERATIONS):
            _recentre_heading(problem, state)
        logger.debug("iteration %d (%s): step %.3g rad", it, phase, step)
        # residuals at the updated state (also the next linearisation), normalised by the
        # predicted covariance of this solve
        dR, bias_int, r, e, d2 = _residuals(
            problem, state, problem.predicted_variance(cov, cov_next)
        )
        converged = False
        if phase == "plain":
            converged = step < STEP_TOLERANCE
        elif phase == "huber":
            if it >= HUBER_ITERATIONS or step < HUBER_SWITCH_STEP:
                phase = "gate"
                weight = None  # the last Huber weights: not alive beside the gate's work
                inlier, gate_scale = _gate(problem, d2)
                weight = inlier.view(np.uint8)  # 0/1 weights: the mask itself, no copy
            else:
                # min(1, H / max(√d², 1e-300)), in place (one (N,) array; the last
                # iteration's released first)
                weight = None
                weight = np.sqrt(d2)
                np.maximum(weight, 1e-300, out=weight)
                np.divide(HUBER_THRESHOLD, weight, out=weight)
                np.minimum(1.0, weight, out=weight)
        else:
            new, gate_scale = _gate(problem, d2)
            converged = np.array_equal(new, inlier) and step < STEP_TOLERANCE
            inlier = new
            weight = inlier.view(np.uint8)
        if converged or it >= max_iterations:
            break
        d2 = None  # the weights are taken: not alive beside the next system (N floats)
    del e, weight
    if not converged and step > 100 * STEP_TOLERANCE:
        logger.warning(
            "Track solve on [%.3f, %.3f] stopped after %d iterations with a last attitude "
            "step of %.3g rad (not converged)", problem.tau[0], problem.tau[-1], it, step,
        )  # fmt: skip
    if robust == "gate" and warn:  # not for a trial solve (`_prepass`: the drift test)
        for src, sc in enumerate(gate_scale):
            if sc > GATE_SCALE_WARN:
                logger.warning(
                    "Orientation residuals of %r are %.2f× its stated σ (median); its gate "
                    "was widened by that factor", names[src], math.sqrt(sc),
                )  # fmt: skip
    gy = problem.gyro
    exceeded = _bridge_exceeded(problem.tau, problem.orient.interval, cov, max_bridge_sigma)
    return TrackSolution(
        node_times=problem.tau,
        node_quat=state.quat,
        node_bias=state.bias,
        node_offset=_total_offset(state.offset[:D], state.heading_ref[:D]),
        _delta=state.offset[:D].copy(),
        _heading_ref=state.heading_ref[:D].copy(),
        node_cov=cov,
        node_cov_next=cov_next,
        drifting=tuple(problem.drifting),
        inlier=inlier,
        normalised_residual=np.sqrt(d2, out=d2),  # d² is not needed any more
        iterations=it,
        gate_scale=np.sqrt(gate_scale),
        bridge_sigma_exceeded=exceeded,
        unobservable_heading=unobservable,
        levelling=tuple(problem.levelling),
        _rate_centre=problem.rate_centre,
        _gyro=_HeldGyro(gy.start, gy.times, gy.rates, gy.noise_var),
        _gyro_residual=r,
        _bias_interval=bias_int,
    )


#: The keyword options of `solve_track` and their defaults (also `FixedLagTrackSolver`'s).
SOLVE_OPTIONS: dict[str, object] = {
    "node_spacing": DEFAULT_NODE_SPACING,
    "robust": "gate",
    "max_iterations": DEFAULT_MAX_ITERATIONS,
    "max_gyro_gap": MAX_GYRO_GAP,
    "max_bridge_sigma": MAX_BRIDGE_SIGMA,
    "source_names": None,
    "levelling": True,
}

#: Default lag of `FixedLagTrackSolver` (s): nodes older than this behind the newest
#: orientation sample are marginalised. 30 s covers camera gaps of several seconds with the
#: camera segments on both sides (the offsets are smoothed across a gap only within the lag).
DEFAULT_LAG = 30.0


class FixedLagTrackSolver:
    """Streaming (fixed-lag) version of `solve_track` with bounded memory.

    Samples are pushed in time order; `solution` solves the window [τ_m, newest orientation
    sample] with a Gaussian prior on its first node τ_m that carries everything before it,
    then marginalises the nodes older than `lag` behind the newest sample: the factors on
    the intervals before the new first node are eliminated by the forward block recursion
    (the Schur complement of the window's normal equations at the converged estimate), which
    becomes the new prior, and the samples before it are dropped. The node grid is absolute
    (first orientation sample + k·spacing), so the window's nodes are the batch's nodes.

    With `lag` ≥ the track, nothing is marginalised and `solution` is `solve_track` on the
    same data (identical numbers). With a shorter lag the window equals the batch solution
    on the data so far up to the linearisation of the marginalised factors (they keep the
    linearisation point they had when eliminated) and the frozen outlier decisions there.

    Parameters
    ----------
    sources, gyro : as `solve_track`.
    lag : float
        Window length kept behind the newest orientation sample (s), default `DEFAULT_LAG`.
    **options
        The keyword options of `solve_track` (`SOLVE_OPTIONS`: ``node_spacing``,
        ``robust``, ``max_iterations``, ``max_gyro_gap``, ``max_bridge_sigma``,
        ``source_names``, ``levelling``), with its defaults; each window is solved with
        them (with ``levelling``, each window fits its own levelling model).
    """

    def __init__(
        self,
        sources: Sequence[SourceModel],
        gyro: GyroModel = DEFAULT_GYRO_MODEL,
        *,
        lag: float = DEFAULT_LAG,
        speed_noise: float = DEFAULT_SPEED_NOISE,
        **options: object,
    ) -> None:
        unknown = sorted(set(options) - set(SOLVE_OPTIONS))
        if unknown:
            raise TypeError(
                f"Expected keyword options of `solve_track` {list(SOLVE_OPTIONS)}, got "
                f"{unknown[0]!r}"
            )
        self.lag = positive("lag", lag)
        self.speed_noise = positive("speed_noise", speed_noise)
        self._kw = {**SOLVE_OPTIONS, **options}
        self.spacing = positive("node_spacing", self._kw["node_spacing"])
        self._kw["node_spacing"] = self.spacing
        self.sources = list(sources)
        self.gyro = gyro
        self._g = np.empty(0)
        self._w = np.empty((0, 3))
        self._t = np.empty(0)
        self._q = np.empty((0, 4))
        self._s = np.empty(0, dtype=np.int64)
        self._st = np.empty(0)  # forward speed samples: times, m/s
        self._sv = np.empty(0)
        self._start: float | None = None  # time of the window's first node
        self._prior: tuple | None = None
        self._warned = False
        self.marginalised_nodes = 0

    @property
    def buffered(self) -> int:
        """Samples held (gyro + orientation + speed): bounded by (lag + push size) × rates."""
        return self._g.size + self._t.size + self._st.size

    def push(
        self,
        gyro_times: np.ndarray | None = None,
        gyro_rates: np.ndarray | None = None,
        orientation_times: np.ndarray | None = None,
        orientation_quats: np.ndarray | None = None,
        orientation_source: np.ndarray | None = None,
        speed_times: np.ndarray | None = None,
        speed: np.ndarray | None = None,
    ) -> None:
        """Append samples (each stream after everything pushed before, in time order); the
        forward speed (s, m/s, σ `speed_noise`) goes to the levelling fit."""
        if speed_times is not None:
            st = _as_array("speed_times", speed_times, (None,))
            sv = _as_array("speed", speed, (st.size,))
            if st.size and self._st.size and st[0] < self._st[-1]:
                raise ValueError(
                    f"Expected `speed_times` after the last pushed {self._st[-1]}, got {st[0]}"
                )
            self._st = np.concatenate([self._st, st])
            self._sv = np.concatenate([self._sv, sv])
        if gyro_times is not None:
            g = _as_array("gyro_times", gyro_times, (None,))
            w = _as_array("gyro_rates", gyro_rates, (g.size, 3))
            if g.size and self._g.size and g[0] <= self._g[-1]:
                raise ValueError(
                    f"Expected `gyro_times` after the last pushed {self._g[-1]}, got {g[0]}"
                )
            self._g = np.concatenate([self._g, g])
            self._w = np.concatenate([self._w, w])
        if orientation_times is not None:
            t = _as_array("orientation_times", orientation_times, (None,))
            q = _as_array("orientation_quats", orientation_quats, (t.size, 4))
            s = np.asarray(orientation_source)
            if t.size and self._t.size and t[0] < self._t[-1]:
                raise ValueError(
                    f"Expected `orientation_times` after the last pushed {self._t[-1]}, got {t[0]}"
                )
            self._t = np.concatenate([self._t, t])
            self._q = np.concatenate([self._q, q])
            self._s = np.concatenate([self._s, s.astype(np.int64)])

    def solution(self) -> TrackSolution:
        """Solve the current window, then marginalise what falls out of the lag."""
        if self._t.size < 2 or self._t[-1] <= (
            self._start if self._start is not None else self._t[0]
        ):
            raise ValueError("Expected at least two orientation samples at distinct times")
        if self._start is None:
            self._start = float(self._t[0])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UnobservableHeadingWarning)
            speed = (self._st, self._sv, self.speed_noise) if self._st.size else None
            problem, state = solve_track(
                self._g, self._w, self._t, self._q, self._s, self.sources, self.gyro,
                **self._kw, speed=speed, _prior=self._prior, _build_only=True,
                _start=self._start,
            )  # fmt: skip
        drifting = problem.drifting
        absolute_seen = self._prior is not None and getattr(self, "_absolute_seen", False)
        absolute_seen |= any(self.sources[s].drift is None for s in problem.present)
        self._absolute_seen = absolute_seen
        unobservable = () if absolute_seen else tuple(d for d in drifting if d in problem.present)
        if unobservable and not self._warned:
            for w in caught:
                warnings.warn(w.message, stacklevel=2)
            if not caught:
                warnings.warn(
                    UnobservableHeadingWarning(f"Heading offset of {unobservable} unobservable"),
                    stacklevel=2,
                )
            self._warned = True
        kw = self._kw
        sol = _iterate(
            problem, state, kw["robust"], kw["max_iterations"], kw["max_bridge_sigma"],
            unobservable, self._t,
        )  # fmt: skip
        if kw["levelling"]:
            sol = _level_and_solve(
                problem, state, sol, kw["robust"], kw["max_iterations"],
                kw["max_bridge_sigma"], unobservable, self._t,
            )  # fmt: skip
        self._marginalise(problem, state, sol)
        return sol

    def _marginalise(self, problem: _Problem, state: _State, sol: TrackSolution) -> None:
        tau = problem.tau
        keep_from = float(self._t[-1]) - self.lag
        j = int(np.searchsorted(tau, keep_from, side="right")) - 1
        j = min(j, tau.size - 3)  # keep at least two intervals in the window
        if j < 1:
            return
        weight = sol.inlier.astype(float)
        dR, _, r, e = _residuals(problem, state)
        diag, upper, grad = problem.assemble(state, dR, r, e, weight, upto=j)
        status, _, _, _, pivot, pivot_rhs = _solve(diag, upper, -grad, False)
        if status >= 0:
            raise np.linalg.LinAlgError(f"Marginalisation failed at node {status}")
        D = len(problem.drifting)
        self._prior = (
            state.quat[j].copy(),
            state.bias[j].copy(),
            state.offset[:D, j].copy(),
            0.5 * (pivot + pivot.T),
            pivot_rhs.copy(),
            state.heading_ref[:D].copy(),
        )
        self._start = float(tau[j])
        self.marginalised_nodes += j
        # keep the gyro sample holding at the new start, and the orientation samples after it
        g0 = max(int(np.searchsorted(self._g, self._start, side="right")) - 1, 0)
        self._g, self._w = self._g[g0:], self._w[g0:]
        o0 = int(np.searchsorted(self._t, self._start, side="left"))
        self._t, self._q, self._s = self._t[o0:], self._q[o0:], self._s[o0:]
        # speed samples nearest the new first node or later (`node_speed`'s bins)
        s0 = int(np.searchsorted(self._st, self._start - 0.5 * self.spacing, side="left"))
        self._st, self._sv = self._st[s0:], self._sv[s0:]
