"""Live input on real python-can virtual buses."""

from __future__ import annotations

import threading
import uuid

import can
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples
from ingest import (
    BusError,
    BusReader,
    DecodeResult,
    FrameBatch,
    decode_frames,
    default_mapping,
    encode_orientations,
    encode_vectors,
    make_bus,
    merge_batches,
)


def _channel() -> str:
    return f"nearcubic-test-{uuid.uuid4().hex}"


def test_bus_reader_decodes_sent_frames_with_bus_timestamps():
    mapping = default_mapping()
    n = 120
    t = np.arange(n) * 0.001
    rng = np.random.default_rng(5)
    rot = Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.2)
    batch = merge_batches(
        [
            encode_orientations(OrientationSamples(t, rot), mapping, "IMU_QUAT"),
            encode_vectors(t, rng.normal(size=(n, 3)) * 0.5, mapping, "IMU_RATE"),
        ]
    )
    msgs = batch.to_messages()
    msgs[10].data[3] ^= 0xFF  # one CRC failure
    ch = _channel()
    with make_bus("virtual", ch) as rx, can.Bus(interface="virtual", channel=ch) as tx:
        reader = BusReader(rx, mapping, timeout=0.05, batch_size=50)
        sender = threading.Thread(target=lambda: [tx.send(m) for m in msgs])
        sender.start()
        results = list(reader.batches(max_frames=len(msgs), idle_timeout=2.0))
        sender.join()
    assert reader.frames == len(msgs)
    assert len(results) >= len(msgs) // 50  # batches of at most 50
    reader.report.check()
    # The corrupted frame fails its CRC, so the next IMU_QUAT frame sees a counter gap of one
    # and is rejected too (max_counter_delta = 1 in the shipped mapping).
    assert reader.report.n_decoded == len(msgs) - 2
    assert reader.report.by_reason() == {"checksum failure": 1, "counter jump": 1}
    assert reader.report.frames_lost == {"IMU_QUAT": 1}
    res = DecodeResult.concatenate(results)
    # The virtual bus stamps frames on send (time.time()): times come from the bus, increasing.
    assert np.all(np.diff(res.orientations["imu"].times) >= 0)
    assert res.orientations["imu"].times[0] > 1e9
    # Values bit-exact against decoding the same (corrupted) frames from a log-like batch.
    direct = decode_frames(FrameBatch.from_messages(msgs), mapping)
    assert np.array_equal(
        res.orientations["imu"].rotations.as_quat(),
        direct.orientations["imu"].rotations.as_quat(),
    )
    assert np.array_equal(res.rates["gyro"].rates, direct.rates["gyro"].rates)


def test_bus_reader_idle_timeout_and_errors():
    ch = _channel()
    with can.Bus(interface="virtual", channel=ch) as rx:
        reader = BusReader(rx, default_mapping(), timeout=0.02)
        assert list(reader.batches(idle_timeout=0.1)) == []
        with pytest.raises(ValueError, match="Expected `timeout` > 0 s, got 0"):
            BusReader(rx, default_mapping(), timeout=0)
    with pytest.raises(BusError, match="cannot open CAN bus \\(interface='no-such-interface'"):
        make_bus(interface="no-such-interface", channel="x")
