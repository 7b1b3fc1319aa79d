"""Live input from any python-can bus.

The bus is created by :func:`can.Bus`, so python-can's configuration resolution applies:
explicit arguments first, then environment (``CAN_INTERFACE``, ``CAN_CHANNEL``, ...), then
config files (``can.rc``/``~/.canrc``, section chosen by ``--bus-context``). Sample times are
the bus's receive timestamps (unless a mapping uses a sensor timestamp signal).

Socket-based buses (python-can ``socketcan``, :class:`ingest.LoopbackBus`): the kernel receive
buffer is sized with :func:`set_receive_buffer` and the frames the kernel dropped because it
overflowed are read with :func:`receive_drops`; both return None for buses without a socket.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from collections.abc import Iterator

import can

from ._decode import Decoder, DecodeResult
from ._frames import FrameBatch
from ._mapping import Mapping
from ._report import DecodeReport
from .exceptions import BusError

__all__ = [
    "DEFAULT_RECEIVE_BUFFER",
    "BusReader",
    "make_bus",
    "receive_drops",
    "set_receive_buffer",
]

log = logging.getLogger(__name__)

#: Frames per decoded batch by default: large enough for numpy to pay off, small enough that
#: a batch at 1 kHz arrives every second.
DEFAULT_BATCH_SIZE = 1000


#: Bytes of kernel receive buffer asked for on socket-based buses (python-can ``socketcan``).
#: Linux's default (``net.core.rmem_default``, 212 KiB) holds only ~250 CAN frames (each costs
#: ~850 bytes of skb); a block solve that takes 0.5 s under emulation overflowed it at 430
#: frames/s and the kernel dropped frames. 4 MiB holds ~5000 frames: 4 s of the 1 kHz suite.
DEFAULT_RECEIVE_BUFFER = 4 << 20

#: ``getsockopt(SOL_SOCKET, SO_MEMINFO)`` (Linux ≥ 3.16) returns the socket's ``u32
#: sk_meminfo[SK_MEMINFO_VARS]``; index 8 is ``sk_drops``, the frames the kernel dropped
#: because the receive queue was full. python-can's ``recvmsg`` accepts only one ancillary
#: item, so ``SO_RXQ_OVFL`` cannot be used with it; this counter needs no ancillary data.
_SO_MEMINFO = getattr(socket, "SO_MEMINFO", 55)
_SK_MEMINFO_DROPS = 8
_SK_MEMINFO_VARS = 9
#: Linux's SO_RCVBUFFORCE (needs CAP_NET_ADMIN; exceeds net.core.rmem_max).
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)


def _bus_socket(bus: can.BusABC) -> socket.socket | None:
    sock = getattr(bus, "socket", None)
    return sock if isinstance(sock, socket.socket) else None


def set_receive_buffer(bus: can.BusABC, nbytes: int) -> int | None:
    """Ask the kernel for an `nbytes` receive buffer on a socket-based bus.

    Tries ``SO_RCVBUFFORCE`` (root: beyond ``net.core.rmem_max``), then ``SO_RCVBUF``.

    Returns
    -------
    int or None
        The buffer the kernel granted (``getsockopt``; Linux reports twice the usable
        payload size), or None when the bus has no socket (e.g. python-can ``virtual``).
    """
    if nbytes < 1:
        raise ValueError(f"Expected `nbytes` >= 1, got {nbytes}")
    sock = _bus_socket(bus)
    if sock is None:
        return None
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, nbytes)
    except OSError:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)
        except OSError as exc:
            log.warning("Cannot set the receive buffer of %s: %r", bus.channel_info, exc)
    granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    if granted < nbytes:
        log.warning(
            "Receive buffer of %s is %d bytes, asked for %d (raise net.core.rmem_max, or run "
            "with CAP_NET_ADMIN); bursts may overflow it",
            bus.channel_info,
            granted,
            nbytes,
        )
    return granted


def receive_drops(bus: can.BusABC) -> int | None:
    """Frames the kernel dropped on the bus's socket because its receive queue was full.

    A running count since the socket was opened (``SO_MEMINFO``'s ``sk_drops``); None when
    the bus has no socket, the kernel does not report it, or the socket is a stream
    (:class:`ingest.LoopbackBus`'s TCP: its ``sk_drops`` counts segments TCP sends again, no
    frame is lost).
    """
    sock = _bus_socket(bus)
    if sock is None or sock.type == socket.SOCK_STREAM:
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 4 * _SK_MEMINFO_VARS)
    except OSError:
        return None
    if len(raw) < 4 * (_SK_MEMINFO_DROPS + 1):
        return None
    return struct.unpack_from("I", raw, 4 * _SK_MEMINFO_DROPS)[0]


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
