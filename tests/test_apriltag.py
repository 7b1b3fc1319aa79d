"""AprilTag attitude: render tags through known poses (replay.render_tags), recover them.

Everything runs real OpenCV (rendering, ArUco detection, IPPE) on 640×480 synthetic frames;
noise is seeded. Attitude errors are geodesic angles between truth and estimate.
"""

from __future__ import annotations

import copy
import csv
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples
from ingest.apriltag import (
    AMBIGUITY_RATIO_THRESHOLD,
    AprilTagConfig,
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

FILES = Path(__file__).parent / "files" / "apriltag"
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


# --------------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------------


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
    with pytest.raises(error, match=re.escape(message)):
        AprilTagConfig.from_dict(_set(single_tag_dict(), path, value))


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


# --------------------------------------------------------------------------------------------
# Attitude accuracy and ambiguity
# --------------------------------------------------------------------------------------------


def test_tilted_views_within_0p3_degrees() -> None:
    cfg = AprilTagConfig.from_dict(single_tag_dict())
    rng = np.random.default_rng(20240601)
    n = 12
    tilts = rng.uniform(25, 50, n)
    frames, truth, truth_pos = [], [], []
    for tilt in tilts:
        r_wc, p_wc = view(cfg, tilt, rng.uniform(0, 2 * np.pi), rng.uniform(0.8, 1.6))
        # A little roll about the optical axis and an off-centre tag, as in a real drive.
        r_wc = r_wc * Rotation.from_rotvec(rng.normal(0, 0.05, 3))
        # Noise 2 grey levels and blur 0.7 px: a decent automotive camera in daylight.
        frames.append(render_frame(cfg, r_wc, p_wc, rng=rng, noise_sigma=2.0, blur_sigma=0.7))
        r_wv = r_wc * cfg.vehicle_from_camera.inv()
        truth.append(r_wv)
        truth_pos.append(p_wc - r_wv.apply(cfg.camera_position))
    res = attitudes_from_frames(frames, np.arange(n) * 0.1, cfg)
    assert len(res) == n and res.report.frames_without_tag == 0
    err = angle_deg(Rotation.concatenate(truth)[res.frame_indices], res.rotations)
    print(f"tilted 25–50°: attitude error mean {err.mean():.3f}°, max {err.max():.3f}°")
    # Brief: 0.3°. These 12 draws measure max 0.20°; over 40 draws of the same setup the
    # median is 0.08°, p95 0.23°, max 0.30° (0.8–1.6 m, 120–240 px tags), so 0.3° is the
    # tail of the distribution, met here with a fixed seed, not with a wide margin.
    assert err.max() < 0.3
    assert not res.ambiguous.any()  # such views decide the IPPE branch from pixels alone
    assert np.all(res.ambiguity_ratios > 2 * AMBIGUITY_RATIO_THRESHOLD)
    # σ is a worst-axis 1-σ, so the total error should rarely exceed 3σ; 4σ allows 12 draws
    # of a 3-D error against a per-axis σ without flaking.
    assert np.all(np.radians(err) < 4 * res.sigmas)
    # Positions: ~1 m range, ~0.1° attitude → mm-level; 2 cm is generous.
    pos_err = np.linalg.norm(res.positions - np.asarray(truth_pos)[res.frame_indices], axis=1)
    assert pos_err.max() < 0.02


def test_frontal_views_flagged_ambiguous() -> None:
    cfg = AprilTagConfig.from_dict(single_tag_dict())
    rng = np.random.default_rng(7)
    frames, truth = [], []
    for tilt in (0.0, 0.5, 1.0, 1.5):
        r_wc, p_wc = view(cfg, tilt, rng.uniform(0, 2 * np.pi), 1.2)
        frames.append(render_frame(cfg, r_wc, p_wc, rng=rng, noise_sigma=2.0, blur_sigma=0.7))
        truth.append(r_wc * cfg.vehicle_from_camera.inv())
    res = attitudes_from_frames(frames, np.arange(4) * 0.1, cfg)
    assert len(res) == 4
    print("face-on ambiguity ratios", np.round(res.ambiguity_ratios, 3))
    assert res.ambiguous.all()
    # "Near 1": exactly face-on both branches fit within the corner noise (measured 1.06);
    # the ratio grows fast with tilt for this 120 px tag (measured 1.68 at 1.5°), still well
    # below the threshold of 3.
    assert res.ambiguity_ratios[0] < 1.2
    assert np.all(res.ambiguity_ratios < 2.0)
    # Ambiguous is not useless: both branches are close to the truth (within the flip of a
    # ≤ 1.5° tilt plus noise), and σ says the tilt is poorly known.
    err = angle_deg(Rotation.concatenate(truth)[res.frame_indices], res.rotations)
    assert np.all(np.radians(err) < 4 * res.sigmas)
    assert np.all(res.sigmas > np.radians(0.3))  # far above the 0.1° of tilted views


def _sweep(seed: int, lo_tilt: float) -> tuple[AprilTagConfig, list, np.ndarray, Rotation]:
    """A 36 px tag seen from 35° sweeping to `lo_tilt`°, noisy: the lower reprojection error
    picks the flipped branch on several frames."""
    cfg = AprilTagConfig.from_dict(single_tag_dict(size=0.12))
    rng = np.random.default_rng(seed)
    t = np.arange(30) / 10
    tilt = np.maximum(lo_tilt, 35 - 35 * t) + 0.5 * np.sin(7 * t)
    axis = np.array([1.0, 0.3, 0.0]) / np.hypot(1.0, 0.3)
    tag = cfg.tags[7]
    r_wc = tag.rotation * Rotation.from_rotvec(np.radians(tilt)[:, None] * axis) * FACE_ON
    p_wc = tag.position - r_wc.apply([0.0, 0.0, 2.0])
    frames = [
        render_frame(cfg, r_wc[i], p_wc[i], rng=rng, noise_sigma=4.0, blur_sigma=0.8, supersample=2)
        for i in range(t.size)
    ]
    return cfg, frames, t, r_wc * cfg.vehicle_from_camera.inv()


def _wrong_branches(res, truth: Rotation) -> int:
    """Samples whose *other* branch is closer to the truth by more than 1° (beyond noise)."""
    e = angle_deg(truth[res.frame_indices], res.rotations)
    a = angle_deg(truth[res.frame_indices], res.alternatives)
    return int(np.sum(e > a + 1.0))


def test_continuity_picks_the_right_branch() -> None:
    cfg, frames, t, truth = _sweep(seed=4, lo_tilt=8.0)
    naive = attitudes_from_frames(frames, t, cfg, choose="lowest_error")
    cont = attitudes_from_frames(frames, t, cfg, choose="continuity")
    print(
        "wrong branches: lowest error",
        _wrong_branches(naive, truth),
        "continuity",
        _wrong_branches(cont, truth),
    )
    # Premise: this sequence really fools the lower-error rule (measured: 6 of 30 frames;
    # seeds 1–6 give 2–6 wrong for lowest error, 0 for continuity).
    assert _wrong_branches(naive, truth) >= 3
    assert _wrong_branches(cont, truth) == 0
    assert len(cont) == len(naive) == 30


def test_prior_chooses_branches_through_a_face_on_pass() -> None:
    # Tilt passes through 0: pure continuity may follow the mirror branch after the pass,
    # an IMU-like prior (truth + 2° noise) does not.
    cfg = AprilTagConfig.from_dict(single_tag_dict(size=0.12))
    rng = np.random.default_rng(11)
    t = np.arange(24) / 10
    tilt = np.radians(12 * np.cos(np.pi * t / 2.3))  # +12° … −12°
    tag = cfg.tags[7]
    r_wc = tag.rotation * Rotation.from_rotvec(tilt[:, None] * [1.0, 0.0, 0.0]) * FACE_ON
    p_wc = tag.position - r_wc.apply([0.0, 0.0, 2.0])
    frames = [
        render_frame(cfg, r_wc[i], p_wc[i], rng=rng, noise_sigma=4.0, blur_sigma=0.8, supersample=2)
        for i in range(t.size)
    ]
    truth = r_wc * cfg.vehicle_from_camera.inv()
    noisy = truth * Rotation.from_rotvec(rng.normal(0, np.radians(2.0) / np.sqrt(3), (t.size, 3)))
    prior = OrientationSamples(t, noisy, source="imu")
    res = attitudes_from_frames(frames, t, cfg, prior=prior)
    assert len(res) == t.size
    assert _wrong_branches(res, truth) == 0


# --------------------------------------------------------------------------------------------
# Files: video round trip, image folders, empty frames, unknown ids
# --------------------------------------------------------------------------------------------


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
    with pytest.raises(FileNotFoundError, match="No images"):
        attitudes_from_images(tmp_path / "nothing-*.png", cfg)
    res = attitudes_from_images(tmp_path / "s", cfg, fps=5.0, t0=10.0)
    assert len(res) == 0 and res.report.frames_without_tag == 2
