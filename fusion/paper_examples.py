"""The worked examples of L. Noakes, *Approximating near-geodesic natural cubic splines*.

A public namespace (``from fusion import paper_examples``) for tests, benchmarks and the demo.
Data only: the times, points and geodesics of Example 1.1 (the sphere S²) and Example 6.1
(bi-invariant SO(3)), :func:`example_1_1` / :func:`example_6_1` building them, and the
reference numbers the paper prints for them (``*_PRINTED``), as constants. Nothing here
computes a spline; tests use these to check solvers against the paper.

Conventions
-----------
- SO(3) geodesics follow the project's convention
  ``γ(t) = start · exp((t − t_ref) · hat(rate))`` with `start` a scipy `Rotation` and `rate`
  the body-frame angular velocity, shape (3,).
- S² geodesics are ``γ(t) = cos(ω s)·p + sin(ω s)·v/ω`` with ``s = t − t_ref``,
  ``p = γ(t_ref)`` (`start_point`) and ``v = γ'(t_ref)`` (`start_velocity`), ``ω = |v|``.

Printed numbers carry the paper's 6 significant digits. The matrices of Example 6.1 are
printed to 6 digits too, so they are not exactly orthogonal (errors up to ~2e-6); use
`Example61.matrices` (projected onto SO(3)) for computation and `matrices_printed` only to
see what the paper shows.

The paper prints ω = 0.8 for Example 6.1. That is evidently a typo for ω = 1.8: with 1.8 the
printed nearly-cubic J table reproduces (to the data's rounding) and the data lie 0.106 rad
from γ, as the text describes ("neither far from the geodesic nor especially close"); with
0.8 they lie 2.06 rad away. Both values are provided.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "EXAMPLE_1_1_J_CHART_PRINTED",
    "EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED",
    "EXAMPLE_1_1_J_NORMALISED_PRINTED",
    "EXAMPLE_1_1_OMEGA",
    "EXAMPLE_1_1_POINTS_PRINTED",
    "EXAMPLE_1_1_TIMES",
    "EXAMPLE_1_1_Y1_PRINTED",
    "EXAMPLE_1_1_Y2_PRINTED",
    "EXAMPLE_6_1_J_CHART_PRINTED",
    "EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED",
    "EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED",
    "EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED",
    "EXAMPLE_6_1_MATRICES_PRINTED",
    "EXAMPLE_6_1_OMEGA",
    "EXAMPLE_6_1_OMEGA_PRINTED",
    "EXAMPLE_6_1_TIMES",
    "Example11",
    "Example61",
    "example_1_1",
    "example_6_1",
    "nearest_rotation_matrix",
]

# --------------------------------------------------------------------------------------------
# Example 1.1: S² ⊂ E³, γ(t) = (cos t, sin t, 0), ω = 1.
# --------------------------------------------------------------------------------------------

#: Angular speed of the geodesic of Example 1.1.
EXAMPLE_1_1_OMEGA = 1.0

#: Sample times t0, t1, t2 of Example 1.1.
EXAMPLE_1_1_TIMES = np.array([0.0, np.pi / 6.0, 2.0 * np.pi / 3.0])

#: Points as printed: x0 = γ(0), x1 (6 digits, |x1| = 1 − 4e-7), x2 = γ(2π/3).
EXAMPLE_1_1_POINTS_PRINTED = np.array(
    [
        [1.0, 0.0, 0.0],
        [0.85529, 0.486954, 0.177074],
        [-0.5, np.sqrt(3.0) / 2.0, 0.0],
    ]
)

#: Printed coefficients y¹ of the first interval in the paper's basis B_1 … B_8.
EXAMPLE_1_1_Y1_PRINTED = np.array([0.0, -0.0134274, 0.0, 0.00699674, 0.0, 0.0674479, 0.322409, 0.0])

#: Printed coefficients y² of the second interval in the paper's basis B_1 … B_8.
EXAMPLE_1_1_Y2_PRINTED = np.array(
    [
        0.00133915,
        -0.0211002,
        0.0146539,
        -0.00233225,
        -0.0129975,
        0.382353,
        0.0806023,
        -0.139607,
    ]
)

#: Printed J of the nearly cubic interpolant x_Ỹ(D).
EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED = 0.109762

#: Printed J of the stereographic chart-based interpolant x_ch (pole (0, 0, 1)).
EXAMPLE_1_1_J_CHART_PRINTED = 3.72049

#: Printed J of the normalised Euclidean spline x_norm. Not reproduced by the project's
#: oracle (which gets a smaller value; see tests/test_paper_oracle.py).
EXAMPLE_1_1_J_NORMALISED_PRINTED = 0.644315

# --------------------------------------------------------------------------------------------
# Example 6.1: bi-invariant SO(3), γ(t) = rotation about the x axis by ω t, T = 2.
# --------------------------------------------------------------------------------------------

#: ω as printed in the paper (a typo, see the module docstring).
EXAMPLE_6_1_OMEGA_PRINTED = 0.8

#: ω that reproduces the paper's nearly-cubic J table.
EXAMPLE_6_1_OMEGA = 1.8

#: Sample times t0 … t4 of Example 6.1.
EXAMPLE_6_1_TIMES = np.array([0.0, 0.206811, 0.43208, 0.89426, 2.0])

#: The five 3×3 data matrices x0 … x4 exactly as printed (6 digits, not exactly orthogonal).
EXAMPLE_6_1_MATRICES_PRINTED = np.array(
    [
        [
            [0.996136, -0.0725445, 0.0494948],
            [0.0701445, 0.996351, 0.0486186],
            [-0.0528412, -0.0449589, 0.99759],
        ],
        [
            [0.999253, -0.0184091, -0.0339881],
            [0.00628044, 0.944945, -0.32717],
            [0.0381398, 0.326712, 0.944354],
        ],
        [
            [0.996511, -0.0803521, -0.0225835],
            [0.0365764, 0.663613, -0.747181],
            [0.0750243, 0.743748, 0.664236],
        ],
        [
            [0.998571, 0.0501545, -0.0184616],
            [-0.0158622, -0.0517393, -0.998535],
            [-0.0510362, 0.9974, -0.0508698],
        ],
        [
            [0.998105, 0.0308313, -0.0532549],
            [0.0531121, -0.868682, 0.492515],
            [-0.0310767, -0.49441, -0.868673],
        ],
    ]
)

#: Printed per-interval J of the nearly cubic interpolant, [t0,t1] … [t3,t4].
EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED = np.array([2.67332, 2.63957, 2.63603, 0.543595])

#: Printed total J of the nearly cubic interpolant.
EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED = 8.49251

#: Printed per-interval J of the Cayley-chart interpolant, [t0,t1] … [t3,t4].
EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED = np.array([2.05117, 4.03758, 23.5679, 314.007])

#: Printed total J of the Cayley-chart interpolant.
EXAMPLE_6_1_J_CHART_PRINTED = 343.664


def nearest_rotation_matrix(matrices: np.ndarray) -> np.ndarray:
    """Project 3×3 matrices onto SO(3): the nearest rotation in the Frobenius norm.

    For ``M = U Σ Vᵀ`` (SVD) the nearest rotation is ``U diag(1, 1, det(U Vᵀ)) Vᵀ``; for a
    matrix with positive determinant this is the orthogonal factor of its polar
    decomposition ``M = R·S``, ``S`` symmetric positive definite.

    Parameters
    ----------
    matrices : ndarray, shape (N, 3, 3) or (3, 3)

    Returns
    -------
    ndarray, same shape as `matrices`
        Rotation matrices (orthogonal, determinant +1).
    """
    m = np.asarray(matrices, dtype=float)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"Expected `matrices` to have shape (N, 3, 3) or (3, 3), got {m.shape}")
    u, _, vt = np.linalg.svd(m)
    d = np.ones(m.shape[:-1])
    d[..., 2] = np.sign(np.linalg.det(u @ vt))
    return (u * d[..., None, :]) @ vt


@dataclass(frozen=True)
class Example11:
    """Example 1.1 of the paper: three points on S² near ``γ(t) = (cos t, sin t, 0)``.

    Attributes
    ----------
    times : ndarray, shape (3,)
    points : ndarray, shape (3, 3)
        The printed points normalised to unit length (x1 is printed with |x1| = 1 − 4e-7).
    points_printed : ndarray, shape (3, 3)
    start_point : ndarray, shape (3,)
        ``γ(t_ref) = (1, 0, 0)``.
    start_velocity : ndarray, shape (3,)
        ``γ'(t_ref) = (0, ω, 0)``; ``ω = |start_velocity| = 1``.
    t_ref : float
    """

    times: np.ndarray
    points: np.ndarray
    points_printed: np.ndarray
    start_point: np.ndarray
    start_velocity: np.ndarray
    t_ref: float

    @property
    def omega(self) -> float:
        """Angular speed ``|γ'|`` of the geodesic."""
        return float(np.linalg.norm(self.start_velocity))

    def geodesic(self, t: np.ndarray) -> np.ndarray:
        """``γ(t)``, shape (M, 3), for times `t` of shape (M,)."""
        s = np.atleast_1d(np.asarray(t, dtype=float)) - self.t_ref
        w = self.omega
        return np.cos(w * s)[:, None] * self.start_point + np.sin(w * s)[:, None] * (
            self.start_velocity / w
        )


@dataclass(frozen=True)
class Example61:
    """Example 6.1 of the paper: five rotations near the x-axis geodesic, ``T = 2``.

    Attributes
    ----------
    times : ndarray, shape (5,)
    matrices : ndarray, shape (5, 3, 3)
        The printed matrices projected onto SO(3) with `nearest_rotation_matrix`.
    matrices_printed : ndarray, shape (5, 3, 3)
    rotations : Rotation, length 5
        `matrices` as a scipy Rotation.
    start : Rotation
        ``γ(t_ref)`` (the identity).
    rate : ndarray, shape (3,)
        Body-frame angular velocity of γ, ``(ω, 0, 0)``.
    t_ref : float
    """

    times: np.ndarray
    matrices: np.ndarray
    matrices_printed: np.ndarray
    rotations: Rotation
    start: Rotation
    rate: np.ndarray
    t_ref: float

    @property
    def omega(self) -> float:
        """Angular speed ``|rate|`` of the geodesic."""
        return float(np.linalg.norm(self.rate))

    def geodesic(self, t: np.ndarray) -> Rotation:
        """``γ(t) = start · exp((t − t_ref)·hat(rate))`` for times `t` of shape (M,)."""
        s = np.atleast_1d(np.asarray(t, dtype=float)) - self.t_ref
        return self.start * Rotation.from_rotvec(s[:, None] * self.rate[None, :])


def example_1_1() -> Example11:
    """Example 1.1 (S²) with fresh arrays (safe to modify)."""
    printed = EXAMPLE_1_1_POINTS_PRINTED.copy()
    return Example11(
        times=EXAMPLE_1_1_TIMES.copy(),
        points=printed / np.linalg.norm(printed, axis=1, keepdims=True),
        points_printed=printed,
        start_point=np.array([1.0, 0.0, 0.0]),
        start_velocity=np.array([0.0, EXAMPLE_1_1_OMEGA, 0.0]),
        t_ref=0.0,
    )


def example_6_1(omega: float = EXAMPLE_6_1_OMEGA) -> Example61:
    """Example 6.1 (SO(3)) with fresh arrays (safe to modify).

    Parameters
    ----------
    omega : float
        Angular speed of the geodesic about the x axis. Default `EXAMPLE_6_1_OMEGA` (1.8);
        pass `EXAMPLE_6_1_OMEGA_PRINTED` (0.8) for the value the paper prints.
    """
    printed = EXAMPLE_6_1_MATRICES_PRINTED.copy()
    projected = nearest_rotation_matrix(printed)
    return Example61(
        times=EXAMPLE_6_1_TIMES.copy(),
        matrices=projected,
        matrices_printed=printed,
        rotations=Rotation.from_matrix(projected),
        start=Rotation.identity(),
        rate=np.array([float(omega), 0.0, 0.0]),
        t_ref=0.0,
    )
