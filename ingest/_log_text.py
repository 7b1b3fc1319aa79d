"""Block-wise reading of text CAN logs into arrays, every line accounted for.

The file is read in blocks of :data:`BLOCK_BYTES` (bounded memory whatever the file: a line
longer than :data:`MAX_RECORD_BYTES` is skipped while it streams past and counted as
``record too long``). Each block's lines go through the format's compiled kernel
(:mod:`ingest._log_kernels`); the few lines the kernel does not accept (headers, events,
remote and error frames, anything odd) go one by one to the format's Python classifier
(:mod:`ingest._log_formats`), which hands anything that may be a frame to python-can's own
reader. Every line ends up as exactly one of: a frame, a blank line, a header or comment
line, or a :class:`ReadProblem` (corrupt, non-data record, record too long, non-finite
timestamp) with its ``file:line``.

python-can's readers log warnings (raw line text) on the ``can.io.*`` loggers; while a log is
read here they are captured (:func:`capture_python_can_warnings`) into the batch's
``warnings`` instead of reaching stderr.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from . import _log_kernels as K
from ._report import MAX_QUOTED_CHARS, Reason, quote

__all__ = [
    "BLOCK_BYTES",
    "MAX_RECORD_BYTES",
    "LineCounts",
    "ParsedBlock",
    "capture_python_can_warnings",
    "parse_text",
]

#: Bytes read per block: large enough that per-block Python work is negligible, small enough
#: that the per-line arrays (64 payload bytes per line) stay a few tens of MB.
BLOCK_BYTES = 1 << 21

#: Bytes at the start of a file a format's header is read from (python-can reads the header
#: lines before any record; headers are a few dozen lines).
HEADER_PEEK_BYTES = 1 << 16

#: Longest line read as a record (bytes). The longest real record (a CAN FD .asc line with
#: 64 bytes and bus statistics) is under 600 bytes; a longer line is counted and skipped.
MAX_RECORD_BYTES = 1 << 14

# --- python-can warnings ---------------------------------------------------------------------
_SINK: contextvars.ContextVar[list | None] = contextvars.ContextVar(
    "_can_warning_sink", default=None
)
_CAN_LOGGERS = ("can.io.asc", "can.io.trc", "can.io.canutils", "can.io.csv", "can.io.blf")
_CAN_LOGGERS += ("can.io.mf4", "can.io.generic", "can.io.player")


class _CaptureFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        sink = _SINK.get()
        if sink is None:
            return True
        if record.levelno >= logging.WARNING:
            sink.append(record)
        return False  # accounted for by our own line classification or reported


_FILTER = _CaptureFilter()
for _name in _CAN_LOGGERS:
    logging.getLogger(_name).addFilter(_FILTER)


@contextlib.contextmanager
def capture_python_can_warnings() -> Iterator[list[logging.LogRecord]]:
    """Collect python-can reader log records (WARNING and above) instead of emitting them.

    Per thread/context (a :class:`contextvars.ContextVar`), so concurrent reads do not mix.
    """
    sink: list[logging.LogRecord] = []
    token = _SINK.set(sink)
    try:
        yield sink
    finally:
        _SINK.reset(token)


def summarise_warnings(records: list[logging.LogRecord]) -> tuple[tuple[str, int], ...]:
    """(first message text, count) per warning template, text cut to a readable length."""
    first: dict[str, str] = {}
    counts: Counter = Counter()
    for r in records:
        key = f"{r.name}:{r.msg}"
        if key not in first:
            try:
                text = r.getMessage()
            except Exception:  # a malformed record must not stop reading
                text = str(r.msg)
            first[key] = f"{r.name}: {quote(text, MAX_QUOTED_CHARS)}"
        counts[key] += 1
    return tuple((first[k], counts[k]) for k in first)


# --- outcome of the Python line classifier ----------------------------------------------------
FRAME, BLANK, HEADER, PROBLEM = "frame", "blank", "header", "problem"


@dataclass
class LineCounts:
    """How the lines of a text log were classified (they add up to ``lines``)."""

    lines: int = 0
    frames: int = 0
    blank: int = 0
    header: int = 0
    problems: Counter = field(default_factory=Counter)  # by Reason
    #: lines the compiled kernel left to the Python classifier (headers, events, odd lines)
    slow: int = 0

    def check(self) -> None:
        total = self.frames + self.blank + self.header + sum(self.problems.values())
        if total != self.lines:
            raise AssertionError(f"LineCounts out of balance: {self} adds up to {total}")


@dataclass
class ParsedBlock:
    """Frames of one block (arrays, in line order) and its problems."""

    ts: np.ndarray
    ident: np.ndarray
    flags: np.ndarray
    dlc: np.ndarray
    length: np.ndarray
    data: np.ndarray  # (n, W) uint8, W = 8 or the widest payload of the block (≤ 64)
    lines: np.ndarray  # 1-based line numbers
    problems: list = field(default_factory=list)  # (line, reason, detail)


def _empty_arrays(n: int) -> dict[str, np.ndarray]:
    return {
        "status": np.zeros(n, dtype=np.int8),
        "ts": np.zeros(n, dtype=np.float64),
        "ident": np.zeros(n, dtype=np.int64),
        "flags": np.zeros(n, dtype=np.int64),
        "dlc": np.zeros(n, dtype=np.int64),
        "length": np.zeros(n, dtype=np.int64),
        # not zeroed: only bytes below each frame's length are kept (see _parse_block)
        "data": np.empty((n, K.MAX_PAYLOAD), dtype=np.uint8),
    }


def _message_flags(msg) -> int:
    f = 0
    f |= K.F_EXT if msg.is_extended_id else 0
    f |= K.F_REMOTE if msg.is_remote_frame else 0
    f |= K.F_ERROR if msg.is_error_frame else 0
    f |= K.F_FD if msg.is_fd else 0
    f |= K.F_BRS if msg.bitrate_switch else 0
    f |= K.F_ESI if msg.error_state_indicator else 0
    f |= K.F_RX if msg.is_rx else 0
    return f


class _Prefixed:
    """A binary reader returning `head` first, then the rest of `f`."""

    def __init__(self, head: bytes, f) -> None:
        self._head = memoryview(head)
        self._f = f

    def read(self, n: int) -> bytes:
        if self._head.nbytes:
            out = bytes(self._head[:n])
            self._head = self._head[n:]
            return out
        return self._f.read(n)


def _blocks(f, block_bytes: int, max_record: int):
    """Yield ``("block", bytes)`` and ``("long", nbytes, head)`` in file order.

    Blocks end at a newline (except the file's last line). A line longer than `max_record`
    never sits in memory whole: it is skipped as it streams past.
    """
    carry = b""
    skipping = False
    skipped = 0
    head = b""
    while True:
        chunk = f.read(block_bytes)
        if not chunk:
            break
        if skipping:
            pos = chunk.find(b"\n")
            if pos < 0:
                skipped += len(chunk)
                continue
            skipped += pos
            yield ("long", skipped, head)
            skipping = False
            chunk = chunk[pos + 1 :]
            carry = b""
        data = carry + chunk if carry else chunk
        last = data.rfind(b"\n")
        if last < 0:
            if len(data) > max_record:
                skipping, skipped, head, carry = True, len(data), data[:MAX_QUOTED_CHARS], b""
            else:
                carry = data
            continue
        body, carry = memoryview(data)[: last + 1], data[last + 1 :]  # no copy of the body
        yield ("block", body)
        if len(carry) > max_record:
            skipping, skipped, head, carry = True, len(carry), carry[:MAX_QUOTED_CHARS], b""
    if skipping:
        yield ("long", skipped, head)
    elif carry:
        yield ("block", carry)


def _too_long(nbytes: int, head: bytes, limit: int) -> str:
    text = head.decode("utf-8", errors="replace")
    return f"line of {nbytes} bytes is longer than MAX_RECORD_BYTES = {limit}: {quote(text)}…"


def parse_text(
    f,
    fmt,
    counts: LineCounts | None = None,
    block_bytes: int | None = None,
    max_record: int | None = None,
) -> Iterator[ParsedBlock]:
    """Parse an open binary file `f` in blocks with the text format `fmt`.

    Parameters
    ----------
    f : binary file object
    fmt : _log_formats.TextParser
        A fresh parser (it keeps header state: number base, TRC columns, ...).
    counts : LineCounts, optional
        Filled with the classification of every line.
    block_bytes, max_record : int, optional
        Default :data:`BLOCK_BYTES`, :data:`MAX_RECORD_BYTES` (looked up at call time).

    Yields
    ------
    ParsedBlock
        One per block, frames in line order; problems as ``(line, Reason, detail)``.
    """
    counts = counts if counts is not None else LineCounts()
    block_bytes = BLOCK_BYTES if block_bytes is None else block_bytes
    max_record = MAX_RECORD_BYTES if max_record is None else max_record
    head = f.read(HEADER_PEEK_BYTES)
    fmt.read_header(head)  # header state is known before any line is parsed
    lineno = 1  # of the next line
    for item in _blocks(_Prefixed(head, f), block_bytes, max_record):
        if item[0] == "long":
            _, nbytes, head = item
            lineno += 1
            counts.lines += 1
            counts.problems[Reason.RECORD_TOO_LONG] += 1
            yield ParsedBlock(
                *(np.zeros(0, dt) for dt in (np.float64, np.int64, np.int64, np.int64, np.int64)),
                np.zeros((0, K.MAX_PAYLOAD), np.uint8),
                np.zeros(0, np.int64),
                [(lineno - 1, Reason.RECORD_TOO_LONG, _too_long(nbytes, head, max_record))],
            )
            continue
        blk, n_lines = _parse_block(item[1], lineno, fmt, counts, max_record)
        lineno += n_lines
        yield blk


def _parse_block(
    body, first: int, fmt, counts: LineCounts, max_record: int
) -> tuple[ParsedBlock, int]:
    buf = np.frombuffer(body, dtype=np.uint8)
    starts, ends, high = K.split_lines(buf, int(np.count_nonzero(buf == 10)))
    n = starts.size
    arr = _empty_arrays(n)
    fmt.kernel(buf, starts, ends, high, arr)
    status = arr["status"]
    problems: list = []
    too_long = np.flatnonzero(ends - starts > max_record)
    for r in too_long.tolist():
        status[r] = -1
        head = bytes(body[starts[r] : starts[r] + MAX_QUOTED_CHARS])
        detail = _too_long(int(ends[r] - starts[r]), head, max_record)
        problems.append((first + r, Reason.RECORD_TOO_LONG, detail))
    n_header = 0
    slow = np.flatnonzero(status == K.SLOW)
    counts.slow += slow.size
    for r in slow.tolist():
        text = bytes(body[starts[r] : ends[r]]).decode("utf-8", errors="replace")
        kind, value = fmt.slow(text, first + r)
        if kind == FRAME:
            msg = value
            status[r] = K.FRAME
            arr["ts"][r] = msg.timestamp
            arr["ident"][r] = msg.arbitration_id
            arr["flags"][r] = _message_flags(msg)
            arr["dlc"][r] = msg.dlc
            payload = bytes(msg.data) if msg.data is not None else b""
            if len(payload) > K.MAX_PAYLOAD:
                status[r] = -1
                problems.append(
                    (
                        first + r,
                        Reason.CORRUPT_RECORD,
                        f"payload of {len(payload)} bytes is longer than {K.MAX_PAYLOAD}:"
                        f" {quote(text)}",
                    )
                )
                continue
            arr["length"][r] = len(payload)
            arr["data"][r] = 0
            arr["data"][r, : len(payload)] = np.frombuffer(payload, dtype=np.uint8)
        elif kind == BLANK:
            status[r] = K.BLANK
        elif kind == HEADER:
            status[r] = K.BLANK
            n_header += 1
        else:
            status[r] = -1
            reason, detail = value
            problems.append((first + r, reason, detail))
    problems.sort(key=lambda p: p[0])
    keep = np.flatnonzero(status == K.FRAME)
    length = arr["length"][keep]
    # payload columns actually used (8 for classic CAN): later copies move only those
    width = max(8, int(length.max())) if keep.size else 8
    data = arr["data"][keep, :width]
    if width > 8:  # the kernels zero-pad to 8 bytes; an FD block pads here
        data[np.arange(width)[None, :] >= length[:, None]] = 0
    counts.lines += n
    counts.frames += keep.size
    counts.header += n_header
    counts.blank += int(np.count_nonzero(status == K.BLANK)) - n_header
    for _, reason, _ in problems:
        counts.problems[reason] += 1
    blk = ParsedBlock(
        arr["ts"][keep],
        arr["ident"][keep],
        arr["flags"][keep],
        arr["dlc"][keep],
        length,
        data,
        keep.astype(np.int64) + first,
        problems,
    )
    return blk, n
