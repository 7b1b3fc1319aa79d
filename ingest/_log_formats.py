"""Line parsers of the text log formats: compiled kernel + Python classifier per format.

A :class:`TextParser` keeps one file's header state (number base, TRC version and columns).
Its kernel (:mod:`ingest._log_kernels`) reads plain data lines; :meth:`TextParser.slow`
decides every other line:

* a line that may be a frame is given to python-can's own reader (with the header lines it
  needs), so remote frames, error frames, odd spacing and every quirk come out exactly as
  python-can reads them; an exception from python-can is a ``corrupt record``;
* a line python-can skips is a header/comment line, a ``non-data record`` (real tool output
  that is not a CAN frame: bus statistics, chip status, J1939 transport-protocol lines,
  PCAN-View status rows, TRC bus-info lines), or a ``corrupt record``;
* the patterns deciding which are in per-format registries (:data:`ASC_NON_DATA`), not in
  if/elif chains.
"""

from __future__ import annotations

import io
import math
import re
from datetime import UTC, datetime, timedelta

import can
import numpy as np

from . import _log_kernels as K
from ._log_text import BLANK, FRAME, HEADER, PROBLEM
from ._report import Reason, quote

__all__ = [
    "ASC_NON_DATA",
    "CANDUMP_PATTERN",
    "AscParser",
    "CandumpParser",
    "CsvParser",
    "TextParser",
    "TrcParser",
]


def _python_can(reader: type, text: str):
    """Messages python-can's `reader` yields for the file `text`, or the exception it raised."""
    try:
        return list(reader(io.StringIO(text))), None
    except Exception as exc:  # python-can raises ValueError, IndexError, ... per bad line
        return [], exc


def _arrays(arr):
    return tuple(arr[k] for k in ("status", "ts", "ident", "flags", "dlc", "length", "data"))


class TextParser:
    """One text format: header state, compiled kernel, Python classifier of other lines."""

    name = ""
    reader: type = type(None)

    def read_header(self, first_block: bytes) -> None:
        """Set header state from the file's first block (before its lines are parsed)."""

    def kernel(self, buf, starts, ends, high, arr) -> None:
        raise NotImplementedError

    def slow(self, text: str, lineno: int):
        """Classify one line: ``(FRAME, Message)``, ``(BLANK, None)``, ``(HEADER, None)`` or
        ``(PROBLEM, (Reason, detail))``."""
        raise NotImplementedError

    def _by_python_can(self, file_text: str, line: str):
        msgs, exc = _python_can(self.reader, file_text)
        if exc is not None:
            return PROBLEM, (
                Reason.CORRUPT_RECORD,
                f"cannot parse {self.name} record ({type(exc).__name__}: {exc}): {quote(line)}",
            )
        if len(msgs) == 1:
            return FRAME, msgs[0]
        return None


# --- candump -L ------------------------------------------------------------------------------
#: What a candump -L record looks like; other lines are not given to python-can (it would
#: misread odd hex digit counts silently).
CANDUMP_PATTERN = re.compile(
    r"^\(\d+(?:\.\d+)?\)\s+\S+\s+(?:[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"(?:R\d*|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2})*|(?:[0-9A-Fa-f]{2})*)(?:\s+[RrTt])?$"
)
CANDUMP_MESSAGE = "not a candump -L record '(<seconds>) <channel> <3 or 8 hex id>#<hex byte pairs>'"
_CANDUMP_TIME = re.compile(r"^\((\S*)\)\s")


class CandumpParser(TextParser):
    name = "candump -L"
    reader = can.CanutilsLogReader

    def kernel(self, buf, starts, ends, high, arr) -> None:
        K.parse_candump(buf, starts, ends, high, *_arrays(arr))

    def slow(self, text: str, lineno: int):
        s = text.strip()
        if not s:
            return BLANK, None
        if CANDUMP_PATTERN.match(s):
            out = self._by_python_can(s + "\n", s)
            if out is not None:
                return out
            return PROBLEM, (Reason.CORRUPT_RECORD, f"record skipped by python-can: {quote(s)}")
        m = _CANDUMP_TIME.match(s)
        if m:
            try:
                t = float(m.group(1))
            except ValueError:
                t = 0.0
            if not math.isfinite(t):
                return PROBLEM, (Reason.NON_FINITE_TIMESTAMP, f"t={t!r}: {quote(s)}")
        return PROBLEM, (Reason.CORRUPT_RECORD, f"{CANDUMP_MESSAGE}: {quote(s)}")


# --- Vector ASC ------------------------------------------------------------------------------
_ASC_MESSAGE = re.compile(
    r"\d+\.\d+\s+(\d+\s+(\w+\s+(Tx|Rx)|ErrorFrame)|CANFD)", re.ASCII | re.IGNORECASE
)  # python-can's ASC_MESSAGE_REGEX: the lines its reader parses
_ASC_HEADER_LINE = re.compile(
    r"^(date\s|base\s+(hex|dec)|//|(no\s+)?internal\s+events\s+logged|begin\s+triggerblock"
    r"|end\s+triggerblock|\d+\.\d+\s+start of measurement)",
    re.IGNORECASE,
)
#: Vector ASC records that are not CAN frames: (pattern, what it is). python-can skips them.
ASC_NON_DATA: list[tuple[re.Pattern, str]] = [
    (re.compile(r"^\d+\.\d+\s+\d+\s+Statistic:"), "bus statistics"),
    (re.compile(r"^\d+\.\d+\s+CAN\s+\d+\s+Status:"), "CAN controller status"),
    (re.compile(r"^\d+\.\d+\s+\d+\s+J1939TP\s"), "J1939 transport-protocol message"),
    (re.compile(r"^\d+\.\d+\s+SV:"), "system variable"),
    (re.compile(r"^\d+\.\d+\s+(?:CAN(?:FD)?\s+)?\d+\s+[A-Za-z]\w*:"), "bus event"),
]


class AscParser(TextParser):
    name = "Vector ASC"
    reader = can.ASCReader

    def __init__(self) -> None:
        self.base = "hex"
        self.base_text = "hex"  # as written: python-can refuses "HEX" (the whole file)

    def read_header(self, first_block: bytes) -> None:
        # python-can's header scan: date / base / comment lines, up to the first other line
        for raw in first_block[:65536].decode("utf-8", errors="replace").splitlines():
            line = raw.strip()
            if re.match(r"date\s+\w+\s+(?P<datetime_string>.+)", line, re.IGNORECASE):
                continue
            m = re.match(r"base\s+(?P<base>hex|dec)", line, re.IGNORECASE)
            if m:
                self.base = self.base_text = m.group("base")
                continue
            if re.match(r"//.*", line):
                continue
            break
        if self.base not in ("hex", "dec"):  # python-can: only lower-case bases are valid
            self.base = "invalid"

    def kernel(self, buf, starts, ends, high, arr) -> None:
        if self.base == "invalid":
            arr["status"][:] = K.SLOW
            return
        K.parse_asc(buf, starts, ends, high, 16 if self.base == "hex" else 10, *_arrays(arr))

    def slow(self, text: str, lineno: int):
        s = text.strip()
        if not s:
            return BLANK, None
        if _ASC_HEADER_LINE.match(s):
            return HEADER, None
        if _ASC_MESSAGE.match(s):
            out = self._by_python_can(f"base {self.base_text}\ninternal events logged\n{s}\n", s)
            if out is not None:
                return out
            return PROBLEM, (
                Reason.CORRUPT_RECORD,
                f"record skipped by python-can's ASCReader: {quote(s)}",
            )
        for pattern, what in ASC_NON_DATA:
            if pattern.match(s):
                return PROBLEM, (Reason.NON_DATA_RECORD, f"{what}: {quote(s)}")
        return PROBLEM, (Reason.CORRUPT_RECORD, f"not a Vector ASC record: {quote(s)}")


# --- python-can CSV --------------------------------------------------------------------------
class CsvParser(TextParser):
    name = "python-can CSV"
    reader = can.CSVReader

    def kernel(self, buf, starts, ends, high, arr) -> None:
        K.parse_csv(buf, starts, ends, high, K._B64, *_arrays(arr))

    def slow(self, text: str, lineno: int):
        if lineno == 1:  # python-can skips the first line: the header
            if text.count(",") == 6:
                return HEADER, None
            return PROBLEM, (
                Reason.CORRUPT_RECORD,
                f"not a python-can CSV header (7 comma-separated column names): {quote(text)}",
            )
        if not text.strip():
            return BLANK, None
        out = self._by_python_can("header\n" + text + "\n", text.strip())
        if out is not None:
            return out
        return PROBLEM, (Reason.CORRUPT_RECORD, f"record skipped by python-can: {quote(text)}")


# --- PEAK TRC --------------------------------------------------------------------------------
_TRC_VERSIONS = {"1.1": 101, "1.3": 103, "2.0": 200, "2.1": 200}  # else: read as 1.0
_TRC_DATA_TYPES = {"DT", "FD", "FB", "FE", "BI", "RR"}
_TRC_NUMBER = re.compile(r"^\d+\)?$")


class TrcParser(TextParser):
    name = "PEAK TRC"
    reader = can.TRCReader

    def __init__(self) -> None:
        self.version = 100
        self.start_time = 0.0
        self.columns: dict[str, int] = {}
        self.num_columns = -1
        self.header_text = ""

    def read_header(self, first_block: bytes) -> None:
        # python-can's TRCReader._extract_header: the leading ';' lines
        keep = []
        for raw in first_block[:65536].decode("utf-8", errors="replace").splitlines():
            line = raw.strip()
            if not line.startswith(";"):
                break
            if line.startswith(";$FILEVERSION"):
                keep.append(line)
                parts = line.split("=")
                if len(parts) > 1:
                    self.version = _TRC_VERSIONS.get(parts[1], 100)
            elif line.startswith(";$STARTTIME"):
                keep.append(line)
                parts = line.split("=")
                if len(parts) > 1:
                    try:
                        self.start_time = (
                            datetime(1899, 12, 30, tzinfo=UTC) + timedelta(days=float(parts[1]))
                        ).timestamp()
                    except (ValueError, OverflowError):
                        self.version = -1  # python-can fails on it: every line goes to it
            elif line.startswith(";$COLUMNS"):
                keep.append(line)
                parts = line.split("=")
                if len(parts) > 1:
                    cols = parts[1].split(",")
                    self.columns = {c: cols.index(c) for c in cols}
                    self.num_columns = len(cols) - 1
        self.header_text = "".join(h + "\n" for h in keep)
        if self.version == 200 and not self.columns:
            self.version = -1  # python-can refuses such a file: every line is reported

    def layout(self) -> np.ndarray:
        """Column positions for the kernel (see ``_log_kernels.parse_trc``)."""
        c = self.columns
        cols = [c.get(k, -1) for k in ("O", "T", "B", "I", "d", "L", "l", "D")]
        return np.array([self.version, *cols, self.num_columns + 1], dtype=np.int64)

    def kernel(self, buf, starts, ends, high, arr) -> None:
        if self.version < 0:
            arr["status"][:] = K.SLOW
            return
        K.parse_trc(buf, starts, ends, high, self.layout(), self.start_time, *_arrays(arr))

    def _record_type(self, s: str) -> str | None:
        """The type column python-can looks at, or None when the line has too few columns."""
        cols = s.split(maxsplit=self.num_columns) if self.version == 200 else s.split()
        col = {101: 2, 103: 3, 100: 2}.get(self.version)
        if self.version == 200:
            col = self.columns.get("T")
        try:
            return cols[col] if col is not None else None
        except IndexError:
            return None

    def slow(self, text: str, lineno: int):
        s = text.strip()
        if not s:
            return BLANK, None
        if s.startswith(";"):
            return HEADER, None
        out = self._by_python_can(self.header_text + s + "\n", s)
        if out is not None:
            return out
        cols = s.split()
        kind = self._record_type(s)
        looks_like_record = len(cols) >= 3 and _TRC_NUMBER.match(cols[0]) and _is_float(cols[1])
        if looks_like_record and kind is not None:
            if self.version == 100 and kind == "FFFFFFFF":
                return PROBLEM, (Reason.NON_DATA_RECORD, f"TRC bus information row: {quote(s)}")
            data_types = _TRC_DATA_TYPES if self.version == 200 else {"Tx", "Rx"}
            if kind not in data_types:
                return PROBLEM, (
                    Reason.NON_DATA_RECORD,
                    f"TRC record of type {kind!r} (status/error row, not a CAN frame): {quote(s)}",
                )
        return PROBLEM, (Reason.CORRUPT_RECORD, f"not a PEAK TRC record: {quote(s)}")


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True
