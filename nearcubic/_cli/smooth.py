"""``nearcubic smooth``: post-process recorded drives (logs → smoothed attitude, ω, α)."""

from __future__ import annotations

import argparse
import glob
import math
from pathlib import Path

from fusion import AttitudeSmoother

from .. import fleet, pipeline
from ._common import positive, progress_factory


def _noise(text: str) -> tuple[str, float]:
    source, sep, value = text.partition("=")
    try:
        sigma = float(value)
    except ValueError:
        sigma = math.nan
    if not sep or not source or not (math.isfinite(sigma) and sigma > 0):
        raise argparse.ArgumentTypeError(
            f"expected SOURCE=DEGREES with a positive number, e.g. imu=0.2, got {text!r}"
        )
    return source, math.radians(sigma)


def _smoothing(text: str) -> float | str:
    if text in ("auto", "none"):
        return text  # "none" becomes smoothing=None in run(): None means "not given" here
    return positive(text)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "smooth",
        help="smooth attitude, ω and α of recorded drives (CAN logs)",
        description="Decode CAN logs (every frame accounted for: decoded or rejected by "
        "reason), smooth the vehicle attitude with windowed nearly cubic splines (IMU, camera "
        "and gyro together, robust to outliers, gyro bias estimated), print a summary and "
        "write the estimate on a uniform grid. Without LOG, runs on the bundled 30 s "
        "synthetic city drive.",
    )
    parser.add_argument(
        "logs",
        nargs="*",
        type=Path,
        metavar="LOG",
        help="log files (.log .asc .blf .csv .trc .mf4), decoded in order as one recording",
    )
    parser.add_argument("--dbc", type=Path, help="DBC file (default: the shipped one)")
    parser.add_argument("--mapping", type=Path, help="TOML mapping of DBC messages to sources")
    parser.add_argument("--fd", action="store_true", help="use the shipped CAN FD message set")
    parser.add_argument(
        "-o", "--output", type=Path, help="write the estimate to .csv or .parquet (pyarrow)"
    )
    parser.add_argument("--plot", type=Path, help="write a PNG of samples and estimate")
    parser.add_argument(
        "--truth",
        type=Path,
        help="truth CSV (as written by `nearcubic synth --truth`) to compare with; the "
        "bundled recording's truth is used when no LOG is given",
    )
    parser.add_argument(
        "--rate",
        type=positive,
        default=pipeline.DEFAULT_OUTPUT_RATE,
        metavar="HZ",
        help=f"output grid rate (default {pipeline.DEFAULT_OUTPUT_RATE:g} Hz)",
    )
    g = parser.add_argument_group("smoother (fusion.AttitudeSmoother)")
    g.add_argument("--window", type=positive, help="block length in s (default 2)")
    g.add_argument("--overlap", type=positive, help="block overlap in s (default 0.5)")
    g.add_argument(
        "--smoothing",
        type=_smoothing,
        help="penalty weight λ, 'auto' (default) or 'none' (interpolate)",
    )
    g.add_argument(
        "--robust",
        choices=["huber", "cauchy", "none"],
        help="robust loss on orientation residuals (default huber)",
    )
    g.add_argument("--robust-scale", type=positive, help="its scale in σ (default 2.5)")
    g.add_argument("--max-gap", type=positive, help="longest bridged gap in s (default 0.5)")
    g.add_argument("--knot-spacing", type=positive, help="B-spline knot spacing in s")
    g.add_argument(
        "--noise",
        type=_noise,
        action="append",
        default=[],
        metavar="SOURCE=DEG",
        help="σ of an orientation source in degrees (repeatable; default imu=0.2 camera=1, "
        "or the noise_sigma of a --mapping file)",
    )
    g.add_argument("--gyro-noise", type=positive, metavar="RAD_S", help="gyro σ in rad/s")
    g.add_argument("--no-bias", action="store_true", help="do not estimate a gyro bias")
    fleet.add_fleet_arguments(parser)
    parser.set_defaults(func=run)


def expand_logs(patterns: list[str]) -> list[str]:
    """Paths as given, with glob patterns (quoted on the shell) expanded in sorted order."""
    logs: list[str] = []
    for pattern in patterns:
        if glob.has_magic(pattern):
            matches = sorted(glob.glob(pattern))
            if not matches:
                raise FileNotFoundError(f"no log file matches {pattern!r}")
            logs.extend(matches)
        else:
            logs.append(pattern)
    return logs


def run(args: argparse.Namespace) -> int:
    mapping = pipeline.message_set(args.dbc, args.mapping, fd=args.fd)
    if args.output is not None:
        pipeline.check_output(args.output)
    logs = expand_logs([str(p) for p in args.logs])
    truth = args.truth
    if not logs:
        log_path, bundled_truth = pipeline.bundled_recording()
        logs = [log_path]
        truth = truth or bundled_truth
        print(f"no LOG given: using the bundled recording {log_path.name}")
    robust = None if args.robust == "none" else args.robust
    options = pipeline.smoother_options(
        mapping if args.mapping is not None else None,
        noise=dict(args.noise),
        window=args.window,
        overlap=args.overlap,
        smoothing=None if args.smoothing == "none" else args.smoothing,
        robust=robust,
        robust_scale=args.robust_scale,
        max_gap=args.max_gap,
        knot_spacing=args.knot_spacing,
        gyro_noise=args.gyro_noise,
    )
    if args.smoothing == "none":
        options["smoothing"] = None
    if args.robust == "none":
        options["robust"] = None
    if args.no_bias:
        options["estimate_bias"] = False
    if fleet.fleet_requested(args):
        # Each log (or time chunk of a long one) is a Dask task; see nearcubic.fleet.
        summary = fleet.run_fleet(
            logs,
            mapping=mapping,
            smoother=AttitudeSmoother(**options),
            scheduler=args.scheduler,
            workers=args.workers,
            output=args.output_dataset or "fleet_output",
            chunk_duration=args.chunk_duration,
            **({} if args.rate is None else {"rate": args.rate}),
        )
        print(summary.format())
        return 1 if summary.failures else 0
    progress = progress_factory()
    decoded = pipeline.decode_logs(logs, mapping, progress=progress)
    print(decoded.report.format())
    smoothed = pipeline.smooth(decoded, mapping, options, rate=args.rate)
    print(pipeline.format_summary(smoothed))
    if truth is not None:
        print(pipeline.compare_truth(smoothed, truth))
    if args.output is not None:
        rows = pipeline.write_table(smoothed, args.output, progress=progress)
        print(f"wrote {rows} rows to {args.output}")
    if args.plot is not None:
        pipeline.plot_run(smoothed, args.plot, truth)
        print(f"plot written to {args.plot}")
    return 0
