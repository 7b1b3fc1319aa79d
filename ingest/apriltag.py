"""Vehicle attitude from AprilTag (tag36h11) camera images and video.

See `ingest._apriltag` for frames, conventions, the σ formula and the branch choice.
"""

from ._apriltag import (
    AMBIGUITY_RATIO_THRESHOLD,
    MAX_CONTINUITY_GAP,
    PIXEL_SIGMA_FLOOR,
    AprilTagConfig,
    DetectionReport,
    TagAttitudes,
    TagPlacement,
    attitudes_from_frames,
    attitudes_from_images,
    attitudes_from_video,
    make_detector,
    read_times_sidecar,
    tag_corners,
)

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
