"""Readers: image sequences and video files (with their frame times) → `TagAttitudes`."""

from __future__ import annotations

import csv
import glob
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from ..exceptions import AprilTagFileNotFoundError, AprilTagReadError
from ._config import AprilTagConfig
from ._pose import TagAttitudes, attitudes_from_frames

__all__ = ["IMAGE_SUFFIXES", "attitudes_from_images", "attitudes_from_video", "read_times_sidecar"]

logger = logging.getLogger(__name__)

#: Image files picked up from a folder.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")


def read_times_sidecar(path: str | Path) -> np.ndarray:
    """Frame times from a CSV sidecar with a ``time`` column (seconds), one row per frame.

    Other columns (e.g. ``frame`` or ``file``) are ignored; rows are in frame order.

    Returns
    -------
    ndarray, shape (F,)

    Raises
    ------
    AprilTagFileNotFoundError
        `path` does not exist.
    AprilTagReadError
        No ``time`` column, or a value in it that is not a number (names the line).
    """
    path = Path(path)
    if not path.is_file():
        raise AprilTagFileNotFoundError(f"Times sidecar {path} does not exist")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or "time" not in reader.fieldnames:
            raise AprilTagReadError(
                f"Expected a `time` column in times sidecar {path}, got columns {reader.fieldnames}"
            )
        out = []
        for row_no, row in enumerate(reader, start=2):
            try:
                out.append(float(row["time"]))
            except (TypeError, ValueError) as exc:
                raise AprilTagReadError(
                    f"Expected a number in column `time` of {path} line {row_no}, "
                    f"got {row['time']!r}"
                ) from exc
    return np.asarray(out, dtype=float)


def _image_paths(source: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(source, str | Path):
        p = Path(source)
        if p.is_dir():
            paths = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            where = f"folder {p}"
        else:
            paths = sorted(Path(q) for q in glob.glob(str(source)))
            where = f"glob {str(source)!r}"
    else:
        paths = [Path(q) for q in source]
        where = "the given list"
    if not paths:
        raise AprilTagFileNotFoundError(f"No images ({', '.join(IMAGE_SUFFIXES)}) found in {where}")
    return paths


def _frame_times(
    n: int, times: object, sidecar: str | Path | None, fps: float | None, t0: float, what: str
) -> np.ndarray:
    given = [name for name, v in (("times", times), ("sidecar", sidecar), ("fps", fps)) if v]
    if len(given) > 1:
        raise ValueError(f"Give only one of `times`, `sidecar`, `fps` for {what}, got {given}")
    if times is not None:
        t = np.asarray(times, dtype=float)
    elif sidecar is not None:
        t = read_times_sidecar(sidecar)
    elif fps is not None:
        if not fps > 0:
            raise ValueError(f"Expected `fps` > 0, got {fps}")
        t = np.arange(n) / float(fps)
    else:
        raise ValueError(f"No frame times for {what}: give `times`, `sidecar` or `fps`")
    if t.shape != (n,):
        raise ValueError(f"Expected {n} frame times for {what} (one per frame), got {t.shape}")
    return t + t0


def attitudes_from_images(
    source: str | Path | Sequence[str | Path],
    config: AprilTagConfig,
    *,
    times: Sequence[float] | np.ndarray | None = None,
    sidecar: str | Path | None = None,
    fps: float | None = None,
    t0: float = 0.0,
    **kwargs: object,
) -> TagAttitudes:
    """Vehicle attitudes from an image sequence.

    Parameters
    ----------
    source : folder, glob pattern, or list of paths
        A folder means every ``IMAGE_SUFFIXES`` file in it; sorted by name.
    config : AprilTagConfig
    times, sidecar, fps : optional, at most one
        Frame times: an array; a CSV with a ``time`` column; or ``index / fps``. With none
        given, a ``times.csv`` next to the images is used if present.
    t0 : float
        Added to every frame time (camera clock → bus clock), seconds.
    **kwargs
        Passed to `attitudes_from_frames`.

    Raises
    ------
    AprilTagFileNotFoundError
        No image matches `source`, or the times sidecar does not exist.
    AprilTagReadError
        An image OpenCV cannot decode, or a malformed times sidecar.
    """
    paths = _image_paths(source)
    if times is None and sidecar is None and fps is None:
        default = paths[0].parent / "times.csv"
        if not default.exists():
            raise ValueError(
                f"No frame times for {len(paths)} images: give `times`, `sidecar` or `fps`, "
                f"or put a times.csv next to them ({default})"
            )
        sidecar = default
        logger.info("Frame times from %s", default)
    t = _frame_times(len(paths), times, sidecar, fps, t0, f"{len(paths)} images")

    def frames() -> Iterator[np.ndarray]:
        for p in paths:
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise AprilTagReadError(
                    f"Could not read image {p} (missing, corrupt or unsupported)"
                )
            yield img

    return attitudes_from_frames(frames(), t, config, **kwargs)


def attitudes_from_video(
    path: str | Path,
    config: AprilTagConfig,
    *,
    sidecar: str | Path | None = None,
    fps: float | None = None,
    t0: float = 0.0,
    **kwargs: object,
) -> TagAttitudes:
    """Vehicle attitudes from a video file read with `cv2.VideoCapture`.

    Frame times come from `sidecar` (CSV, ``time`` column) or, failing that, from
    ``index / fps`` with `fps` given or read from the container (``CAP_PROP_FPS``). A sidecar
    named ``<video>.times.csv`` is used when present and neither is given.

    Raises
    ------
    AprilTagFileNotFoundError
        The video or the times sidecar does not exist.
    AprilTagReadError
        OpenCV cannot open the video or decode any frame, the container reports no frame rate
        (and none is given), or the times sidecar is malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise AprilTagFileNotFoundError(f"Video file {path} does not exist")
    if sidecar is None and fps is None:
        default = path.with_name(path.name + ".times.csv")
        if default.exists():
            sidecar = default
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise AprilTagReadError(f"cv2.VideoCapture could not open {path}")
    try:
        frames: list[np.ndarray] = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(img)
        if sidecar is None and fps is None:
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            if not fps > 0:
                raise AprilTagReadError(f"{path} reports no frame rate; give `fps` or `sidecar`")
    finally:
        cap.release()
    if not frames:
        raise AprilTagReadError(f"No frames could be decoded from {path}")
    t = _frame_times(len(frames), None, sidecar, fps, t0, f"video {path}")
    return attitudes_from_frames(frames, t, config, **kwargs)
