"""Finding tag36h11 markers in frames: the ArUco detector, frame checks and the report."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "REJECT_BEHIND",
    "REJECT_PNP_FAILED",
    "REJECT_UNKNOWN_ID",
    "DetectionReport",
    "make_detector",
]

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
        ``"subpix"`` measured best on rendered tags here (see tests/apriltag/test_apriltag_pose.py).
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
