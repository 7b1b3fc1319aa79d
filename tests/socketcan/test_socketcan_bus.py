"""python-can's ``socketcan`` interface over a real kernel ``vcan0``, back to back.

These check what the kernel's CAN stack does and the ``virtual`` bus does not: classic and
CAN FD framing through ``struct can(fd)_frame``, kernel-side ID filters, kernel receive
timestamps, the broadcast manager, and delivery between separate processes.

They need ``vcan0`` (MTU 72, up); see ``conftest.py`` for how they run in CI.
"""

from __future__ import annotations

import multiprocessing
import os
import select
import socket
import statistics
import struct
import time

import can
import numpy as np
import pytest
from can.interfaces.socketcan.socketcan import capture_message

pytestmark = pytest.mark.socketcan

# Generous per-frame receive timeout: under QEMU/TCG the guest runs ~15x slower than the host
# and shares 2 cores with other work; a frame on vcan arrives in microseconds when it arrives.
RECV_TIMEOUT_S = 5.0
# Silence after which a socket's receive queue is taken as complete (no more frames coming).
QUIET_S = 0.5
CANFD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def _recv(bus: can.BusABC) -> can.Message:
    msg = bus.recv(timeout=RECV_TIMEOUT_S)
    assert msg is not None, f"no frame on {bus.channel_info} within {RECV_TIMEOUT_S} s"
    return msg


def _assert_same_frame(got: can.Message, sent: can.Message) -> None:
    assert got.arbitration_id == sent.arbitration_id
    assert got.is_extended_id == sent.is_extended_id
    assert got.is_remote_frame == sent.is_remote_frame
    assert got.is_fd == sent.is_fd
    assert got.dlc == sent.dlc
    assert bytes(got.data) == bytes(sent.data)
    if sent.is_fd:
        assert got.bitrate_switch == sent.bitrate_switch
        assert got.error_state_indicator == sent.error_state_indicator
    assert not got.is_error_frame
    assert got.channel == "vcan0"


def _drain_raw(sock: socket.socket) -> list[can.Message]:
    """Every frame queued on the raw socket, read below python-can's software filtering."""
    frames = []
    while select.select([sock], [], [], QUIET_S)[0]:
        msg = capture_message(sock)
        assert msg is not None
        frames.append(msg)
    return frames


def test_classic_frames_round_trip(open_bus):
    tx = open_bus()
    rx = open_bus()
    sent = [
        can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDE01, data=b"\xde\xad\xbe", is_extended_id=True),
        can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x000, data=b"\xff" * 8, is_extended_id=False),
        can.Message(arbitration_id=0x1FFFFFFF, data=b"\x01", is_extended_id=True),
        can.Message(arbitration_id=0x456, is_remote_frame=True, dlc=4, is_extended_id=False),
    ]
    for msg in sent:
        tx.send(msg)
    for msg in sent:
        _assert_same_frame(_recv(rx), msg)
    # The sender does not see its own frames unless it asks to.
    assert tx.recv(timeout=QUIET_S) is None


def test_receive_own_messages(open_bus):
    tx = open_bus(receive_own_messages=True)
    msg = can.Message(arbitration_id=0x321, data=b"echo", is_extended_id=False)
    tx.send(msg)
    echo = _recv(tx)
    _assert_same_frame(echo, msg)
    # The kernel flags frames sent from this host with MSG_DONTROUTE; python-can maps that to
    # is_rx=False, for the echo on the sending socket.
    assert not echo.is_rx


def test_fd_frames_round_trip(vcan0_fd, open_bus):
    rng = np.random.default_rng(20240611)
    tx = open_bus(fd=True)
    rx = open_bus(fd=True)
    sent = []
    for i, length in enumerate(CANFD_LENGTHS):
        extended = bool(i % 2)
        sent.append(
            can.Message(
                arbitration_id=int(rng.integers(0, 0x1FFFFFFF if extended else 0x7FF)),
                is_extended_id=extended,
                data=rng.integers(0, 256, size=length, dtype=np.uint8).tobytes(),
                is_fd=True,
                bitrate_switch=bool(i % 3 == 0),
                error_state_indicator=bool(i % 4 == 1),
            )
        )
    for msg in sent:
        tx.send(msg)
    for msg in sent:
        got = _recv(rx)
        _assert_same_frame(got, msg)
        assert got.dlc == len(msg.data) == len(got.data)


def test_fd_frames_reach_only_fd_sockets(vcan0_fd, open_bus):
    tx = open_bus(fd=True)
    rx_fd = open_bus(fd=True)
    rx_classic = open_bus(fd=False)
    classic = can.Message(arbitration_id=0x10, data=b"classic", is_extended_id=False)
    fd = can.Message(arbitration_id=0x11, data=bytes(range(64)), is_fd=True, is_extended_id=False)
    tx.send(fd)
    tx.send(classic)
    # An FD socket gets both, the classic one still as a classic frame.
    _assert_same_frame(_recv(rx_fd), fd)
    _assert_same_frame(_recv(rx_fd), classic)
    # A socket without CAN_RAW_FD_FRAMES never sees the FD frame: the kernel drops it there.
    assert [m.arbitration_id for m in _drain_raw(rx_classic.socket)] == [0x10]


def test_kernel_filters(open_bus):
    # Standard IDs 0x100..0x1FF only: mask 0x700 compares the top three of the 11 ID bits.
    rx = open_bus(can_filters=[{"can_id": 0x100, "can_mask": 0x700, "extended": False}])
    everything = open_bus()
    tx = open_bus()
    sent = [
        (0x0FF, False),
        (0x100, False),
        (0x17F, False),
        (0x200, False),
        (0x100, True),  # same number, extended: the filter's `extended: False` rejects it
        (0x1FF, False),
    ]
    for arbitration_id, extended in sent:
        tx.send(can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=b"f"))
    assert [(m.arbitration_id, m.is_extended_id) for m in _drain_raw(everything.socket)] == sent
    # Read the raw socket, not rx.recv(): python-can would filter in software too, and this
    # must show the kernel's filter.
    assert [m.arbitration_id for m in _drain_raw(rx.socket)] == [0x100, 0x17F, 0x1FF]

    # Replacing the filters at run time: now only extended 0x18DAF1xx.
    rx.set_filters([{"can_id": 0x18DAF100, "can_mask": 0x1FFFFF00, "extended": True}])
    for arbitration_id, extended in [(0x18DAF110, True), (0x18DAF210, True), (0x100, False)]:
        tx.send(can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=b"g"))
    assert [m.arbitration_id for m in _drain_raw(rx.socket)] == [0x18DAF110]


def test_timestamps_are_kernel_wall_clock_and_monotonic(open_bus):
    n_frames = 200
    tx = open_bus()
    rx = open_bus()
    before = time.time()
    for i in range(n_frames):
        tx.send(can.Message(arbitration_id=0x200, data=struct.pack("<I", i), is_extended_id=False))
    received = [_recv(rx) for _ in range(n_frames)]
    after = time.time()
    stamps = np.array([m.timestamp for m in received])
    assert [struct.unpack("<I", m.data)[0] for m in received] == list(range(n_frames))
    # Kernel receive timestamps (SO_TIMESTAMPNS, CLOCK_REALTIME) in arrival order never go back.
    assert np.all(np.diff(stamps) >= 0), f"timestamps went backwards: {np.diff(stamps).min()}"
    # Same clock as time.time(); 1 ms allows for the float conversion (~0.2 µs at 1.7e9 s) and
    # the kernel's and Python's different reads of the clock; far below the test's duration.
    tolerance = 1e-3
    assert before - tolerance <= stamps[0] and stamps[-1] <= after + tolerance


def test_broadcast_manager_periodic_send(open_bus):
    period = 0.02
    n_frames = 15
    tx = open_bus()
    rx = open_bus(can_filters=[{"can_id": 0x555, "can_mask": 0x7FF, "extended": False}])
    msg = can.Message(arbitration_id=0x555, data=b"cyclic", is_extended_id=False)
    task = tx.send_periodic(msg, period)
    try:
        received = [_recv(rx) for _ in range(n_frames)]
    finally:
        task.stop()
    for got in received:
        _assert_same_frame(got, msg)
    # The kernel's BCM sends on an hrtimer and stamps each frame; the median interval is robust
    # to a few late ticks when the emulated CPU is descheduled. ±50 % still tells a 20 ms period
    # from the 10 ms or 40 ms that a unit mix-up (ms vs s, period halved/doubled) would give.
    median = statistics.median(np.diff([m.timestamp for m in received]))
    assert period * 0.5 < median < period * 1.5, f"median interval {median * 1e3:.2f} ms"
    # Stopped means stopped: nothing after the task's frames already in flight.
    time.sleep(3 * period)
    while rx.recv(timeout=0) is not None:
        pass
    assert rx.recv(timeout=5 * period) is None


# Frames exchanged between processes; enough to overflow a default receive buffer
# (~212 KiB, a few hundred frames) if the reader lagged and nothing sized it.
N_PROCESS_FRAMES = 2000
PROCESS_ID = 0x300
# Room for all N_PROCESS_FRAMES queued at once (a frame's skb costs well under 1 KiB), so a
# reader slowed down by emulation loses nothing however the two processes are scheduled.
RECEIVE_BUFFER_BYTES = 4 * 2**20
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)


def _send_numbered_frames(channel: str, n_frames: int, arbitration_id: int) -> None:
    """Child process: its own bus and socket, frames numbered 0..n-1 in the payload."""
    bus = can.Bus(interface="socketcan", channel=channel)
    try:
        for i in range(n_frames):
            payload = struct.pack("<II", i, os.getpid())
            bus.send(can.Message(arbitration_id=arbitration_id, data=payload, is_extended_id=False))
    finally:
        bus.shutdown()


def test_frames_between_processes_none_lost(open_bus, vcan0):
    rx = open_bus(can_filters=[{"can_id": PROCESS_ID, "can_mask": 0x7FF, "extended": False}])
    option = SO_RCVBUFFORCE if os.geteuid() == 0 else socket.SO_RCVBUF
    rx.socket.setsockopt(socket.SOL_SOCKET, option, RECEIVE_BUFFER_BYTES)
    # fork: the child inherits the imported modules instead of importing numpy, scipy and
    # python-can again, which takes tens of seconds under emulation. It opens its own socket.
    ctx = multiprocessing.get_context("fork")
    child = ctx.Process(target=_send_numbered_frames, args=(vcan0, N_PROCESS_FRAMES, PROCESS_ID))
    child.start()
    try:
        received = [_recv(rx) for _ in range(N_PROCESS_FRAMES)]
    finally:
        child.join(timeout=60)
    assert child.exitcode == 0
    numbers, pids = zip(*(struct.unpack("<II", m.data) for m in received), strict=True)
    assert list(numbers) == list(range(N_PROCESS_FRAMES)), "frames lost, duplicated or reordered"
    assert set(pids) == {child.pid} and child.pid != os.getpid()
    assert rx.recv(timeout=QUIET_S) is None, "more frames than were sent"
