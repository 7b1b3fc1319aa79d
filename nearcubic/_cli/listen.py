"""``nearcubic listen``: smooth a live bus and publish the estimates back on it."""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from ingest import add_bus_arguments, bus_from_args, default_mapping, load_mapping
from replay.live import DEFAULT_OUTPUT_STEP, LivePipeline

#: Seconds between two printed estimates: a terminal cannot show 100 rows/s usefully.
PRINT_INTERVAL_S = 0.5


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "listen",
        help="smooth a live CAN bus and publish the estimates on it",
        description="Read attitude, gyro and camera frames from a python-can bus, smooth them "
        "with the streaming nearly cubic smoother and publish attitude, angular velocity and "
        "angular acceleration as the output messages of the message set (SMO_QUAT, SMO_RATE, "
        "SMO_ACC with counters and CRCs). Prints an estimate every "
        f"{PRINT_INTERVAL_S} s and a summary at the end.",
    )
    add_bus_arguments(parser)
    parser.add_argument("--mapping", help="mapping TOML (default: the shipped message set)")
    parser.add_argument("--duration", type=float, help="stop after this many seconds")
    parser.add_argument(
        "--idle-timeout", type=float, help="stop when no frame arrived for this many seconds"
    )
    parser.add_argument(
        "--publish",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="send the estimates on the bus (default: yes)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="replay speed of the source, if the bus carries a replay (default 1: live)",
    )
    parser.add_argument(
        "--output-step",
        type=float,
        default=DEFAULT_OUTPUT_STEP,
        help=f"estimate spacing in seconds (default {DEFAULT_OUTPUT_STEP})",
    )
    parser.add_argument("--quiet", "-q", action="store_true", help="print only the summary")
    parser.set_defaults(func=run)


def format_row(row: np.void) -> str:
    """One estimate: time, attitude as yaw/pitch/roll (deg), |ω| (deg/s), |α| (deg/s²)."""
    from scipy.spatial.transform import Rotation

    q = [row["qx"], row["qy"], row["qz"], row["qw"]]
    ypr = Rotation.from_quat(q).as_euler("ZYX", degrees=True)
    w = math.degrees(math.sqrt(row["wx"] ** 2 + row["wy"] ** 2 + row["wz"] ** 2))
    a = math.degrees(math.sqrt(row["ax"] ** 2 + row["ay"] ** 2 + row["az"] ** 2))
    return (
        f"t={row['t']:.3f}  yaw={ypr[0]:8.3f}°  pitch={ypr[1]:7.3f}°  roll={ypr[2]:7.3f}°  "
        f"|ω|={w:7.3f}°/s  |α|={a:8.2f}°/s²"
    )


def run(args: argparse.Namespace) -> int:
    for name in ("duration", "idle_timeout"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            raise ValueError(f"Expected --{name.replace('_', '-')} > 0 s, got {v}")
    mapping = load_mapping(args.mapping) if args.mapping else default_mapping(fd=bool(args.fd))
    bus = bus_from_args(args)
    next_print = [0.0]

    def show(rows: np.ndarray) -> None:
        now = time.monotonic()
        if args.quiet or now < next_print[0]:
            return
        next_print[0] = now + PRINT_INTERVAL_S
        print(format_row(rows[-1]), flush=True)

    try:
        pipe = LivePipeline(
            bus,
            mapping,
            publish=args.publish,
            speed=args.speed,
            output_step=args.output_step,
            on_estimates=show,
        )
        try:
            stats = pipe.run(duration=args.duration, idle_timeout=args.idle_timeout)
        except KeyboardInterrupt:
            stats = pipe.stats
            print("interrupted", file=sys.stderr)
    finally:
        bus.shutdown()
    print(stats.summary())
    print(stats.decode.format())
    return 0
