"""A python-can bus between two processes of one machine, over TCP on 127.0.0.1 only.

A test and benchmark transport: python-can's ``virtual`` bus connects buses of one process
only, ``socketcan``'s ``vcan`` needs a kernel module this host may not have, and
``udp_multicast`` leaves the machine. :class:`LoopbackBus` is a point-to-point link: one side
listens (:class:`LoopbackListener`), the other connects; every frame one side sends the other
receives, in order, none lost (TCP), with the timestamp the sender gave it when it went on the
link (as python-can's ``virtual`` bus and a ``vcan`` socket stamp it). Nothing binds or
connects to any address but :data:`LOOPBACK_HOST`.

Each frame is one fixed-size record (`FRAME_SIZE` bytes), so a receive
parses every complete record of a socket read at once.

Examples
--------
>>> listener = LoopbackListener()                   # doctest: +SKIP
>>> # another process: bus = LoopbackBus(listener.port)
>>> bus = listener.accept(timeout=10.0)             # doctest: +SKIP
"""

from __future__ import annotations

import collections
import logging
import select
import socket
import struct
import time

import can

__all__ = ["LOOPBACK_HOST", "LoopbackBus", "LoopbackListener"]

log = logging.getLogger(__name__)

#: The only address a loopback bus binds or connects to.
LOOPBACK_HOST = "127.0.0.1"

#: One frame on the link, little-endian: sender timestamp (f8), identifier (u4), flag bits
#: (u1, `_FLAGS`), data length (u1; a remote frame's DLC), 2 pad bytes, data (CAN FD's 64
#: bytes at most, unused bytes zero).
_RECORD = struct.Struct("<dIBB2x64s")
FRAME_SIZE = _RECORD.size

#: Flag bit of each boolean :class:`can.Message` attribute carried.
_FLAGS = {
    "is_extended_id": 1,
    "is_remote_frame": 2,
    "is_error_frame": 4,
    "is_fd": 8,
    "bitrate_switch": 16,
    "error_state_indicator": 32,
}

#: Bytes asked of the socket per read: ~800 frames.
_READ_SIZE = 64 * 1024


class LoopbackListener:
    """The listening side of a :class:`LoopbackBus` link, bound to 127.0.0.1.

    Parameters
    ----------
    port : int
        TCP port; 0 lets the kernel choose one (read it from :attr:`port`).
    """

    def __init__(self, port: int = 0) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"Expected `port` in [0, 65535], got {port}")
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self._sock.bind((LOOPBACK_HOST, port))
            self._sock.listen(1)
        except OSError:
            self._sock.close()
            raise
        self.port: int = self._sock.getsockname()[1]

    def accept(self, timeout: float | None = None, **kwargs: object) -> LoopbackBus:
        """Wait for the other side to connect; returns this side's bus.

        Raises
        ------
        can.CanTimeoutError
            When nobody connected within `timeout` seconds.
        """
        self._sock.settimeout(timeout)
        try:
            conn, _ = self._sock.accept()
        except TimeoutError as exc:
            raise can.CanTimeoutError(
                f"no LoopbackBus connected to {LOOPBACK_HOST}:{self.port} within {timeout} s"
            ) from exc
        return LoopbackBus(self.port, sock=conn, **kwargs)

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> LoopbackListener:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LoopbackBus(can.BusABC):
    """One end of a point-to-point CAN link over TCP on 127.0.0.1 (test/bench transport).

    Parameters
    ----------
    channel : int
        Port of the :class:`LoopbackListener` to connect to.
    sock : socket.socket, optional
        An already connected socket (what :meth:`LoopbackListener.accept` passes).
    connect_timeout : float
        Seconds to wait for the connection.

    Attributes
    ----------
    socket : socket.socket
        The link's socket: :func:`ingest.set_receive_buffer` applies to it;
        :func:`ingest.receive_drops` returns None (TCP drops no frame).
    peer_closed : bool
        The other side closed the link; :meth:`recv` then returns None after its timeout.
    """

    def __init__(
        self,
        channel: int,
        *,
        sock: socket.socket | None = None,
        connect_timeout: float = 10.0,
        **kwargs: object,
    ) -> None:
        port = int(channel)
        if sock is None:
            sock = socket.create_connection((LOOPBACK_HOST, port), timeout=connect_timeout)
        sock.settimeout(None)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # frames go out as sent
        self.socket = sock
        self.channel_info = f"loopback {LOOPBACK_HOST}:{port}"
        self.peer_closed = False
        self._pending = b""
        self._queue: collections.deque[can.Message] = collections.deque()
        super().__init__(channel=port, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._write(_pack(msg, time.time()), timeout)

    def send_many(self, msgs: list[can.Message], timeout: float | None = None) -> None:
        """Send `msgs` in one socket write (each stamped now, as it goes on the link)."""
        now = time.time()
        self._write(b"".join([_pack(m, now) for m in msgs]), timeout)

    def _write(self, data: bytes, timeout: float | None) -> None:
        sock = self.socket
        try:
            if timeout is None:  # python-can's default: block until sent
                sock.sendall(data)
            else:
                sock.settimeout(timeout)
                try:
                    sock.sendall(data)
                finally:
                    sock.settimeout(None)
        except TimeoutError as exc:
            raise can.CanOperationError(f"{self.channel_info}: send timed out") from exc
        except OSError as exc:
            raise can.CanOperationError(f"{self.channel_info}: send failed: {exc}") from exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._queue:
            self._fill(timeout)
        if self._queue:
            return self._queue.popleft(), False
        return None, False

    def _fill(self, timeout: float | None) -> None:
        """Wait up to `timeout` s for data and queue every complete frame of one read."""
        if self.peer_closed:
            if timeout:
                time.sleep(timeout)
            return
        ready, _, _ = select.select([self.socket], [], [], timeout)
        if not ready:
            return
        try:
            chunk = self.socket.recv(_READ_SIZE)
        except OSError as exc:
            raise can.CanOperationError(f"{self.channel_info}: receive failed: {exc}") from exc
        if not chunk:
            self.peer_closed = True
            if self._pending:
                log.error("%s: peer closed inside a frame (%d bytes cut)",
                          self.channel_info, len(self._pending))  # fmt: skip
            return
        buf = self._pending + chunk
        n = len(buf) // FRAME_SIZE
        self._pending = buf[n * FRAME_SIZE :]
        if n:
            self._queue.extend(_messages(buf[: n * FRAME_SIZE], self.channel_info))

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self.socket.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.socket.close()


def _pack(m: can.Message, now: float) -> bytes:
    """The link record of `m`, stamped `now`."""
    n = len(m.data)
    if n > 64:
        raise ValueError(f"Expected at most 64 data bytes, got {n} in {m}")
    flags = 0
    for attr, bit in _FLAGS.items():
        if getattr(m, attr):
            flags |= bit
    dlc = m.dlc if m.is_remote_frame else n
    return _RECORD.pack(now, m.arbitration_id, flags, dlc, bytes(m.data))


def _messages(buf: bytes, channel: str) -> list[can.Message]:
    """:class:`can.Message` of each record of `buf` (a whole number of records)."""
    out = []
    for ts, aid, flags, dlc, data in _RECORD.iter_unpack(buf):
        remote = bool(flags & 2)
        out.append(
            can.Message(
                timestamp=ts,
                arbitration_id=aid,
                is_extended_id=bool(flags & 1),
                is_remote_frame=remote,
                is_error_frame=bool(flags & 4),
                is_fd=bool(flags & 8),
                bitrate_switch=bool(flags & 16),
                error_state_indicator=bool(flags & 32),
                dlc=dlc,
                data=None if remote else data[:dlc],
                channel=channel,
                check=False,
            )
        )
    return out
