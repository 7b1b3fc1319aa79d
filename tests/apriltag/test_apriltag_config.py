"""AprilTag config (ingest.apriltag._config): TOML reading, round trip, precise errors.

Everything runs real OpenCV (rendering, ArUco detection, IPPE) on 640×480 synthetic frames;
noise is seeded. Attitude errors are geodesic angles between truth and estimate.
"""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from apriltag_helpers import FILES, angle_deg, single_tag_dict

from ingest import IngestError
from ingest.apriltag import (
    AprilTagConfig,
    AprilTagConfigError,
    AprilTagConfigTypeError,
)


def test_config_reads_and_round_trips(tmp_path: Path) -> None:
    cfg = AprilTagConfig.from_toml(FILES / "camera.toml")
    assert sorted(cfg.tags) == [0, 5]
    assert cfg.tags[5].size == 0.2 and cfg.tags[0].size == 0.16  # per-tag size overrides
    assert cfg.image_size == (640, 480)
    # Both tags face the vehicle (−x in world): tag z axis = world −x, given two ways.
    for tid in (0, 5):
        np.testing.assert_allclose(cfg.tags[tid].rotation.apply([0, 0, 1]), [-1, 0, 0], atol=1e-12)
    path = tmp_path / "again.toml"
    path.write_text(cfg.to_toml())
    again = AprilTagConfig.from_toml(path)
    np.testing.assert_array_equal(again.camera_matrix, cfg.camera_matrix)
    np.testing.assert_array_equal(again.dist_coeffs, cfg.dist_coeffs)
    # Quaternions are written with repr(), so the round trip is exact to ~1 ulp.
    assert angle_deg(again.vehicle_from_camera, cfg.vehicle_from_camera) < 1e-10
    for tid in cfg.tags:
        assert angle_deg(again.tags[tid].rotation, cfg.tags[tid].rotation) < 1e-10
        np.testing.assert_array_equal(again.tags[tid].position, cfg.tags[tid].position)


def _set(d: dict, path: str, value: object) -> dict:
    d = copy.deepcopy(d)
    *head, last = path.split(".")
    node = d
    for key in head:
        node = node[int(key)] if key.isdigit() else node[key]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return d


_DELETE = object()
_TAG0 = "tags.placement.0"


@pytest.mark.parametrize(
    ("path", "value", "error", "message"),
    [
        ("camera.fx", _DELETE, ValueError, "Missing `camera.fx`"),
        ("camera.fx", -600.0, ValueError, "Expected `camera.fx` to be > 0, got -600.0"),
        ("camera.fy", "600", TypeError, "Expected `camera.fy` to be a number, got str '600'"),
        ("camera.distortion", [0.1, 0.0, 0.0], ValueError, "0, 4, 5, 8, 12 or 14 coefficients"),
        ("camera.cx", 700.0, ValueError, "principal point inside the 640×480 image"),
        ("camera.zoom", 2.0, ValueError, "Unknown key(s) ['zoom'] in `camera`"),
        ("extrinsics.quaternion", [0, 0, 0, 1], ValueError, "exactly one of quaternion, matrix"),
        ("extrinsics.position", [1.0, 2.0], ValueError, "`extrinsics.position` to have shape (3,)"),
        ("tags.family", "tag25h9", ValueError, "`tags.family` to be 'tag36h11', got 'tag25h9'"),
        ("tags.size", 0.0, ValueError, "Expected `tags.size` to be > 0, got 0.0"),
        ("tags.placement", [], ValueError, "at least one `[[tags.placement]]`"),
        (f"{_TAG0}.id", 600, ValueError, "`tags.placement[0].id` in 0…586 (tag36h11), got 600"),
        (f"{_TAG0}.id", 1.5, ValueError, "`tags.placement[0].id` to be an integer, got 1.5"),
        (f"{_TAG0}.rotvec_deg", _DELETE, ValueError, "in `tags.placement[0]`, got none"),
        (f"{_TAG0}.position", [0, float("nan"), 0], ValueError, "finite, got nan at index 1"),
    ],
)
def test_bad_config_precise_errors(path: str, value: object, error: type, message: str) -> None:
    with pytest.raises(error, match=re.escape(message)) as info:
        AprilTagConfig.from_dict(_set(single_tag_dict(), path, value))
    # Config errors sit in the ingest tree and keep their built-in base (ingest.exceptions).
    assert isinstance(info.value, AprilTagConfigError) and isinstance(info.value, IngestError)
    assert isinstance(info.value, AprilTagConfigTypeError) == (error is TypeError)


def test_bad_config_more_cases(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=re.escape("`extrinsics.matrix` to be a rotation matrix")):
        AprilTagConfig.from_toml(FILES / "bad_matrix.toml")
    d = single_tag_dict()
    d["tags"]["placement"].append(dict(d["tags"]["placement"][0]))
    with pytest.raises(ValueError, match=re.escape("Duplicate tag id 7 in `tags.placement[1]`")):
        AprilTagConfig.from_dict(d)
    d = _set(single_tag_dict(), f"{_TAG0}.rotvec_deg", _DELETE)
    d["tags"]["placement"][0]["quaternion"] = [1.0, 0.0, 0.0, 1.0]  # forgot to normalise
    with pytest.raises(ValueError, match=re.escape("unit quaternion (x, y, z, w), got norm 1.41")):
        AprilTagConfig.from_dict(d)
    d = _set(single_tag_dict(), f"{_TAG0}.rotvec_deg", _DELETE)
    d["tags"]["placement"][0].update(euler_deg=[0, 0, 0], euler_seq="xyq")
    with pytest.raises(ValueError, match=re.escape("Invalid `tags.placement[0].euler_seq` 'xyq'")):
        AprilTagConfig.from_dict(d)
    broken = tmp_path / "broken.toml"
    broken.write_text("[camera\nfx = 1\n")
    with pytest.raises(ValueError, match=r"Invalid TOML in AprilTag config .*broken\.toml"):
        AprilTagConfig.from_toml(broken)
    # The fixture itself is valid TOML: the failure above is the file, not tomllib misuse.
    tomllib.loads((FILES / "camera.toml").read_text())


def test_every_config_error_is_an_ingest_error(tmp_path: Path) -> None:
    # The constructor and the TOML reader raise the same class as `from_dict`.
    cfg = AprilTagConfig.from_dict(single_tag_dict())
    with pytest.raises(AprilTagConfigError, match=re.escape("`camera_matrix` to have shape")):
        AprilTagConfig(np.eye(2), cfg.dist_coeffs, cfg.tags, cfg.vehicle_from_camera, [0, 0, 0])
    broken = tmp_path / "broken.toml"
    broken.write_text("[camera\nfx = 1\n")
    with pytest.raises(IngestError, match="Invalid TOML in AprilTag config"):
        AprilTagConfig.from_toml(broken)
    with pytest.raises(AprilTagConfigTypeError, match=re.escape("`camera` to be a table, got")):
        AprilTagConfig.from_dict({**single_tag_dict(), "camera": [1.0]})
