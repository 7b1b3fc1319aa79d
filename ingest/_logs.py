"""Reading CAN log files through python-can, tolerant of corrupt records.

Formats are looked up in :data:`LOG_READERS` (suffix → :class:`LogFormat`), never by
if/elif. Every reader is python-can's own; what this module adds is accounting:

* Text formats (.asc, .log, .csv, .trc) are fed to the python-can reader line by line through
  a counting iterator, so each frame gets its line number. python-can's readers stop at the
  first exception (bad hex, missing fields); here the bad line is recorded as a
  :class:`ReadProblem` (``file:line``) and a fresh reader resumes on the next line, after
  re-reading the file's header lines so its state (number base, columns) is the same.
  Lines that look like records but that python-can skips silently (the TRC reader logs and
  drops unparseable lines; the ASC reader ignores lines its regex does not match) are counted
  too. For candump .log files a strict pattern check first catches what python-can would
  misread silently (odd hex digit counts, a malformed timestamp).
* Binary formats (.blf, .mf4) cannot resynchronise after a broken block: an exception stops
  reading and is recorded with the frame index reached; a BLF file shorter than its header
  says is reported as truncated (python-can drops the partial tail silently).

A missing or unopenable file, or an unknown suffix, raises one exception
(:class:`LogReadError`, :class:`LogFormatError`).
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from ._frames import FrameBatch, ReadProblem
from .exceptions import LogFormatError, LogReadError

__all__ = ["LOG_READERS", "LogFormat", "iter_log", "read_log", "register_log_format"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LogFormat:
    """How to read one log format.

    Attributes
    ----------
    name : str
    reader : type
        python-can ``MessageReader`` class.
    text : bool
        Line-based (resumable after a bad line) or binary.
    is_record : callable(str) -> bool, optional
        Text formats: whether a line should yield a frame; such lines that yield nothing are
        counted as corrupt records.
    validate : callable(str) -> str or None, optional
        Text formats: return a problem description for a record line python-can would misread
        silently, else None. Invalid lines are not given to python-can.
    resume_prefix : callable(list of str) -> list of str, optional
        Text formats: from the header lines (lines before the first record), the lines a new
        reader must see first to resume in the same state.
    """

    name: str
    reader: type
    text: bool
    is_record: Callable[[str], bool] | None = None
    validate: Callable[[str], str | None] | None = None
    resume_prefix: Callable[[list[str]], list[str]] | None = None


# --- candump -L (.log) -------------------------------------------------------------------
_CANDUMP = re.compile(
    r"^\(\d+(?:\.\d+)?\)\s+\S+\s+(?:[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"(?:R\d*|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2})*|(?:[0-9A-Fa-f]{2})*)(?:\s+[RrTt])?$"
)


def _candump_validate(line: str) -> str | None:
    if _CANDUMP.match(line.strip()):
        return None
    return "not a candump -L record '(<seconds>) <channel> <3 or 8 hex id>#<hex byte pairs>'"


# --- Vector ASC ----------------------------------------------------------------------------
_ASC_RECORD = re.compile(r"^\s*\d\S*\s+(?:\d+|CANFD)\s+(?P<third>\S+)")
_ASC_HEADER = re.compile(r"^\s*(date\s|base\s|//|(no\s+)?internal\s+events\s+logged)", re.I)
_ASC_TRIGGER = re.compile(r"^\s*begin\s+triggerblock", re.I)


def _asc_is_record(line: str) -> bool:
    m = _ASC_RECORD.match(line)
    # "1.0 1 Statistic: ..." / "Status:" lines are bus statistics, not frames
    return bool(m) and not m.group("third").endswith(":")


def _asc_prefix(header: list[str]) -> list[str]:
    keep = [h for h in header if _ASC_HEADER.match(h) and "internal" not in h.lower()]
    # python-can's header scan consumes the first line that is not a header line; an
    # "internal events logged" line ends the scan without eating a record.
    keep.append("internal events logged\n")
    keep.extend(h for h in header if _ASC_TRIGGER.match(h))
    return keep


# --- CSV (python-can's own) ----------------------------------------------------------------
def _csv_prefix(header: list[str]) -> list[str]:
    return header[:1]


# --- PEAK TRC ------------------------------------------------------------------------------
def _trc_is_record(line: str) -> bool:
    s = line.strip()
    return bool(s) and not s.startswith(";")


def _trc_prefix(header: list[str]) -> list[str]:
    return [h for h in header if h.strip().startswith(";")]


def _nonempty(line: str) -> bool:
    return bool(line.strip())


#: Registered log formats by lower-case suffix (``".asc"``). Add with :func:`register_log_format`.
LOG_READERS: dict[str, LogFormat] = {
    ".asc": LogFormat("Vector ASC", can.ASCReader, True, _asc_is_record, None, _asc_prefix),
    ".log": LogFormat(
        "candump -L", can.CanutilsLogReader, True, _nonempty, _candump_validate, list
    ),
    ".csv": LogFormat("python-can CSV", can.CSVReader, True, _nonempty, None, _csv_prefix),
    ".trc": LogFormat("PEAK TRC", can.TRCReader, True, _trc_is_record, None, _trc_prefix),
    ".blf": LogFormat("Vector BLF", can.BLFReader, False),
    ".mf4": LogFormat("ASAM MDF4", can.MF4Reader, False),
}


def register_log_format(suffix: str, fmt: LogFormat) -> None:
    """Register (or replace) the reader for `suffix` (e.g. ``".asc"``)."""
    if not suffix.startswith("."):
        raise ValueError(f"Expected `suffix` to start with '.', got {suffix!r}")
    LOG_READERS[suffix.lower()] = fmt


class _Lines:
    """Line iterator handed to a python-can reader as its "file": counts and classifies."""

    def __init__(self, f, fmt: LogFormat, origin: str, problems: list[ReadProblem]) -> None:
        self._f = f
        self._fmt = fmt
        self._origin = origin
        self._problems = problems
        self._prefix: list[str] = []
        self.lineno = 0
        self.pending: list[int] = []  # record lines pulled since the last yielded frame
        self.header: list[str] = []  # lines before the first record
        self.seen_record = False
        self.closed = False

    def feed_prefix(self, lines: list[str]) -> None:
        self._prefix = list(lines)

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        if self._prefix:
            return self._prefix.pop(0)
        while True:
            line = next(self._f)
            self.lineno += 1
            if self._fmt.is_record(line) and not (
                self.lineno == 1 and self._fmt.reader is can.CSVReader
            ):
                self.seen_record = True
                if self._fmt.validate is not None:
                    bad = self._fmt.validate(line)
                    if bad is not None:
                        self.problem(self.lineno, f"{bad}: {line.strip()!r}")
                        continue
                self.pending.append(self.lineno)
            elif not self.seen_record:
                self.header.append(line)
            return line

    def problem(self, lineno: int, detail: str) -> None:
        self._problems.append(ReadProblem(self._origin, f"{self._origin}:{lineno}", detail))

    def flush_skipped(self, keep: int | None = None) -> None:
        for n in self.pending:
            if n != keep:
                self.problem(n, f"record skipped by python-can's {self._fmt.reader.__name__}")
        self.pending.clear()

    def close(self) -> None:  # python-can readers close their file when done
        self.closed = True


def _iter_text(
    path: Path, fmt: LogFormat, problems: list[ReadProblem]
) -> Iterator[tuple[can.Message, int]]:
    origin = str(path)
    try:
        f = path.open("r", encoding="utf-8", errors="replace", newline=None)
    except OSError as exc:
        raise LogReadError(f"cannot open log file {origin!r}: {exc.strerror or exc}") from exc
    with f:
        lines = _Lines(f, fmt, origin, problems)
        while True:
            reader = fmt.reader(lines)
            try:
                for msg in reader:
                    lines.flush_skipped(keep=lines.lineno)
                    yield msg, lines.lineno
                lines.flush_skipped()
                return
            except Exception as exc:  # python-can raises ValueError, IndexError, ... per line
                bad = lines.lineno
                if bad in lines.pending:
                    lines.pending.remove(bad)
                lines.flush_skipped()
                lines.problem(bad, f"cannot parse {fmt.name} record ({type(exc).__name__}: {exc})")
                lines.feed_prefix(fmt.resume_prefix(lines.header))


def _iter_binary(
    path: Path, fmt: LogFormat, problems: list[ReadProblem]
) -> Iterator[tuple[can.Message, int]]:
    origin = str(path)
    try:
        reader = fmt.reader(str(path))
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
        problems.append(
            ReadProblem(
                origin, f"{origin}@frame {k}", f"reading stopped: {type(exc).__name__}: {exc}"
            )
        )
    finally:
        reader.stop()
    declared = getattr(reader, "file_size", None)  # BLF header: total file size
    if fmt.reader is can.BLFReader and declared:
        actual = os.path.getsize(path)
        if actual < declared:
            problems.append(
                ReadProblem(
                    origin,
                    f"{origin}@byte {actual}",
                    f"truncated: file has {actual} bytes, its header says {declared};"
                    f" frames after frame {k} are lost",
                )
            )


def _format_for(path: Path) -> LogFormat:
    suffix = path.suffix.lower()
    try:
        return LOG_READERS[suffix]
    except KeyError:
        known = ", ".join(sorted(LOG_READERS))
        raise LogFormatError(
            f"no reader for log file {str(path)!r}: suffix {suffix!r} is not one of {known}"
        ) from None


def iter_log(
    path: str | os.PathLike, problems: list[ReadProblem] | None = None
) -> Iterator[tuple[can.Message, int]]:
    """Yield ``(message, location)`` for every frame of a log file.

    `location` is the 1-based line number (text formats) or the frame index (binary).
    Corrupt records are appended to `problems` (a list you pass) instead of raising.

    Raises
    ------
    LogFormatError
        Unknown suffix.
    LogReadError
        Missing or unreadable file.
    """
    p = Path(path)
    fmt = _format_for(p)
    if not p.is_file():
        raise LogReadError(f"cannot open log file {str(p)!r}: no such file")
    sink = problems if problems is not None else []
    if fmt.text:
        yield from _iter_text(p, fmt, sink)
    else:
        yield from _iter_binary(p, fmt, sink)


def read_log(path: str | os.PathLike) -> FrameBatch:
    """Read a whole log file into a :class:`FrameBatch` (with its corrupt records).

    Parameters
    ----------
    path : str or PathLike
        ``.asc``, ``.blf``, ``.log``, ``.csv``, ``.trc``, ``.mf4`` (see :data:`LOG_READERS`).

    Returns
    -------
    FrameBatch
        Locations are line numbers for text formats, frame indices for binary ones.
    """
    p = Path(path)
    problems: list[ReadProblem] = []
    pairs = list(iter_log(p, problems))
    fmt = LOG_READERS[p.suffix.lower()]
    return FrameBatch.from_messages(
        (m for m, _ in pairs),
        origin=str(p),
        locations=[loc for _, loc in pairs],
        location_kind="line" if fmt.text else "frame",
        problems=problems,
    )
