"""Errors of an estimate against a truth: the one rule every comparison uses.

``nearcubic validate`` (:mod:`replay.validate`), ``nearcubic smooth --truth``
(:func:`nearcubic.pipeline.compare_truth`) and the error panels of :mod:`nearcubic.plot`
all measure the same way:

* attitude error: the rotation ``estimate⁻¹ · truth`` — its rotation vector (rad) is the
  truth seen in the estimate's body axes (what a 1σ per body axis describes), its angle the
  error angle (`attitude_error`, `error_angle`);
* ω and α error: the Euclidean norm of the body-frame difference per sample;
* a summary is the RMS over samples of those norms, ``sqrt(mean(|e|²))`` (`rms`), and the
  largest one (`error_summary`, in degrees).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["attitude_error", "error_angle", "error_summary", "rms"]


def attitude_error(estimate: Rotation, truth: Rotation) -> np.ndarray:
    """Rotation vectors of ``estimate⁻¹ · truth``, shape (M, 3), rad (estimate body axes)."""
    if len(estimate) != len(truth):
        raise ValueError(
            f"Expected `estimate` and `truth` of the same length, got {len(estimate)} and "
            f"{len(truth)}"
        )
    return (estimate.inv() * truth).as_rotvec() if len(truth) else np.empty((0, 3))


def error_angle(estimate: Rotation, truth: Rotation) -> np.ndarray:
    """Angle of ``estimate⁻¹ · truth``, shape (M,), rad."""
    if len(estimate) != len(truth):
        raise ValueError(
            f"Expected `estimate` and `truth` of the same length, got {len(estimate)} and "
            f"{len(truth)}"
        )
    return (estimate.inv() * truth).magnitude() if len(truth) else np.empty(0)


def rms(errors: np.ndarray) -> float:
    """RMS over samples of the error norm: ``sqrt(mean(|e|²))``; NaN without samples.

    Parameters
    ----------
    errors : ndarray, shape (M,) or (M, 3)
        Scalar errors (e.g. angles) or error vectors (one per row).
    """
    e = np.asarray(errors, dtype=float)
    if not e.size:
        return math.nan
    sq = e**2 if e.ndim == 1 else np.sum(e**2, axis=-1)
    return float(np.sqrt(np.mean(sq)))


def error_summary(
    estimate: Rotation,
    truth: Rotation,
    omega: np.ndarray | None = None,
    omega_true: np.ndarray | None = None,
    alpha: np.ndarray | None = None,
    alpha_true: np.ndarray | None = None,
) -> tuple[dict[str, dict[str, float]], dict[str, np.ndarray]]:
    """RMS and max error of attitude, ω and α at the same M times, in degrees.

    Parameters
    ----------
    estimate, truth : Rotation, length M
    omega, omega_true : ndarray, shape (M, 3), optional
        Body angular velocity (rad/s) of the estimate and the truth; both or neither.
    alpha, alpha_true : ndarray, shape (M, 3), optional
        Body angular acceleration (rad/s²); both or neither.

    Returns
    -------
    summary : dict
        ``{"attitude_deg" | "rate_dps" | "accel_dps2": {"rms": …, "max": …}}``, the keys whose
        inputs were given.
    per_sample : dict of str to ndarray (M,)
        The same keys: the error norm of every sample (°, °/s, °/s²).
    """
    per_sample = {"attitude_deg": np.degrees(error_angle(estimate, truth))}
    for key, est, ref in (("rate_dps", omega, omega_true), ("accel_dps2", alpha, alpha_true)):
        if (est is None) != (ref is None):
            raise ValueError(f"Expected both or neither of the estimate and truth for {key!r}")
        if est is not None:
            diff = np.asarray(est, dtype=float) - np.asarray(ref, dtype=float)
            per_sample[key] = np.degrees(np.linalg.norm(diff, axis=-1))
    summary = {
        key: {"rms": rms(e), "max": float(e.max()) if e.size else math.nan}
        for key, e in per_sample.items()
    }
    return summary, per_sample
