"""Live input from any python-can bus.

The bus is created by :func:`can.Bus`, so python-can's configuration resolution applies:
explicit arguments first, then environment (``CAN_INTERFACE``, ``CAN_CHANNEL``, ...), then
config files (``can.rc``/``~/.canrc``, section chosen by ``--bus-context``). Sample times are
the bus's receive timestamps (unless a mapping uses a sensor timestamp signal).
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Iterator

import can

from ._decode import Decoder, DecodeResult
from ._frames import FrameBatch
from ._mapping import Mapping
from ._report import DecodeReport
from .exceptions import BusError

__all__ = ["BusReader", "add_bus_arguments", "bus_from_args", "make_bus"]

log = logging.getLogger(__name__)

#: Frames per decoded batch by default: large enough for numpy to pay off, small enough that
#: a batch at 1 kHz arrives every second.
DEFAULT_BATCH_SIZE = 1000


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--interface``, ``--channel``, ``--bitrate``, ``--fd``, ``--data-bitrate``,
    ``--bus-context`` to `parser` (anything left out comes from python-can's config)."""
    g = parser.add_argument_group("CAN bus (python-can; unset options come from can.rc/env)")
    g.add_argument("--interface", "-i", help="python-can interface, e.g. socketcan, virtual, pcan")
    g.add_argument("--channel", "-c", help="channel, e.g. can0, vcan0, PCAN_USBBUS1")
    g.add_argument("--bitrate", "-b", type=int, help="nominal bitrate in bit/s (as can.logger -b)")
    g.add_argument("--fd", action="store_true", default=None, help="open the bus in CAN FD mode")
    g.add_argument("--data-bitrate", type=int, help="CAN FD data-phase bitrate in bit/s")
    g.add_argument("--bus-context", help="section of the python-can config file to use")


def make_bus(
    interface: str | None = None,
    channel: str | int | None = None,
    bitrate: int | None = None,
    *,
    fd: bool | None = None,
    data_bitrate: int | None = None,
    config_context: str | None = None,
    **options: object,
) -> can.BusABC:
    """Open a python-can bus; arguments left None come from python-can's configuration.

    Parameters
    ----------
    interface, channel, bitrate, fd, data_bitrate : optional
        As :class:`can.Bus`.
    config_context : str, optional
        Section of the python-can config file.
    **options
        Further :class:`can.Bus` keyword arguments (``timing``, ``can_filters``, …).

    Raises
    ------
    BusError
        When python-can cannot create the bus (names interface and channel).
    """
    kwargs = {"interface": interface, "channel": channel, "bitrate": bitrate, "fd": fd,
              "data_bitrate": data_bitrate, **options}  # fmt: skip
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    try:
        return can.Bus(config_context=config_context, **kwargs)
    except (can.CanError, ValueError, ImportError, OSError, NotImplementedError) as exc:
        raise BusError(
            f"cannot open CAN bus (interface={kwargs.get('interface')!r}, "
            f"channel={kwargs.get('channel')!r}): {type(exc).__name__}: {exc}"
        ) from exc


def bus_from_args(args: argparse.Namespace) -> can.BusABC:
    """Open the bus described by :func:`add_bus_arguments` options.

    Raises
    ------
    BusError
        When python-can cannot create the bus (names interface and channel).
    """
    kwargs = {}
    for key in ("interface", "channel", "bitrate", "fd", "data_bitrate"):
        v = getattr(args, key, None)
        if v is not None:
            kwargs[key] = v
    context = getattr(args, "bus_context", None)
    try:
        return can.Bus(config_context=context, **kwargs)
    except (can.CanError, ValueError, ImportError, OSError, NotImplementedError) as exc:
        raise BusError(
            f"cannot open CAN bus (interface={kwargs.get('interface')!r}, "
            f"channel={kwargs.get('channel')!r}): {type(exc).__name__}: {exc}"
        ) from exc


class BusReader:
    """Pull frames from a bus and yield decoded batches with a running report.

    Parameters
    ----------
    bus : can.BusABC
    mapping : Mapping
    timeout : float
        Seconds one ``recv`` waits; a batch is also closed when a ``recv`` times out.
    batch_size : int
        Frames per batch at most.

    Attributes
    ----------
    report : DecodeReport
        Sum over all batches so far.
    frames : int
        Frames received so far.
    """

    def __init__(
        self,
        bus: can.BusABC,
        mapping: Mapping,
        timeout: float = 0.1,
        batch_size: int = DEFAULT_BATCH_SIZE,
    ) -> None:
        if not timeout > 0:
            raise ValueError(f"Expected `timeout` > 0 s, got {timeout}")
        if batch_size < 1:
            raise ValueError(f"Expected `batch_size` >= 1, got {batch_size}")
        self.bus = bus
        self.decoder = Decoder(mapping)
        self.timeout = float(timeout)
        self.batch_size = int(batch_size)
        self.report = DecodeReport()
        self.frames = 0

    def batches(
        self,
        max_frames: int | None = None,
        duration: float | None = None,
        idle_timeout: float | None = None,
    ) -> Iterator[DecodeResult]:
        """Yield one :class:`DecodeResult` per batch until a limit is reached.

        Parameters
        ----------
        max_frames : int, optional
            Stop after this many frames.
        duration : float, optional
            Stop after this many seconds (wall clock).
        idle_timeout : float, optional
            Stop when no frame arrived for this many seconds.
        """
        start = time.monotonic()
        last_rx = start
        channel = str(getattr(self.bus, "channel_info", "bus"))
        while True:
            msgs: list[can.Message] = []
            stop = False
            while len(msgs) < self.batch_size:
                if max_frames is not None and self.frames + len(msgs) >= max_frames:
                    stop = True
                    break
                now = time.monotonic()
                if duration is not None and now - start >= duration:
                    stop = True
                    break
                try:
                    msg = self.bus.recv(timeout=self.timeout)
                except can.CanError as exc:
                    raise BusError(f"receiving from {channel} failed: {exc}") from exc
                if msg is None:
                    if idle_timeout is not None and time.monotonic() - last_rx >= idle_timeout:
                        stop = True
                    break
                last_rx = time.monotonic()
                msgs.append(msg)
            if msgs:
                batch = FrameBatch.from_messages(msgs, origin=channel, first_index=self.frames)
                self.frames += len(msgs)
                result = self.decoder.decode(batch)
                self.report.merge(result.report)
                yield result
            if stop:
                return
