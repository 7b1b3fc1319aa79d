"""Accounting of decoding: every frame read is either decoded or rejected for one reason."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from enum import StrEnum

__all__ = [
    "LOG_SOURCE",
    "MAX_DETAIL_CHARS",
    "MAX_EXAMPLES",
    "MAX_QUOTED_CHARS",
    "DecodeReport",
    "Reason",
    "RejectExample",
    "quote",
]

#: Examples kept per (message, reason): enough to find the spot in a log, few enough to print.
MAX_EXAMPLES = 3

#: Characters of a log line quoted in a report (a 10 MB garbage line is not printed whole).
MAX_QUOTED_CHARS = 80

#: Characters kept of one example's detail (a quoted line plus what was wrong with it).
MAX_DETAIL_CHARS = 240

#: Message name under which the log reader's rejections (lines, not frames of an id) count.
LOG_SOURCE = "(log)"


def quote(text: str, limit: int = MAX_QUOTED_CHARS) -> str:
    """``repr`` of `text`, cut to about `limit` characters with the full length said.

    The cut is on the ``repr`` (a NUL byte takes four characters there).
    """
    r = repr(text)
    if len(r) <= limit + 2:
        return r
    cut = text[:limit]
    while len(repr(cut)) > limit + 2 and len(cut) > 1:
        cut = cut[: max(1, len(cut) * (limit + 2) // len(repr(cut)) - 1)]
    return f"{cut!r}… ({len(text)} chars)"


def _truncate(detail: str) -> str:
    if len(detail) <= MAX_DETAIL_CHARS:
        return detail
    return f"{detail[: MAX_DETAIL_CHARS - 1]}…"


class Reason(StrEnum):
    """Why a frame was rejected. Checks run in this order; the first failure counts.

    The first five are the log reader's (counted under :data:`LOG_SOURCE`, ``"(log)"``).
    """

    CORRUPT_RECORD = "corrupt record"  # the log reader could not parse the line/block
    NON_DATA_RECORD = "non-data record"  # a real tool's record that is no CAN frame
    RECORD_TOO_LONG = "record too long"  # a line longer than the reader's record cap
    NON_FINITE_TIMESTAMP = "non-finite timestamp"  # NaN or ±inf frame time
    IMPLAUSIBLE_TIMESTAMP = "implausible timestamp"  # far from its neighbours' median time
    UNKNOWN_ID = "unknown id"  # arbitration id not in the mapping
    NOT_DATA_FRAME = "not a data frame"  # remote or error frame
    WRONG_LENGTH = "wrong length"  # payload length differs from the DBC's
    MUX_UNMAPPED = "multiplexer value not mapped"  # no mapping entry reads this mux value
    CHECKSUM = "checksum failure"  # E2E CRC-8 mismatch
    COUNTER_REPEAT = "counter repeat"  # same counter as the previous frame of the id
    COUNTER_JUMP = "counter jump"  # counter advanced by more than max_counter_delta
    NON_FINITE = "non-finite value"  # NaN/inf in a float signal
    OUT_OF_RANGE = "out of range"  # outside the DBC's [minimum, maximum]
    QUATERNION_NORM = "quaternion norm"  # |‖q‖ - 1| (or |v|² - 1) above norm_tolerance
    NO_COMPANION = "no companion frame"  # no fresh, unused frame of a joined message
    FLAGGED_INVALID = "flagged invalid"  # a mapped validity/status signal says invalid
    SENSOR_TIME_IMPLAUSIBLE = "implausible sensor time"  # offset to bus time off by > max_skew
    TIMESTAMP_BACKWARDS = "timestamp backwards"  # earlier than an accepted frame of the id


@dataclass(frozen=True)
class RejectExample:
    """One rejected frame, to find it again: `location` is ``file:line``, ``file@offset``..."""

    message: str
    reason: Reason
    location: str
    detail: str

    def __str__(self) -> str:
        return f"{self.location}: {self.message}: {self.reason}: {self.detail}"


@dataclass
class DecodeReport:
    """Counts of decoded and rejected frames, by message and reason.

    Attributes
    ----------
    read : int
        Frames (and corrupt records) seen.
    decoded : Counter
        Decoded frames by message name.
    rejected : Counter
        Rejected frames by ``(message, Reason)``; message is the DBC name, or the hex id
        (``"0x123"``, ``"0x01234567x"`` for extended) when unknown, ``"(log)"`` for corrupt
        records.
    frames_lost : Counter
        Frames missing by counter gaps, by message (a jump of k means k - 1 lost).
    examples : list of RejectExample
        The first :data:`MAX_EXAMPLES` per (message, reason).
    reader_warnings : Counter
        Warnings python-can's log readers logged (text of the first of a kind → count); they
        are reported here instead of on stderr.

    The invariant ``read == n_decoded + n_rejected`` holds after every update (see :meth:`check`).
    """

    read: int = 0
    decoded: Counter = field(default_factory=Counter)
    rejected: Counter = field(default_factory=Counter)
    frames_lost: Counter = field(default_factory=Counter)
    examples: list[RejectExample] = field(default_factory=list)
    reader_warnings: Counter = field(default_factory=Counter)

    @property
    def n_decoded(self) -> int:
        return sum(self.decoded.values())

    @property
    def n_rejected(self) -> int:
        return sum(self.rejected.values())

    def by_reason(self) -> Counter:
        """Rejections by reason over all messages."""
        out: Counter = Counter()
        for (_, reason), n in self.rejected.items():
            out[reason] += n
        return out

    def add_rejection(self, message: str, reason: Reason, n: int, examples=()) -> None:
        """Count `n` rejections; keep the first few `(location, detail)` `examples`."""
        if n <= 0:
            return
        self.rejected[(message, reason)] += n
        have = sum(1 for e in self.examples if e.message == message and e.reason == reason)
        for location, detail in list(examples)[: max(0, MAX_EXAMPLES - have)]:
            self.examples.append(RejectExample(message, reason, location, _truncate(detail)))

    def add_read_problems(self, problems=(), warnings=()) -> None:
        """Count a log reader's problems (each under its own ``reason``) and warnings.

        Parameters
        ----------
        problems : sequence of ReadProblem
            Counted as rejections of :data:`LOG_SOURCE`; ``read`` is not changed.
        warnings : sequence of (str, int)
            python-can reader warnings (text, count), added to :attr:`reader_warnings`.
        """
        by_reason: dict[Reason, list] = {}
        for p in problems:
            by_reason.setdefault(Reason(getattr(p, "reason", Reason.CORRUPT_RECORD)), []).append(p)
        for reason, group in by_reason.items():
            self.add_rejection(
                LOG_SOURCE,
                reason,
                len(group),
                [(p.location, p.detail) for p in group[:MAX_EXAMPLES]],
            )
        for text, n in warnings:
            self.reader_warnings[_truncate(text)] += n

    def merge(self, other: DecodeReport) -> None:
        """Add the counts of `other` (e.g. the next batch of a live bus) into this report."""
        self.read += other.read
        self.decoded.update(other.decoded)
        self.rejected.update(other.rejected)
        self.frames_lost.update(other.frames_lost)
        self.reader_warnings.update(other.reader_warnings)
        for e in other.examples:
            have = sum(1 for x in self.examples if x.message == e.message and x.reason == e.reason)
            if have < MAX_EXAMPLES:
                self.examples.append(e)

    def check(self) -> None:
        """Raise AssertionError unless every frame read is decoded or rejected exactly once."""
        if self.read != self.n_decoded + self.n_rejected:
            raise AssertionError(
                f"DecodeReport out of balance: read {self.read} != decoded {self.n_decoded}"
                f" + rejected {self.n_rejected}"
            )

    def format(self) -> str:
        """Multi-line human-readable summary."""
        lines = [f"read {self.read} frames: decoded {self.n_decoded}, rejected {self.n_rejected}"]
        for name, n in sorted(self.decoded.items()):
            lost = self.frames_lost.get(name, 0)
            extra = f" ({lost} lost by counter gaps)" if lost else ""
            lines.append(f"  decoded  {name:<20} {n:>9}{extra}")
        for (name, reason), n in sorted(self.rejected.items(), key=lambda kv: (kv[0][0], kv[0][1])):
            lines.append(f"  rejected {name:<20} {n:>9}  {reason}")
        for name, lost in sorted(self.frames_lost.items()):
            if name not in self.decoded:
                lines.append(f"  lost     {name:<20} {lost:>9}  (counter gaps)")
        if self.examples:
            lines.append("  examples:")
            lines.extend(f"    {e}" for e in self.examples)
        if self.reader_warnings:
            n = sum(self.reader_warnings.values())
            lines.append(f"  python-can reader warnings: {n}")
            for text, k in list(self.reader_warnings.most_common())[:MAX_EXAMPLES]:
                lines.append(f"    {k} x {text}")
        return "\n".join(lines)

    __str__ = format
