"""AprilTag configuration: intrinsics, camera-in-vehicle extrinsics and the tag map (TOML).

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
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..exceptions import AprilTagConfigError, AprilTagConfigTypeError

__all__ = [
    "ROTATION_MATRIX_TOLERANCE",
    "SUPPORTED_FAMILY",
    "TAG36H11_COUNT",
    "AprilTagConfig",
    "TagPlacement",
    "tag_corners",
]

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
        raise AprilTagConfigError(f"Missing {_where(context, key)} in AprilTag config")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise AprilTagConfigTypeError(
            f"Expected {_where(context, key)} to be a number, got {type(value).__name__} {value!r}"
        )
    value = float(value)
    if not math.isfinite(value):
        raise AprilTagConfigError(f"Expected {_where(context, key)} to be finite, got {value}")
    if positive and value <= 0:
        raise AprilTagConfigError(f"Expected {_where(context, key)} to be > 0, got {value}")
    return value


def _vector(table: Mapping, key: str, context: str, length: int | None) -> np.ndarray:
    if key not in table:
        raise AprilTagConfigError(f"Missing {_where(context, key)} in AprilTag config")
    try:
        v = np.asarray(table[key], dtype=float)
    except (TypeError, ValueError) as exc:
        raise AprilTagConfigTypeError(
            f"Expected {_where(context, key)} to be a list of numbers, got {table[key]!r}"
        ) from exc
    if v.ndim != 1 or (length is not None and v.size != length):
        want = f"({length},)" if length is not None else "(k,)"
        raise AprilTagConfigError(
            f"Expected {_where(context, key)} to have shape {want}, got {v.shape}"
        )
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise AprilTagConfigError(
            f"Expected {_where(context, key)} to be finite, got {v[bad[0]]} at index {bad[0]}"
        )
    return v


def _rotation(table: Mapping, context: str) -> Rotation:
    given = [k for k in _ROTATION_KEYS if k in table]
    if len(given) != 1:
        raise AprilTagConfigError(
            f"Expected exactly one of {', '.join(_ROTATION_KEYS)} in `{context}`, "
            f"got {given if given else 'none'}"
        )
    key = given[0]
    if key == "quaternion":
        q = _vector(table, key, context, 4)
        norm = float(np.linalg.norm(q))
        if norm < 0.5 or abs(norm - 1.0) > 1e-3:
            # A typo (or a w-first quaternion of norm ≠ 1) should not be normalised away.
            raise AprilTagConfigError(
                f"Expected {_where(context, key)} to be a unit quaternion (x, y, z, w), "
                f"got norm {norm:.6g} for {q.tolist()}"
            )
        return Rotation.from_quat(q)
    if key == "matrix":
        try:
            m = np.asarray(table[key], dtype=float)
        except (TypeError, ValueError) as exc:
            raise AprilTagConfigTypeError(
                f"Expected {_where(context, key)} to be a 3×3 list of numbers, got {table[key]!r}"
            ) from exc
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise AprilTagConfigError(
                f"Expected {_where(context, key)} to be a finite 3×3 matrix, got shape {m.shape}"
            )
        ortho = float(np.max(np.abs(m.T @ m - np.eye(3))))
        det = float(np.linalg.det(m))
        if ortho > ROTATION_MATRIX_TOLERANCE or abs(det - 1.0) > ROTATION_MATRIX_TOLERANCE:
            raise AprilTagConfigError(
                f"Expected {_where(context, key)} to be a rotation matrix, got "
                f"max |RᵀR − I| = {ortho:.3g} and det = {det:.6g}"
            )
        return Rotation.from_matrix(m)
    if key == "rotvec_deg":
        return Rotation.from_rotvec(_vector(table, key, context, 3), degrees=True)
    seq = table.get("euler_seq")
    if not isinstance(seq, str) or len(seq) != 3:
        raise AprilTagConfigError(
            f"Expected {_where(context, 'euler_seq')} to be a 3-letter axis sequence such as "
            f"'xyz' or 'ZYX' alongside `euler_deg`, got {seq!r}"
        )
    angles = _vector(table, key, context, 3)
    try:
        return Rotation.from_euler(seq, angles, degrees=True)
    except ValueError as exc:
        raise AprilTagConfigError(f"Invalid {_where(context, 'euler_seq')} {seq!r}: {exc}") from exc


def _reject_unknown(table: Mapping, allowed: set[str], context: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise AprilTagConfigError(
            f"Unknown key(s) {unknown} in `{context}` of AprilTag config; "
            f"allowed: {sorted(allowed)}"
        )


def _table(data: Mapping, key: str) -> Mapping:
    if key not in data:
        raise AprilTagConfigError(f"Missing table `[{key}]` in AprilTag config")
    value = data[key]
    if not isinstance(value, Mapping):
        raise AprilTagConfigTypeError(f"Expected `{key}` to be a table, got {type(value).__name__}")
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
            raise AprilTagConfigError(
                f"Expected `camera_matrix` to have shape (3, 3), got {k.shape}"
            )
        d = np.asarray(self.dist_coeffs, dtype=float).reshape(-1)
        if d.size not in (0, 4, 5, 8, 12, 14):
            raise AprilTagConfigError(
                f"Expected `distortion` to have 0, 4, 5, 8, 12 or 14 coefficients "
                f"(OpenCV order), got {d.size}"
            )
        if self.family != SUPPORTED_FAMILY:
            raise AprilTagConfigError(
                f"Expected `tags.family` to be {SUPPORTED_FAMILY!r}, got {self.family!r}"
            )
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "camera_position", np.asarray(self.camera_position, float))

    @classmethod
    def from_toml(cls, path: str | Path) -> AprilTagConfig:
        """Read and validate a TOML file (layout in the module docstring).

        Raises
        ------
        AprilTagConfigError
            Invalid TOML, or a missing, unknown or bad key (`AprilTagConfigTypeError` when a
            value has the wrong type); the message names the key and the value.
        """
        path = Path(path)
        with path.open("rb") as f:
            try:
                data = tomllib.load(f)
            except tomllib.TOMLDecodeError as exc:
                raise AprilTagConfigError(f"Invalid TOML in AprilTag config {path}: {exc}") from exc
        return cls.from_dict(data)

    @classmethod
    def from_dict(cls, data: Mapping) -> AprilTagConfig:
        """Validate a parsed TOML document; errors name the offending key and value.

        Raises
        ------
        AprilTagConfigError
            A missing, unknown or bad key (`AprilTagConfigTypeError`: wrong type).
        """
        _reject_unknown(data, {"camera", "extrinsics", "tags"}, "<root>")
        cam = _table(data, "camera")
        _reject_unknown(cam, {"fx", "fy", "cx", "cy", "distortion", "width", "height"}, "camera")
        fx = _float(cam, "fx", "camera", positive=True)
        fy = _float(cam, "fy", "camera", positive=True)
        cx = _float(cam, "cx", "camera")
        cy = _float(cam, "cy", "camera")
        dist = _vector(cam, "distortion", "camera", None) if "distortion" in cam else np.zeros(0)
        if ("width" in cam) != ("height" in cam):
            raise AprilTagConfigError(
                "Expected both or neither of `camera.width` and `camera.height`"
            )
        size = None
        if "width" in cam:
            w, h = cam["width"], cam["height"]
            for key, v in (("width", w), ("height", h)):
                if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                    raise AprilTagConfigError(
                        f"Expected `camera.{key}` to be a positive integer, got {v!r}"
                    )
            size = (int(w), int(h))
            if not (0 <= cx < w and 0 <= cy < h):
                raise AprilTagConfigError(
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
            raise AprilTagConfigError(
                f"Expected `tags.family` to be {SUPPORTED_FAMILY!r}, got {family!r}"
            )
        default_size = _float(tags_t, "size", "tags", positive=True) if "size" in tags_t else None
        placements = tags_t.get("placement")
        if not isinstance(placements, list) or not placements:
            raise AprilTagConfigError(
                "Expected at least one `[[tags.placement]]` table (id, position, rotation)"
            )
        tags: dict[int, TagPlacement] = {}
        for i, p in enumerate(placements):
            ctx = f"tags.placement[{i}]"
            if not isinstance(p, Mapping):
                raise AprilTagConfigTypeError(
                    f"Expected `{ctx}` to be a table, got {type(p).__name__}"
                )
            _reject_unknown(p, {"id", "position", "size", "euler_seq", *_ROTATION_KEYS}, ctx)
            tid = p.get("id")
            if isinstance(tid, bool) or not isinstance(tid, int):
                raise AprilTagConfigError(f"Expected `{ctx}.id` to be an integer, got {tid!r}")
            if not 0 <= tid < TAG36H11_COUNT:
                raise AprilTagConfigError(
                    f"Expected `{ctx}.id` in 0…{TAG36H11_COUNT - 1} (tag36h11), got {tid}"
                )
            if tid in tags:
                raise AprilTagConfigError(f"Duplicate tag id {tid} in `{ctx}`")
            if "size" in p:
                tsize = _float(p, "size", ctx, positive=True)
            elif default_size is not None:
                tsize = default_size
            else:
                raise AprilTagConfigError(f"Missing `{ctx}.size` and no default `tags.size`")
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
