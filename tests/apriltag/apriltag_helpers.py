"""Shared fixtures of the AprilTag tests: the fixture folder, a one-tag config, camera views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ingest.apriltag import AprilTagConfig

FILES = Path(__file__).parent.parent / "files" / "apriltag"
#: Camera frame (x right, y down, z forward) seen head-on from the tag's +z side: the camera
#: looks along the tag's −z, its x along tag x, its y along tag −y.
FACE_ON = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))


def single_tag_dict(size: float = 0.2, tag_id: int = 7) -> dict:
    """A config whose vehicle *is* the camera's rig (identity-free extrinsics) and one tag."""
    return {
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480},
        "extrinsics": {"position": [0.1, 0.0, 0.3], "matrix": [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]},
        "tags": {
            "size": size,
            "placement": [{"id": tag_id, "position": [1.0, 2.0, 0.5], "rotvec_deg": [0, 0, 30]}],
        },
    }


def view(config: AprilTagConfig, tilt_deg: float, azimuth: float, dist: float) -> Rotation:
    """Camera pose looking at the single tag `tilt_deg` off its normal; returns R_world_from_cam
    and sets the camera on the line of sight at `dist`."""
    tag = next(iter(config.tags.values()))
    axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    r_tc = Rotation.from_rotvec(np.radians(tilt_deg) * axis) * FACE_ON
    r_wc = tag.rotation * r_tc
    return r_wc, tag.position - r_wc.apply([0.0, 0.0, dist])


def angle_deg(a: Rotation, b: Rotation) -> np.ndarray:
    return np.degrees((a.inv() * b).magnitude())
