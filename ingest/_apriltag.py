"""Vehicle attitude from AprilTag (tag36h11) detections: config, detection, pose, branch choice.

Configuration (TOML → `AprilTagConfig`)
---------------------------------------

Frames and conventions (used by `ingest.apriltag` and `replay.render_tags`):

* **Camera frame** — OpenCV: x right, y down, z along the optical axis; pixel centres sit at
  integer pixel coordinates.
* **Tag frame** — origin at the centre of the black square, x to the right and y up as the tag
  is printed, z out of the printed face (towards a viewer who can read it). The corners, in
  ArUco order (top-left, top-right, bottom-right, bottom-left), are at
  ``(∓s/2, ±s/2, 0)`` exactly as `cv2.SOLVEPNP_IPPE_SQUARE` expects; ``s`` is the edge of the
  black square (8 of the 10 cells of a tag36h11, the usual AprilTag "tag size").
* **World frame** — whatever frame the tag positions are surveyed in (e.g. x east, y north,
  z up). Vehicle attitudes come out in this frame.
* **Vehicle frame** — the frame the smoother works in (e.g. ISO 8855: x forward, y left, z up).

A rotation named ``R_a_from_b`` maps coordinates in frame *b* to frame *a*; the tag placement
gives ``R_world_from_tag``, the extrinsics give ``R_vehicle_from_camera`` and the position of
the camera's optical centre in the vehicle frame.

TOML layout (see ``tests/files/apriltag/camera.toml``)::

    [camera]
    fx = 600.0             # focal lengths and principal point in pixels
    fy = 600.0
    cx = 319.5
    cy = 239.5
    distortion = []        # OpenCV order k1 k2 p1 p2 [k3 [k4 k5 k6 ...]]; empty = none
    width = 640            # optional; needed only to render
    height = 480

    [extrinsics]           # camera in the vehicle
    position = [1.5, 0.0, 1.2]
    matrix = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]   # R_vehicle_from_camera

    [tags]
    family = "tag36h11"
    size = 0.16            # black-square edge, metres

    [[tags.placement]]
    id = 0
    position = [10.0, 0.0, 1.2]
    euler_deg = [90.0, 0.0, 90.0]                  # R_world_from_tag
    euler_seq = "xyz"

Every rotation is given by exactly one of ``quaternion`` (x, y, z, w: scipy's scalar-last
order), ``matrix`` (3×3, proper orthonormal), ``rotvec_deg``, or ``euler_deg`` with
``euler_seq`` (scipy notation: lower case extrinsic, upper case intrinsic).

Pose, branch choice and σ
-------------------------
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

import csv
import glob
import logging
import math
import tomllib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fusion import OrientationSamples

__all__ = [
    "AMBIGUITY_RATIO_THRESHOLD",
    "MAX_CONTINUITY_GAP",
    "PIXEL_SIGMA_FLOOR",
    "AprilTagConfig",
    "DetectionReport",
    "TagAttitudes",
    "TagPlacement",
    "attitudes_from_frames",
    "attitudes_from_images",
    "attitudes_from_video",
    "make_detector",
    "read_times_sidecar",
    "tag_corners",
]

logger = logging.getLogger(__name__)

#: The only family this reader decodes (OpenCV's ``DICT_APRILTAG_36h11``).
SUPPORTED_FAMILY = "tag36h11"
#: Number of ids in tag36h11.
TAG36H11_COUNT = 587
#: A 3×3 matrix counts as a rotation if ``‖RᵀR − I‖∞`` and ``|det R − 1|`` stay below this;
#: 1e-6 admits matrices typed with 7 significant digits, rejects anything visibly skewed.
ROTATION_MATRIX_TOLERANCE = 1e-6

_ROTATION_KEYS = ("quaternion", "matrix", "rotvec_deg", "euler_deg")


def _where(context: str, key: str) -> str:
    return f"`{context}.{key}`" if context else f"`{key}`"


def _float(table: Mapping, key: str, context: str, *, positive: bool = False) -> float:
    if key not in table:
        raise ValueError(f"Missing {_where(context, key)} in AprilTag config")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(
            f"Expected {_where(context, key)} to be a number, got {type(value).__name__} {value!r}"
        )
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"Expected {_where(context, key)} to be finite, got {value}")
    if positive and value <= 0:
        raise ValueError(f"Expected {_where(context, key)} to be > 0, got {value}")
    return value


def _vector(table: Mapping, key: str, context: str, length: int | None) -> np.ndarray:
    if key not in table:
        raise ValueError(f"Missing {_where(context, key)} in AprilTag config")
    try:
        v = np.asarray(table[key], dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"Expected {_where(context, key)} to be a list of numbers, got {table[key]!r}"
        ) from exc
    if v.ndim != 1 or (length is not None and v.size != length):
        want = f"({length},)" if length is not None else "(k,)"
        raise ValueError(f"Expected {_where(context, key)} to have shape {want}, got {v.shape}")
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise ValueError(
            f"Expected {_where(context, key)} to be finite, got {v[bad[0]]} at index {bad[0]}"
        )
    return v


def _rotation(table: Mapping, context: str) -> Rotation:
    given = [k for k in _ROTATION_KEYS if k in table]
    if len(given) != 1:
        raise ValueError(
            f"Expected exactly one of {', '.join(_ROTATION_KEYS)} in `{context}`, "
            f"got {given if given else 'none'}"
        )
    key = given[0]
    if key == "quaternion":
        q = _vector(table, key, context, 4)
        norm = float(np.linalg.norm(q))
        if norm < 0.5 or abs(norm - 1.0) > 1e-3:
            # A typo (or a w-first quaternion of norm ≠ 1) should not be normalised away.
            raise ValueError(
                f"Expected {_where(context, key)} to be a unit quaternion (x, y, z, w), "
                f"got norm {norm:.6g} for {q.tolist()}"
            )
        return Rotation.from_quat(q)
    if key == "matrix":
        try:
            m = np.asarray(table[key], dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(
                f"Expected {_where(context, key)} to be a 3×3 list of numbers, got {table[key]!r}"
            ) from exc
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise ValueError(
                f"Expected {_where(context, key)} to be a finite 3×3 matrix, got shape {m.shape}"
            )
        ortho = float(np.max(np.abs(m.T @ m - np.eye(3))))
        det = float(np.linalg.det(m))
        if ortho > ROTATION_MATRIX_TOLERANCE or abs(det - 1.0) > ROTATION_MATRIX_TOLERANCE:
            raise ValueError(
                f"Expected {_where(context, key)} to be a rotation matrix, got "
                f"max |RᵀR − I| = {ortho:.3g} and det = {det:.6g}"
            )
        return Rotation.from_matrix(m)
    if key == "rotvec_deg":
        return Rotation.from_rotvec(_vector(table, key, context, 3), degrees=True)
    seq = table.get("euler_seq")
    if not isinstance(seq, str) or len(seq) != 3:
        raise ValueError(
            f"Expected {_where(context, 'euler_seq')} to be a 3-letter axis sequence such as "
            f"'xyz' or 'ZYX' alongside `euler_deg`, got {seq!r}"
        )
    angles = _vector(table, key, context, 3)
    try:
        return Rotation.from_euler(seq, angles, degrees=True)
    except ValueError as exc:
        raise ValueError(f"Invalid {_where(context, 'euler_seq')} {seq!r}: {exc}") from exc


def _reject_unknown(table: Mapping, allowed: set[str], context: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ValueError(
            f"Unknown key(s) {unknown} in `{context}` of AprilTag config; "
            f"allowed: {sorted(allowed)}"
        )


def _table(data: Mapping, key: str) -> Mapping:
    if key not in data:
        raise ValueError(f"Missing table `[{key}]` in AprilTag config")
    value = data[key]
    if not isinstance(value, Mapping):
        raise TypeError(f"Expected `{key}` to be a table, got {type(value).__name__}")
    return value


@dataclass(frozen=True)
class TagPlacement:
    """Where one tag sits in the world.

    Parameters
    ----------
    tag_id : int
        tag36h11 id, 0 … 586.
    rotation : Rotation
        ``R_world_from_tag`` (single rotation).
    position : ndarray, shape (3,)
        Centre of the black square in world coordinates, metres.
    size : float
        Edge of the black square in metres.
    """

    tag_id: int
    rotation: Rotation
    position: np.ndarray
    size: float

    def corners_world(self) -> np.ndarray:
        """The 4 corners in ArUco order, world coordinates, shape (4, 3)."""
        return self.position + self.rotation.apply(tag_corners(self.size))


def tag_corners(size: float) -> np.ndarray:
    """Corners of a tag in its own frame, ArUco/IPPE_SQUARE order, shape (4, 3)."""
    h = size / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class AprilTagConfig:
    """Intrinsics, extrinsics and tag map, validated.

    Parameters
    ----------
    camera_matrix : ndarray, shape (3, 3)
        ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    dist_coeffs : ndarray, shape (k,)
        OpenCV distortion coefficients (k ∈ {0, 4, 5, 8, 12, 14}).
    tags : dict of int to TagPlacement
        Known tags by id; detections of other ids are rejected and counted.
    vehicle_from_camera : Rotation
        ``R_vehicle_from_camera`` (single).
    camera_position : ndarray, shape (3,)
        Optical centre in vehicle coordinates, metres.
    image_size : tuple of int or None
        ``(width, height)`` in pixels if given; needed only to render.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    tags: dict[int, TagPlacement]
    vehicle_from_camera: Rotation
    camera_position: np.ndarray
    image_size: tuple[int, int] | None = None
    family: str = field(default=SUPPORTED_FAMILY)

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=float)
        if k.shape != (3, 3):
            raise ValueError(f"Expected `camera_matrix` to have shape (3, 3), got {k.shape}")
        d = np.asarray(self.dist_coeffs, dtype=float).reshape(-1)
        if d.size not in (0, 4, 5, 8, 12, 14):
            raise ValueError(
                f"Expected `distortion` to have 0, 4, 5, 8, 12 or 14 coefficients "
                f"(OpenCV order), got {d.size}"
            )
        if self.family != SUPPORTED_FAMILY:
            raise ValueError(
                f"Expected `tags.family` to be {SUPPORTED_FAMILY!r}, got {self.family!r}"
            )
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "camera_position", np.asarray(self.camera_position, float))

    @classmethod
    def from_toml(cls, path: str | Path) -> AprilTagConfig:
        """Read and validate a TOML file (layout in the module docstring)."""
        path = Path(path)
        with path.open("rb") as f:
            try:
                data = tomllib.load(f)
            except tomllib.TOMLDecodeError as exc:
                raise ValueError(f"Invalid TOML in AprilTag config {path}: {exc}") from exc
        return cls.from_dict(data)

    @classmethod
    def from_dict(cls, data: Mapping) -> AprilTagConfig:
        """Validate a parsed TOML document; errors name the offending key and value."""
        _reject_unknown(data, {"camera", "extrinsics", "tags"}, "<root>")
        cam = _table(data, "camera")
        _reject_unknown(cam, {"fx", "fy", "cx", "cy", "distortion", "width", "height"}, "camera")
        fx = _float(cam, "fx", "camera", positive=True)
        fy = _float(cam, "fy", "camera", positive=True)
        cx = _float(cam, "cx", "camera")
        cy = _float(cam, "cy", "camera")
        dist = _vector(cam, "distortion", "camera", None) if "distortion" in cam else np.zeros(0)
        if ("width" in cam) != ("height" in cam):
            raise ValueError("Expected both or neither of `camera.width` and `camera.height`")
        size = None
        if "width" in cam:
            w, h = cam["width"], cam["height"]
            for key, v in (("width", w), ("height", h)):
                if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                    raise ValueError(f"Expected `camera.{key}` to be a positive integer, got {v!r}")
            size = (int(w), int(h))
            if not (0 <= cx < w and 0 <= cy < h):
                raise ValueError(
                    f"Expected the principal point inside the {w}×{h} image, got cx={cx}, cy={cy}"
                )

        ext = _table(data, "extrinsics")
        _reject_unknown(ext, {"position", "euler_seq", *_ROTATION_KEYS}, "extrinsics")
        r_vc = _rotation(ext, "extrinsics")
        p_vc = _vector(ext, "position", "extrinsics", 3)

        tags_t = _table(data, "tags")
        _reject_unknown(tags_t, {"family", "size", "placement"}, "tags")
        family = tags_t.get("family", SUPPORTED_FAMILY)
        if family != SUPPORTED_FAMILY:
            raise ValueError(f"Expected `tags.family` to be {SUPPORTED_FAMILY!r}, got {family!r}")
        default_size = _float(tags_t, "size", "tags", positive=True) if "size" in tags_t else None
        placements = tags_t.get("placement")
        if not isinstance(placements, list) or not placements:
            raise ValueError(
                "Expected at least one `[[tags.placement]]` table (id, position, rotation)"
            )
        tags: dict[int, TagPlacement] = {}
        for i, p in enumerate(placements):
            ctx = f"tags.placement[{i}]"
            if not isinstance(p, Mapping):
                raise TypeError(f"Expected `{ctx}` to be a table, got {type(p).__name__}")
            _reject_unknown(p, {"id", "position", "size", "euler_seq", *_ROTATION_KEYS}, ctx)
            tid = p.get("id")
            if isinstance(tid, bool) or not isinstance(tid, int):
                raise ValueError(f"Expected `{ctx}.id` to be an integer, got {tid!r}")
            if not 0 <= tid < TAG36H11_COUNT:
                raise ValueError(
                    f"Expected `{ctx}.id` in 0…{TAG36H11_COUNT - 1} (tag36h11), got {tid}"
                )
            if tid in tags:
                raise ValueError(f"Duplicate tag id {tid} in `{ctx}`")
            if "size" in p:
                tsize = _float(p, "size", ctx, positive=True)
            elif default_size is not None:
                tsize = default_size
            else:
                raise ValueError(f"Missing `{ctx}.size` and no default `tags.size`")
            tags[tid] = TagPlacement(tid, _rotation(p, ctx), _vector(p, "position", ctx, 3), tsize)

        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(k, dist, tags, r_vc, p_vc, size, family)

    def to_toml(self) -> str:
        """TOML text that `from_toml` reads back to an equal config (rotations as quaternions)."""

        def num(x: float) -> str:
            return repr(float(x))

        def vec(v: np.ndarray) -> str:
            return "[" + ", ".join(num(x) for x in np.ravel(v)) + "]"

        k = self.camera_matrix
        lines = [
            "[camera]",
            f"fx = {num(k[0, 0])}",
            f"fy = {num(k[1, 1])}",
            f"cx = {num(k[0, 2])}",
            f"cy = {num(k[1, 2])}",
            f"distortion = {vec(self.dist_coeffs)}",
        ]
        if self.image_size is not None:
            lines += [f"width = {self.image_size[0]}", f"height = {self.image_size[1]}"]
        lines += [
            "",
            "[extrinsics]  # camera in vehicle: R_vehicle_from_camera, optical centre",
            f"position = {vec(self.camera_position)}",
            f"quaternion = {vec(self.vehicle_from_camera.as_quat())}",
            "",
            "[tags]",
            f'family = "{self.family}"',
        ]
        for tag in self.tags.values():
            lines += [
                "",
                "[[tags.placement]]  # R_world_from_tag, centre in world",
                f"id = {tag.tag_id}",
                f"size = {num(tag.size)}",
                f"position = {vec(tag.position)}",
                f"quaternion = {vec(tag.rotation.as_quat())}",
            ]
        return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Detection and pose
# ---------------------------------------------------------------------------------------------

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
#: Image files picked up from a folder.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")
#: Rejection reasons counted in `DetectionReport.rejected`.
REJECT_UNKNOWN_ID = "unknown tag id (not in config)"
REJECT_PNP_FAILED = "solvePnPGeneric(SOLVEPNP_IPPE_SQUARE) returned fewer than 2 solutions"
REJECT_BEHIND = "pose puts the tag behind the camera or shows its back face"

_REFINEMENTS = {
    "none": "CORNER_REFINE_NONE",
    "subpix": "CORNER_REFINE_SUBPIX",
    "contour": "CORNER_REFINE_CONTOUR",
    "apriltag": "CORNER_REFINE_APRILTAG",
}


def make_detector(corner_refinement: str = "subpix") -> cv2.aruco.ArucoDetector:
    """An ArUco detector for tag36h11 with corner refinement.

    Parameters
    ----------
    corner_refinement : {"subpix", "apriltag", "contour", "none"}
        OpenCV corner refinement (`cv2.aruco.CORNER_REFINE_*`, looked up by name).
        ``"subpix"`` measured best on rendered tags here (see tests/test_apriltag.py).
    """
    if corner_refinement not in _REFINEMENTS:
        raise ValueError(
            f"Expected `corner_refinement` in {sorted(_REFINEMENTS)}, got {corner_refinement!r}"
        )
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = getattr(cv2.aruco, _REFINEMENTS[corner_refinement])
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    return cv2.aruco.ArucoDetector(dictionary, params)


@dataclass
class DetectionReport:
    """What happened to every frame and every decoded marker.

    Attributes
    ----------
    frames_read : int
        Frames (images or video frames) decoded.
    frames_without_tag : int
        Frames in which no tag36h11 marker was decoded at all (not an error).
    frames_without_known_tag : int
        Frames whose decoded markers all had ids missing from the config.
    detections : int
        Known-tag detections turned into poses.
    rejected : dict of str to int
        Decoded markers not turned into poses, by reason (``REJECT_*``).
    unknown_ids : dict of int to int
        Occurrences of each id missing from the config.
    ambiguous : int
        Posed detections flagged ambiguous (before any one-per-frame selection).
    empty_frames : list of int
        Indices of the frames without any tag.
    """

    frames_read: int = 0
    frames_without_tag: int = 0
    frames_without_known_tag: int = 0
    detections: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    unknown_ids: dict[int, int] = field(default_factory=dict)
    ambiguous: int = 0
    empty_frames: list[int] = field(default_factory=list)

    def _reject(self, reason: str, n: int = 1) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + n

    def summary(self) -> str:
        """One human-readable paragraph."""
        parts = [
            f"{self.frames_read} frames read, {self.frames_without_tag} without any tag, "
            f"{self.frames_without_known_tag} with only unknown tags; "
            f"{self.detections} detections posed, {self.ambiguous} ambiguous"
        ]
        for reason, n in sorted(self.rejected.items()):
            parts.append(f"{n} rejected: {reason}")
        if self.unknown_ids:
            ids = ", ".join(f"{k}×{v}" for k, v in sorted(self.unknown_ids.items()))
            parts.append(f"unknown ids: {ids}")
        return "; ".join(parts)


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

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for an encoder (e.g. CAN frames): times, quaternions (x, y, z, w), …"""
        return {
            "times": self.samples.times,
            "quaternions": self.samples.rotations.as_quat(),
            "positions": self.positions,
            "tag_ids": self.tag_ids,
            "sigmas": self.sigmas,
            "ambiguity_ratios": self.ambiguity_ratios,
            "ambiguous": self.ambiguous,
        }


@dataclass
class _Raw:
    """Per-detection raw PnP output, collected frame by frame, vectorised afterwards."""

    frame: list[int] = field(default_factory=list)
    tag: list[int] = field(default_factory=list)
    rvecs: list[np.ndarray] = field(default_factory=list)  # (2, 3), sorted by error
    tvecs: list[np.ndarray] = field(default_factory=list)  # (2, 3)
    errors: list[np.ndarray] = field(default_factory=list)  # (2,)
    corners: list[np.ndarray] = field(default_factory=list)  # (4, 2) distorted pixels


def _to_gray(frame: np.ndarray, index: int) -> np.ndarray:
    img = np.asarray(frame)
    if img.dtype != np.uint8:
        raise ValueError(f"Expected frame {index} to be uint8, got {img.dtype}")
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    raise ValueError(f"Expected frame {index} to be (H, W) or (H, W, 3), got shape {img.shape}")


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


# ---------------------------------------------------------------------------------------------
# Readers: image sequences and video files
# ---------------------------------------------------------------------------------------------


def read_times_sidecar(path: str | Path) -> np.ndarray:
    """Frame times from a CSV sidecar with a ``time`` column (seconds), one row per frame.

    Other columns (e.g. ``frame`` or ``file``) are ignored; rows are in frame order.

    Returns
    -------
    ndarray, shape (F,)
    """
    path = Path(path)
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or "time" not in reader.fieldnames:
            raise ValueError(
                f"Expected a `time` column in times sidecar {path}, got columns {reader.fieldnames}"
            )
        out = []
        for row_no, row in enumerate(reader, start=2):
            try:
                out.append(float(row["time"]))
            except (TypeError, ValueError) as exc:
                raise ValueError(
                    f"Expected a number in column `time` of {path} line {row_no}, "
                    f"got {row['time']!r}"
                ) from exc
    return np.asarray(out, dtype=float)


def _image_paths(source: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(source, str | Path):
        p = Path(source)
        if p.is_dir():
            paths = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            where = f"folder {p}"
        else:
            paths = sorted(Path(q) for q in glob.glob(str(source)))
            where = f"glob {str(source)!r}"
    else:
        paths = [Path(q) for q in source]
        where = "the given list"
    if not paths:
        raise FileNotFoundError(f"No images ({', '.join(IMAGE_SUFFIXES)}) found in {where}")
    return paths


def _frame_times(
    n: int, times: object, sidecar: str | Path | None, fps: float | None, t0: float, what: str
) -> np.ndarray:
    given = [name for name, v in (("times", times), ("sidecar", sidecar), ("fps", fps)) if v]
    if len(given) > 1:
        raise ValueError(f"Give only one of `times`, `sidecar`, `fps` for {what}, got {given}")
    if times is not None:
        t = np.asarray(times, dtype=float)
    elif sidecar is not None:
        t = read_times_sidecar(sidecar)
    elif fps is not None:
        if not fps > 0:
            raise ValueError(f"Expected `fps` > 0, got {fps}")
        t = np.arange(n) / float(fps)
    else:
        raise ValueError(f"No frame times for {what}: give `times`, `sidecar` or `fps`")
    if t.shape != (n,):
        raise ValueError(f"Expected {n} frame times for {what} (one per frame), got {t.shape}")
    return t + t0


def attitudes_from_images(
    source: str | Path | Sequence[str | Path],
    config: AprilTagConfig,
    *,
    times: Sequence[float] | np.ndarray | None = None,
    sidecar: str | Path | None = None,
    fps: float | None = None,
    t0: float = 0.0,
    **kwargs: object,
) -> TagAttitudes:
    """Vehicle attitudes from an image sequence.

    Parameters
    ----------
    source : folder, glob pattern, or list of paths
        A folder means every ``IMAGE_SUFFIXES`` file in it; sorted by name.
    config : AprilTagConfig
    times, sidecar, fps : optional, at most one
        Frame times: an array; a CSV with a ``time`` column; or ``index / fps``. With none
        given, a ``times.csv`` next to the images is used if present.
    t0 : float
        Added to every frame time (camera clock → bus clock), seconds.
    **kwargs
        Passed to `attitudes_from_frames`.
    """
    paths = _image_paths(source)
    if times is None and sidecar is None and fps is None:
        default = paths[0].parent / "times.csv"
        if not default.exists():
            raise ValueError(
                f"No frame times for {len(paths)} images: give `times`, `sidecar` or `fps`, "
                f"or put a times.csv next to them ({default})"
            )
        sidecar = default
        logger.info("Frame times from %s", default)
    t = _frame_times(len(paths), times, sidecar, fps, t0, f"{len(paths)} images")

    def frames() -> Iterator[np.ndarray]:
        for p in paths:
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise ValueError(f"Could not read image {p} (missing, corrupt or unsupported)")
            yield img

    return attitudes_from_frames(frames(), t, config, **kwargs)


def attitudes_from_video(
    path: str | Path,
    config: AprilTagConfig,
    *,
    sidecar: str | Path | None = None,
    fps: float | None = None,
    t0: float = 0.0,
    **kwargs: object,
) -> TagAttitudes:
    """Vehicle attitudes from a video file read with `cv2.VideoCapture`.

    Frame times come from `sidecar` (CSV, ``time`` column) or, failing that, from
    ``index / fps`` with `fps` given or read from the container (``CAP_PROP_FPS``). A sidecar
    named ``<video>.times.csv`` is used when present and neither is given.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Video file {path} does not exist")
    if sidecar is None and fps is None:
        default = path.with_name(path.name + ".times.csv")
        if default.exists():
            sidecar = default
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"cv2.VideoCapture could not open {path}")
    try:
        frames: list[np.ndarray] = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(img)
        if sidecar is None and fps is None:
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            if not fps > 0:
                raise ValueError(f"{path} reports no frame rate; give `fps` or `sidecar`")
    finally:
        cap.release()
    if not frames:
        raise ValueError(f"No frames could be decoded from {path}")
    t = _frame_times(len(frames), None, sidecar, fps, t0, f"video {path}")
    return attitudes_from_frames(frames, t, config, **kwargs)
