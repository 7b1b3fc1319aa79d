"""AprilTag pose (ingest.apriltag._pose): render tags through known poses, recover them;
accuracy, ambiguity, branch choice by continuity and by a prior.

Everything runs real OpenCV (rendering, ArUco detection, IPPE) on 640×480 synthetic frames;
noise is seeded. Attitude errors are geodesic angles between truth and estimate.
"""

from __future__ import annotations

import numpy as np
from apriltag_helpers import FACE_ON, angle_deg, single_tag_dict, view
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples
from ingest.apriltag import (
    AMBIGUITY_RATIO_THRESHOLD,
    AprilTagConfig,
    attitudes_from_frames,
)
from replay.render_tags import (
    render_frame,
)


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
