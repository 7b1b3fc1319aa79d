"""AprilTag readers (ingest.apriltag._readers): video round trip, image folders, empty frames,
unknown ids, frame times.

Everything runs real OpenCV (rendering, ArUco detection, IPPE) on 640×480 synthetic frames;
noise is seeded. Attitude errors are geodesic angles between truth and estimate.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest
from apriltag_helpers import FILES, angle_deg, single_tag_dict, view
from scipy.spatial.transform import Rotation

from ingest import IngestError
from ingest.apriltag import (
    AprilTagConfig,
    AprilTagFileNotFoundError,
    AprilTagReadError,
    attitudes_from_frames,
    attitudes_from_images,
    attitudes_from_video,
)
from replay.render_tags import (
    render_frame,
    render_frames,
    write_image_sequence,
    write_truth,
    write_video,
)


def _drive(cfg: AprilTagConfig, n: int) -> tuple[np.ndarray, Rotation, np.ndarray]:
    """Vehicle 4 m before the tags' wall, yawing ±15° and pitching ±5°."""
    t = np.arange(n) / 10
    rot = Rotation.from_euler(
        "ZYX", np.column_stack([15 * np.sin(2 * t), 5 * np.sin(3 * t), 0 * t]), degrees=True
    )
    return t, rot, np.column_stack([-0.5 + 0.1 * t, 0 * t, 0 * t])


def test_video_round_trip(tmp_path: Path) -> None:
    cfg = AprilTagConfig.from_toml(FILES / "camera.toml")  # has lens distortion
    t, rot, pos = _drive(cfg, 10)
    frames = render_frames(cfg, rot, pos, seed=3, noise_sigma=1.5, blur_sigma=0.6, supersample=2)
    video = write_video(tmp_path / "clip.avi", frames, fps=10.0, quality=95, times=t + 100.0)
    write_truth(tmp_path / "truth.csv", t, rot, pos)
    assert video.stat().st_size > 10_000  # MJPG really encoded frames headless
    res = attitudes_from_video(video, cfg)  # picks up clip.avi.times.csv
    assert res.report.frames_read == 10
    np.testing.assert_allclose(res.times, t[res.frame_indices] + 100.0)  # sidecar clock
    direct = attitudes_from_frames(frames, t, cfg)
    assert len(res) == len(direct) == 10
    err_video = angle_deg(rot[res.frame_indices], res.rotations)
    err_direct = angle_deg(rot[direct.frame_indices], direct.rotations)
    print(f"video round trip: max error {err_video.max():.3f}° (direct {err_direct.max():.3f}°)")
    # A 32–40 px tag 4 m away, partly near face-on: errors follow σ, not a fixed 0.3°.
    # JPEG at quality 95 should add little: within 4σ of truth like the direct frames.
    assert np.all(np.radians(err_video) < 4 * res.sigmas)
    assert np.all(np.radians(err_direct) < 4 * direct.sigmas)
    # Without sidecar, times come from the container's fps (10 frames/s).
    (tmp_path / "clip.avi.times.csv").unlink()
    again = attitudes_from_video(video, cfg)
    np.testing.assert_allclose(again.times, again.frame_indices / 10.0, atol=1e-9)
    with open(tmp_path / "truth.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    q = np.array([[float(r[k]) for k in ("qx", "qy", "qz", "qw")] for r in rows])
    assert angle_deg(Rotation.from_quat(q), rot).max() < 1e-9


def test_images_without_tags_are_counted(tmp_path: Path) -> None:
    d = single_tag_dict()
    d["tags"]["placement"].append({"id": 9, "position": [1.0, 2.0, 1.0], "rotvec_deg": [0, 0, 30]})
    both = AprilTagConfig.from_dict(d)
    only7 = AprilTagConfig.from_dict(single_tag_dict())
    rng = np.random.default_rng(5)
    r_wc, p_wc = view(only7, 30.0, 0.3, 1.8)
    seen = render_frame(both, r_wc, p_wc, rng=rng, noise_sigma=1.0)
    away = render_frame(both, r_wc * Rotation.from_euler("y", 180, degrees=True), p_wc)
    frames = np.stack([away, seen, away, seen, away])
    write_image_sequence(tmp_path / "seq", frames, np.arange(5) * 0.2)
    res = attitudes_from_images(tmp_path / "seq", only7, per_frame="all")
    rep = res.report
    assert rep.frames_read == 5
    assert rep.frames_without_tag == 3 and rep.empty_frames == [0, 2, 4]
    assert rep.unknown_ids == {9: 2} and rep.frames_without_known_tag == 0
    assert sum(rep.rejected.values()) == 2
    assert len(res) == 2 and set(res.tag_ids) == {7}
    np.testing.assert_allclose(res.times, [0.2, 0.6])
    assert "3 without any tag" in rep.summary()
    # Detections of tag 9 alone: frames with only unknown tags are counted separately.
    res9 = attitudes_from_frames(
        [seen], [0.0], AprilTagConfig.from_dict(single_tag_dict(tag_id=11))
    )
    assert len(res9) == 0 and res9.report.frames_without_known_tag == 1


def test_frame_times_are_checked(tmp_path: Path) -> None:
    cfg = AprilTagConfig.from_dict(single_tag_dict())
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(
        ValueError, match=re.escape("Expected 3 frames (one per entry of `times`), got 2")
    ):
        attitudes_from_frames([blank, blank], [0.0, 0.1, 0.2], cfg)
    with pytest.raises(ValueError, match=re.escape("Got more frames than `times` (1)")):
        attitudes_from_frames([blank, blank], [0.0], cfg)
    with pytest.raises(
        ValueError, match=re.escape("strictly increasing, got 0.1 after 0.1 at index 2")
    ):
        attitudes_from_frames([blank] * 3, [0.0, 0.1, 0.1], cfg)
    write_image_sequence(tmp_path / "s", np.stack([blank, blank]), [0.0, 0.1])
    (tmp_path / "s" / "times.csv").unlink()
    with pytest.raises(ValueError, match="No frame times for 2 images"):
        attitudes_from_images(tmp_path / "s", cfg)
    with pytest.raises(ValueError, match=re.escape("Expected 2 frame times for 2 images")):
        attitudes_from_images(tmp_path / "s", cfg, times=[0.0])
    with pytest.raises(FileNotFoundError, match="No images") as info:
        attitudes_from_images(tmp_path / "nothing-*.png", cfg)
    assert isinstance(info.value, AprilTagFileNotFoundError)  # in the ingest tree too
    res = attitudes_from_images(tmp_path / "s", cfg, fps=5.0, t0=10.0)
    assert len(res) == 0 and res.report.frames_without_tag == 2


def test_unreadable_inputs_raise_read_errors(tmp_path: Path) -> None:
    # What the readers read (images, video, sidecars) fails with the ingest tree's read errors,
    # which keep ValueError / FileNotFoundError as bases (ingest.exceptions).
    cfg = AprilTagConfig.from_dict(single_tag_dict())
    blank = np.full((480, 640), 128, np.uint8)
    write_image_sequence(tmp_path / "s", np.stack([blank, blank]), [0.0, 0.1])
    sidecar = tmp_path / "s" / "times.csv"
    sidecar.write_text("frame,t\n0,0.0\n1,0.1\n")
    with pytest.raises(AprilTagReadError, match=re.escape("Expected a `time` column in times")):
        attitudes_from_images(tmp_path / "s", cfg)
    sidecar.write_text("time\n0.0\nsoon\n")
    with pytest.raises(ValueError, match=re.escape("column `time` of")) as info:
        attitudes_from_images(tmp_path / "s", cfg)
    assert isinstance(info.value, AprilTagReadError) and isinstance(info.value, IngestError)
    with pytest.raises(AprilTagFileNotFoundError, match=r"sidecar .*gone\.csv does not exist"):
        attitudes_from_images(tmp_path / "s", cfg, sidecar=tmp_path / "gone.csv")
    bad = tmp_path / "bad" / "0.png"
    bad.parent.mkdir()
    bad.write_bytes(b"not a png")
    with pytest.raises(AprilTagReadError, match=re.escape(f"Could not read image {bad}")):
        attitudes_from_images(bad.parent, cfg, fps=10.0)
    with pytest.raises(FileNotFoundError, match=r"Video file .*none\.avi does not exist") as info:
        attitudes_from_video(tmp_path / "none.avi", cfg, fps=10.0)
    assert isinstance(info.value, AprilTagFileNotFoundError)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"\0" * 1000)
    with pytest.raises(AprilTagReadError, match=re.escape(str(junk))):
        attitudes_from_video(junk, cfg, fps=10.0)
