"""Render tag36h11 tags placed in the world, seen through known camera poses (synthetic truth).

Each tag's texture (`cv2.aruco.generateImageMarker` with a one-cell white quiet zone) is mapped
into the image by the homography of the pinhole model, ``H = K [r₁ r₂ t] A`` (``A`` maps
texture pixels to tag-plane metres, ``[r₁ r₂ t]`` the tag plane into the camera), with
`cv2.warpPerspective` at `supersample`× resolution then area-averaged down, so edges are
anti-aliased like a real sensor's. Lens distortion, if the config has any, is applied by
remapping the ideal image. Blur (optics) then Gaussian noise (sensor) are added last.

Frames and conventions are those of `ingest.apriltag` (OpenCV camera frame, tag frame x right,
y up, z out of the printed face; pixel centres at integer coordinates).

The demo clip in ``recordings/apriltag/`` is :func:`render_demo_clip`; its command line is
``nearcubic render-tags`` (:mod:`nearcubic._cli.render_tags`)::

    python -m nearcubic render-tags --out recordings/apriltag --seconds 4 --fps 15
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ingest.apriltag import AprilTagConfig, TagPlacement

__all__ = [
    "camera_poses",
    "demo_config",
    "demo_drive",
    "render_demo_clip",
    "render_frame",
    "render_frames",
    "write_image_sequence",
    "write_truth",
    "write_video",
]

#: White quiet zone around the black square, in cells (tag36h11 prints one cell).
QUIET_ZONE_CELLS = 1
#: Cells across the black square of a tag36h11 (6 data + 2 border).
BLACK_CELLS = 8
#: Tags whose quad comes closer to the camera plane than this (m) are not drawn: the
#: homography of a plane crossing z = 0 folds through infinity.
NEAR_PLANE = 0.05
#: Texture pixels per cell are chosen so the texture is at least as fine as the image it is
#: warped into (no aliasing by minification), capped to bound memory.
MAX_CELL_PX = 64


def camera_poses(
    config: AprilTagConfig, vehicle_rotations: Rotation, vehicle_positions: np.ndarray
) -> tuple[Rotation, np.ndarray]:
    """Camera poses from vehicle poses through the config's extrinsics.

    Parameters
    ----------
    vehicle_rotations : Rotation, length N
        ``R_world_from_vehicle``.
    vehicle_positions : ndarray, shape (N, 3)
        Vehicle origin in world, metres.

    Returns
    -------
    r_world_from_camera : Rotation, length N
    camera_positions : ndarray, shape (N, 3)
    """
    p = np.asarray(vehicle_positions, dtype=float)
    if p.shape != (len(vehicle_rotations), 3):
        raise ValueError(
            f"Expected `vehicle_positions` to have shape ({len(vehicle_rotations)}, 3), "
            f"got {p.shape}"
        )
    r_wc = vehicle_rotations * config.vehicle_from_camera
    return r_wc, p + vehicle_rotations.apply(config.camera_position)


def _texture(tag_id: int, cell_px: int) -> np.ndarray:
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    img = cv2.aruco.generateImageMarker(dictionary, tag_id, BLACK_CELLS * cell_px, borderBits=1)
    pad = QUIET_ZONE_CELLS * cell_px
    return cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)


def _tex_to_plane(size: float, cell_px: int) -> np.ndarray:
    """3×3 map from texture pixel coords (u, v, 1) to tag-plane metres (x, y, 1)."""
    n = BLACK_CELLS * cell_px
    lo = QUIET_ZONE_CELLS * cell_px - 0.5  # left/top edge of the black square, texture coords
    s = size / n
    return np.array([[s, 0.0, -lo * s - size / 2], [0.0, -s, size / 2 + lo * s], [0, 0, 1.0]])


def _draw_tag(
    canvas: np.ndarray, k: np.ndarray, r_ct: np.ndarray, t_ct: np.ndarray, tag: TagPlacement
) -> None:
    """Composite one tag into the float canvas in place (pinhole camera `k`)."""
    margin = tag.size / 2 * (1 + 2 * QUIET_ZONE_CELLS / BLACK_CELLS)
    quad = np.array([[-margin, margin, 0], [margin, margin, 0], [margin, -margin, 0]])
    quad = np.vstack([quad, [-margin, -margin, 0]])
    xc = quad @ r_ct.T + t_ct
    if np.any(xc[:, 2] < NEAR_PLANE) or float(r_ct[:, 2] @ t_ct) >= 0:
        return  # behind the camera, or its back face (blank) towards us
    uv = xc[:, :2] / xc[:, 2:] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
    edge = float(np.max(np.linalg.norm(uv - np.roll(uv, 1, axis=0), axis=1)))
    cells = BLACK_CELLS + 2 * QUIET_ZONE_CELLS
    cell_px = int(min(MAX_CELL_PX, max(4, math.ceil(edge / cells) + 1)))
    tex = _texture(tag.tag_id, cell_px).astype(np.float32)
    h = k @ np.column_stack([r_ct[:, 0], r_ct[:, 1], t_ct]) @ _tex_to_plane(tag.size, cell_px)
    size = (canvas.shape[1], canvas.shape[0])
    warped = cv2.warpPerspective(tex, h, size, flags=cv2.INTER_LINEAR, borderValue=0)
    mask = cv2.warpPerspective(np.ones_like(tex), h, size, flags=cv2.INTER_LINEAR, borderValue=0)
    canvas *= 1.0 - mask
    canvas += warped


def _distortion_map(
    config: AprilTagConfig, size: tuple[int, int], pad: int, ss: int
) -> tuple[np.ndarray, np.ndarray]:
    """For each supersampled distorted pixel, where it comes from in the padded ideal canvas."""
    w, h = size
    jj, ii = np.meshgrid(np.arange(w * ss), np.arange(h * ss))
    low = np.stack([(jj + 0.5) / ss - 0.5, (ii + 0.5) / ss - 0.5], -1).reshape(-1, 1, 2)
    k = config.camera_matrix
    ideal = cv2.undistortPoints(low.astype(np.float64), k, config.dist_coeffs, P=k).reshape(
        h * ss, w * ss, 2
    )
    src = (ideal + pad + 0.5) * ss - 0.5
    return src[..., 0].astype(np.float32), src[..., 1].astype(np.float32)


def render_frame(
    config: AprilTagConfig,
    r_world_from_camera: Rotation,
    camera_position: np.ndarray,
    *,
    image_size: tuple[int, int] | None = None,
    rng: np.random.Generator | None = None,
    noise_sigma: float = 0.0,
    blur_sigma: float = 0.0,
    background: float = 128.0,
    supersample: int = 3,
) -> np.ndarray:
    """Render every configured tag as seen by one camera.

    Parameters
    ----------
    config : AprilTagConfig
        Intrinsics (distortion honoured), tag map; extrinsics unused here.
    r_world_from_camera : Rotation (single)
    camera_position : ndarray, shape (3,)
        Optical centre in world, metres.
    image_size : (width, height), optional
        Defaults to the config's ``camera.width/height``.
    rng : numpy Generator, optional
        Needed when `noise_sigma` > 0.
    noise_sigma : float
        Gaussian sensor noise, grey levels (0–255 scale).
    blur_sigma : float
        Gaussian optical blur, pixels.
    background : float
        Grey level around the tags.
    supersample : int
        Rendering resolution factor before area-averaging down.

    Returns
    -------
    ndarray of uint8, shape (height, width)
    """
    size = image_size if image_size is not None else config.image_size
    if size is None:
        raise ValueError("Expected `image_size` or `camera.width/height` in the config")
    if noise_sigma > 0 and rng is None:
        raise ValueError("Expected an `rng` (numpy Generator) when `noise_sigma` > 0")
    if not (isinstance(supersample, int) and supersample >= 1):
        raise ValueError(f"Expected `supersample` to be a positive int, got {supersample!r}")
    w, h = size
    distorted = bool(np.any(config.dist_coeffs != 0))
    # With distortion the ideal image must cover what barrel distortion pulls in from outside.
    pad = int(0.25 * max(w, h)) if distorted else 0
    ss = supersample
    k = config.camera_matrix.copy()
    k[0, 2] += pad
    k[1, 2] += pad
    k_ss = k.copy()
    k_ss[:2] *= ss
    k_ss[0, 2] = ss * (k[0, 2] + 0.5) - 0.5  # pixel-centre convention at the finer grid
    k_ss[1, 2] = ss * (k[1, 2] + 0.5) - 0.5
    canvas = np.full(((h + 2 * pad) * ss, (w + 2 * pad) * ss), float(background), np.float32)
    r_cw = r_world_from_camera.inv()
    for tag in config.tags.values():
        r_ct = (r_cw * tag.rotation).as_matrix()
        t_ct = r_cw.apply(tag.position - np.asarray(camera_position, dtype=float))
        _draw_tag(canvas, k_ss, r_ct, t_ct, tag)
    if distorted:
        mx, my = _distortion_map(config, (w, h), pad, ss)
        canvas = cv2.remap(canvas, mx, my, cv2.INTER_LINEAR, borderValue=float(background))
    img = cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA)
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        img = img + rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_frames(
    config: AprilTagConfig,
    vehicle_rotations: Rotation,
    vehicle_positions: np.ndarray,
    *,
    seed: int = 0,
    **kwargs: object,
) -> np.ndarray:
    """Render one frame per vehicle pose; returns uint8 array (N, height, width).

    `kwargs` go to `render_frame`; noise is drawn from ``numpy.random.default_rng(seed)``.
    """
    rng = np.random.default_rng(seed)
    r_wc, p_wc = camera_poses(config, vehicle_rotations, vehicle_positions)
    return np.stack(
        [render_frame(config, r_wc[i], p_wc[i], rng=rng, **kwargs) for i in range(len(r_wc))]
    )


def write_image_sequence(folder: str | Path, frames: np.ndarray, times: np.ndarray) -> list[Path]:
    """Write ``frame_00000.png`` … and ``times.csv`` (columns ``file,time``) into `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    t = np.asarray(times, dtype=float)
    if t.shape != (len(frames),):
        raise ValueError(f"Expected `times` to have shape ({len(frames)},), got {t.shape}")
    paths = []
    with (folder / "times.csv").open("w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["file", "time"])
        for i, (img, ti) in enumerate(zip(frames, t, strict=True)):
            p = folder / f"frame_{i:05d}.png"
            if not cv2.imwrite(str(p), img):
                raise OSError(f"cv2.imwrite failed for {p}")
            out.writerow([p.name, repr(float(ti))])
            paths.append(p)
    return paths


def write_video(
    path: str | Path,
    frames: np.ndarray,
    fps: float,
    *,
    fourcc: str = "MJPG",
    quality: int | None = None,
    times: np.ndarray | None = None,
) -> Path:
    """Write frames (N, H, W) uint8 with `cv2.VideoWriter` (MJPG in .avi works headless).

    With `times`, also writes the sidecar ``<path>.times.csv`` that
    `ingest.apriltag.attitudes_from_video` picks up. `quality` (0–100) sets
    ``VIDEOWRITER_PROP_QUALITY`` for MJPG.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.dtype != np.uint8:
        raise ValueError(
            f"Expected `frames` uint8 of shape (N, H, W), got {frames.dtype} {frames.shape}"
        )
    n, h, w = frames.shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h), True)
    if not writer.isOpened():
        raise OSError(f"cv2.VideoWriter could not open {path} with fourcc {fourcc!r}")
    try:
        if quality is not None:
            writer.set(cv2.VIDEOWRITER_PROP_QUALITY, float(quality))
        for img in frames:
            writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    finally:
        writer.release()
    if times is not None:
        t = np.asarray(times, dtype=float)
        if t.shape != (n,):
            raise ValueError(f"Expected `times` to have shape ({n},), got {t.shape}")
        with path.with_name(path.name + ".times.csv").open("w", newline="") as f:
            out = csv.writer(f)
            out.writerow(["frame", "time"])
            out.writerows([i, repr(float(ti))] for i, ti in enumerate(t))
    return path


def write_truth(
    path: str | Path, times: np.ndarray, rotations: Rotation, positions: np.ndarray
) -> Path:
    """CSV of true vehicle poses: ``time,qx,qy,qz,qw,x,y,z`` (R_world_from_vehicle)."""
    path = Path(path)
    q = rotations.as_quat()
    with path.open("w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["time", "qx", "qy", "qz", "qw", "x", "y", "z"])
        for row in zip(times, q, positions, strict=True):
            out.writerow([repr(float(row[0])), *map(repr, row[1].tolist()), *row[2].tolist()])
    return path


def demo_config(width: int = 640, height: int = 480) -> AprilTagConfig:
    """A forward camera on a vehicle (ISO 8855: x forward, y left, z up) facing a wall of tags.

    World: x towards the wall, z up. Tags 0, 1, 2 hang on the wall x = 4 m, facing the vehicle;
    tag 1 is turned 35° about the vertical so it is always seen obliquely.
    """
    fx = 0.9 * width
    data = {
        "camera": {
            "fx": fx,
            "fy": fx,
            "cx": (width - 1) / 2,
            "cy": (height - 1) / 2,
            "distortion": [],
            "width": width,
            "height": height,
        },
        # Camera axes (x right, y down, z forward) in vehicle axes (x fwd, y left, z up).
        "extrinsics": {"position": [1.5, 0.0, 1.2], "matrix": [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]},
        "tags": {
            "family": "tag36h11",
            "size": 0.3,
            "placement": [
                # Tag z (out of face) = world −x, tag y = world z: euler xyz (90°, 0, −90°).
                {
                    "id": 0,
                    "position": [4.0, 0.5, 1.2],
                    "euler_deg": [90, 0, -90],
                    "euler_seq": "xyz",
                },
                {
                    "id": 1,
                    "position": [4.0, -0.4, 1.3],
                    "euler_deg": [90, 0, -55],
                    "euler_seq": "xyz",
                },
                {
                    "id": 2,
                    "position": [4.0, 0.0, 0.7],
                    "euler_deg": [90, 0, -90],
                    "euler_seq": "xyz",
                },
            ],
        },
    }
    return AprilTagConfig.from_dict(data)


def demo_drive(times: np.ndarray) -> tuple[Rotation, np.ndarray]:
    """Vehicle yawing ±25°, pitching ±6°, rolling ±4° while creeping towards the wall."""
    t = np.asarray(times, dtype=float)
    yaw = 25 * np.sin(2 * np.pi * 0.4 * t)
    pitch = 6 * np.sin(2 * np.pi * 0.7 * t + 0.5)
    roll = 4 * np.sin(2 * np.pi * 0.9 * t + 1.0)
    rot = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]), degrees=True)
    pos = np.column_stack([-1.0 + 0.3 * t, 0.2 * np.sin(t), np.zeros_like(t)])
    return rot, pos


def render_demo_clip(
    out: str | Path,
    *,
    seconds: float = 2.0,
    fps: float = 15.0,
    width: int = 640,
    height: int = 480,
    noise: float = 1.5,
    blur: float = 0.6,
    quality: int = 85,
    seed: int = 0,
) -> tuple[Path, int]:
    """Render the demo clip into folder `out`: ``tags.avi``, ``camera.toml``, ``truth.csv``.

    The camera of :func:`demo_config` (`width` × `height` px) rides :func:`demo_drive` for
    `seconds` at `fps`; `noise` is the sensor noise σ (grey levels), `blur` the optical blur
    σ (px), `quality` the MJPG quality (0–100), `seed` the noise generator's seed.

    Returns
    -------
    (Path, int)
        The video's path and its number of frames.
    """
    out = Path(out)
    config = demo_config(width, height)
    times = np.arange(round(seconds * fps)) / fps
    rot, pos = demo_drive(times)
    frames = render_frames(config, rot, pos, seed=seed, noise_sigma=noise, blur_sigma=blur)
    out.mkdir(parents=True, exist_ok=True)
    video = write_video(out / "tags.avi", frames, fps, quality=quality, times=times)
    (out / "camera.toml").write_text(config.to_toml())
    write_truth(out / "truth.csv", times, rot, pos)
    return video, len(frames)
