"""``nearcubic smooth``: post-process recorded drives (logs → smoothed attitude, ω, α)."""

from __future__ import annotations

import argparse
import glob
import math
from pathlib import Path

from fusion import AttitudeSmoother

from .. import fleet, pipeline
from ._common import SIGMA_BOUNDS, positive, progress_factory, sigma
from ._fleet import add_fleet_arguments, fleet_requested
from ._sources import add_source_arguments, resolve_sources


def _default_noise_text() -> str:
    """``imu=0.2 camera=1``: `fusion.smoother.DEFAULT_ORIENTATION_NOISE` in degrees."""
    from fusion.smoother import DEFAULT_ORIENTATION_NOISE

    return " ".join(f"{k}={math.degrees(v):g}" for k, v in DEFAULT_ORIENTATION_NOISE.items())


def _default_gyro_text() -> str:
    from fusion.smoother import DEFAULT_GYRO_NOISE

    return f"default {DEFAULT_GYRO_NOISE:g}, or the noise_sigma of a --mapping file"


def _noise(text: str) -> tuple[str, float]:
    source, sep, value = text.partition("=")
    try:
        degrees = float(value)
    except ValueError:
        degrees = math.nan
    if not sep or not source or not (math.isfinite(degrees) and degrees > 0):
        raise argparse.ArgumentTypeError(
            f"expected SOURCE=DEGREES with a positive number, e.g. imu=0.2, got {text!r}"
        )
    lo, hi = SIGMA_BOUNDS
    if not lo <= degrees <= hi:
        raise argparse.ArgumentTypeError(
            f"expected a σ between {lo:g} and {hi:g} degrees (the smoother weighs by 1/σ²), "
            f"got {text!r}"
        )
    return source, math.radians(degrees)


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
        help="log files (.log .asc .blf .csv .trc .mf4) or quoted glob patterns; each log is "
        "one drive, smoothed on its own (with several, -o/--plot files get the log's name: "
        "out.csv → out_<log>.csv; --output-dataset writes one Parquet dataset partitioned "
        "by log)",
    )
    parser.add_argument("--dbc", type=Path, help="DBC file (default: the shipped one)")
    parser.add_argument("--mapping", type=Path, help="TOML mapping of DBC messages to sources")
    parser.add_argument("--fd", action="store_true", help="use the shipped CAN FD message set")
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        help="write the estimate to .csv or .parquet (pyarrow); columns and units: "
        "nearcubic.schema (t_s, track, qx..qw scalar last, omega_body_*_dps, …)",
    )
    parser.add_argument(
        "--euler",
        action="store_true",
        help="add roll_deg, pitch_deg, yaw_deg columns (ZYX intrinsic, vehicle→world)",
    )
    parser.add_argument("--plot", type=Path, help="write a PNG of samples and estimate")
    parser.add_argument(
        "--truth",
        type=Path,
        help="truth CSV to compare with: the output schema's columns (t_s, qx..qw or "
        "roll_deg, pitch_deg, yaw_deg), or `nearcubic synth --truth` files; the bundled "
        "recording's truth is used when no LOG is given",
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
        help="σ of an orientation source in degrees (repeatable; default "
        f"{_default_noise_text()}, or the noise_sigma of a --mapping file)",
    )
    g.add_argument(
        "--gyro-noise",
        type=sigma,
        metavar="RAD_S",
        help=f"gyro σ in rad/s ({_default_gyro_text()})",
    )
    g.add_argument("--no-bias", action="store_true", help="do not estimate a gyro bias")
    add_source_arguments(g)
    add_fleet_arguments(parser)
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


def _orientation_sources(mapping) -> list[str]:
    return sorted(
        {
            mm.source
            for mm in mapping.messages.values()
            if mm.family == "orientation" and mm.kind in pipeline.SMOOTHER_INPUT_KINDS
        }
    )


def _check_noise_sources(noise: list[tuple[str, float]], mapping) -> None:
    """Every ``--noise SOURCE=…`` names an orientation source of the message set."""
    known = _orientation_sources(mapping)
    for source, _ in noise:
        if source not in known:
            raise ValueError(
                f"--noise {source}=…: unknown source {source!r}; the message set's orientation "
                f"sources are {', '.join(known)}"
            )


def _per_log_path(path: Path | None, name: str, several: bool) -> Path | None:
    """`path` for one log; with several logs ``<stem>_<log name><suffix>`` beside it."""
    if path is None or not several:
        return path
    return path.with_name(f"{path.stem}_{name}{path.suffix}")


def run(args: argparse.Namespace) -> int:
    mapping = pipeline.message_set(args.dbc, args.mapping, fd=args.fd)
    _check_noise_sources(args.noise, mapping)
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
    models, described = resolve_sources(
        mapping.sources, args.source, options["orientation_noise"], dict(args.noise),
        _orientation_sources(mapping),
    )  # fmt: skip
    if models:
        options["sources"] = models
        print("source models (value and origin; --source > --noise > mapping > defaults):")
        print("\n".join(f"  {line}" for line in described))
    quiet = bool(getattr(args, "quiet", False))
    if fleet_requested(args) or args.output_dataset is not None:
        # Each log (or time chunk of a long one) is a task, on Dask with --workers or
        # --scheduler, else in this process, one log after another; see nearcubic.fleet.
        common = dict(
            mapping=mapping,
            smoother=AttitudeSmoother(**options),
            output=args.output_dataset or "fleet_output",
            chunk_duration=args.chunk_duration,
            rate=args.rate,
        )
        if fleet_requested(args):
            summary = fleet.run_fleet(
                logs, scheduler=args.scheduler, workers=args.workers, progress=not quiet,
                **common,
            )  # fmt: skip
        else:
            summary = fleet.run_serial(logs, **common)
        print(summary.format())
        return 1 if summary.failures else 0
    # Several logs are several drives: each is decoded, smoothed and written on its own; a
    # log that fails is reported and the others go on (as the fleet path), exit code 1.
    progress = progress_factory(quiet)
    several = len(logs) > 1
    names = fleet.log_names(logs) if several else [Path(logs[0]).name]
    if several:
        for path in logs:  # every suffix before minutes of work (as decode_logs does)
            pipeline.check_log_suffix(path)
    failed: list[str] = []
    for path, name in zip(logs, names, strict=True):
        if not several:
            _smooth_one(args, path, name, mapping, options, truth, progress, several)
            continue
        print(f"== {path}")
        try:
            _smooth_one(args, path, name, mapping, options, truth, progress, several)
        except Exception as exc:  # this drive fails alone; KeyboardInterrupt still stops all
            if getattr(args, "debug", False):
                raise
            message = " ".join(str(exc).split()) or type(exc).__name__
            print(f"FAILED {path}: {message}")
            failed.append(str(path))
    if failed:
        print(f"{len(failed)} of {len(logs)} logs failed: {', '.join(failed)}")
        return 1
    return 0


def _smooth_one(args, path, name, mapping, options, truth, progress, several) -> None:
    """Decode, smooth, compare and write one drive."""
    stages = progress(total=3, desc=f"{name}: decoding", unit="stage")
    try:
        decoded = pipeline.decode_logs([path], mapping)
        print(decoded.report.format())
        stages.update(1)
        stages.set_description(f"{name}: smoothing")
        smoothed = pipeline.smooth(decoded, mapping, options, rate=args.rate)
        stages.update(1)
        print(pipeline.format_summary(smoothed))
        if truth is not None:
            print(pipeline.compare_truth(smoothed, truth))
        stages.set_description(f"{name}: writing")
        output = _per_log_path(args.output, name, several)
        if output is not None:
            rows = pipeline.write_table(smoothed, output, progress=progress, euler=args.euler)
            print(f"wrote {rows} rows to {output}")
        plot = _per_log_path(args.plot, name, several)
        if plot is not None:
            pipeline.plot_run(smoothed, plot, truth)
            print(f"plot written to {plot}")
        stages.update(1)
    finally:
        stages.close()
