"""``nearcubic validate``: the end-to-end check, synthetic drive → bus → smoother → bus."""

from __future__ import annotations

import argparse
from pathlib import Path

from replay.validate import (
    DEFAULT_SPEED,
    FAULTS,
    TIMESTAMPS,
    VERDICTS,
    Thresholds,
    validate,
)

from ._bus import add_bus_arguments, bus_options
from ._common import positive
from .synth import add_synth_arguments


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "validate",
        help="end-to-end check of the live chain against a synthetic truth",
        description="Play a seeded synthetic drive (1 kHz IMU, 200 Hz gyro, 30 Hz camera; "
        "or the 200 Hz standard suite with --suite standard) onto a CAN bus, smooth it live, "
        "read the published estimates back from the bus and compare them with the truth. Exit "
        "code 0 when every check passes, 1 when one fails, 2 on errors, 3 when only checks "
        "that depend on wall-clock timing failed while the player measured this host running "
        "it late ('host overloaded: lateness p95 X ms': not a verdict on the software). "
        "Default bus: "
        "python-can virtual (player and smoother in threads); any other interface runs them in "
        "separate processes.",
    )
    add_bus_arguments(parser)
    # The drive: the arguments of `nearcubic synth` (one seed rule, replay.synth.simulate);
    # 15 s of the 1 kHz IMU suite by default.
    add_synth_arguments(parser, fd=False, duration=15.0, suite="fast_imu")
    parser.add_argument(
        "--speed",
        type=positive,
        default=DEFAULT_SPEED,
        help=f"replay speed factor (default {DEFAULT_SPEED:g}; higher needs an idle host)",
    )
    parser.add_argument("--report", type=Path, help="write the JSON report here")
    parser.add_argument("--plots", type=Path, help="write PNG plots into this directory")
    parser.add_argument(
        "--latency-margin",
        type=float,
        default=Thresholds.latency_margin_s,
        help="allowed p95 latency beyond window/speed, seconds (default %(default)s)",
    )
    parser.add_argument("--fault", choices=FAULTS, help="inject a fault (must make it fail)")
    parser.add_argument(
        "--timestamps",
        choices=TIMESTAMPS,
        default="sensor",
        help="sample times: the sensor's own clock carried in the frames (default; immune to "
        "a busy host) or the bus receive time (as logs without sensor time)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    options = bus_options(args)
    interface = options.pop("interface", None) or "virtual"
    channel = options.pop("channel", None)
    fd = bool(options.pop("fd", False))
    if interface == "virtual" and args.bus_context:
        raise ValueError("Expected no --bus-context with the virtual bus")
    thresholds = Thresholds(latency_margin_s=args.latency_margin)
    result = validate(
        args.duration,
        args.speed,
        args.seed,
        args.profile,
        interface=interface,
        channel=channel,
        bus_options=options,
        fd=fd,
        thresholds=thresholds,
        fault=args.fault,
        suite=args.suite,
        timestamps=args.timestamps,
    )
    if args.plots:
        from nearcubic.plot import plot_validation

        plot_validation(result, args.plots)
    if args.report:
        result.write(args.report)
    for c in result.report["checks"]:
        mark = "PASS" if c["passed"] else ("HOST" if c.get("host_overloaded") else "FAIL")
        line = f"{mark}  {c['name']:<26} {_fmt(c['value']):>14}  limit {_fmt(c['limit'])}"
        if not c["passed"]:  # the reason on the line itself, not only in the JSON
            line += f"  ({c['detail']})"
        print(line)
    print(result.verdict_text)
    return VERDICTS[result.verdict]


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
