"""Fleet options of ``nearcubic smooth`` (the Dask path of :mod:`nearcubic.fleet`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..fleet import DASK_EXTRA, DEFAULT_CHUNK_DURATION

__all__ = ["add_fleet_arguments", "fleet_requested"]


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {v}")
    return v


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text}")
    return v


def add_fleet_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--scheduler``, ``--workers``, ``--output-dataset``, ``--chunk-duration``."""
    g = parser.add_argument_group(f"fleet (Dask; needs {DASK_EXTRA})")
    g.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on the Dask scheduler at ADDRESS (e.g. tcp://host:8786); logs must be at "
        "the same paths on every worker",
    )
    g.add_argument(
        "--workers", metavar="N", type=_positive_int,
        help="run on a local Dask cluster of N worker processes",
    )  # fmt: skip
    g.add_argument(
        "--output-dataset", metavar="DIR", type=Path, default=None,
        help="Parquet dataset folder (estimates/, blocks/, decode/ partitioned by log, "
        "summary.parquet); default fleet_output",
    )  # fmt: skip
    g.add_argument(
        "--chunk-duration", metavar="S", type=_positive_seconds, default=DEFAULT_CHUNK_DURATION,
        help=f"split logs longer than S seconds into chunks (default {DEFAULT_CHUNK_DURATION:g})",
    )  # fmt: skip


def fleet_requested(args: argparse.Namespace) -> bool:
    """Whether the parsed arguments ask for a fleet run (``--scheduler`` or ``--workers``)."""
    return getattr(args, "scheduler", None) is not None or getattr(args, "workers", None)
