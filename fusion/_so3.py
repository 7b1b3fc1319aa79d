"""Small SO(3) helpers: input validation, the Cayley map and its inverse, vectorised."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ._exceptions import FarFromGeodesicError

__all__ = [
    "HALF_TURN_MARGIN",
    "MIN_QUATERNION_NORM",
    "ORTHOGONALITY_TOLERANCE",
    "as_rotation",
    "as_times",
    "cayley",
    "cayley_inverse",
    "cayley_inverse_quat",
    "cayley_quat",
    "half_turn_error",
    "rotation_from_quat",
    "rotation_angle",
]

#: Largest ‖RᵀR − I‖ (max-abs entry) accepted for a matrix given as a rotation. Matrices
#: decoded from 16-bit CAN signals are orthogonal to ~1e-9 once renormalised; 1e-6 rejects
#: anything that was not meant to be a rotation while accepting float32 round-off (≈ 1e-7).
ORTHOGONALITY_TOLERANCE = 1e-6

#: A relative rotation with |cos(φ/2)| below this is treated as a half-turn: its Cayley
#: coordinates 2 tan(φ/2) would exceed 2e6, far outside anything near a geodesic.
HALF_TURN_MARGIN = 1e-6


def as_times(
    times: object, name: str = "times", minimum: int = 2, increasing: bool = True
) -> np.ndarray:
    """Validate finite times, shape (N,), N ≥ `minimum`, strictly increasing if `increasing`."""
    t = np.asarray(times, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"Expected `{name}` to have shape (N,), got {t.shape}")
    if t.size < minimum:
        raise ValueError(f"Expected at least {minimum} samples in `{name}`, got {t.size}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise ValueError(f"Expected `{name}` to be finite, got {t[bad[0]]} at index {bad[0]}")
    if not increasing:
        return t
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ValueError(
            f"Expected `{name}` to be strictly increasing, got {t[i]} after {t[i - 1]} at index {i}"
        )
    return t


def as_rotation(rotations: object, n: int | None = None, name: str = "rotations") -> Rotation:
    """A `Rotation` stack from a `Rotation` or an (N, 3, 3) array of rotation matrices.

    Matrices are checked, not silently projected: orthogonality error above
    `ORTHOGONALITY_TOLERANCE`, a determinant of −1 or a non-finite entry is a `ValueError`
    naming the index.
    """
    if isinstance(rotations, Rotation):
        if rotations.single:
            raise ValueError(f"Expected `{name}` to be a stack of rotations, got a single one")
        shape = tuple(getattr(rotations, "shape", (len(rotations),)))
        if len(shape) != 1:
            raise ValueError(
                f"Expected `{name}` to be a 1-D stack of rotations, shape (N,), got a Rotation "
                f"of shape {shape}"
            )
        rot = rotations
    else:
        try:
            mats = np.asarray(rotations, dtype=float)
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"Expected `{name}` to be a Rotation or an (N, 3, 3) array of rotation "
                f"matrices, got {type(rotations).__name__}: {error}"
            ) from None
        if mats.ndim != 3 or mats.shape[1:] != (3, 3):
            raise ValueError(
                f"Expected `{name}` to be a Rotation or an (N, 3, 3) array of rotation "
                f"matrices, got shape {mats.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(mats).all(axis=(1, 2)))
        if bad.size:
            raise ValueError(f"Expected `{name}` to be finite, got NaN/inf at index {bad[0]}")
        err = np.abs(np.einsum("nji,njk->nik", mats, mats) - np.eye(3)).max(axis=(1, 2))
        bad = np.flatnonzero(err > ORTHOGONALITY_TOLERANCE)
        if bad.size:
            i = bad[0]
            raise ValueError(
                f"Expected `{name}` to be rotation matrices, got orthogonality error "
                f"{err[i]:.3g} > {ORTHOGONALITY_TOLERANCE:g} at index {i}"
            )
        det = np.linalg.det(mats)
        bad = np.flatnonzero(det < 0)
        if bad.size:
            raise ValueError(
                f"Expected `{name}` to be rotation matrices, got determinant {det[bad[0]]:.6g} "
                f"(a reflection) at index {bad[0]}"
            )
        rot = Rotation.from_matrix(mats)
    if n is not None and len(rot) != n:
        raise ValueError(f"Expected `{name}` to have length {n} (as `times`), got {len(rot)}")
    return rot


#: A quaternion with norm below this cannot be normalised meaningfully (scipy: "Found zero
#: norm quaternions"); real ones have norm ≈ 1, float32-decoded ones to ~1e-7.
MIN_QUATERNION_NORM = 1e-6


def rotation_from_quat(quat: object, name: str = "quaternions") -> Rotation:
    """`Rotation.from_quat` (scalar last) with errors naming `name` and the first bad index.

    Parameters
    ----------
    quat : array_like, shape (N, 4) or (4,)

    Raises
    ------
    ValueError
        Wrong shape, a non-finite entry, or a norm below `MIN_QUATERNION_NORM` (index named).
    """
    q = np.asarray(quat, dtype=float)
    if q.ndim not in (1, 2) or q.shape[-1] != 4:
        raise ValueError(f"Expected `{name}` to have shape (N, 4) or (4,), got {q.shape}")
    rows = q.reshape(-1, 4)
    bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
    if bad.size:
        raise ValueError(
            f"Expected `{name}` to be finite, got {rows[bad[0]].tolist()} at index {bad[0]}"
        )
    norm = np.linalg.norm(rows, axis=1)
    bad = np.flatnonzero(norm < MIN_QUATERNION_NORM)
    if bad.size:
        raise ValueError(
            f"Expected `{name}` to be non-zero quaternions, got norm {norm[bad[0]]:.3g} "
            f"< {MIN_QUATERNION_NORM:g} at index {bad[0]}"
        )
    return Rotation.from_quat(q)


def cayley_quat(v: np.ndarray) -> np.ndarray:
    """cay(V) = (I + hat(V)/2)(I − hat(V)/2)⁻¹ for V (M, 3), as unit quaternions (M, 4).

    The Cayley map is the rotation with Gibbs vector V/2: angle 2·atan(|V|/2) about V, i.e.
    the unit quaternion (V/2, 1)/√(1 + |V|²/4) (scalar last, scipy's order).
    """
    q = np.concatenate([0.5 * v, np.ones((*v.shape[:-1], 1))], axis=-1)
    return q / np.sqrt(1.0 + 0.25 * np.einsum("...i,...i->...", v, v))[..., None]


def cayley(v: np.ndarray) -> Rotation:
    """cay(V) as a `Rotation` (see `cayley_quat`)."""
    return Rotation.from_quat(cayley_quat(v))


def cayley_inverse_quat(
    q: np.ndarray, name: str = "rotations", relative_to: str = "the geodesic"
) -> np.ndarray:
    """V = cay⁻¹(Q) = 2 q_xyz / q_w from quaternions (M, 4), either sign; shape (M, 3).

    A half-turn (|q_w| < `HALF_TURN_MARGIN`) raises `FarFromGeodesicError` naming the index.
    """
    bad = np.flatnonzero(np.abs(q[:, 3]) < HALF_TURN_MARGIN)
    if bad.size:
        i = bad[0]
        angle = 2.0 * np.arctan2(np.linalg.norm(q[i, :3]), abs(q[i, 3]))
        raise half_turn_error(angle, i, name, relative_to)
    return 2.0 * q[:, :3] / q[:, 3:]


def half_turn_error(
    angle: float, index: int, name: str = "rotations", relative_to: str = "the geodesic"
) -> FarFromGeodesicError:
    """The `FarFromGeodesicError` for a sample `angle` rad (≈ π) from `relative_to`."""
    return FarFromGeodesicError(
        f"Expected every sample of `{name}` to be less than a half-turn (π) from "
        f"{relative_to}, got {np.degrees(angle):.4f}° at index {index}"
    )


def cayley_inverse(
    rot: Rotation, name: str = "rotations", relative_to: str = "the geodesic"
) -> np.ndarray:
    """V = cay⁻¹(Q) for a `Rotation` stack (see `cayley_inverse_quat`)."""
    return cayley_inverse_quat(rot.as_quat(), name, relative_to)


def rotation_angle(rot: Rotation) -> np.ndarray:
    """Rotation angle in [0, π] of each rotation, shape (M,)."""
    q = rot.as_quat()
    return 2.0 * np.arctan2(np.linalg.norm(q[:, :3], axis=1), np.abs(q[:, 3]))
