"""Vehicle attitude from AprilTag corners: IPPE_SQUARE pose, branch choice, ambiguity and σ.

Frames and the ``R_a_from_b`` naming are those of `ingest.apriltag._config`.

Pose of one tag: `cv2.solvePnPGeneric(..., flags=cv2.SOLVEPNP_IPPE_SQUARE)` returns the two
IPPE solutions ``(R_camera_from_tag, t)`` of the planar-square problem. When the tag is seen
nearly face-on the two fit the 4 corners almost equally well (the classic "flip" ambiguity:
the second is the first mirrored about the line of sight), so the lower reprojection error
alone picks the wrong branch about half the time. Both are kept; the ambiguity ratio
≈ ``err₂ / err₁`` (RMS reprojection errors, regularised, see `TagAttitudes`) says how
decisive the image is, and the branch is chosen by continuity (`attitudes_from_frames`).

Attitude: R_world_from_vehicle = R_world_from_tag · R_camera_from_tagᵀ · R_vehicle_from_cameraᵀ.

σ (rad) of one sample, a Gauss–Newton covariance:
  * residuals rᵢ (4 corners × 2) of the chosen pose, in undistorted pixels;
  * pixel noise σ_px² = max(Σ‖rᵢ‖² / (8 − 6), PIXEL_SIGMA_FLOOR²)  (8 residuals, 6 pose
    parameters; the floor stops a lucky near-zero residual from claiming absurd precision);
  * J (8×6) = ∂(pixels)/∂(δθ, δt) of the pinhole projection, δθ a small rotation applied to
    R_camera_from_tag on the left; Σ = σ_px² (JᵀJ)⁻¹;
  * its 3×3 rotation block, mapped to the vehicle body frame (R_world_from_vehicle·exp(ε)):
    Σ_ε = R_vehicle_from_camera Σ_δθ R_vehicle_from_cameraᵀ, returned as `covariances`;
  * σ = √(largest eigenvalue of Σ_ε), conservative: the worst direction (usually the tilt
    about an axis in the tag plane, poorly seen face-on).
Distortion is removed from the corners before the residuals (cv2.undistortPoints) and ignored
in J, a second-order effect for the modest distortion of automotive cameras.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fusion import OrientationSamples

from ._config import AprilTagConfig, tag_corners
from ._detection import (
    REJECT_BEHIND,
    REJECT_PNP_FAILED,
    REJECT_UNKNOWN_ID,
    DetectionReport,
    _to_gray,
    make_detector,
)

__all__ = [
    "AMBIGUITY_RATIO_THRESHOLD",
    "MAX_CONTINUITY_GAP",
    "PIXEL_SIGMA_FLOOR",
    "TagAttitudes",
    "attitudes_from_frames",
]

logger = logging.getLogger(__name__)

#: Below this ambiguity ratio (≈ err₂/err₁, see `TagAttitudes.ambiguity_ratios`) a sample is
#: flagged ``ambiguous``: the image barely prefers one IPPE branch, so the branch came from
#: continuity, not from the pixels. The flip's reprojection cost grows with the viewing angle
#: and the tag's size in pixels: measured on renders, a 120 px tag scores above 3 from ~3°
#: off-axis, a 50 px tag from ~15°.
AMBIGUITY_RATIO_THRESHOLD = 3.0
#: Floor of the per-sample pixel noise used in σ (px): corner refinement does not beat
#: ~0.1 px on real sensors, and 2 residual degrees of freedom give a very noisy estimate.
PIXEL_SIGMA_FLOOR = 0.1
#: Consecutive samples further apart than this (s) are not linked by continuity: the vehicle
#: may have turned by more than the branch separation; each such segment is seeded anew.
MAX_CONTINUITY_GAP = 1.0


@dataclass(frozen=True)
class TagAttitudes:
    """Camera-derived vehicle attitudes and their per-sample diagnostics (all arrays, length N).

    Attributes
    ----------
    samples : OrientationSamples
        ``R_world_from_vehicle`` at the frame times, ``source="camera"``.
    positions : ndarray, shape (N, 3)
        Vehicle origin in world coordinates, metres.
    tag_ids : ndarray of int, shape (N,)
        Tag each sample was computed from.
    frame_indices : ndarray of int, shape (N,)
        Index of the frame (0-based, in reading order).
    sigmas : ndarray, shape (N,)
        1-σ attitude uncertainty in rad (worst axis; formula in the module docstring).
    covariances : ndarray, shape (N, 3, 3)
        Attitude covariance in rad², body-frame perturbation ``R·exp(ε)``.
    alternatives : Rotation, length N
        ``R_world_from_vehicle`` of the IPPE branch *not* chosen.
    branch_errors : ndarray, shape (N, 2)
        Raw RMS reprojection errors (px) of the better and the worse IPPE branch.
    ambiguity_ratios : ndarray, shape (N,)
        ``√((e₂² + f²) / (e₁² + f²))`` with ``e₁ ≤ e₂`` the columns of `branch_errors` and
        ``f`` the pixel-noise floor: the reprojection-error ratio of the worse branch over the
        better one, tending to 1 when both fit within the noise (≥ 1).
    ambiguous : ndarray of bool, shape (N,)
        ``ambiguity_ratios < ambiguity threshold``.
    reprojection_errors : ndarray, shape (N,)
        RMS reprojection error of the chosen branch, pixels.
    branches : ndarray of int, shape (N,)
        0 if the chosen branch is the lower-error one, 1 otherwise.
    report : DetectionReport
        Frame and rejection counts.
    """

    samples: OrientationSamples
    positions: np.ndarray
    tag_ids: np.ndarray
    frame_indices: np.ndarray
    sigmas: np.ndarray
    covariances: np.ndarray
    alternatives: Rotation
    branch_errors: np.ndarray
    ambiguity_ratios: np.ndarray
    ambiguous: np.ndarray
    reprojection_errors: np.ndarray
    branches: np.ndarray
    report: DetectionReport

    def __len__(self) -> int:
        return len(self.samples)

    @property
    def times(self) -> np.ndarray:
        """Sample times, seconds, shape (N,)."""
        return self.samples.times

    @property
    def rotations(self) -> Rotation:
        """``R_world_from_vehicle``, length N."""
        return self.samples.rotations


@dataclass
class _Raw:
    """Per-detection raw PnP output, collected frame by frame, vectorised afterwards."""

    frame: list[int] = field(default_factory=list)
    tag: list[int] = field(default_factory=list)
    rvecs: list[np.ndarray] = field(default_factory=list)  # (2, 3), sorted by error
    tvecs: list[np.ndarray] = field(default_factory=list)  # (2, 3)
    errors: list[np.ndarray] = field(default_factory=list)  # (2,)
    corners: list[np.ndarray] = field(default_factory=list)  # (4, 2) distorted pixels


def _detect(
    frames: Iterable[np.ndarray],
    config: AprilTagConfig,
    detector: cv2.aruco.ArucoDetector,
    report: DetectionReport,
) -> _Raw:
    raw = _Raw()
    k, dist = config.camera_matrix, config.dist_coeffs
    objects = {tid: tag_corners(tag.size) for tid, tag in config.tags.items()}
    for index, frame in enumerate(frames):
        report.frames_read += 1
        corners, ids, _ = detector.detectMarkers(_to_gray(frame, index))
        if ids is None or len(ids) == 0:
            report.frames_without_tag += 1
            report.empty_frames.append(index)
            continue
        known = 0
        for c, tid in zip(corners, np.asarray(ids).reshape(-1).tolist(), strict=True):
            if tid not in objects:
                report._reject(REJECT_UNKNOWN_ID)
                report.unknown_ids[tid] = report.unknown_ids.get(tid, 0) + 1
                continue
            known += 1
            img_pts = np.ascontiguousarray(c, dtype=np.float64).reshape(4, 1, 2)
            n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
                objects[tid], img_pts, k, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
            )
            if n < 2:
                report._reject(REJECT_PNP_FAILED)
                continue
            e = np.asarray(errs, dtype=float).reshape(-1)[:2]
            order = np.argsort(e, kind="stable")
            raw.frame.append(index)
            raw.tag.append(tid)
            raw.rvecs.append(np.stack([np.reshape(rvecs[j], 3) for j in order]))
            raw.tvecs.append(np.stack([np.reshape(tvecs[j], 3) for j in order]))
            raw.errors.append(e[order])
            raw.corners.append(img_pts.reshape(4, 2))
        if known == 0:
            report.frames_without_known_tag += 1
    return raw


def _choose_branches(
    times: np.ndarray,
    candidates: np.ndarray,
    ratios: np.ndarray,
    threshold: float,
    prior: OrientationSamples | None,
    max_gap: float,
) -> np.ndarray:
    """Pick IPPE branch 0/1 per detection. `candidates`: quaternions (M, 2, 4), time order.

    1. Decisive samples (``ratio >= threshold``) keep the lower-error branch: the pixels
       decide, and they must be able to overrule a continuity that followed the mirror branch
       through a face-on pass (where the branches meet and cannot be told apart).
    2. Ambiguous samples where a `prior` (e.g. IMU attitude in the tags' world frame) covers
       the time take the branch closest to the prior slerped to that time.
    3. The rest follow continuity: samples are walked in time order within segments without
       gaps > `max_gap`, forwards then backwards, each taking the branch closest to the
       attitude already chosen next to it. A segment with nothing chosen yet is seeded by its
       most decisive sample's lower-error branch.
    """
    m = times.size
    branch = np.where(ratios >= threshold, 0, -1)

    def closest(ref: np.ndarray, idx: np.ndarray | int) -> np.ndarray:
        c = candidates[idx]  # (..., 2, 4)
        return np.argmax(np.abs(np.einsum("...bk,...k->...b", c, ref)), axis=-1)

    if prior is not None and len(prior) < 2:
        raise ValueError(f"Expected `prior` to hold at least 2 samples, got {len(prior)}")
    if prior is not None:
        order = np.argsort(prior.times, kind="stable")
        pt = prior.times[order]
        keep = np.concatenate(([True], np.diff(pt) > 0))
        slerp = Slerp(pt[keep], prior.rotations[order][keep])
        use = (branch < 0) & (times >= pt[0]) & (times <= pt[-1])
        if use.any():
            idx = np.flatnonzero(use)
            branch[idx] = closest(slerp(times[idx]).as_quat(), idx)

    breaks = np.flatnonzero(np.diff(times) > max_gap) + 1
    for seg in np.split(np.arange(m), breaks):
        if seg.size == 0:
            continue
        if np.all(branch[seg] < 0):
            seed = seg[np.argmax(ratios[seg])]
            branch[seed] = 0
        # Forward then backward sweep: each unset sample follows its already-set neighbour.
        for i in seg[1:]:
            if branch[i] < 0 and branch[i - 1] >= 0:
                branch[i] = closest(candidates[i - 1, branch[i - 1]], i)
        for i in seg[-2::-1]:
            if branch[i] < 0 and branch[i + 1] >= 0:
                branch[i] = closest(candidates[i + 1, branch[i + 1]], i)
    return branch


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of (..., 3) vectors, shape (..., 3, 3)."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def attitudes_from_frames(
    frames: Iterable[np.ndarray],
    times: Sequence[float] | np.ndarray,
    config: AprilTagConfig,
    *,
    prior: OrientationSamples | None = None,
    choose: Literal["continuity", "lowest_error"] = "continuity",
    per_frame: Literal["best", "all"] = "best",
    detector: cv2.aruco.ArucoDetector | None = None,
    ambiguity_threshold: float = AMBIGUITY_RATIO_THRESHOLD,
    pixel_sigma_floor: float = PIXEL_SIGMA_FLOOR,
    max_continuity_gap: float = MAX_CONTINUITY_GAP,
) -> TagAttitudes:
    """Detect tags in frames and turn them into vehicle attitude samples.

    Parameters
    ----------
    frames : iterable of ndarray, each (H, W) or (H, W, 3) uint8 (BGR)
        Images in time order; consumed once (a generator over a video is fine).
    times : array_like, shape (F,)
        Time of each frame in seconds on the common clock; F must equal the number of frames.
    config : AprilTagConfig
        Intrinsics, extrinsics and tag map.
    prior : OrientationSamples, optional
        Predicted vehicle attitude (e.g. from the IMU, expressed in the tags' world frame);
        where it covers the time of an ambiguous sample, the IPPE branch closest to it wins.
    choose : {"continuity", "lowest_error"}
        ``"continuity"`` (default): decisive samples keep the lower-error branch, ambiguous
        ones take the branch closest to the prior or to their neighbour; ``"lowest_error"``
        always takes the branch with the smaller reprojection error (for comparison).
    per_frame : {"best", "all"}
        ``"best"`` keeps one sample per frame, the detection with the smallest σ, so times
        are unique; ``"all"`` keeps every known-tag detection (times may repeat).
    detector : cv2.aruco.ArucoDetector, optional
        Defaults to `make_detector()`.
    ambiguity_threshold : float
        Samples with ambiguity ratio below this are flagged ``ambiguous``.
    pixel_sigma_floor : float
        Lower bound of the pixel noise in the σ formula, px.
    max_continuity_gap : float
        Continuity does not bridge gaps longer than this, seconds.

    Returns
    -------
    TagAttitudes
        Samples (possibly empty) and the detection report.
    """
    t = np.asarray(times, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"Expected `times` to have shape (F,), got {t.shape}")
    if choose not in ("continuity", "lowest_error"):
        raise ValueError(f"Expected `choose` in ('continuity', 'lowest_error'), got {choose!r}")
    if per_frame not in ("best", "all"):
        raise ValueError(f"Expected `per_frame` in ('best', 'all'), got {per_frame!r}")
    if not ambiguity_threshold >= 1.0:
        raise ValueError(f"Expected `ambiguity_threshold` >= 1, got {ambiguity_threshold}")
    if not pixel_sigma_floor > 0:
        raise ValueError(f"Expected `pixel_sigma_floor` > 0, got {pixel_sigma_floor}")
    detector = make_detector() if detector is None else detector
    report = DetectionReport()

    def counted() -> Iterator[np.ndarray]:
        for i, f in enumerate(frames):
            if i >= t.size:
                raise ValueError(f"Got more frames than `times` ({t.size}): frame {i} has no time")
            yield f

    raw = _detect(counted(), config, detector, report)
    if report.frames_read != t.size:
        raise ValueError(
            f"Expected {t.size} frames (one per entry of `times`), got {report.frames_read}"
        )
    if t.size > 1 and np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ValueError(
            f"Expected `times` to be strictly increasing, got {t[i]} after {t[i - 1]} at index {i}"
        )
    m = len(raw.frame)
    if m == 0:
        logger.info("No known tag in %d frames: %s", report.frames_read, report.summary())
        return _empty(report)

    frame_idx = np.asarray(raw.frame)
    tag_ids = np.asarray(raw.tag)
    rvecs = np.stack(raw.rvecs)  # (M, 2, 3)
    tvecs = np.stack(raw.tvecs)  # (M, 2, 3)
    errors = np.stack(raw.errors)  # (M, 2)
    corners = np.stack(raw.corners)  # (M, 4, 2)
    # Ambiguity ratio, regularised by the pixel-noise floor f: √((e₂² + f²) / (e₁² + f²)).
    # Raw e₂/e₁ is meaningless once both errors are below the corner noise (a face-on tag
    # with a lucky e₁ ≈ 0.005 px would score 10 though both branches fit equally well); with
    # f it tends to 1 when the pixels cannot tell the branches apart and to e₂/e₁ when they can.
    f2 = pixel_sigma_floor**2
    ratios = np.sqrt((errors[:, 1] ** 2 + f2) / (errors[:, 0] ** 2 + f2))

    # Vehicle attitude of both branches: R_wv = R_wt · R_ctᵀ · R_vcᵀ.
    r_ct = Rotation.from_rotvec(rvecs.reshape(-1, 3))
    tag_quat = {tid: tag.rotation.as_quat() for tid, tag in config.tags.items()}
    r_wt = Rotation.from_quat(np.stack([tag_quat[i] for i in np.repeat(tag_ids, 2)]))
    r_wc = r_wt * r_ct.inv()
    r_wv = r_wc * config.vehicle_from_camera.inv()
    quats = r_wv.as_quat().reshape(m, 2, 4)

    sample_t = t[frame_idx]
    if choose == "lowest_error":
        branch = np.zeros(m, dtype=int)
    else:
        branch = _choose_branches(
            sample_t, quats, ratios, ambiguity_threshold, prior, max_continuity_gap
        )
    pick = np.arange(m) * 2 + branch
    r_ct_c, r_wc_c, r_wv_c = r_ct[pick], r_wc[pick], r_wv[pick]
    t_ct = tvecs[np.arange(m), branch]  # (M, 3) tag centre in camera

    # Positions: camera centre p_wc = p_wt − R_wc·t_ct; vehicle p_wv = p_wc − R_wv·p_vc.
    p_wt = np.stack([config.tags[i].position for i in tag_ids])
    p_wc = p_wt - r_wc_c.apply(t_ct)
    p_wv = p_wc - r_wv_c.apply(config.camera_position)

    # Gauss–Newton covariance (module docstring), vectorised over detections and corners.
    obj = np.stack([tag_corners(config.tags[i].size) for i in tag_ids])  # (M, 4, 3)
    rx = np.einsum("mij,mkj->mki", r_ct_c.as_matrix(), obj)  # R·X, (M, 4, 3)
    xc = rx + t_ct[:, None, :]
    k = config.camera_matrix
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    z = xc[..., 2]
    proj = np.stack([fx * xc[..., 0] / z + cx, fy * xc[..., 1] / z + cy], -1)
    undist = cv2.undistortPoints(corners.reshape(-1, 1, 2), k, config.dist_coeffs, P=k).reshape(
        m, 4, 2
    )
    resid = undist - proj
    dof = 2 * 4 - 6
    sigma_px2 = np.maximum(np.sum(resid**2, axis=(1, 2)) / dof, pixel_sigma_floor**2)
    duv = np.zeros((m, 4, 2, 3))
    duv[..., 0, 0] = fx / z
    duv[..., 0, 2] = -fx * xc[..., 0] / z**2
    duv[..., 1, 1] = fy / z
    duv[..., 1, 2] = -fy * xc[..., 1] / z**2
    dx = np.concatenate([-_skew(rx), np.broadcast_to(np.eye(3), (m, 4, 3, 3))], axis=-1)
    jac = np.einsum("mkij,mkjl->mkil", duv, dx).reshape(m, 8, 6)
    info = np.einsum("mki,mkj->mij", jac, jac)
    cov6 = sigma_px2[:, None, None] * np.linalg.pinv(info, hermitian=True)
    r_vc = config.vehicle_from_camera.as_matrix()
    cov = r_vc @ cov6[:, :3, :3] @ r_vc.T
    sigmas = np.sqrt(np.linalg.eigvalsh(cov)[:, -1])

    normal_c = r_ct_c.apply(np.array([0.0, 0.0, 1.0]))  # printed face's normal, camera frame
    behind = (t_ct[:, 2] <= 0) | (np.einsum("mi,mi->m", normal_c, t_ct) >= 0)
    if behind.any():
        # Physically impossible poses (tag behind the camera, or its back face shown).
        report._reject(REJECT_BEHIND, int(behind.sum()))
    ok = ~behind

    ambiguous = ratios < ambiguity_threshold
    report.detections = int(ok.sum())
    report.ambiguous = int((ambiguous & ok).sum())
    sel = np.flatnonzero(ok)
    if per_frame == "best" and sel.size:
        order = sel[np.lexsort((sigmas[sel], frame_idx[sel]))]
        first = np.concatenate(([True], np.diff(frame_idx[order]) > 0))
        sel = order[first]
    logger.info("AprilTag: %s", report.summary())
    return TagAttitudes(
        samples=OrientationSamples(sample_t[sel], r_wv_c[sel], source="camera"),
        positions=p_wv[sel],
        tag_ids=tag_ids[sel],
        frame_indices=frame_idx[sel],
        sigmas=sigmas[sel],
        covariances=cov[sel],
        alternatives=r_wv[np.arange(m) * 2 + 1 - branch][sel],
        branch_errors=errors[sel],
        ambiguity_ratios=ratios[sel],
        ambiguous=ambiguous[sel],
        reprojection_errors=errors[np.arange(m), branch][sel],
        branches=branch[sel],
        report=report,
    )


def _empty(report: DetectionReport) -> TagAttitudes:
    return TagAttitudes(
        samples=OrientationSamples(np.zeros(0), Rotation.from_quat(np.zeros((0, 4))), "camera"),
        positions=np.zeros((0, 3)),
        tag_ids=np.zeros(0, dtype=int),
        frame_indices=np.zeros(0, dtype=int),
        sigmas=np.zeros(0),
        covariances=np.zeros((0, 3, 3)),
        alternatives=Rotation.from_quat(np.zeros((0, 4))),
        branch_errors=np.zeros((0, 2)),
        ambiguity_ratios=np.zeros(0),
        ambiguous=np.zeros(0, dtype=bool),
        reprojection_errors=np.zeros(0),
        branches=np.zeros(0, dtype=int),
        report=report,
    )
