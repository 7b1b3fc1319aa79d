"""``nearcubic synth``: a seeded synthetic drive encoded into a CAN log, plus its truth CSV."""

from __future__ import annotations

import argparse
from pathlib import Path

from .. import pipeline
from ._common import positive, progress_factory

#: Truth CSV rate by default: 100 Hz is finer than any sensor-noise-limited error structure
#: and keeps a 30 s truth file near 0.7 MB (17-digit columns).
DEFAULT_TRUTH_RATE = 100.0


def add_synth_arguments(
    parser: argparse.ArgumentParser,
    fd: bool = True,
    duration: float = 30.0,
    suite: str = "standard",
) -> None:
    """``--duration --seed --profile --suite [--fd]``: the arguments of
    :func:`replay.synth.simulate`, spelt alike in ``synth``, ``play --synth`` and ``validate``
    (``play`` and ``validate`` take ``--fd`` from the bus arguments, where it also selects the
    CAN FD message set)."""
    from replay.synth import PROFILES, SUITE_ALIASES, SUITES

    g = parser.add_argument_group("synthetic drive (replay.synth.simulate)")
    g.add_argument(
        "--duration",
        type=positive,
        default=duration,
        help=f"seconds of drive (default {duration:g})",
    )
    g.add_argument(
        "--seed",
        type=int,
        default=0,
        help="random seed of the drive and the sensors (default 0); the same --seed --profile "
        "--suite --duration give the same drive in synth, play and validate",
    )
    g.add_argument(
        "--profile", choices=sorted(PROFILES), default="city", help="drive profile (city)"
    )
    g.add_argument(
        "--suite",
        choices=[*SUITES, *SUITE_ALIASES],
        default=suite,
        help=f"sensors (default {suite}): standard (IMU 200 Hz, gyro 200 Hz, camera 30 Hz), "
        "fast_imu (alias fast: IMU 1 kHz), drifting_mild / drifting_severe (drifting AHRS "
        "attitude, wandering gyro bias, camera in view 60 %% of the time, wheel speed "
        "50 Hz); see "
        "replay.synth.SUITES",
    )
    if fd:
        g.add_argument("--fd", action="store_true", help="encode with the shipped CAN FD DBC")


def synthesize(args: argparse.Namespace):
    """(trajectory, recording, frame batch): :func:`nearcubic.pipeline.synthesize` of the
    synth arguments in `args`."""
    rec, batch = pipeline.synthesize(
        args.duration, args.seed, args.profile, args.suite, fd=bool(args.fd)
    )
    return rec.trajectory, rec, batch


def describe(args: argparse.Namespace, rec, batch) -> str:
    counts = ", ".join(f"{k} {len(v)}" for k, v in rec.samples.items())
    dbc = "CAN FD" if args.fd else "classic CAN"
    return (
        f"synthetic {args.profile} drive, {args.duration:g} s, seed {args.seed}, "
        f"{args.suite} suite ({counts} samples), {len(batch)} {dbc} frames"
    )


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "synth",
        help="write a synthetic drive as a CAN log (+ truth CSV)",
        description="Simulate a seeded vehicle drive (exact attitude truth) with IMU, gyro, "
        "camera (and, in the drifting suites, wheel-speed) sensor models, encode the samples "
        "with the shipped DBC (counters, E2E CRC) and write them to a python-can log of any "
        "format. The same arguments always give the same frames.",
    )
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        help="log file: .log (candump), .asc, .blf, .csv, .trc or .mf4",
    )
    add_synth_arguments(parser)
    parser.add_argument(
        "--truth", type=Path, help="also write the truth (t, quaternion, ω, α) as CSV"
    )
    parser.add_argument(
        "--truth-rate",
        type=positive,
        default=DEFAULT_TRUTH_RATE,
        metavar="HZ",
        help=f"truth grid rate (default {DEFAULT_TRUTH_RATE:g} Hz)",
    )
    parser.set_defaults(func=run)


def check_log_suffix(path: Path, verb: str = "write") -> None:
    """Raise ``ingest.LogFormatError`` unless nearcubic can read `path`'s format back."""
    from ingest import LOG_READERS, LogFormatError

    if path.suffix.lower() not in LOG_READERS:
        known = ", ".join(sorted(LOG_READERS))
        raise LogFormatError(
            f"cannot {verb} log file {str(path)!r}: suffix {path.suffix.lower()!r} is not one "
            f"of {known}"
        )


def run(args: argparse.Namespace) -> int:
    from replay import write_log
    from replay.synth import write_truth_csv

    check_log_suffix(args.output)
    drive, rec, batch = synthesize(args)
    print(describe(args, rec, batch))
    progress = progress_factory()
    bar = progress(total=len(batch), desc="writing", unit="frame")

    def advance(done: int, _log_seconds: float) -> None:
        bar.update(done - bar.n)

    try:
        n = write_log(batch.to_messages(), args.output, progress=advance)
    finally:
        bar.close()
    print(f"wrote {n} frames to {args.output}")
    if args.truth is not None:
        truth = drive.sample(args.truth_rate)
        write_truth_csv(args.truth, truth)
        print(f"wrote truth ({truth.times.size} rows at {args.truth_rate:g} Hz) to {args.truth}")
    return 0
