"""Vehicle attitude from AprilTag (tag36h11) camera images and video.

Imports OpenCV, so :mod:`ingest` does not import it for you: ``from ingest import apriltag``.

Modules (private; everything public is re-exported here):

* ``_config`` — `AprilTagConfig` and `TagPlacement`: intrinsics, camera-in-vehicle
  extrinsics, the tag map; their TOML layout, loading, validation and writing; the frames and
  rotation conventions every other module uses.
* ``_detection`` — `make_detector` (ArUco tag36h11 detector, corner refinement) and the
  `DetectionReport` that counts every frame and every rejected marker.
* ``_pose`` — `attitudes_from_frames`: IPPE_SQUARE pose of each marker (both branches), the
  branch choice by pixels / prior / continuity, the ambiguity ratio and the Gauss–Newton σ;
  its result `TagAttitudes`.
* ``_readers`` — `attitudes_from_images`, `attitudes_from_video` and `read_times_sidecar`:
  image folders, globs and video files with their frame times, fed to `attitudes_from_frames`.

Configuration problems raise `AprilTagConfigError` (a ``ValueError``) or, for a value of the
wrong type, `AprilTagConfigTypeError` (also a ``TypeError``); unreadable images, video or
times sidecars raise `AprilTagReadError` (a ``ValueError``) or, when missing,
`AprilTagFileNotFoundError` (also a ``FileNotFoundError``). See :mod:`ingest.exceptions`.
"""

from ..exceptions import (
    AprilTagConfigError,
    AprilTagConfigTypeError,
    AprilTagFileNotFoundError,
    AprilTagReadError,
)
from ._config import AprilTagConfig, TagPlacement, tag_corners
from ._detection import DetectionReport, make_detector
from ._pose import (
    AMBIGUITY_RATIO_THRESHOLD,
    MAX_CONTINUITY_GAP,
    PIXEL_SIGMA_FLOOR,
    TagAttitudes,
    attitudes_from_frames,
)
from ._readers import attitudes_from_images, attitudes_from_video, read_times_sidecar

__all__ = [
    "AMBIGUITY_RATIO_THRESHOLD",
    "MAX_CONTINUITY_GAP",
    "PIXEL_SIGMA_FLOOR",
    "AprilTagConfig",
    "AprilTagConfigError",
    "AprilTagConfigTypeError",
    "AprilTagFileNotFoundError",
    "AprilTagReadError",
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
