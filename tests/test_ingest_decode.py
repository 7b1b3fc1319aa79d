"""Vectorised decoding: bit extraction vs cantools, CRC, accounting, round trips."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples, RateSamples
from ingest import (
    Decoder,
    DecodeResult,
    Reason,
    SignalLayout,
    crc8,
    decode_frames,
    default_mapping,
    e2e_crc,
    e2e_crc_rows,
    extract_physical,
    load_mapping,
)
from ingest._reference import decode_frames_reference
from replay.encode import encode_orientations, encode_signals, encode_vectors, merge_batches

FILES = Path(__file__).parent / "files" / "ingest"
BITFIELDS = cantools.database.load_file(str(FILES / "bitfields.dbc"))


def test_crc8_sae_j1850_check_value():
    # Published check value of CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF).
    assert crc8(b"123456789") == 0x4B
    assert crc8(b"") == 0x00  # init 0xFF xor-out 0xFF


def test_e2e_crc_rows_matches_scalar():
    rng = np.random.default_rng(3)
    data = rng.integers(0, 256, (200, 64), dtype=np.uint8)
    for length, crc_byte, data_id in [(8, 0, 0x100), (8, 7, 0xBEEF), (64, 0, 0x210), (64, 5, 0)]:
        rows = e2e_crc_rows(data, length, crc_byte, data_id)
        ref = [e2e_crc(r[:length].tobytes(), crc_byte, data_id) for r in data]
        assert rows.tolist() == ref


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_extraction_identical_to_cantools(data):
    """Every signal layout of bitfields.dbc (Intel/Motorola, signed, unaligned, 64-bit, float)."""
    msg = data.draw(st.sampled_from(BITFIELDS.messages))
    n = data.draw(st.integers(1, 20))
    raw = data.draw(st.binary(min_size=n * msg.length, max_size=n * msg.length))
    arr = np.frombuffer(raw, dtype=np.uint8).reshape(n, msg.length)
    for sig in msg.signals:
        mine = extract_physical(arr, SignalLayout.from_cantools(sig))
        ref = np.array([float(msg.decode(bytes(r), decode_choices=False)[sig.name]) for r in arr])
        # Bit-identical, NaN payloads of float signals included.
        assert np.array_equal(mine, ref, equal_nan=True), sig.name


def _drive(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = 10.0 + np.arange(n) * 0.01
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(size=(n, 3)) * 0.05, axis=0))
    rot = Rotation.from_rotvec(np.clip(rot.as_rotvec(), -1.2, 1.2))  # pitch stays < 90°
    w = rng.normal(size=(n, 3)) * 0.8
    acc = rng.normal(size=(n, 3)) * 5.0
    return t, rot, w, acc


def _all_messages(mapping, n=50, seed=0):
    t, rot, w, acc = _drive(n, seed)
    p = "FD_" if "FD_IMU_QUAT" in mapping.messages else ""
    ori = OrientationSamples(t, rot, "imu")
    batches = [
        encode_orientations(ori, mapping, p + "IMU_QUAT"),
        encode_orientations(ori, mapping, p + "IMU_EULER", start_counter=5),
        encode_orientations(ori, mapping, p + "CAM_POSE"),
        encode_orientations(ori, mapping, p + "SMO_QUAT"),
        encode_vectors(t, w, mapping, p + "IMU_RATE"),
        encode_vectors(t, w, mapping, p + "SMO_RATE"),
        encode_vectors(t, acc, mapping, p + "SMO_ACC"),
    ]
    tag = {"TagId": np.arange(n) % 587, "Ambiguity": np.linspace(0, 1, n)}
    if p:
        batches[2] = encode_orientations(ori, mapping, p + "CAM_POSE", extra=tag)
    else:
        batches.append(encode_signals(mapping, "CAM_POSE_INFO", t, tag))
    return merge_batches(batches), (t, rot, w, acc)


@pytest.mark.parametrize("fd", [False, True])
def test_round_trip_every_message(fd):
    mapping = default_mapping(fd)
    batch, (t, rot, w, acc) = _all_messages(mapping)
    res = decode_frames(batch, mapping)
    res.report.check()
    assert res.report.n_rejected == 0 and res.report.n_decoded == len(batch)
    # Tolerances: half a quantisation step per component. Quaternion 16-bit: 3.05e-5 per
    # component → angle error ≤ ~2×|Δq| ≈ 1.1e-4 rad; FD 1e-9 → 4e-9 rad. Euler 0.006°/1e-6°.
    q_tol, e_tol, w_tol, a_tol = (4e-9, 1e-7, 5e-8, 5e-7) if fd else (1.2e-4, 2.2e-4, 5e-5, 5e-4)
    # FD frames carry a µs sensor timestamp: times within half a microsecond.
    t_tol = 5e-7 if fd else 0.0
    for src in ("imu", "camera", "smoother"):
        assert np.abs(res.orientations[src].times - t).max() <= t_tol
        assert (res.orientations[src].rotations.inv() * rot).magnitude().max() < q_tol
    assert (res.orientations["imu_euler"].rotations.inv() * rot).magnitude().max() < e_tol
    assert np.abs(res.rates["gyro"].rates - w).max() < w_tol
    assert np.abs(res.rates["smoother"].rates - w).max() < w_tol
    assert np.abs(res.accelerations["smoother"].accelerations - acc).max() < a_tol
    info = res.extras["FD_CAM_POSE" if fd else "CAM_POSE_INFO"]
    assert info["TagId"].tolist() == (np.arange(50) % 587).tolist()
    # Signal values are bit-exact against cantools decoding the same bytes.
    ref = decode_frames_reference(batch, mapping)
    assert np.array_equal(res.rates["gyro"].rates, ref.rates["gyro"].rates)
    assert np.array_equal(
        res.orientations["imu"].rotations.as_quat(), ref.orientations["imu"].rotations.as_quat()
    )


def _corrupt(batch, seed):
    rng = np.random.default_rng(seed)
    n = len(batch)
    flip = np.flatnonzero(rng.random(n) < 0.05)
    batch.data[flip, rng.integers(0, 8, flip.size)] ^= np.uint8(1) << rng.integers(
        0, 8, flip.size
    ).astype(np.uint8)
    batch.length[rng.random(n) < 0.02] = 7
    batch.arbitration_id[rng.random(n) < 0.02] = 0x7FF
    batch.timestamps[rng.random(n) < 0.02] -= 1.0
    batch.is_remote[rng.random(n) < 0.01] = True
    return batch


@pytest.mark.parametrize("seed", [1, 2])
def test_fast_path_matches_per_frame_cantools_on_corrupt_stream(seed):
    mapping = default_mapping()
    batch, _ = _all_messages(mapping, n=80, seed=seed)
    batch = _corrupt(batch, seed)
    fast, slow = decode_frames(batch, mapping), decode_frames_reference(batch, mapping)
    fast.report.check()
    assert fast.report.rejected == slow.report.rejected
    assert fast.report.decoded == slow.report.decoded
    assert fast.report.frames_lost == slow.report.frames_lost
    assert sorted(map(str, fast.report.examples)) == sorted(map(str, slow.report.examples))
    assert fast.report.n_rejected > 20  # the corruption really hit
    for src, o in fast.orientations.items():
        assert np.array_equal(o.times, slow.orientations[src].times)
        assert np.array_equal(o.rotations.as_quat(), slow.orientations[src].rotations.as_quat())
    for src, r in fast.rates.items():
        assert np.array_equal(r.rates, slow.rates[src].rates)


def test_counter_jump_repeat_and_frames_lost_exact():
    mapping = default_mapping()
    t = np.arange(10) * 0.01
    w = np.zeros((10, 3))
    counters = np.array([0, 1, 2, 2, 3, 7, 8, 9, 9, 10])  # repeat, jump of 4 (3 lost), repeat
    b = encode_vectors(t, w, mapping, "IMU_RATE", counters=counters)
    res = decode_frames(b, mapping)
    rep = res.report
    assert rep.rejected[("IMU_RATE", Reason.COUNTER_REPEAT)] == 2
    assert rep.rejected[("IMU_RATE", Reason.COUNTER_JUMP)] == 1
    assert rep.frames_lost["IMU_RATE"] == 3
    assert rep.decoded["IMU_RATE"] == 7
    assert np.array_equal(res.rates["gyro"].times, t[[0, 1, 2, 4, 6, 7, 9]])
    msgs = [str(e) for e in rep.examples if e.reason is Reason.COUNTER_JUMP]
    assert msgs == [
        "<encoded IMU_RATE>@frame 5: IMU_RATE: counter jump: counter 3 -> 7 (3 frames lost)"
    ]


def test_counter_state_carries_across_batches():
    mapping = default_mapping()
    dec = Decoder(mapping)
    w = np.zeros((4, 3))
    r1 = dec.decode(encode_vectors(np.arange(4.0), w, mapping, "IMU_RATE", start_counter=14))
    r2 = dec.decode(encode_vectors(np.arange(4.0) + 4, w, mapping, "IMU_RATE", start_counter=3))
    assert r1.report.n_rejected == 0
    # 14,15,0,1 then 3: one frame lost across the batch boundary (the wrap 15→0 is fine).
    assert r2.report.rejected[("IMU_RATE", Reason.COUNTER_JUMP)] == 1
    assert r2.report.frames_lost["IMU_RATE"] == 1
    r3 = dec.decode(encode_vectors(np.arange(2.0), w[:2], mapping, "IMU_RATE", start_counter=7))
    assert r3.report.rejected[("IMU_RATE", Reason.TIMESTAMP_BACKWARDS)] == 2


def test_quaternion_norm_and_range_checks():
    mapping = default_mapping(fd=True)
    t = np.arange(4) * 0.1
    q = {"QW": [1.0, 0.9995, 0.5, 0.0], "QX": [0.0, 0.0, 0.5, 0.0]}
    b = encode_signals(mapping, "FD_IMU_QUAT", t, {k: np.array(v) for k, v in q.items()})
    rep = decode_frames(b, mapping).report
    # ‖q‖ = 1, 0.9995 (inside the 1e-3 tolerance), 0.707 and 0 (rejected).
    assert rep.rejected[("FD_IMU_QUAT", Reason.QUATERNION_NORM)] == 2
    assert rep.decoded["FD_IMU_QUAT"] == 2
    details = [e.detail for e in rep.examples if e.reason is Reason.QUATERNION_NORM]
    assert "|‖q‖ - 1| = 0.293 > 0.001" in details and "|‖q‖ - 1| = 1 > 0.001" in details
    # Classic: |v|² > 1 is impossible for a unit quaternion's vector part.
    m = default_mapping()
    vals = {"QX": np.array([0.8, 0.2]), "QY": np.array([0.8, 0.2]), "QZ": np.array([0.0, 0.0])}
    rep = decode_frames(encode_signals(m, "IMU_QUAT", t[:2], vals), m).report
    assert rep.rejected[("IMU_QUAT", Reason.QUATERNION_NORM)] == 1
    # Out of range: pitch beyond the DBC's ±90°.
    vals = {"Yaw": np.array([0.0, 0.0]), "Pitch": np.array([45.0, 120.0])}
    rep = decode_frames(encode_signals(m, "IMU_EULER", t[:2], vals), m).report
    [ex] = [e for e in rep.examples if e.reason is Reason.OUT_OF_RANGE]
    assert ex.detail == "Pitch=120.0 outside [-90.0, 90.0]"


def test_non_finite_float_signal_rejected():
    mapping = load_mapping(FILES / "bitfields.toml")
    vals = {"F32": np.array([1.0, np.nan, 3.0]), "MotoF32": np.array([0.0, 0.0, np.inf])}
    # encode_signals refuses non-finite values, so write the float bits directly.
    b = encode_signals(mapping, "FLOATS", np.arange(3.0), {"F32": np.array([1.0, 2.0, 3.0])})
    b.data[:, 0:4] = np.frombuffer(vals["F32"].astype("<f4").tobytes(), np.uint8).reshape(3, 4)
    b.data[2, 4:8] = np.frombuffer(np.array([np.inf], ">f4").tobytes(), np.uint8)
    res = decode_frames(b, mapping)
    assert res.report.rejected[("FLOATS", Reason.NON_FINITE)] == 2
    # deg/s → rad/s conversion of the one good frame (F32 = 1 deg/s; MotoF32 = 2·0 + 1).
    assert np.allclose(
        res.rates["float_gyro"].rates, np.deg2rad([[1.0, 1.0, 1.0]]), rtol=0, atol=1e-15
    )


def test_mounting_applied_and_inverted(tmp_path):
    text = (Path(default_mapping().path)).read_text()
    text = text.replace('dbc = "nearcubic.dbc"', f'dbc = "{default_mapping().dbc_path}"')
    text = text.replace(
        'mounting = { quaternion = [1.0, 0.0, 0.0, 0.0], order = "wxyz" }',
        'mounting = { euler = [0, 0, 90], convention = "xyz", units = "deg" }',
    )
    text = text.replace(
        "[messages.IMU_RATE]\n",
        '[messages.IMU_RATE]\nmounting = { euler = [0, 0, 90], convention = "xyz", units = "deg" }'
        "\n",
    )
    p = tmp_path / "mounted.toml"
    p.write_text(text)
    m = load_mapping(p)
    t, rot, w, _ = _drive(20)
    b = merge_batches(
        [
            encode_orientations(OrientationSamples(t, rot), m, "IMU_QUAT"),
            encode_vectors(t, w, m, "IMU_RATE"),
        ]
    )
    # The frames carry sensor-frame values: raw decoding with the identity mapping differs…
    plain = decode_frames(b, default_mapping())
    assert np.abs(plain.rates["gyro"].rates - w).max() > 0.1
    # …and the mounted mapping restores the vehicle frame (16-bit quantisation tolerances).
    res = decode_frames(b, m)
    assert np.abs(res.rates["gyro"].rates - w).max() < 1e-4
    assert (res.orientations["imu"].rotations.inv() * rot).magnitude().max() < 1.2e-4
    # Rate about sensor x = vehicle y for a 90° yaw mounting.
    M = Rotation.from_euler("z", 90, degrees=True)
    assert np.allclose(M.apply([1.0, 0, 0]), [0, 1, 0], atol=1e-12)


def test_report_formatting_and_concatenate():
    mapping = default_mapping()
    t = np.arange(6) * 0.01
    b = encode_vectors(
        t, np.zeros((6, 3)), mapping, "IMU_RATE", counters=np.array([0, 1, 1, 2, 5, 6])
    )
    r = decode_frames(b, mapping)
    text = r.report.format()
    assert text.splitlines()[0] == "read 6 frames: decoded 4, rejected 2"
    assert "  rejected IMU_RATE                     1  counter repeat" in text
    assert "(2 lost by counter gaps)" in text
    both = DecodeResult.concatenate([r, r])
    assert both.report.read == 12 and len(both.rates["gyro"]) == 8
    both.report.check()
    assert isinstance(both.rates["gyro"], RateSamples)


# --- sensor time of the shipped classic set ---------------------------------------------------

#: Start 0.5 s before the IMU clock's 2^32 µs wrap (71.6 min), so every drive crosses it.
WRAP_T0 = 2**32 * 1e-6 - 0.5


def _sensor_timed_stream(mapping, n=200, seed=3):
    """IMU_QUAT + IMU_RATE (with their time frames) at 100 Hz; bus clock = sample time +
    a growing player lateness of up to 50 ms (a loaded host), frames still in order."""
    t = WRAP_T0 + 0.01 * np.arange(n)
    rot = Rotation.from_rotvec(np.outer(np.linspace(0, 2, n), [0.1, 0.2, 1.0]))
    w = np.tile([0.1, -0.2, 0.3], (n, 1))
    batch = merge_batches(
        [
            encode_orientations(OrientationSamples(t, rot, "imu"), mapping, "IMU_QUAT"),
            encode_vectors(t + 0.002, w, mapping, "IMU_RATE"),
        ]
    )
    rng = np.random.default_rng(seed)
    lateness = np.maximum.accumulate(rng.uniform(0, 0.05, len(batch)))
    batch.timestamps[:] = batch.timestamps + lateness
    return batch, t, rot


def test_shipped_sensor_time_survives_lateness_and_wrap():
    mapping = default_mapping(timestamps="sensor")
    assert mapping.messages["IMU_QUAT"].sensor_time == "IMU_QUAT_TIME.T"
    assert mapping.messages["IMU_QUAT"].sensor_time_wrap == pytest.approx(2**32 * 1e-6)
    batch, t, rot = _sensor_timed_stream(mapping)
    assert len(batch) == 4 * 200  # each sample frame follows its time frame
    res = decode_frames(batch, mapping)
    assert res.report.n_rejected == 0
    assert res.report.decoded["IMU_QUAT_TIME"] == 200 == res.report.decoded["IMU_QUAT"]
    # microsecond ticks: sample times within half a microsecond, lateness gone, wrap undone
    assert np.abs(res.orientations["imu"].times - t).max() <= 5e-7
    assert np.abs(res.rates["gyro"].times - (t + 0.002)).max() <= 5e-7
    assert (res.orientations["imu"].rotations.inv() * rot).magnitude().max() < 1.2e-4
    # the receive times of the samples give the player's lateness back (0 to 50 ms)
    lateness = res.receive_times["IMU_QUAT"] - res.orientations["imu"].times
    assert 0 <= lateness.min() and lateness.max() <= 0.05 + 5e-7
    # live batches of 7 frames give the same samples
    dec = Decoder(mapping)
    parts = [
        dec.decode(batch.select(np.arange(i, min(i + 7, len(batch)))))
        for i in range(0, len(batch), 7)
    ]
    joined = DecodeResult.concatenate(parts)
    assert joined.report.decoded == res.report.decoded and joined.report.n_rejected == 0
    assert np.array_equal(joined.orientations["imu"].times, res.orientations["imu"].times)
    assert np.array_equal(joined.receive_times["IMU_QUAT"], res.receive_times["IMU_QUAT"])


def test_receive_time_default_reads_time_frames_and_sends_none():
    receive = default_mapping()
    assert receive.timestamps == "receive" and receive.messages["IMU_QUAT"].sensor_time is None
    batch, t, _ = _sensor_timed_stream(default_mapping(timestamps="sensor"))
    res = decode_frames(batch, receive)
    assert res.report.n_rejected == 0 and res.report.decoded["IMU_QUAT_TIME"] == 200
    quat = batch.arbitration_id == receive.messages["IMU_QUAT"].frame_id
    assert np.array_equal(res.orientations["imu"].times, batch.timestamps[quat])
    # the encoder under receive time sends the sample frames only (old recordings unchanged)
    plain = encode_orientations(
        OrientationSamples(t, Rotation.identity(t.size), "imu"), receive, "IMU_QUAT"
    )
    assert set(plain.arbitration_id.tolist()) == {0x100}


def test_sensor_time_backwards_and_implausible_rejected_alone():
    mapping = default_mapping(timestamps="sensor")
    n = 50
    t = 100.0 + 0.01 * np.arange(n)
    st = t.copy()
    st[10] = t[10] + 300.0  # garbage: 300 s ahead of the bus clock
    st[20] = t[20] - 0.5  # half a second back: not a wrap (< 2147 s), a step backwards
    batch = encode_vectors(
        t, np.zeros((n, 3)), mapping, "IMU_RATE", extra={"IMU_RATE_TIME.T": st * 1e6}
    )
    res = decode_frames(batch, mapping)
    assert res.report.rejected == {
        ("IMU_RATE", Reason.SENSOR_TIME_IMPLAUSIBLE): 1,
        ("IMU_RATE", Reason.TIMESTAMP_BACKWARDS): 1,
    }
    # µs ticks: within half a microsecond
    np.testing.assert_allclose(res.rates["gyro"].times, np.delete(t, [10, 20]), rtol=0, atol=5e-7)
