"""Frames as arrays: what log and bus readers produce and the decoder consumes."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import can
import numpy as np

__all__ = ["FrameBatch", "ReadProblem"]

CLASSIC_WIDTH = 8
FD_WIDTH = 64


@dataclass(frozen=True)
class ReadProblem:
    """A record the reader could not turn into a frame (counted as a corrupt record).

    Where it is comes as numbers (`line`, `frame` or `byte`: the one the format has) and,
    for people, as the formatted :attr:`location`.

    Attributes
    ----------
    origin : str
        File name (or bus channel).
    detail : str
        What went wrong, with the offending text where there is one.
    reason : str
        The :class:`ingest.Reason` value it is counted under (``"corrupt record"``,
        ``"non-data record"``, ``"record too long"``, ``"non-finite timestamp"``,
        ``"implausible timestamp"``).
    line : int or None
        1-based line number (text formats), as :attr:`FrameBatch.locations` of a text log.
    frame : int or None
        0-based frame index (binary formats), as :attr:`FrameBatch.locations` of a binary log.
    byte : int or None
        Byte offset in the file (a binary file shorter than its header says: its end).
    """

    origin: str
    detail: str
    reason: str = "corrupt record"
    line: int | None = None
    frame: int | None = None
    byte: int | None = None

    def __post_init__(self) -> None:
        given = [k for k in ("line", "frame", "byte") if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(
                f"Expected at most one of `line`, `frame`, `byte`, got {', '.join(given)}"
            )

    @property
    def location(self) -> str:
        """``"file:line"``, ``"file@frame N"`` or ``"file@byte N"`` (``origin`` alone if none)."""
        if self.line is not None:
            return f"{self.origin}:{self.line}"
        if self.frame is not None:
            return f"{self.origin}@frame {self.frame}"
        if self.byte is not None:
            return f"{self.origin}@byte {self.byte}"
        return self.origin

    @property
    def position(self) -> float:
        """The line number or frame index, comparable with :attr:`FrameBatch.locations`;
        ``inf`` (after every frame) for a byte offset or no position."""
        index = self.line if self.line is not None else self.frame
        return math.inf if index is None else float(index)

    def __str__(self) -> str:
        return f"{self.location}: {self.detail}"


@dataclass(frozen=True, eq=False)
class FrameBatch:
    """N CAN frames as arrays, in reception order.

    Attributes
    ----------
    timestamps : ndarray of float64, shape (N,)
        Bus (or log) timestamps in seconds.
    arbitration_id : ndarray of int64, shape (N,)
    is_extended, is_remote, is_error : ndarray of bool, shape (N,)
    length : ndarray of int64, shape (N,)
        Number of payload bytes actually present.
    data : ndarray of uint8, shape (N, W)
        Payloads, zero-padded to W = 8 (classic only) or 64 (any CAN FD frame).
    locations : ndarray of int64, shape (N,)
        Line number (text logs, 1-based) or frame index (binary logs, buses) of each frame.
    origin : str
        File name or bus channel, used in locations.
    location_kind : str
        ``"line"`` or ``"frame"``.
    problems : tuple of ReadProblem
        Records that could not be read; they count as read and rejected.
    warnings : tuple of (str, int)
        Warnings python-can's readers logged while reading (first text, count per kind);
        reported, not printed.
    """

    timestamps: np.ndarray
    arbitration_id: np.ndarray
    is_extended: np.ndarray
    length: np.ndarray
    data: np.ndarray
    is_remote: np.ndarray
    is_error: np.ndarray
    locations: np.ndarray
    origin: str = "<frames>"
    location_kind: str = "frame"
    problems: tuple[ReadProblem, ...] = field(default=())
    warnings: tuple[tuple[str, int], ...] = field(default=())

    def __len__(self) -> int:
        return self.timestamps.size

    @property
    def nbytes_payload(self) -> int:
        """Payload bytes carried (sum of lengths)."""
        return int(self.length.sum())

    def select(
        self,
        indices: np.ndarray,
        problems: Sequence[ReadProblem] = (),
        warnings: Sequence[tuple[str, int]] = (),
    ) -> FrameBatch:
        """The frames at `indices` (e.g. a slice of a log fed as live batches).

        Parameters
        ----------
        indices : ndarray of int, shape (M,), or of bool, shape (N,)
            Frame indices, or a mask over the frames.
        problems, warnings : sequence, optional
            The read problems and reader warnings the selection carries (default none: the
            batch's own belong to whichever part the caller counts them in).
        """
        i = np.asarray(indices)
        if i.dtype != bool:
            i = i.astype(np.int64, copy=False)
        return FrameBatch(
            timestamps=self.timestamps[i],
            arbitration_id=self.arbitration_id[i],
            is_extended=self.is_extended[i],
            length=self.length[i],
            data=self.data[i],
            is_remote=self.is_remote[i],
            is_error=self.is_error[i],
            locations=self.locations[i],
            origin=self.origin,
            location_kind=self.location_kind,
            problems=tuple(problems),
            warnings=tuple(warnings),
        )

    def location(self, i: int) -> str:
        """Human-readable location of frame `i`."""
        if self.location_kind == "line":
            return f"{self.origin}:{int(self.locations[i])}"
        return f"{self.origin}@frame {int(self.locations[i])}"

    @classmethod
    def from_messages(
        cls,
        messages: Iterable[can.Message],
        origin: str = "<frames>",
        locations: Sequence[int] | None = None,
        location_kind: str = "frame",
        problems: Sequence[ReadProblem] = (),
        first_index: int = 0,
    ) -> FrameBatch:
        """Build a batch from python-can messages (one Python step per message).

        `locations` defaults to ``first_index, first_index + 1, ...``.
        """
        ts: list[float] = []
        ids: list[int] = []
        ext: list[bool] = []
        rem: list[bool] = []
        err: list[bool] = []
        payloads: list[bytes] = []
        for m in messages:
            ts.append(m.timestamp)
            ids.append(m.arbitration_id)
            ext.append(m.is_extended_id)
            rem.append(m.is_remote_frame)
            err.append(m.is_error_frame)
            payloads.append(bytes(m.data) if m.data is not None else b"")
        lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=len(payloads))
        width = FD_WIDTH if lengths.size and lengths.max() > CLASSIC_WIDTH else CLASSIC_WIDTH
        buf = b"".join(p.ljust(width, b"\0")[:width] for p in payloads)
        data = np.frombuffer(buf, dtype=np.uint8).reshape(len(payloads), width).copy()
        n = len(payloads)
        if locations is None:
            loc = np.arange(first_index, first_index + n, dtype=np.int64)
        else:
            loc = np.asarray(locations, dtype=np.int64)
        return cls(
            timestamps=np.asarray(ts, dtype=np.float64),
            arbitration_id=np.asarray(ids, dtype=np.int64),
            is_extended=np.asarray(ext, dtype=bool),
            length=lengths,
            data=data,
            is_remote=np.asarray(rem, dtype=bool),
            is_error=np.asarray(err, dtype=bool),
            locations=loc,
            origin=origin,
            location_kind=location_kind,
            problems=tuple(problems),
        )

    def to_messages(self) -> list[can.Message]:
        """The frames as python-can messages (FD where a payload exceeds 8 bytes)."""
        out = []
        for i in range(len(self)):
            n = int(self.length[i])
            out.append(
                can.Message(
                    timestamp=float(self.timestamps[i]),
                    arbitration_id=int(self.arbitration_id[i]),
                    is_extended_id=bool(self.is_extended[i]),
                    is_remote_frame=bool(self.is_remote[i]),
                    is_error_frame=bool(self.is_error[i]),
                    is_fd=n > CLASSIC_WIDTH,
                    data=self.data[i, :n].tobytes(),
                )
            )
        return out
