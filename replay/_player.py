"""Replay CAN frames onto a python-can bus with their original timing, or into a log file.

The player schedules every frame against absolute time on a monotonic clock::

    target_wall = t_start_wall + (msg.timestamp - t0_log) / speed

so a late frame never delays the ones after it (delays do not accumulate). It sleeps
(interruptibly, on a :class:`threading.Event`) until :data:`SPIN_MARGIN_S` before the target
and then spins for the rest: ``time.sleep(0)`` turns (yielding the GIL), then a busy wait for
the last :data:`BUSY_SPIN_S`. For every frame it
records the *lateness* ``actual_send_wall - target_wall`` and reports median / p95 / max in a
:class:`PlaybackStats`.

Frames come from :func:`iter_frames`, which accepts a log path (read with
:class:`can.LogReader`) or any iterable of :class:`can.Message`, cuts a window
``[start, stop]`` in log seconds after the first frame, and loops the window N times (or
forever) with the loop period added to the timestamps so they stay monotonic.
"""

from __future__ import annotations

import array
import copy
import dataclasses
import logging
import math
import os
import pathlib
import threading
import time
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Final, Literal

import can
import numpy as np

__all__ = [
    "BUSY_SPIN_S",
    "PROGRESS_INTERVAL_S",
    "SPIN_MARGIN_S",
    "PlaybackStats",
    "Player",
    "ProgressCallback",
    "TimestampMode",
    "iter_frames",
    "play",
    "write_log",
]

_log = logging.getLogger(__name__)

#: Seconds before a frame's target time at which the player stops sleeping and starts to spin
#: (``time.sleep(0)`` turns, then a busy wait for the last :data:`BUSY_SPIN_S`).
#: Measured on the shared 2-core development VM: ``time.sleep``/``Event.wait`` overshoot by
#: ~0.1 ms (median) and 0.1–0.5 ms (p95), several ms under load. Interleaved runs of
#: ``tests/bench/bench_player.py``-style playback (1 kHz + 200 Hz + 30 Hz, 2 s, 5 rounds,
#: yield-only spin) gave median lateness 0.108 ms without spinning (margin 0) and
#: 0.040–0.052 ms for margins from 0.1 to 2 ms; p95 varied between 0.09 and 1.7 ms from
#: round to round with the load of other processes, with no margin consistently better.
#: 0.5 ms covers the usual sleep overshoot while spinning less (fewer CPU cycles, and less
#: scheduler penalty under load) than the 1–2 ms margins.
SPIN_MARGIN_S: Final[float] = 0.5e-3

#: Seconds before the target below which the spin stops yielding and busy-waits (holding the
#: GIL). One ``time.sleep(0)`` turn takes 50–80 µs here, so yielding to the end leaves a
#: median lateness of ~0.05 ms; busy-waiting the last 0.1 ms brought it to 0.2–9 µs in six
#: alternating runs (p95, dominated by other processes' load, was unchanged), at the cost of
#: blocking other Python threads for at most 0.1 ms per frame.
BUSY_SPIN_S: Final[float] = 1e-4

#: Minimum wall-clock seconds between two calls of the progress callback; one call per frame
#: would cost more than the send itself at kHz frame rates.
PROGRESS_INTERVAL_S: Final[float] = 0.1

#: What the timestamp of each *sent* message is set to.
#: ``"log"``: the log timestamp (plus the loop offset, so it stays monotonic when looping);
#: ``"wall"``: :func:`time.time` just before :meth:`can.BusABC.send`, as a live bus would stamp.
#: Note that python-can's ``virtual`` bus replaces timestamps with its own ``time.time()``
#: unless it was created with ``preserve_timestamps=True``.
TimestampMode = Literal["log", "wall"]

#: ``progress(frames_done, log_seconds_done)``: frames handed to the bus (or the log writer) so
#: far, and the log time of the latest one relative to the first frame played.
ProgressCallback = Callable[[int, float], None]

Source = str | os.PathLike[str] | Iterable[can.Message]


@dataclass(frozen=True)
class PlaybackStats:
    """Result of one :meth:`Player.play` run.

    Attributes
    ----------
    count : int
        Frames the player tried to send (``sent + errors``).
    sent : int
        Frames accepted by :meth:`can.BusABC.send`.
    errors : int
        Frames whose send raised :class:`can.CanError`.
    first_error : str or None
        ``repr`` of the first such error, with the frame index, or None.
    lateness_median_ms, lateness_p95_ms, lateness_max_ms : float
        Statistics of ``actual_send_wall - target_wall`` over all attempted frames, in ms.
        Negative values cannot occur (the player never sends early). NaN when nothing was
        sent or when playing as fast as possible (there is no target time then).
    log_duration_s : float
        Log time spanned by the attempted frames (last minus first timestamp, loops included).
    wall_duration_s : float
        Wall time from the start of playback (the first frame's target) to the last send
        attempt.
    achieved_speed : float
        ``log_duration_s / wall_duration_s`` (NaN with fewer than two frames or zero wall time).
    stopped_early : bool
        True when :meth:`Player.stop` ended the playback before the frames ran out.
    lateness_ms : numpy.ndarray, shape (count,)
        Per-frame lateness in ms (empty when playing as fast as possible).
    read : int
        Frames taken from the source (loop copies included): ``read == count +
        sum(skipped.values())``, every frame is either attempted or skipped with a reason.
    skipped : dict of str to int
        Frames not sent, by reason (:data:`SKIP_BEFORE_START`, :data:`SKIP_AFTER_STOP`,
        :data:`SKIP_STOPPED`, :data:`SKIP_NON_FINITE`).
    out_of_order : int
        Attempted frames stamped earlier than the frame before them: their target time had
        passed, so they were sent at once (counted in the lateness like any other).
    unreadable : int
        Records of a log file the reader could not turn into a frame (a corrupt line, a
        non-UTF-8 byte in a text log): skipped, counted, never sent.
    unreadable_examples : tuple of str
        ``"file:line: detail"`` of the first few of them.
    """

    count: int
    sent: int
    errors: int
    first_error: str | None
    lateness_median_ms: float
    lateness_p95_ms: float
    lateness_max_ms: float
    log_duration_s: float
    wall_duration_s: float
    achieved_speed: float
    stopped_early: bool
    lateness_ms: np.ndarray = field(repr=False)
    read: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    out_of_order: int = 0
    unreadable: int = 0
    unreadable_examples: tuple[str, ...] = ()

    def accounting(self) -> str:
        """Where every frame went: read = sent + send errors + skipped (by reason)."""
        parts = [f"read {self.read} frames: sent {self.sent}, {self.errors} send errors"]
        for reason, n in sorted(self.skipped.items()):
            parts.append(f"skipped {n} ({reason})")
        text = ", ".join(parts)
        if self.out_of_order:
            text += (
                f"; {self.out_of_order} of them stamped earlier than the frame before "
                "(out of order: sent at once, not at their time)"
            )
        if self.unreadable:
            text += f"; {self.unreadable} unreadable log records skipped"
            if self.unreadable_examples:
                text += f" (first: {self.unreadable_examples[0]})"
        return text

    def summary(self) -> str:
        """One human-readable line (for logs and the CLI)."""
        text = (
            f"{self.sent}/{self.count} frames sent, {self.errors} errors, lateness median "
            f"{self.lateness_median_ms:.3f} ms, p95 {self.lateness_p95_ms:.3f} ms, max "
            f"{self.lateness_max_ms:.3f} ms, {self.log_duration_s:.3f} s of log in "
            f"{self.wall_duration_s:.3f} s (×{self.achieved_speed:.2f})"
        )
        if self.first_error is not None:
            text += f"; first error: {self.first_error}"
        if self.stopped_early:
            text += "; stopped early"
        if self.skipped or self.out_of_order or self.unreadable:
            text += "; " + self.accounting()
        return text


#: Reasons in :attr:`PlaybackStats.skipped`.
SKIP_BEFORE_START: Final[str] = "before --start"
SKIP_AFTER_STOP: Final[str] = "after --stop: reading ended there"
SKIP_STOPPED: Final[str] = "playback stopped"
SKIP_NON_FINITE: Final[str] = "non-finite timestamp"
#: Unreadable records kept as examples in :attr:`PlaybackStats.unreadable_examples`.
MAX_UNREADABLE_EXAMPLES: Final[int] = 5


class _Tally:
    """What the frame source did with every frame (filled while the player iterates)."""

    def __init__(self) -> None:
        self.yielded = 0
        self.skipped: dict[str, int] = {}
        self.out_of_order = 0
        self.problems: list = []  # ingest.ReadProblem of unreadable records

    def skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1


def _check_window(start: float | None, stop: float | None) -> tuple[float, float]:
    lo = 0.0 if start is None else float(start)
    hi = math.inf if stop is None else float(stop)
    if not (math.isfinite(lo) and lo >= 0.0):
        raise ValueError(f"Expected `start` to be a finite number >= 0 s, got {start!r}")
    if math.isnan(hi) or hi < lo:
        raise ValueError(f"Expected `stop` to be >= `start` ({lo!r} s), got {stop!r}")
    return lo, hi


def _check_loops(loops: int | None) -> None:
    if loops is None:
        return
    if isinstance(loops, bool) or not isinstance(loops, int) or loops < 1:
        raise ValueError(f"Expected `loops` to be an int >= 1 or None (forever), got {loops!r}")


def _checked(messages: Iterable[can.Message], tally: _Tally | None) -> Iterator[can.Message]:
    for i, msg in enumerate(messages):
        if not isinstance(msg, can.Message):
            raise TypeError(f"Expected frame {i} to be a can.Message, got {type(msg).__name__}")
        if not math.isfinite(msg.timestamp):
            if tally is None:
                raise ValueError(
                    f"Expected frame {i} to have a finite timestamp, got {msg.timestamp}"
                )
            tally.skip(SKIP_NON_FINITE)
            continue
        yield msg


def _read_log(path: pathlib.Path, tally: _Tally | None) -> Iterator[can.Message]:
    """Frames of a log file: through :func:`ingest.iter_log` (the reader `smooth` uses, which
    counts and skips unreadable records) for the formats it knows, else python-can's."""
    from ingest import LogFormatError, iter_log, log_format

    try:
        log_format(path)  # `.asc.gz` and friends too
        known = True
    except LogFormatError:
        known = False
    if known:
        problems = tally.problems if tally is not None else []
        for msg, _location in iter_log(path, problems):
            yield msg
        if problems and tally is None:
            _log.warning("%d unreadable records in %s; first: %s", len(problems), path, problems[0])
        return
    # LogReader is a context manager; closing the generator closes the file.
    with can.LogReader(path) as reader:
        yield from reader


def _open_source(source: Source, tally: _Tally | None = None) -> Generator[can.Message, None, None]:
    if isinstance(source, str | os.PathLike):
        yield from _checked(_read_log(pathlib.Path(source), tally), tally)
    else:
        yield from _checked(source, tally)


def _default_loop_gap(timestamps: np.ndarray) -> float:
    diffs = np.diff(timestamps)
    diffs = diffs[diffs > 0]
    if diffs.size == 0:
        raise ValueError(
            "Cannot infer `loop_gap` (no two frames in the window have different timestamps); "
            "pass `loop_gap` explicitly"
        )
    return float(np.median(diffs))


def _shifted(msg: can.Message, offset: float) -> can.Message:
    out = copy.copy(msg)
    out.timestamp = msg.timestamp + offset
    return out


def iter_frames(
    source: Source,
    *,
    start: float | None = None,
    stop: float | None = None,
    loops: int | None = 1,
    loop_gap: float | None = None,
) -> Generator[can.Message, None, None]:
    """Yield CAN frames from a log file or an iterable, windowed and optionally looped.

    Parameters
    ----------
    source : str, os.PathLike or iterable of can.Message
        A log path (any suffix :class:`can.LogReader` reads: .asc .blf .log .csv .trc .mf4 .db,
        optionally .gz) or frames with timestamps in seconds.
    start, stop : float, optional
        Window in log seconds after the first frame's timestamp: frames earlier than ``start``
        are skipped; reading ends at the first frame later than ``stop`` (so a log is not read
        past the window; a later frame that is out of order would not be seen).
    loops : int or None
        Number of passes over the window; None loops forever. Pass ``k`` (0-based) yields copies
        whose timestamps are shifted by ``k * period`` with
        ``period = last - first + loop_gap`` over the window, so timestamps stay monotonic.
        When looping, the window is held in memory after the first pass.
    loop_gap : float, optional
        Log seconds between the window's last frame and the next pass's first frame. Default:
        the median positive gap between consecutive frames in the window.

    Yields
    ------
    can.Message
        The input messages themselves in the first pass (never modified), shifted copies in
        later passes.

    Raises
    ------
    TypeError
        If an element is not a :class:`can.Message`.
    ValueError
        For a bad argument, a non-finite timestamp, or an undeterminable default ``loop_gap``.
    """
    # Validate eagerly (a generator would only complain at the first ``next``).
    lo, hi = _check_window(start, stop)
    _check_loops(loops)
    if loop_gap is not None and not (math.isfinite(loop_gap) and loop_gap > 0):
        raise ValueError(f"Expected `loop_gap` to be a finite number > 0 s, got {loop_gap!r}")
    return _iter_frames(source, lo, hi, loops, loop_gap)


def _iter_frames(
    source: Source,
    lo: float,
    hi: float,
    loops: int | None,
    loop_gap: float | None,
    tally: _Tally | None = None,
) -> Generator[can.Message, None, None]:
    keep = loops != 1
    window: list[can.Message] = []
    t_first: float | None = None
    t_prev = -math.inf
    frames = _open_source(source, tally)
    # Without a start offset every frame is in the window, including frames stamped before
    # the first one (an out-of-order log): they are sent, late, and counted as out of order.
    skip_early = lo > 0.0
    try:
        for msg in frames:
            if t_first is None:
                t_first = msg.timestamp
            rel = msg.timestamp - t_first
            if skip_early and rel < lo:
                if tally is not None:
                    tally.skip(SKIP_BEFORE_START)
                continue
            if rel > hi:
                if tally is not None:
                    tally.skip(SKIP_AFTER_STOP)
                break
            if tally is not None:
                tally.yielded += 1
                if msg.timestamp < t_prev:
                    tally.out_of_order += 1
            t_prev = msg.timestamp
            if keep:
                window.append(msg)
            yield msg
    finally:
        frames.close()  # close the log file even when the caller stops early
    if not keep:
        return
    if not window:
        _log.warning("No frames in the window [%s, %s] s; nothing to loop", lo, hi)
        return
    stamps = np.fromiter((m.timestamp for m in window), dtype=float, count=len(window))
    gap = _default_loop_gap(stamps) if loop_gap is None else float(loop_gap)
    period = float(stamps.max() - stamps[0]) + gap
    window_out_of_order = int(np.count_nonzero(np.diff(stamps) < 0))
    k = 1
    while loops is None or k < loops:
        offset = k * period
        for msg in window:
            if tally is not None:
                tally.yielded += 1
            yield _shifted(msg, offset)
        if tally is not None:
            tally.out_of_order += window_out_of_order
        k += 1


def _stats(
    lateness: array.array,
    count: int,
    sent: int,
    errors: int,
    first_error: str | None,
    log_span: float,
    wall_span: float,
    stopped: bool,
) -> PlaybackStats:
    late_ms = np.frombuffer(lateness, dtype=float) * 1e3 if len(lateness) else np.empty(0)
    if late_ms.size:
        median, p95, worst = np.percentile(late_ms, [50.0, 95.0, 100.0])
    else:
        median = p95 = worst = math.nan
    speed = log_span / wall_span if count >= 2 and wall_span > 0 else math.nan
    return PlaybackStats(
        count=count,
        sent=sent,
        errors=errors,
        first_error=first_error,
        lateness_median_ms=float(median),
        lateness_p95_ms=float(p95),
        lateness_max_ms=float(worst),
        log_duration_s=log_span,
        wall_duration_s=wall_span,
        achieved_speed=speed,
        stopped_early=stopped,
        lateness_ms=late_ms,
    )


class Player:
    """Send CAN frames onto a python-can bus at their recorded times.

    Parameters
    ----------
    bus : can.BusABC
        Any python-can bus (``virtual``, ``socketcan``, …). Not closed by the player.
    speed : float or None
        Playback speed factor (2.0 plays twice as fast as recorded). None or ``math.inf``
        sends as fast as possible; no lateness is recorded then.
    timestamps : {"log", "wall"}
        Timestamp of the sent messages, see :data:`TimestampMode`. ``"wall"`` sends copies,
        ``"log"`` the frames from :func:`iter_frames` themselves.
    spin_margin : float
        Seconds before each target at which sleeping turns into spinning
        (default :data:`SPIN_MARGIN_S`).
    on_error : {"continue", "raise"}
        What a :class:`can.CanError` from ``bus.send`` does. ``"continue"`` (default) counts it
        in :attr:`PlaybackStats.errors`, logs the first one as a warning (later ones at debug
        level, and a summary warning at the end) and keeps the schedule: a transient TX-buffer
        overflow on a real bus should not end a long replay, and the stats report it.
        ``"raise"`` logs and re-raises the error, ending the playback.
    send_timeout : float, optional
        ``timeout`` passed to :meth:`can.BusABC.send`.
    progress : ProgressCallback, optional
        Called as ``progress(frames_done, log_seconds_done)`` at most every
        ``progress_interval`` wall seconds, and once at the end.
    progress_interval : float
        See ``progress``.

    Notes
    -----
    :meth:`stop` may be called from any thread; it wakes a sleeping player at once. A stopped
    player stays stopped (a later :meth:`play` returns immediately), so a stop issued just
    before :meth:`play` begins is never lost; make a new player to play again.

    Frames are sent in input order. A frame stamped earlier than the one before it (logs
    merged from several channels can be slightly out of order) has its target in the past:
    it is sent at once and its lateness is counted like any other.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        speed: float | None = 1.0,
        timestamps: TimestampMode = "log",
        spin_margin: float = SPIN_MARGIN_S,
        on_error: Literal["continue", "raise"] = "continue",
        send_timeout: float | None = None,
        progress: ProgressCallback | None = None,
        progress_interval: float = PROGRESS_INTERVAL_S,
    ) -> None:
        if speed is not None and not (speed > 0):  # also rejects NaN
            raise ValueError(f"Expected `speed` to be > 0, math.inf or None, got {speed!r}")
        if timestamps not in ("log", "wall"):
            raise ValueError(f"Expected `timestamps` to be 'log' or 'wall', got {timestamps!r}")
        if not (math.isfinite(spin_margin) and spin_margin >= 0):
            raise ValueError(
                f"Expected `spin_margin` to be a finite number >= 0 s, got {spin_margin!r}"
            )
        if on_error not in ("continue", "raise"):
            raise ValueError(f"Expected `on_error` to be 'continue' or 'raise', got {on_error!r}")
        if not (progress_interval >= 0):
            raise ValueError(
                f"Expected `progress_interval` to be >= 0 s, got {progress_interval!r}"
            )
        self.bus = bus
        self.speed = math.inf if speed is None else float(speed)
        self.timestamps: TimestampMode = timestamps
        self.spin_margin = float(spin_margin)
        self.on_error = on_error
        self.send_timeout = send_timeout
        self.progress = progress
        self.progress_interval = float(progress_interval)
        self._stop_event = threading.Event()

    def stop(self) -> None:
        """End the playback as soon as possible (thread-safe; the current frame is not sent
        if the player is still waiting for its target time)."""
        self._stop_event.set()

    @property
    def stopped(self) -> bool:
        """Whether :meth:`stop` has been called."""
        return self._stop_event.is_set()

    def play(
        self,
        source: Source,
        *,
        start: float | None = None,
        stop: float | None = None,
        loops: int | None = 1,
        loop_gap: float | None = None,
    ) -> PlaybackStats:
        """Send the frames of `source` with their original timing and return timing stats.

        Parameters
        ----------
        source, start, stop, loops, loop_gap
            As for :func:`iter_frames`. With ``loops=None`` playback ends only at :meth:`stop`.

        Returns
        -------
        PlaybackStats

        Raises
        ------
        can.CanError
            Only with ``on_error="raise"``.
        """
        iter_frames(source, start=start, stop=stop, loops=loops, loop_gap=loop_gap)  # checks
        lo, hi = _check_window(start, stop)
        tally = _Tally()
        frames = _iter_frames(source, lo, hi, loops, loop_gap, tally)
        try:
            stats = self._run(frames, tally)
        finally:
            frames.close()
        return dataclasses.replace(
            stats,
            read=tally.yielded + sum(tally.skipped.values()),
            skipped=dict(tally.skipped),
            out_of_order=tally.out_of_order,
            unreadable=len(tally.problems),
            unreadable_examples=tuple(str(p) for p in tally.problems[:MAX_UNREADABLE_EXAMPLES]),
        )

    def _run(self, frames: Iterator[can.Message], tally: _Tally) -> PlaybackStats:
        # Everything used per frame is bound to a local: this loop runs at up to tens of kHz.
        clock = time.perf_counter
        wall_clock = time.time
        yield_gil = time.sleep
        event = self._stop_event
        wait = event.wait
        is_set = event.is_set
        send = self.bus.send
        send_timeout = self.send_timeout
        realtime = math.isfinite(self.speed)
        inv_speed = 1.0 / self.speed
        margin = self.spin_margin
        busy = BUSY_SPIN_S
        stamp_wall = self.timestamps == "wall"
        progress = self.progress
        progress_interval = self.progress_interval
        raise_errors = self.on_error == "raise"

        lateness = array.array("d")
        count = sent = errors = 0
        first_error: str | None = None
        t0_log = t0_wall = 0.0
        rel = t_send = 0.0
        next_progress = 0.0
        stopped = False

        for msg in frames:
            if is_set():
                stopped = True
                tally.skip(SKIP_STOPPED)  # the frame in hand: taken, not attempted
                tally.yielded -= 1
                break
            if count == 0:
                t0_log = msg.timestamp
                t0_wall = clock()
                next_progress = t0_wall + progress_interval
            rel = msg.timestamp - t0_log
            if realtime:
                target = t0_wall + rel * inv_speed
                remaining = target - clock()
                if remaining > margin and wait(remaining - margin):
                    stopped = True
                    tally.skip(SKIP_STOPPED)
                    tally.yielded -= 1
                    break
                # Final stretch: spin on the clock. Yield the GIL and CPU (sleep(0)) so
                # receiver threads and the thread that may call stop() keep running, but
                # busy-wait the last BUSY_SPIN_S, which a sleep(0) turn would overshoot.
                while (left := target - clock()) > 0:
                    if left > busy:
                        yield_gil(0)
            if stamp_wall:
                msg = copy.copy(msg)
                msg.timestamp = wall_clock()
            t_send = clock()
            if realtime:
                lateness.append(t_send - target)
            count += 1
            try:
                send(msg, send_timeout)
            except can.CanError as exc:
                errors += 1
                if first_error is None:
                    first_error = f"frame {count - 1}: {exc!r}"
                    _log.warning("CAN send failed (%s)", first_error)
                else:
                    _log.debug("CAN send failed (frame %d): %r", count - 1, exc)
                if raise_errors:
                    raise
            else:
                sent += 1
            if progress is not None and t_send >= next_progress:
                progress(count, rel)
                next_progress = t_send + progress_interval

        if progress is not None and count:
            progress(count, rel)
        if not stopped and is_set():
            stopped = True
        stats = _stats(lateness, count, sent, errors, first_error, rel, t_send - t0_wall, stopped)
        if errors:
            _log.warning("%d of %d CAN sends failed; first: %s", errors, count, first_error)
        _log.info("Playback: %s", stats.summary())
        return stats


def play(
    source: Source,
    bus: can.BusABC,
    *,
    start: float | None = None,
    stop: float | None = None,
    loops: int | None = 1,
    loop_gap: float | None = None,
    **player_options,
) -> PlaybackStats:
    """Play `source` onto `bus`: ``Player(bus, **player_options).play(source, ...)``.

    See :class:`Player` for `player_options` and :func:`iter_frames` for the rest.
    """
    return Player(bus, **player_options).play(
        source, start=start, stop=stop, loops=loops, loop_gap=loop_gap
    )


def write_log(
    source: Source,
    path: str | os.PathLike[str],
    *,
    start: float | None = None,
    stop: float | None = None,
    loops: int = 1,
    loop_gap: float | None = None,
    progress: ProgressCallback | None = None,
    progress_interval: float = PROGRESS_INTERVAL_S,
) -> int:
    """Write frames to a log file in any format python-can writes, keeping their timestamps.

    :func:`iter_frames` (window, loops) into :func:`ingest.write_log` (the format's writer,
    atomic). The timestamps are the log timestamps from :func:`iter_frames` (loop offsets
    included); there is no speed factor: a log is a record of times, not of a playback.

    Parameters
    ----------
    source, start, stop, loops, loop_gap
        As for :func:`iter_frames`; ``loops`` must be finite.
    path : str or os.PathLike
        Output file, as for :func:`ingest.write_log`: the writer of its suffix in
        :data:`ingest.LOG_WRITERS` (.asc .blf .log .csv .trc .mf4 .db .txt, optionally +
        .gz). Resolution of the stored timestamps: 1 ns for .blf, float64 for .csv, .mf4
        and .db, 1 µs for .asc, .log and .trc (.asc stores times relative to the first
        frame; python-can reads them back relative by default).
    progress, progress_interval
        As for :class:`Player`.

    Returns
    -------
    int
        Number of frames written.

    Raises
    ------
    ingest.LogFormatError
        Unknown suffix.
    ValueError
        For an infinite ``loops``, or a frame the format cannot store (CAN FD in .csv, .trc,
        .db; remote or error frames in .trc), naming the frame. The file is written
        atomically (temporary file, fsync, rename), so on any error the previous file at
        `path` is untouched and nothing partial is left.
    """
    from ingest import write_log as write_frames

    if loops is None:
        raise ValueError("Expected `loops` to be a finite int >= 1 when writing a log, got None")
    frames = iter_frames(source, start=start, stop=stop, loops=loops, loop_gap=loop_gap)
    count = 0
    t0_log = rel = 0.0
    clock = time.perf_counter
    next_progress = clock() + progress_interval

    def counted() -> Iterator[can.Message]:
        nonlocal count, t0_log, rel, next_progress
        for msg in frames:
            if count == 0:
                t0_log = msg.timestamp
            rel = msg.timestamp - t0_log
            yield msg
            # Resumed: the writer has stored `msg`.
            count += 1
            if progress is not None and clock() >= next_progress:
                progress(count, rel)
                next_progress = clock() + progress_interval

    try:
        written = write_frames(counted(), path)
    finally:
        frames.close()
    if progress is not None and written:
        progress(written, rel)
    _log.info("Wrote %d frames (%.3f s of log) to %s", written, rel, path)
    return written
