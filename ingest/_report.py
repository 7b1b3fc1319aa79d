"""Accounting of decoding: every frame read is either decoded or rejected for one reason."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from enum import StrEnum

__all__ = ["MAX_EXAMPLES", "DecodeReport", "Reason", "RejectExample"]

#: Examples kept per (message, reason): enough to find the spot in a log, few enough to print.
MAX_EXAMPLES = 3


class Reason(StrEnum):
    """Why a frame was rejected. Checks run in this order; the first failure counts."""

    CORRUPT_RECORD = "corrupt record"  # the log reader could not parse the line/block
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

    The invariant ``read == n_decoded + n_rejected`` holds after every update (see :meth:`check`).
    """

    read: int = 0
    decoded: Counter = field(default_factory=Counter)
    rejected: Counter = field(default_factory=Counter)
    frames_lost: Counter = field(default_factory=Counter)
    examples: list[RejectExample] = field(default_factory=list)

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
            self.examples.append(RejectExample(message, reason, location, detail))

    def merge(self, other: DecodeReport) -> None:
        """Add the counts of `other` (e.g. the next batch of a live bus) into this report."""
        self.read += other.read
        self.decoded.update(other.decoded)
        self.rejected.update(other.rejected)
        self.frames_lost.update(other.frames_lost)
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
        return "\n".join(lines)

    __str__ = format
