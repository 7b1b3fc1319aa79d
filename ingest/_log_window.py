"""Reading one time window of a CAN log, seeking where the format allows.

What each format does (:func:`read_log_window`):

* ``.log`` (candump -L): **seeks**. Every record line starts with ``(<seconds>)`` and candump
  writes in reception order, so the byte offsets of the first record at or after `start`
  and of the first after `stop` are found by bisection over the file (each probe reads one
  or two lines). Only that byte range is read, through :func:`ingest.read_log` (so corrupt
  lines are tolerated and counted exactly as for the whole file); line numbers are shifted
  back to the original file's.
* ``.blf`` (Vector BLF): **streams and skips**. python-can's ``BLFReader`` has no object
  index (LOG_CONTAINER objects follow each other and an object may continue in the next
  container), so frames before `start` are read and counted; reading stops at the first
  frame later than `stop` + :data:`STREAM_STOP_SLACK` (the tail is never read).
* ``.mf4`` (ASAM MDF4 via asammdf): **streams and skips**. python-can's ``MF4Reader`` merges
  its channel groups in time order and offers no start time, so frames before `start` are
  read and counted, and reading stops after `stop` + :data:`STREAM_STOP_SLACK`.
* ``.asc``, ``.csv``, ``.trc`` and registered formats: stream and skip like ``.blf``.

Accounting: every frame read is in the window's batch or counted in
:attr:`LogWindow.n_before` / :attr:`LogWindow.n_after`; every read problem met is in the
batch's ``problems`` with its position in the whole file (:attr:`ReadProblem.position`).
Frames skipped unread (before the seek offset, after the streaming stop) belong to other
windows: windows covering the log account for each frame once.

:func:`log_time_range` gives a cheap (approximate) time range: head and tail lines for
``.log``, the master channels for ``.mf4``; otherwise (``.blf``: the header's start/stop
times are not written by every logger, python-can leaves them unset) a full streaming pass.
:func:`log_timestamps` gives every frame time in file order without decoding.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._frames import FrameBatch, ReadProblem
from ._logs import iter_log, log_format, read_log
from .exceptions import LogReadError

__all__ = [
    "STREAM_STOP_SLACK",
    "LogWindow",
    "log_time_range",
    "log_timestamps",
    "read_log_window",
]

log = logging.getLogger(__name__)

#: Streaming readers stop at the first frame this much (s) past the window's end: loggers
#: write in reception order, and 1 s tolerates the small reordering of multi-channel buffers.
STREAM_STOP_SLACK = 1.0

#: Bytes read per block when counting lines before a seek offset (line numbers of problems).
_COUNT_BLOCK = 1 << 24

_CANDUMP_TS = re.compile(rb"^\s*\((\d+(?:\.\d+)?)\)")
_CANDUMP_TS_ALL = re.compile(rb"^[ \t]*\((\d+(?:\.\d+)?)\)", re.MULTILINE)


@dataclass(frozen=True)
class LogWindow:
    """The frames of a log with ``start ≤ timestamp ≤ stop`` and how they were read.

    Attributes
    ----------
    batch : FrameBatch
        The frames in the window, in reception order, locations as in the whole file;
        ``problems`` holds every read problem met (attribute them with
        :attr:`ReadProblem.position` against ``batch.locations``).
    start, stop : float
        The window (s, log time; ``-inf`` / ``inf`` for open ends).
    method : str
        ``"whole"`` (both ends open: the whole log), ``"seek"`` or ``"stream"``.
    n_before, n_after : int
        Frames read whose timestamps are before `start` / after `stop` (not in `batch`).
    """

    batch: FrameBatch
    start: float
    stop: float
    method: str
    n_before: int = 0
    n_after: int = 0

    @property
    def n_read(self) -> int:
        """Frames read: in the window plus counted outside it."""
        return len(self.batch) + self.n_before + self.n_after


# --- candump seek --------------------------------------------------------------------------
def _record_at(f, offset: int, size: int) -> tuple[int, float]:
    """(byte offset, timestamp) of the first candump record line starting at ≥ `offset`."""
    f.seek(offset)
    pos = offset
    if offset > 0:
        f.seek(offset - 1)
        if f.read(1) != b"\n":  # inside a line: skip to the next line start
            pos = offset + len(f.readline())
    while pos < size:
        line = f.readline()
        if not line:
            break
        m = _CANDUMP_TS.match(line)
        if m:
            return pos, float(m.group(1))
        pos += len(line)
    return size, math.inf


def _first_line_at(f, size: int, t: float, after: bool) -> int:
    """Byte offset of the first record with timestamp ≥ `t` (> `t` if `after`).

    Bisection over byte offsets o with the monotone predicate "the first record at ≥ o
    satisfies the bound" (records are in time order).
    """
    lo, hi = 0, size
    while lo < hi:
        mid = (lo + hi) // 2
        pos, ts = _record_at(f, mid, size)
        if (ts > t) if after else (ts >= t):
            hi = mid
        else:  # every offset ≤ pos starts at a record no later than this one: all fail
            lo = pos + 1
    return _record_at(f, lo, size)[0] if lo < size else size


def _count_lines(path: Path, end: int) -> int:
    n = 0
    with path.open("rb") as f:
        left = end
        while left > 0:
            block = f.read(min(_COUNT_BLOCK, left))
            if not block:
                break
            n += block.count(b"\n")
            left -= len(block)
    return n


def _shifted(p: ReadProblem, origin: str, tmp: str, line0: int) -> ReadProblem:
    """A problem of the window's temporary file as a problem of the original file."""
    return dataclasses.replace(
        p,
        origin=origin,
        detail=p.detail.replace(tmp, origin),
        line=None if p.line is None else p.line + line0,
    )


def _read_candump_window(path: Path, start: float, stop: float) -> LogWindow:
    size = path.stat().st_size
    with path.open("rb") as f:
        a = 0 if start == -math.inf else _first_line_at(f, size, start, after=False)
        b = size if stop == math.inf else _first_line_at(f, size, stop, after=True)
        f.seek(a)
        chunk = f.read(max(0, b - a))
    line0 = _count_lines(path, a) if a else 0
    fd, tmp = tempfile.mkstemp(suffix=".log", prefix="nearcubic-window-")
    try:
        with os.fdopen(fd, "wb") as out:
            out.write(chunk)
        part = read_log(tmp)
    finally:
        os.unlink(tmp)
    origin = str(path)
    problems = tuple(_shifted(p, origin, tmp, line0) for p in part.problems)
    batch = dataclasses.replace(part, origin=origin, locations=part.locations + line0)
    # candump lines are in time order; a line out of order is kept only if inside the window
    ts = batch.timestamps
    keep = (ts >= start) & (ts <= stop)
    return LogWindow(
        batch.select(keep, problems=problems, warnings=batch.warnings),
        start,
        stop,
        "seek",
        n_before=int(np.count_nonzero(ts < start)),
        n_after=int(np.count_nonzero(ts > stop)),
    )


# --- streaming -----------------------------------------------------------------------------
def _read_streaming(path: Path, start: float, stop: float) -> LogWindow:
    problems: list[ReadProblem] = []
    msgs, locs = [], []
    n_before = n_after = 0
    it = iter_log(path, problems)
    try:
        for msg, loc in it:
            ts = msg.timestamp
            if ts < start:
                n_before += 1
            elif ts > stop:
                n_after += 1
                if ts > stop + STREAM_STOP_SLACK:
                    break
            else:
                msgs.append(msg)
                locs.append(loc)
    finally:
        it.close()
    fmt = log_format(path)
    batch = FrameBatch.from_messages(
        msgs,
        origin=str(path),
        locations=locs,
        location_kind="line" if fmt.text else "frame",
        problems=problems,
    )
    return LogWindow(batch, start, stop, "stream", n_before=n_before, n_after=n_after)


def read_log_window(path: str | os.PathLike, start: float, stop: float) -> LogWindow:
    """Read the frames with ``start ≤ timestamp ≤ stop`` of a log, seeking where possible.

    Parameters
    ----------
    path : str or PathLike
        A log of any suffix in :data:`ingest.LOG_READERS`.
    start, stop : float
        Window (s, log time); ``-inf`` / ``inf`` for open ends.

    Returns
    -------
    LogWindow
        The frames (locations as in the whole file), every read problem met, the frames read
        outside the window counted, and the method (see the module docstring).

    Raises
    ------
    ValueError
        `start` after `stop` (or NaN).
    LogFormatError, LogReadError
        As :func:`ingest.read_log`.
    """
    p = Path(path)
    if not (start <= stop):
        raise ValueError(f"Expected `start` ≤ `stop`, got start = {start}, stop = {stop}")
    if start == -math.inf and stop == math.inf:
        return LogWindow(read_log(p), start, stop, "whole")
    if p.suffix.lower() == ".log" and p.is_file():
        return _read_candump_window(p, start, stop)
    return _read_streaming(p, start, stop)


def _existing_log(path: str | os.PathLike) -> tuple[Path, str]:
    """The path and its lower-case suffix, after checking the format is known and it exists."""
    p = Path(path)
    log_format(p)  # LogFormatError naming the known suffixes
    if not p.is_file():
        raise LogReadError(f"cannot open log file {str(p)!r}: no such file")
    return p, p.suffix.lower()


def log_time_range(path: str | os.PathLike) -> tuple[float, float, str]:
    """Approximate first and last frame timestamps of a log (s) and how they were found.

    Returns
    -------
    first, last : float
    method : str
        ``"head/tail lines"`` (``.log``), ``"MDF4 master channels"`` (``.mf4``) or
        ``"full pass"`` (a streaming read).

    Raises
    ------
    LogFormatError, LogReadError
        Unknown suffix, missing or unreadable file.
    """
    p, suffix = _existing_log(path)
    if suffix == ".log":
        size = p.stat().st_size
        with p.open("rb") as f:
            _, t0 = _record_at(f, 0, size)
            t1 = -math.inf
            back = 4096
            while back < 2 * size + 4096:  # last record: scan the tail, growing it if needed
                off = max(0, size - back)
                pos, ts = _record_at(f, off, size)
                while pos < size:
                    t1 = max(t1, ts)
                    f.seek(pos)
                    pos += len(f.readline())
                    pos, ts = _record_at(f, pos, size)
                if t1 > -math.inf or off == 0:
                    break
                back *= 4
        return t0, t1, "head/tail lines"
    if suffix == ".mf4":
        try:
            return (*_mf4_range(p), "MDF4 master channels")
        except Exception as exc:  # asammdf raises many types on a broken file
            log.debug("MDF4 range of %s from master channels failed (%s); streaming", p, exc)
    t0, t1 = math.inf, -math.inf
    for msg, _ in iter_log(p, []):
        t0 = min(t0, msg.timestamp)
        t1 = max(t1, msg.timestamp)
    return t0, t1, "full pass"


def _mf4_range(p: Path) -> tuple[float, float]:
    t = _mf4_times(p)
    if not t.size:
        raise ValueError("no timestamps")
    return float(t.min()), float(t.max())


def _candump_timestamps(p: Path) -> np.ndarray:
    """Every record's timestamp, in file order (regex over blocks: no frame decoding)."""
    parts = []
    tail = b""
    with p.open("rb") as f:
        while True:
            block = f.read(_COUNT_BLOCK)
            if not block:
                break
            block = tail + block
            cut = block.rfind(b"\n") + 1  # the last partial line waits for the next block
            block, tail = block[:cut], block[cut:]
            found = _CANDUMP_TS_ALL.findall(block)
            if found:
                parts.append(np.array(found, dtype=float))
    if tail:
        found = _CANDUMP_TS_ALL.findall(tail)
        if found:
            parts.append(np.array(found, dtype=float))
    return np.concatenate(parts) if parts else np.empty(0)


def log_timestamps(path: str | os.PathLike) -> tuple[np.ndarray, str]:
    """Every frame timestamp of a log in file order (e.g. to plan windows), and how.

    ``.log``: a regex pass over the text (no decoding); ``.mf4``: the master channels
    (python-can's reader merges them in time order, so they are returned sorted); others:
    a streaming pass of the python-can reader.

    Returns
    -------
    times : ndarray of float64, shape (N,)
    method : str
        ``"timestamp scan"``, ``"MDF4 master channels"`` or ``"full pass"``.

    Raises
    ------
    LogFormatError, LogReadError
        Unknown suffix, missing or unreadable file.
    """
    p, suffix = _existing_log(path)
    if suffix == ".log":
        return _candump_timestamps(p), "timestamp scan"
    if suffix == ".mf4":
        try:
            return np.sort(_mf4_times(p)), "MDF4 master channels"
        except Exception as exc:  # asammdf raises many types on a broken file
            log.debug("MDF4 times of %s from master channels failed (%s); streaming", p, exc)
    t = np.fromiter((msg.timestamp for msg, _ in iter_log(p, [])), dtype=float)
    return t, "full pass"


def _mf4_times(p: Path) -> np.ndarray:
    from asammdf import MDF

    mdf = MDF(str(p))
    try:
        base = mdf.header.start_time.timestamp()
        parts = [
            np.asarray(mdf.get_master(i), dtype=float) + base
            for i, g in enumerate(mdf.groups)
            if g.channel_group.cycles_nr
        ]
    finally:
        mdf.close()
    return np.concatenate(parts) if parts else np.empty(0)
