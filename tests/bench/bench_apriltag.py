"""AprilTag attitude accuracy on rendered views: error statistics by off-axis angle.

Run: ``python tests/bench/bench_apriltag.py [--draws 40] [--seed 20240601]``

One 0.2 m tag36h11 at 0.8–1.6 m, rendered through known camera poses with 2 grey levels of
noise and 0.7 px blur (`replay.render_tags.render_frame`), detected and posed by
`ingest.apriltag.attitudes_from_frames`. Prints median / p95 / max attitude error, the median
reported σ, the largest error/σ and how many views were flagged ambiguous.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial.transform import Rotation

from ingest.apriltag import AprilTagConfig, attitudes_from_frames
from replay.render_tags import render_frame

#: Camera frame (x right, y down, z forward) seen head-on from the tag's +z side.
FACE_ON = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))

CONFIG = {
    "camera": {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480},
    "extrinsics": {"position": [0.1, 0.0, 0.3], "matrix": [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]},
    "tags": {
        "size": 0.2,
        "placement": [{"id": 7, "position": [1.0, 2.0, 0.5], "rotvec_deg": [0, 0, 30]}],
    },
}


def run(tilt_range: tuple[float, float], draws: int, rng: np.random.Generator) -> str:
    cfg = AprilTagConfig.from_dict(CONFIG)
    tag = next(iter(cfg.tags.values()))
    frames, truth = [], []
    for _ in range(draws):
        azimuth = rng.uniform(0, 2 * np.pi)
        axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        r_wc = tag.rotation * Rotation.from_rotvec(np.radians(rng.uniform(*tilt_range)) * axis)
        r_wc = r_wc * FACE_ON * Rotation.from_rotvec(rng.normal(0, 0.05, 3))
        p_wc = tag.position - r_wc.apply([0.0, 0.0, rng.uniform(0.8, 1.6)])
        frames.append(render_frame(cfg, r_wc, p_wc, rng=rng, noise_sigma=2.0, blur_sigma=0.7))
        truth.append(r_wc * cfg.vehicle_from_camera.inv())
    res = attitudes_from_frames(frames, np.arange(draws) * 0.1, cfg)
    true = Rotation.concatenate(truth)[res.frame_indices]
    err = np.degrees((true.inv() * res.rotations).magnitude())
    ratio = np.radians(err) / res.sigmas
    return (
        f"| {tilt_range[0]:g}–{tilt_range[1]:g}° | {np.median(err):.3f}° | "
        f"{np.percentile(err, 95):.3f}° | {err.max():.3f}° | "
        f"{np.degrees(np.median(res.sigmas)):.3f}° | "
        f"{ratio.max():.1f} | {int(res.ambiguous.sum())}/{len(err)} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=40)
    parser.add_argument("--seed", type=int, default=20240601)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    print("| off-axis | median error | p95 | max | median σ | max error/σ | ambiguous |")
    print("|---|---|---|---|---|---|---|")
    for tilt_range in [(25.0, 50.0), (10.0, 25.0), (0.0, 3.0)]:
        print(run(tilt_range, args.draws, rng))


if __name__ == "__main__":
    main()
