"""``nearcubic tags``: AprilTag camera poses from a video or images → samples CSV or CAN log."""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .. import pipeline
from .synth import check_log_suffix

#: Suffixes read as video with ``cv2.VideoCapture``; anything else is an image, folder or glob.
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg")

#: Columns of the samples CSV: time and vehicle → world quaternion (scalar last) named as in
#: ``ingest.schema`` (so the file also reads as a truth), then the per-sample diagnostics of
#: `ingest.apriltag.TagAttitudes`.
SAMPLE_COLUMNS = (
    "t_s",
    "qx",
    "qy",
    "qz",
    "qw",
    "tag_id",
    "frame",
    "sigma_deg",
    "ambiguity_ratio",
    "ambiguous",
    "reprojection_error_px",
)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "tags",
        help="AprilTag camera poses from video or images, as samples CSV or CAN log",
        description="Detect tag36h11 AprilTags (OpenCV ArUco), solve each tag's pose "
        "(IPPE, ambiguity resolved by continuity), turn it into vehicle attitude with the "
        "camera extrinsics of --config, and write the camera-pose samples as CSV or as a "
        "CAN log of camera-pose frames encoded with the shipped DBC.",
    )
    parser.add_argument(
        "inputs",
        nargs="+",
        type=Path,
        metavar="VIDEO | IMAGES",
        help="one video file, or images (files, a folder, or a glob pattern)",
    )
    parser.add_argument("--config", type=Path, required=True, help="camera and tag map (TOML)")
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        help="samples .csv, or a CAN log (.log .asc .blf .trc .mf4; python-can .csv is "
        "not offered since .csv means samples here)",
    )
    parser.add_argument("--fps", type=float, help="frame rate for times (index / fps)")
    parser.add_argument("--times", type=Path, help="CSV with a `time` column, one row per frame")
    parser.add_argument("--t0", type=float, default=0.0, help="added to every frame time (s)")
    parser.add_argument(
        "--fd", action="store_true", help="CAN log: use the shipped CAN FD message set"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ingest import apriltag

    out = args.output
    if out is not None and out.suffix.lower() != ".csv":
        check_log_suffix(out)
    if not args.config.is_file():
        raise FileNotFoundError(f"cannot open AprilTag config {str(args.config)!r}: no such file")
    config = apriltag.AprilTagConfig.from_toml(args.config)
    first = args.inputs[0]
    if len(args.inputs) == 1 and first.suffix.lower() in VIDEO_SUFFIXES:
        tags = apriltag.attitudes_from_video(
            first, config, sidecar=args.times, fps=args.fps, t0=args.t0
        )
        what = f"video {first}"
    else:
        source = args.inputs if len(args.inputs) > 1 else first
        tags = apriltag.attitudes_from_images(
            source if isinstance(source, list) else str(source),
            config,
            sidecar=args.times,
            fps=args.fps,
            t0=args.t0,
        )
        what = f"{tags.report.frames_read} images"
    print(f"{what}: {tags.report.summary()}")
    n = len(tags)
    if n:
        t = tags.times
        print(
            f"{n} camera-pose samples, {t[0]:.3f} s to {t[-1]:.3f} s; σ median "
            f"{math.degrees(float(np.median(tags.sigmas))):.3f}°, "
            f"{int(np.sum(tags.ambiguous))} ambiguous"
        )
    else:
        print("0 camera-pose samples")
    if out is None:
        return 0
    if out.suffix.lower() == ".csv":
        write_samples_csv(out, tags)
        print(f"wrote {n} samples to {out}")
    else:
        from replay import write_log

        if not n:
            raise ValueError(f"no camera-pose samples to write to {str(out)!r}")
        batch = pipeline.encode_tag_attitudes(tags, pipeline.message_set(fd=args.fd))
        frames = write_log(batch.to_messages(), out)
        print(f"wrote {frames} frames to {out}")
    return 0


def write_samples_csv(path: Path, tags) -> None:
    """The samples of `tags` (``ingest.apriltag.TagAttitudes``) as CSV, `SAMPLE_COLUMNS`."""
    q = tags.rotations.as_quat() if len(tags) else np.empty((0, 4))
    table = np.column_stack(
        [
            tags.times,
            q,
            tags.tag_ids,
            tags.frame_indices,
            np.degrees(tags.sigmas),
            tags.ambiguity_ratios,
            tags.ambiguous.astype(int),
            tags.reprojection_errors,
        ]
    )
    fmt = ["%.9f"] + ["%.12g"] * 4 + ["%d", "%d"] + ["%.6g"] * 2 + ["%d", "%.6g"]
    # Atomic: a temporary file beside the target, fsynced, renamed over it when complete.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="ascii", newline="") as f:
            f.write(",".join(SAMPLE_COLUMNS) + "\n")
            np.savetxt(f, table, fmt=fmt, delimiter=",")
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
