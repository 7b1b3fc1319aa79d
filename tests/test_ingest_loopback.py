"""LoopbackBus: a python-can link between two processes over 127.0.0.1 (test/bench transport).

Back to back across processes: every frame arrives, in order, equal field by field; the
other direction works on the same link; the socket helpers of ingest apply to it.
"""

import multiprocessing
import socket

import can
import numpy as np
import pytest

from ingest import LOOPBACK_HOST, LoopbackBus, LoopbackListener, receive_drops, set_receive_buffer

#: Frames sent by the child: enough to span many socket reads (~800 frames each) and to fill
#: the kernel's socket buffers several times over while the parent is not reading.
N_FRAMES = 20_000
#: Seconds a test waits for the other process at most (a busy 2-core machine; never reached
#: when things work, so no result depends on it).
PATIENCE_S = 60.0


def _frames(n: int, seed: int = 3) -> list[can.Message]:
    """Classic, extended, remote, FD (with BRS/ESI) and error frames of random content."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        kind = i % 5
        if kind == 3:
            size = int(rng.choice([0, 8, 12, 16, 20, 24, 32, 48, 64]))
        else:
            size = int(rng.integers(0, 9))
        data = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        out.append(
            can.Message(
                arbitration_id=int(rng.integers(0, 1 << 29 if kind == 1 else 1 << 11)),
                is_extended_id=kind == 1,
                is_remote_frame=kind == 2,
                dlc=int(rng.integers(0, 9)) if kind == 2 else None,
                data=None if kind == 2 else data,
                is_fd=kind == 3,
                bitrate_switch=kind == 3 and i % 2 == 0,
                error_state_indicator=kind == 3 and i % 3 == 0,
                is_error_frame=kind == 4,
            )
        )
    return out


def _key(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.is_fd,
            m.bitrate_switch, m.error_state_indicator, m.dlc, bytes(m.data))  # fmt: skip


def _child_send(port: int, n: int, echo: bool) -> None:
    bus = LoopbackBus(port)
    try:
        frames = _frames(n)
        # One by one (as the player sends), then the rest in writes of 100 frames.
        half = n // 2
        for m in frames[:half]:
            bus.send(m)
        for i in range(half, n, 100):
            bus.send_many(frames[i : i + 100])
        if echo:  # read back what the parent sends and return it unchanged
            got = 0
            while got < n:
                m = bus.recv(timeout=PATIENCE_S)
                assert m is not None
                bus.send(m)
                got += 1
    finally:
        bus.shutdown()


def _run_child(port: int, n: int, echo: bool) -> multiprocessing.Process:
    ctx = multiprocessing.get_context("spawn")
    p = ctx.Process(target=_child_send, args=(port, n, echo), daemon=True)
    p.start()
    return p


def test_frames_cross_processes_in_order_without_loss():
    sent = _frames(N_FRAMES)
    with LoopbackListener() as listener:
        child = _run_child(listener.port, N_FRAMES, echo=False)
        bus = listener.accept(timeout=PATIENCE_S)
        try:
            got = [bus.recv(timeout=PATIENCE_S) for _ in range(N_FRAMES)]
            assert bus.recv(timeout=1.0) is None  # nothing more than was sent
            assert bus.peer_closed
        finally:
            bus.shutdown()
        child.join(PATIENCE_S)
    assert child.exitcode == 0
    assert None not in got
    assert [_key(m) for m in got] == [_key(m) for m in sent]
    ts = np.array([m.timestamp for m in got])
    assert np.all(np.diff(ts) >= 0)  # stamped as they went on the link, in order


def test_both_directions_and_socket_helpers():
    n = 2000
    sent = _frames(n, seed=3)
    with LoopbackListener() as listener:
        child = _run_child(listener.port, n, echo=True)
        bus = listener.accept(timeout=PATIENCE_S)
        try:
            assert isinstance(bus.socket, socket.socket)
            assert bus.socket.getpeername()[0] == LOOPBACK_HOST
            assert set_receive_buffer(bus, 1 << 20) >= 1 << 20  # unprivileged: rmem_max
            first = [bus.recv(timeout=PATIENCE_S) for _ in range(n)]
            for m in first:
                bus.send(m)
            echoed = [bus.recv(timeout=PATIENCE_S) for _ in range(n)]
            # TCP loses no frame (checked frame by frame below); its sk_drops counts segments
            # sent again, so the kernel drop counter does not apply to this bus.
            assert receive_drops(bus) is None
        finally:
            bus.shutdown()
        child.join(PATIENCE_S)
    assert child.exitcode == 0
    assert [_key(m) for m in echoed] == [_key(m) for m in sent]
    assert [_key(m) for m in first] == [_key(m) for m in sent]


def test_binds_loopback_only_and_errors_are_precise():
    with LoopbackListener() as listener:
        assert listener._sock.getsockname()[0] == LOOPBACK_HOST
        with pytest.raises(can.CanTimeoutError, match=rf"127\.0\.0\.1:{listener.port}"):
            listener.accept(timeout=0.01)
    with pytest.raises(ValueError, match="Expected `port` in \\[0, 65535\\], got 70000"):
        LoopbackListener(70000)


def test_oversized_frame_is_refused_and_nothing_is_sent():
    with LoopbackListener() as listener:
        a = LoopbackBus(listener.port)  # the kernel queues the connection until accepted
        b = listener.accept(timeout=PATIENCE_S)
        try:
            big = can.Message(arbitration_id=1, data=bytes(65), is_fd=True, check=False)
            with pytest.raises(ValueError, match="Expected at most 64 data bytes, got 65"):
                a.send_many([can.Message(arbitration_id=2, data=b"\x01"), big])
            a.send(can.Message(arbitration_id=3, data=b"\x02"))
            got = b.recv(timeout=PATIENCE_S)
            assert (got.arbitration_id, bytes(got.data)) == (3, b"\x02")  # the batch sent none
        finally:
            a.shutdown()
            b.shutdown()
