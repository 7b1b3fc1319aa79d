"""``nearcubic play``: a log or a synthetic drive onto a python-can bus, original timing."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ._bus import add_bus_arguments, bus_from_args
from ._common import number_type, progress_factory
from ._signals import SignalStop
from .synth import add_synth_arguments, check_log_suffix, describe, synthesize

_factor = number_type(lambda v: v > 0, "a positive factor or 'max'")
_seconds = number_type(lambda v: v >= 0, "seconds >= 0")


def _speed(text: str) -> float | None:
    return None if text in ("max", "inf") else _factor(text)


def _loops(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a count >= 0 (0: forever), got {text!r}")
    return v


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "play",
        help="send a log or a synthetic drive onto a CAN bus with its original timing",
        description="Replay the frames of a CAN log (or of a synthetic drive, --synth) onto "
        "any python-can bus at their recorded times (absolute schedule: late frames do not "
        "delay later ones) and print how late the sends were (median, p95, max).",
    )
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("log", nargs="?", type=Path, metavar="LOG", help="log file to play")
    src.add_argument("--synth", action="store_true", help="play a synthetic drive (options below)")
    add_bus_arguments(parser, python_can_group=False)
    add_synth_arguments(parser, fd=False)
    g = parser.add_argument_group("playback (replay.Player)")
    g.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        help="speed factor (default 1; 'max': as fast as possible, no timing)",
    )
    g.add_argument(
        "--loop", type=_loops, default=1, metavar="N", help="passes (default 1; 0: forever)"
    )
    g.add_argument("--start", type=_seconds, help="skip the first START s of the log")
    g.add_argument("--stop", type=_seconds, help="end at STOP s after the first frame")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from replay import Player

    if args.log is not None:
        check_log_suffix(args.log, "read")
    bus = bus_from_args(args)  # before any work: a wrong bus fails at once
    try:
        player = Player(bus, speed=args.speed)
        # SIGINT/SIGTERM stop the player (also one not started yet); the report still
        # accounts for every frame.
        with SignalStop(player.stop) as signals:
            return _play(args, player, signals)
    finally:
        bus.shutdown()


def _play(args: argparse.Namespace, player, signals: SignalStop) -> int:
    if args.log is not None:
        if not args.log.is_file():
            raise FileNotFoundError(f"cannot open log file {str(args.log)!r}: no such file")
        source = args.log
        total = None
        print(f"playing {args.log}")
    else:
        _, rec, batch = synthesize(args)
        source = batch.to_messages()
        total = len(source) * (args.loop or 1) if args.loop else None
        print(f"playing {describe(args, rec, batch)}")
    bar = progress_factory()(total=total, desc="playing", unit="frame")

    def advance(done: int, _log_seconds: float) -> None:
        bar.update(done - bar.n)

    player.progress = advance
    try:
        stats = player.play(source, start=args.start, stop=args.stop, loops=args.loop or None)
    finally:
        bar.close()
    print(stats.accounting())
    if math.isfinite(stats.lateness_median_ms):
        print(
            f"lateness median {stats.lateness_median_ms:.3f} ms, p95 "
            f"{stats.lateness_p95_ms:.3f} ms, max {stats.lateness_max_ms:.3f} ms"
        )
    print(
        f"{stats.log_duration_s:.3f} s of log in {stats.wall_duration_s:.3f} s wall "
        f"(×{stats.achieved_speed:.2f})"
    )
    if stats.first_error is not None:
        print(f"first send error: {stats.first_error}")
    if signals.exit_code is not None:
        print(f"stopped by {signals.name}", file=sys.stderr)
        return signals.exit_code
    return 0 if stats.errors == 0 else 1
