"""Reading CAN log files into arrays, every record accounted for, and writing them.

Formats are looked up in :data:`LOG_READERS` (suffix → :class:`LogFormat`), never by
if/elif; a compression suffix from :data:`LOG_COMPRESSIONS` (``.gz``) may follow the format's
(``drive.asc.gz``), as python-can's ``LogReader`` allows. A :class:`LogFormat` holds a
format's reader and its writer together, as python-can's ``can/io/<format>.py`` does;
:data:`LOG_WRITERS` is the same registry for writing (the readable formats plus python-can's
write-only ``.db`` and ``.txt``), used by :func:`write_log`.

* Text formats (.asc, .log, .csv, .trc) are parsed block-wise by compiled kernels with the
  exact semantics of python-can's readers (:mod:`ingest._log_text`, :mod:`ingest._log_formats`):
  each line is a frame, a blank/header/comment line, or a :class:`ReadProblem` with its
  ``file:line`` and reason — ``corrupt record``, ``non-data record`` (real tool output that is
  not a CAN frame), ``record too long`` (longer than ``MAX_RECORD_BYTES``).
* Binary formats (.blf, .mf4) are read by python-can's readers. They cannot resynchronise
  after a broken block: an exception stops reading and is recorded with the frame index
  reached; a BLF file shorter than its header says is reported as truncated.
* Writing (:func:`write_log`) goes through python-can's writers (:class:`can.Logger`), into a
  temporary file beside the target that is fsynced and renamed over it only when complete. A
  frame the format cannot store (CAN FD where :attr:`LogFormat.writes_fd` is false, remote or
  error frames where :attr:`LogFormat.writes_remote_error` is) raises instead of being lost.
* Frame times, all formats: a NaN/±inf timestamp is a ``non-finite timestamp`` problem; a
  timestamp farther than :data:`MAX_TIMESTAMP_JUMP` from the median of the
  :data:`TIMESTAMP_WINDOW` frames either side (in file order) is an ``implausible timestamp``
  problem. A single wild time (1e300 mid-log, a first frame at 0 before Unix times) is
  rejected alone instead of making every later frame "backwards"; a genuine step of the
  clock (many frames at the new time) is not, since the median follows it.

python-can's reader warnings are collected into ``FrameBatch.warnings`` (then into the
report) instead of reaching stderr. A missing or unopenable file, or an unknown suffix,
raises one exception (:class:`LogReadError`, :class:`LogFormatError`).
"""

from __future__ import annotations

import gzip
import logging
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from . import _log_kernels as K
from ._frames import CLASSIC_WIDTH, FD_WIDTH, FrameBatch, ReadProblem
from ._log_formats import AscParser, CandumpParser, CsvParser, TextParser, TrcParser
from ._log_text import LineCounts, capture_python_can_warnings, parse_text, summarise_warnings
from ._report import Reason
from .exceptions import LogFormatError, LogReadError

__all__ = [
    "LOG_COMPRESSIONS",
    "LOG_READERS",
    "LOG_WRITERS",
    "MAX_TIMESTAMP_JUMP",
    "TIMESTAMP_WINDOW",
    "LogFormat",
    "LogTable",
    "iter_log",
    "log_format",
    "read_log",
    "read_log_table",
    "register_log_format",
    "write_log",
]

log = logging.getLogger(__name__)

#: A frame time farther than this (s) from the median time of its neighbours is implausible.
#: Five minutes: far beyond any logger's reordering of buffered frames, far below the clock
#: errors seen in the wild (1e300, 1e30, 0 among Unix times) that would otherwise reject the
#: rest of the log as "timestamp backwards".
MAX_TIMESTAMP_JUMP = 300.0

#: Neighbours each side (file order) whose median time a frame's time is compared with. A
#: run of up to this many wild times is rejected; a longer run is a step of the clock.
TIMESTAMP_WINDOW = 8


@dataclass(frozen=True)
class LogFormat:
    """How to read one log format.

    Attributes
    ----------
    name : str
    reader : type or None
        python-can ``MessageReader`` class: the reader itself (binary formats) or the
        reference whose semantics the fast parser has (text formats). None for a format
        that is only written (it is then in :data:`LOG_WRITERS` only).
    text : bool
        Line-based or binary.
    parser : callable() -> TextParser, optional
        Text formats: a fresh line parser per file (see :mod:`ingest._log_formats`).
    writer : type, optional
        python-can ``MessageWriter`` class that :class:`can.Logger` picks for the suffix;
        None: the format is not written.
    writes_fd : bool
        Whether the writer stores CAN FD frames. False for CSV and SQLite (no FD column: the
        frame would come back classic with >8 data bytes) and TRC (the writer drops FD frames
        with a warning); :func:`write_log` refuses such a frame instead of losing it.
    writes_remote_error : bool
        Whether the writer stores remote and error frames (the TRC writer drops them).
    """

    name: str
    reader: type | None
    text: bool
    parser: Callable[[], TextParser] | None = None
    writer: type | None = None
    writes_fd: bool = True
    writes_remote_error: bool = True


#: Registered log formats by lower-case suffix (``".asc"``). Add with :func:`register_log_format`.
LOG_READERS: dict[str, LogFormat] = {
    ".asc": LogFormat("Vector ASC", can.ASCReader, True, AscParser, can.ASCWriter),
    ".log": LogFormat(
        "candump -L", can.CanutilsLogReader, True, CandumpParser, can.CanutilsLogWriter
    ),
    ".csv": LogFormat(
        "python-can CSV", can.CSVReader, True, CsvParser, can.CSVWriter, writes_fd=False
    ),
    ".trc": LogFormat(
        "PEAK TRC",
        can.TRCReader,
        True,
        TrcParser,
        can.TRCWriter,
        writes_fd=False,
        writes_remote_error=False,
    ),
    ".blf": LogFormat("Vector BLF", can.BLFReader, False, writer=can.BLFWriter),
    ".mf4": LogFormat("ASAM MDF4", can.MF4Reader, False, writer=can.MF4Writer),
}

#: Log formats :func:`write_log` writes, by lower-case suffix: the same :class:`LogFormat`
#: entries as :data:`LOG_READERS` (reader and writer of a format together) plus python-can's
#: write-only formats. Add with :func:`register_log_format`.
LOG_WRITERS: dict[str, LogFormat] = {
    **LOG_READERS,
    ".db": LogFormat("SQLite", None, False, writer=can.SqliteWriter, writes_fd=False),
    ".txt": LogFormat("python-can printer", None, True, writer=can.Printer),
}

#: Compression suffixes a log's name may end with (after the format's suffix): opener(path)
#: returning a binary file object.
LOG_COMPRESSIONS: dict[str, Callable[[str], object]] = {".gz": lambda p: gzip.open(p, "rb")}


def register_log_format(suffix: str, fmt: LogFormat) -> None:
    """Register (or replace) the format of `suffix` (e.g. ``".asc"``): in :data:`LOG_READERS`
    if it has a reader, in :data:`LOG_WRITERS` if it has a writer."""
    if not suffix.startswith("."):
        raise ValueError(f"Expected `suffix` to start with '.', got {suffix!r}")
    for registry, side in ((LOG_READERS, fmt.reader), (LOG_WRITERS, fmt.writer)):
        if side is not None:
            registry[suffix.lower()] = fmt
        else:
            registry.pop(suffix.lower(), None)


def _resolve(path: Path) -> tuple[LogFormat, Callable[[str], object] | None]:
    suffixes = [s.lower() for s in path.suffixes]
    opener = None
    suffix = path.suffix.lower()
    if suffix in LOG_COMPRESSIONS and len(suffixes) >= 2:
        opener = LOG_COMPRESSIONS[suffix]
        suffix = suffixes[-2]
    try:
        return LOG_READERS[suffix], opener
    except KeyError:
        known = ", ".join(sorted(LOG_READERS))
        then = f" (optionally followed by {', '.join(sorted(LOG_COMPRESSIONS))})" if opener else ""
        raise LogFormatError(
            f"no reader for log file {str(path)!r}: suffix {suffix!r} is not one of {known}{then}"
        ) from None


def log_format(path: str | os.PathLike) -> LogFormat:
    """The :class:`LogFormat` reading `path` (a ``.gz`` after the format's suffix allowed).

    Raises
    ------
    LogFormatError
        Unknown suffix.
    """
    return _resolve(Path(path))[0]


@dataclass
class LogTable:
    """Frames of a log as arrays, with every flag python-can's messages carry.

    Attributes
    ----------
    timestamps : ndarray of float64, shape (N,)
    arbitration_id, dlc, length : ndarray of int64, shape (N,)
    flags : ndarray of int64, shape (N,)
        Bits ``ingest._log_kernels.F_EXT`` (extended id), ``F_REMOTE``, ``F_ERROR``, ``F_FD``,
        ``F_BRS``, ``F_ESI``, ``F_RX``.
    data : ndarray of uint8, shape (N, W)
        W = 8 (classic CAN only) or 64.
    locations : ndarray of int64, shape (N,)
        Line numbers (text) or frame indices (binary).
    problems : list of ReadProblem
    warnings : tuple of (str, int)
    counts : LineCounts or None
        Text formats: how every line was classified.
    """

    timestamps: np.ndarray
    arbitration_id: np.ndarray
    flags: np.ndarray
    dlc: np.ndarray
    length: np.ndarray
    data: np.ndarray
    locations: np.ndarray
    origin: str
    location_kind: str
    problems: list = field(default_factory=list)
    warnings: tuple = ()
    counts: LineCounts | None = None

    def __len__(self) -> int:
        return self.timestamps.size

    def to_batch(self) -> FrameBatch:
        n = len(self)
        width = FD_WIDTH if n and int(self.length.max()) > CLASSIC_WIDTH else CLASSIC_WIDTH
        data = self.data[:, :width]
        if data.shape[1] < width:
            data = np.zeros((n, width), np.uint8)
            data[:, : self.data.shape[1]] = self.data
        f = self.flags
        return FrameBatch(
            timestamps=self.timestamps,
            arbitration_id=self.arbitration_id,
            is_extended=(f & K.F_EXT) != 0,
            length=self.length,
            data=np.ascontiguousarray(data),
            is_remote=(f & K.F_REMOTE) != 0,
            is_error=(f & K.F_ERROR) != 0,
            locations=self.locations,
            origin=self.origin,
            location_kind=self.location_kind,
            problems=tuple(self.problems),
            warnings=self.warnings,
        )

    def to_messages(self) -> list[can.Message]:
        """The frames as python-can messages (channel not kept)."""
        return [_message(self, i) for i in range(len(self))]


def _message(t, i: int) -> can.Message:
    f = int(t.flags[i])
    n = int(t.length[i])
    remote = bool(f & K.F_REMOTE)
    return can.Message(
        timestamp=float(t.timestamps[i]),
        arbitration_id=int(t.arbitration_id[i]),
        is_extended_id=bool(f & K.F_EXT),
        is_remote_frame=remote,
        is_error_frame=bool(f & K.F_ERROR),
        is_fd=bool(f & K.F_FD),
        bitrate_switch=bool(f & K.F_BRS),
        error_state_indicator=bool(f & K.F_ESI),
        is_rx=bool(f & K.F_RX),
        dlc=int(t.dlc[i]),
        data=None if remote and n == 0 else t.data[i, :n].tobytes(),
        check=False,
    )


# --- timestamp checks ------------------------------------------------------------------------
def _position(kind: str, loc: int) -> dict[str, int]:
    """The :class:`ReadProblem` position keyword of location `loc` of a `kind` log."""
    return {"line": loc} if kind == "line" else {"frame": loc}


def implausible_times(
    t: np.ndarray,
    lo: int = 0,
    hi: int | None = None,
    half: int = TIMESTAMP_WINDOW,
    limit: float = MAX_TIMESTAMP_JUMP,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions in ``[lo, hi)`` whose time is farther than `limit` from its window median.

    The window of position i is ``t[i - half : i + half + 1]`` clipped to `t`; a position is
    only rejected when a strict majority of its window lies within `limit` of the median. Only
    positions within `half` of a step larger than ``limit / (2 half)`` can fail (the window's
    range exceeds `limit` only then), so a regular log costs one ``diff``.

    Returns
    -------
    bad : ndarray of int64
    median : ndarray of float64
        The window medians of `bad`.
    """
    hi = t.size if hi is None else hi
    if t.size < 2 or hi <= lo:
        return np.zeros(0, np.int64), np.zeros(0)
    with np.errstate(invalid="ignore", over="ignore"):
        step = np.abs(np.diff(t))
    big = np.flatnonzero(step > limit / (2 * half))
    if big.size == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    cand = np.unique((big[:, None] + np.arange(-half + 1, half + 1)).ravel())
    cand = cand[(cand >= lo) & (cand < hi)]
    if cand.size == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    pad = np.concatenate([np.full(half, np.nan), t, np.full(half, np.nan)])
    win = pad[cand[:, None] + np.arange(2 * half + 1)]
    med = np.nanmedian(win, axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        # a strict majority of the window agrees with its median: otherwise (two frames
        # 10 min apart, two equal clusters) there is no telling which time is wrong
        agree = np.sum(np.abs(win - med[:, None]) <= limit, axis=1)
        bad = (np.abs(t[cand] - med) > limit) & (2 * agree > np.sum(~np.isnan(win), axis=1))
    return cand[bad], med[bad]


def _concat_parts(parts: list[dict]) -> dict:
    """One part from consecutive parts (payload columns: 8, or 64 if any frame is CAN FD)."""
    if not parts:
        out = {k: np.zeros(0, np.int64) for k in _FIELDS}
        out["ts"] = np.zeros(0)
        out["data"] = np.zeros((0, CLASSIC_WIDTH), np.uint8)
        return out
    if len(parts) == 1 and parts[0]["data"].shape[1] in (CLASSIC_WIDTH, FD_WIDTH):
        return parts[0]
    width = max(q["data"].shape[1] for q in parts)
    width = CLASSIC_WIDTH if width <= CLASSIC_WIDTH else FD_WIDTH
    out = {k: np.concatenate([q[k] for q in parts]) for k in _FIELDS if k != "data"}
    data = np.zeros((out["ts"].size, width), np.uint8)
    i = 0
    for q in parts:
        d = q["data"]
        data[i : i + d.shape[0], : d.shape[1]] = d
        i += d.shape[0]
    out["data"] = data
    return out


def _take(part: dict, idx) -> dict:
    return {k: v[idx] for k, v in part.items()}


def _drop_non_finite(part: dict, origin: str, kind: str, sink: list[ReadProblem]) -> dict:
    ts = part["ts"]
    bad = ~np.isfinite(ts)
    if not bad.any():
        return part
    for i in np.flatnonzero(bad).tolist():
        at = _position(kind, int(part["loc"][i]))
        sink.append(ReadProblem(origin, f"t={float(ts[i])!r}", Reason.NON_FINITE_TIMESTAMP, **at))
    return _take(part, ~bad)


def _implausible_problems(part: dict, pos, med, origin: str, kind: str) -> list[ReadProblem]:
    out = []
    for j, m in zip(pos.tolist(), med.tolist(), strict=True):
        t = float(part["ts"][j])
        out.append(
            ReadProblem(
                origin,
                f"t={t!r} s is {abs(t - m):.3g} s from the median {m!r} s of its"
                f" {TIMESTAMP_WINDOW} neighbours each side"
                f" (MAX_TIMESTAMP_JUMP = {MAX_TIMESTAMP_JUMP:g} s)",
                Reason.IMPLAUSIBLE_TIMESTAMP,
                **_position(kind, int(part["loc"][j])),
            )
        )
    return out


def _drop_implausible(part: dict, origin: str, kind: str, sink: list[ReadProblem]) -> dict:
    """Whole-log timestamp check (the streaming :class:`_TimeCheck` decides the same)."""
    pos, med = implausible_times(part["ts"])
    if pos.size == 0:
        return part
    sink.extend(_implausible_problems(part, pos, med, origin, kind))
    keep = np.ones(part["ts"].size, dtype=bool)
    keep[pos] = False
    return _take(part, keep)


class _TimeCheck:
    """Streaming :func:`implausible_times` over consecutive parts of one log.

    The last :data:`TIMESTAMP_WINDOW` frames of a part wait for the next part (their right
    windows); the times of the last decided frames are kept for the left windows.
    """

    def __init__(self, origin: str, kind: str) -> None:
        self.origin = origin
        self.kind = kind
        self.context = np.zeros(0)
        self.pending: dict | None = None

    def push(self, part: dict | None, final: bool = False) -> tuple[dict, list[ReadProblem]]:
        parts = [q for q in (self.pending, part) if q is not None]
        part = _concat_parts(parts)
        n = part["ts"].size
        stop = n if final else max(0, n - TIMESTAMP_WINDOW)
        c = self.context.size
        t_all = np.concatenate([self.context, part["ts"]])
        pos, med = implausible_times(t_all, c, c + stop)
        problems = _implausible_problems(part, pos - c, med, self.origin, self.kind)
        keep = np.ones(stop, dtype=bool)
        keep[pos - c] = False
        decided = _take(part, slice(0, stop))
        self.pending = _take(part, slice(stop, n))
        self.context = t_all[: c + stop][-TIMESTAMP_WINDOW:]
        return (decided if keep.all() else _take(decided, keep)), problems


# --- text formats ----------------------------------------------------------------------------
_FIELDS = ("ts", "ident", "flags", "dlc", "length", "data", "loc")


def _open_binary(path: Path, opener):
    try:
        return opener(str(path)) if opener is not None else path.open("rb")
    except OSError as exc:
        raise LogReadError(f"cannot open log file {str(path)!r}: {exc.strerror or exc}") from exc


def _text_parts(
    path: Path, fmt: LogFormat, opener, counts: LineCounts, sink: list[ReadProblem]
) -> Iterator[dict]:
    origin = str(path)
    f = _open_binary(path, opener)
    with f:
        parser = fmt.parser()
        try:
            for blk in parse_text(f, parser, counts):
                for line, reason, detail in blk.problems:
                    sink.append(ReadProblem(origin, detail, reason, line=int(line)))
                part = dict(
                    zip(
                        _FIELDS,
                        (blk.ts, blk.ident, blk.flags, blk.dlc, blk.length, blk.data, blk.lines),
                        strict=True,
                    )
                )
                part = _drop_non_finite(part, origin, "line", sink)
                if part["ts"].size:
                    yield part
        except (OSError, EOFError, gzip.BadGzipFile) as exc:  # unreadable mid-file (bad .gz)
            sink.append(
                ReadProblem(
                    origin,
                    f"reading stopped: {type(exc).__name__}: {exc}",
                    line=counts.lines + 1,
                )
            )


# --- binary formats --------------------------------------------------------------------------
def _binary_messages(
    path: Path, fmt: LogFormat, opener, sink: list[ReadProblem]
) -> Iterator[tuple[can.Message, int]]:
    origin = str(path)
    try:
        src = opener(str(path)) if opener is not None else str(path)
        reader = fmt.reader(src)
    except OSError as exc:
        raise LogReadError(f"cannot open log file {origin!r}: {exc.strerror or exc}") from exc
    except Exception as exc:
        raise LogReadError(
            f"cannot read {fmt.name} file {origin!r}: {type(exc).__name__}: {exc}"
        ) from exc
    k = 0
    try:
        for msg in reader:
            yield msg, k
            k += 1
    except Exception as exc:  # broken block: binary formats cannot resynchronise
        sink.append(ReadProblem(origin, f"reading stopped: {type(exc).__name__}: {exc}", frame=k))
    finally:
        reader.stop()
    declared = getattr(reader, "file_size", None)  # BLF header: total file size
    if fmt.reader is can.BLFReader and declared and opener is None:
        actual = os.path.getsize(path)
        if actual < declared:
            sink.append(
                ReadProblem(
                    origin,
                    f"truncated: file has {actual} bytes, its header says {declared};"
                    f" frames after frame {k} are lost",
                    byte=actual,
                )
            )


def _messages_part(pairs: list[tuple[can.Message, int]]) -> dict:
    n = len(pairs)
    part = {
        "ts": np.fromiter((m.timestamp for m, _ in pairs), np.float64, n),
        "ident": np.fromiter((m.arbitration_id for m, _ in pairs), np.int64, n),
        "flags": np.fromiter(
            (
                (K.F_EXT if m.is_extended_id else 0)
                | (K.F_REMOTE if m.is_remote_frame else 0)
                | (K.F_ERROR if m.is_error_frame else 0)
                | (K.F_FD if m.is_fd else 0)
                | (K.F_BRS if m.bitrate_switch else 0)
                | (K.F_ESI if m.error_state_indicator else 0)
                | (K.F_RX if m.is_rx else 0)
                for m, _ in pairs
            ),
            np.int64,
            n,
        ),
        "dlc": np.fromiter((m.dlc for m, _ in pairs), np.int64, n),
        "loc": np.fromiter((k for _, k in pairs), np.int64, n),
    }
    payloads = [bytes(m.data or b"")[: K.MAX_PAYLOAD] for m, _ in pairs]
    part["length"] = np.fromiter((len(p) for p in payloads), np.int64, n)
    buf = b"".join(p.ljust(K.MAX_PAYLOAD, b"\0") for p in payloads)
    part["data"] = np.frombuffer(buf, np.uint8).reshape(n, K.MAX_PAYLOAD).copy()
    return part


def _binary_parts(path: Path, fmt: LogFormat, opener, sink: list[ReadProblem]) -> Iterator[dict]:
    chunk: list = []
    for pair in _binary_messages(path, fmt, opener, sink):
        chunk.append(pair)
        if len(chunk) >= 65536:
            yield _drop_non_finite(_messages_part(chunk), str(path), "frame", sink)
            chunk = []
    if chunk:
        yield _drop_non_finite(_messages_part(chunk), str(path), "frame", sink)


# --- public API ------------------------------------------------------------------------------
def _parts(path: Path, sink: list[ReadProblem], counts: LineCounts) -> Iterator[dict]:
    fmt, opener = _resolve(path)
    if not path.is_file():
        raise LogReadError(f"cannot open log file {str(path)!r}: no such file")
    if fmt.text and fmt.parser is not None:
        return _text_parts(path, fmt, opener, counts, sink)
    return _binary_parts(path, fmt, opener, sink)


def read_log_table(path: str | os.PathLike) -> LogTable:
    """Read a whole log into a :class:`LogTable` (every flag, line counts for text logs).

    Raises
    ------
    LogFormatError, LogReadError
        As :func:`read_log`.
    """
    p = Path(path)
    fmt, _ = _resolve(p)
    problems: list[ReadProblem] = []
    counts = LineCounts()
    with capture_python_can_warnings() as records:
        parts = list(_parts(p, problems, counts))
    kind = "line" if fmt.text else "frame"
    cat = _drop_implausible(_concat_parts(parts), str(p), kind, problems)
    del parts
    problems.sort(key=lambda q: q.position)
    return LogTable(
        timestamps=cat["ts"].astype(np.float64, copy=False),
        arbitration_id=cat["ident"],
        flags=cat["flags"],
        dlc=cat["dlc"],
        length=cat["length"],
        data=cat["data"],
        locations=cat["loc"],
        origin=str(p),
        location_kind=kind,
        problems=problems,
        warnings=summarise_warnings(records),
        counts=counts if fmt.text else None,
    )


def read_log(path: str | os.PathLike) -> FrameBatch:
    """Read a whole log file into a :class:`FrameBatch` (with its read problems).

    Parameters
    ----------
    path : str or PathLike
        ``.asc``, ``.blf``, ``.log``, ``.csv``, ``.trc``, ``.mf4`` (see :data:`LOG_READERS`),
        optionally compressed (``.asc.gz``, see :data:`LOG_COMPRESSIONS`).

    Returns
    -------
    FrameBatch
        Locations are line numbers for text formats, frame indices for binary ones;
        ``problems`` holds every rejected record with its reason, ``warnings`` python-can's.

    Raises
    ------
    LogFormatError
        Unknown suffix.
    LogReadError
        Missing or unreadable file.
    """
    return read_log_table(path).to_batch()


def iter_log(
    path: str | os.PathLike, problems: list[ReadProblem] | None = None
) -> Iterator[tuple[can.Message, int]]:
    """Yield ``(message, location)`` for every frame of a log file, streaming block-wise.

    `location` is the 1-based line number (text formats) or the frame index (binary).
    Read problems are appended to `problems` (a list you pass) as they are met, with the
    same accounting as :func:`read_log`.

    Raises
    ------
    LogFormatError
        Unknown suffix.
    LogReadError
        Missing or unreadable file.
    """
    p = Path(path)
    fmt, _ = _resolve(p)
    sink = problems if problems is not None else []
    check = _TimeCheck(str(p), "line" if fmt.text else "frame")
    with capture_python_can_warnings():
        parts = _parts(p, sink, LineCounts())
    try:
        while True:
            with capture_python_can_warnings():
                raw = next(parts, None)
            part, probs = check.push(raw, final=raw is None)
            sink.extend(probs)
            view = _PartView(part)
            for i in range(part["ts"].size):
                yield _message(view, i), int(part["loc"][i])
            if raw is None:
                return
    finally:
        parts.close()  # the file is closed when the caller stops early too


class _PartView:
    def __init__(self, part: dict) -> None:
        self.timestamps = part["ts"]
        self.arbitration_id = part["ident"]
        self.flags = part["flags"]
        self.dlc = part["dlc"]
        self.length = part["length"]
        self.data = part["data"]


def _writer_format(path: Path) -> tuple[str, LogFormat]:
    """The suffix and :class:`LogFormat` writing `path` (a ``.gz`` after it allowed)."""
    suffixes = [x.lower() for x in path.suffixes]
    suffix = suffixes[-1] if suffixes else ""
    if suffix in LOG_COMPRESSIONS and len(suffixes) >= 2:
        suffix = suffixes[-2]
    try:
        return suffix, LOG_WRITERS[suffix]
    except KeyError:
        known = ", ".join(sorted(LOG_WRITERS))
        raise LogFormatError(
            f"no writer for log file {str(path)!r}: suffix {suffix!r} is not one of {known}"
        ) from None


def _storable(msgs: Iterable[can.Message], suffix: str, fmt: LogFormat, path: Path):
    """`msgs`, raising ``ValueError`` at the first frame the format cannot store."""
    for count, msg in enumerate(msgs):
        if not fmt.writes_fd and msg.is_fd:
            raise ValueError(
                f"Frame {count} (id 0x{msg.arbitration_id:X}) is CAN FD, which the "
                f"{suffix!r} format cannot store; use .blf, .asc, .log or .mf4 "
                f"(path {str(path)!r})"
            )
        if not fmt.writes_remote_error and (msg.is_remote_frame or msg.is_error_frame):
            kind = "a remote" if msg.is_remote_frame else "an error"
            raise ValueError(
                f"Frame {count} (id 0x{msg.arbitration_id:X}) is {kind} frame, which "
                f"the {suffix!r} format cannot store (path {str(path)!r})"
            )
        yield msg


def write_log(messages: FrameBatch | Iterable[can.Message], path: str | os.PathLike) -> int:
    """Write frames to a log file in the format of its suffix (:data:`LOG_WRITERS`), atomically.

    Parameters
    ----------
    messages : FrameBatch or iterable of can.Message
        Frames in the order to write, with their timestamps (a batch via
        :meth:`FrameBatch.to_messages`). An iterator is consumed lazily, one frame at a time.
    path : str or os.PathLike
        Output file; .asc .blf .log .csv .trc .mf4 .db .txt, optionally + .gz (not for .blf
        and .db). Resolution of the stored timestamps: 1 ns for .blf, float64 for .csv, .mf4
        and .db, 1 µs for .asc, .log and .trc (.asc stores times relative to the first frame;
        python-can reads them back relative by default). Parent folders are created.

    Returns
    -------
    int
        Number of frames written.

    Raises
    ------
    LogFormatError
        Unknown suffix.
    ValueError
        A frame the format cannot store (CAN FD in .csv, .trc, .db; remote or error frames in
        .trc), naming the frame. The file is written atomically (temporary file beside it,
        fsync, rename), so on any error the previous file at `path` is untouched and nothing
        partial is left.
    """
    out_path = Path(path)
    suffix, fmt = _writer_format(out_path)
    msgs = messages.to_messages() if isinstance(messages, FrameBatch) else messages
    # Atomic: python-can writes a temporary file beside the target (same suffixes, so the
    # same writer), which is fsynced and renamed over it only when complete. A failure or
    # Ctrl-C leaves the previous file as it was and no partial one.
    tail = "".join(out_path.suffixes[-2:]) if suffix != out_path.suffix.lower() else out_path.suffix
    out_path.parent.mkdir(parents=True, exist_ok=True)
    # No other dots in the name: python-can's .gz writer wants exactly two suffixes.
    stem = out_path.name[: len(out_path.name) - len(tail)].replace(".", "_")
    fd, tmp_name = tempfile.mkstemp(dir=out_path.parent, prefix=f".{stem}-", suffix=tail)
    os.close(fd)
    tmp = Path(tmp_name)
    count = 0
    try:
        with can.Logger(tmp) as writer:
            for msg in _storable(msgs, suffix, fmt, out_path):
                writer.on_message_received(msg)
                count += 1
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a log is an ordinary file
        os.replace(tmp, out_path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    log.debug("Wrote %d frames to %s", count, out_path)
    return count
