"""``nearcubic listen``: smooth a live bus and publish the estimates back on it."""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

import numpy as np

from ingest import default_mapping, load_mapping
from replay.live import DEFAULT_OUTPUT_STEP, LivePipeline, LiveStats

from .. import pipeline
from ._bus import add_bus_arguments, bus_from_args
from ._live_view import ViewState, render_view, run_curses, run_plain
from ._signals import SignalStop
from ._sources import add_lag_argument, add_source_arguments, live_smoother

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
        f"{PRINT_INTERVAL_S} s and a summary at the end. SIGINT (Ctrl-C) or SIGTERM stop it "
        "cleanly: the last window is published and the report printed, exit code 128 + the "
        "signal number (130, 143); exit code 1 when no frame arrived.",
    )
    add_bus_arguments(parser, python_can_group=False)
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
    add_source_arguments(parser)
    add_lag_argument(parser)
    parser.add_argument("--quiet", "-q", action="store_true", help="print only the summary")
    parser.add_argument(
        "--view",
        action="store_true",
        help="full-screen live view (like can.viewer): attitude, ω, α and their σ, sample "
        "rates per source, decode rejects; plain text blocks when stdout is not a terminal",
    )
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


#: Exit code when no frame at all arrived: there was nothing to smooth.
EXIT_NO_FRAMES = 1


def _is_virtual(bus) -> bool:
    from can.interfaces.virtual import VirtualBus

    return isinstance(bus, VirtualBus)


def _no_frames_message(bus, args: argparse.Namespace) -> str:
    channel = getattr(bus, "channel_info", None) or args.channel
    text = f"no CAN frame arrived on {channel}"
    if _is_virtual(bus):
        text += (
            ": python-can's virtual bus exists only inside one process, so frames sent by "
            "another program (e.g. `nearcubic play` in another terminal) never reach it; use "
            "a kernel bus (-i socketcan -c vcan0), or `nearcubic validate`, which plays and "
            "listens in one process"
        )
    return text


def run(args: argparse.Namespace) -> int:
    for name in ("duration", "idle_timeout"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            raise ValueError(f"Expected --{name.replace('_', '-')} > 0 s, got {v}")
    stop = threading.Event()
    with SignalStop(stop.set) as signals:
        mapping = load_mapping(args.mapping) if args.mapping else default_mapping(fd=bool(args.fd))
        noise = pipeline.smoother_options(mapping)["orientation_noise"]
        smoother, lines = live_smoother(mapping, args.source, args.lag, noise)
        if lines:
            print("\n".join(lines))
        bus = bus_from_args(args)
        try:
            stats = _listen(args, bus, mapping, stop, signals, smoother)
        finally:
            bus.shutdown()
    print(stats.summary())
    if stats.speed_note():
        print(stats.speed_note())
    print(stats.decode.format())
    if signals.signum is not None:
        print(
            f"stopped by {signals.name}: the last window was published "
            f"({stats.flushed} estimates at the stop)",
            file=sys.stderr,
        )
        return signals.exit_code
    if stats.frames_in == 0:
        print(f"warning: {_no_frames_message(bus, args)}", file=sys.stderr)
        return EXIT_NO_FRAMES
    return 0


def _listen(
    args, bus, mapping, stop: threading.Event, signals: SignalStop, smoother=None
) -> LiveStats:
    next_print = [0.0]
    view = ViewState(str(getattr(bus, "channel_info", args.channel))) if args.view else None

    def show(rows: np.ndarray) -> None:
        if view is not None:
            view.update(rows)
            return
        now = time.monotonic()
        if args.quiet or now < next_print[0]:
            return
        next_print[0] = now + PRINT_INTERVAL_S
        print(format_row(rows[-1]), flush=True)

    pipe = LivePipeline(
        bus,
        mapping,
        smoother,
        lag=args.lag,
        publish=args.publish,
        speed=args.speed,
        output_step=args.output_step,
        on_estimates=show,
    )

    def work() -> LiveStats:
        stats = pipe.run(duration=args.duration, idle_timeout=args.idle_timeout, stop_event=stop)
        if signals.signum is not None:
            stats.stop_reason = signals.name
        return stats

    if view is None:
        return work()
    if _is_virtual(bus):
        view.note = "virtual bus: only this process's senders reach it"
    return _run_with_view(work, pipe, view, stop)


def _run_with_view(work, pipe: LivePipeline, view: ViewState, stop: threading.Event):
    """The pipeline in a worker thread, the view in this (the main) thread, which keeps
    receiving the signals; the view ends when the pipeline does."""
    done = threading.Event()
    result: dict = {}

    def target() -> None:
        try:
            result["stats"] = work()
        except BaseException as exc:  # re-raised below, in the main thread
            result["error"] = exc
        finally:
            done.set()

    worker = threading.Thread(target=target, name="listen-pipeline", daemon=True)
    worker.start()
    try:
        if sys.stdout.isatty():
            run_curses(view, pipe.stats, done, on_quit=lambda: pipe.stop("quit"))
        else:
            run_plain(view, pipe.stats, done, sys.stdout)
    finally:
        if not done.is_set():  # the view failed (e.g. a curses error): stop the pipeline too
            stop.set()
        worker.join()
    if "error" in result:
        raise result["error"]
    print("\n".join(render_view(view.snapshot(pipe.stats))))
    return result["stats"]
