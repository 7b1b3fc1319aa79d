"""Companion signals (heading in another message, a timestamp message), validity bits and
sensor time (wrap-around, implausible values), on cantools-encoded frames of the fixture
tests/files/dbc/acme_ins.dbc: heading in ACME_HEADING, pitch/roll in ACME_PITCH_ROLL, the
sensor clock in ACME_TIME, as vendors split them.
"""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ingest import (
    Decoder,
    DecodeResult,
    FrameBatch,
    MappingError,
    Reason,
    decode_frames,
    load_mapping,
)

DBC = Path(__file__).parent / "files" / "dbc" / "acme_ins.dbc"
MAPPING = f"""format = "nearcubic-mapping"
version = 1
dbc = "{DBC}"
timestamps = "sensor"

[messages.ACME_PITCH_ROLL]
kind = "attitude"
signals = ["ACME_HEADING.Heading", "Pitch", "Roll"]
euler_convention = "ZYX"
counter = "Counter"
valid = ["Valid_Pitch", "Valid_Roll", "ACME_HEADING.Valid_Heading"]
sensor_time = {{ signal = "ACME_TIME.TimeStamp", units = "us", wrap = true }}

[messages.ACME_RATES]
kind = "angular_rate"
signals = ["RollRate", "PitchRate", "YawRate"]
counter = "Counter"
valid = ["Valid_Rates"]
sensor_time = {{ signal = "ACME_TIME.TimeStamp", units = "us", wrap = true }}
"""
N = 60
#: The sensor clock starts 0.1 s before its 2^32 µs wrap, so the drive crosses it.
T0 = 2**32 * 1e-6 - 0.1
#: Bus (receive) clock = sensor clock + this offset + jitter.
BUS_OFFSET = 1000.0


def _mapping(tmp_path, text: str = MAPPING):
    p = tmp_path / "acme.toml"
    p.write_text(text, encoding="utf-8")
    return load_mapping(p)


def _drive(seed: int = 1):
    rng = np.random.default_rng(seed)
    t = T0 + 0.01 * np.arange(N)
    ypr = np.column_stack(
        [np.linspace(-170, 170, N), 10 * np.sin(t - T0), 20 * np.cos(t - T0)]
    )  # degrees
    ypr = np.round(ypr / 0.01) * 0.01  # the DBC's resolution, so the truth is exact
    rates = np.round(rng.uniform(-200, 200, (N, 3)) / 0.01) * 0.01
    return t, ypr, rates


def _frames(t, ypr, rates, *, faults=()):
    """One cycle per sample: ACME_TIME, ACME_HEADING, ACME_RATES, ACME_PITCH_ROLL."""
    db = cantools.database.load_file(str(DBC), encoding="utf-8")
    m = {
        name: db.get_message_by_name(name)
        for name in ("ACME_TIME", "ACME_HEADING", "ACME_RATES", "ACME_PITCH_ROLL")
    }
    faults = dict(faults)
    rng = np.random.default_rng(7)
    out = []
    bus = -np.inf
    for k in range(t.size):
        stamp = round(t[k] * 1e6) % 2**32
        if faults.get(k) == "garbage_time":
            stamp = (stamp + 500_000_000) % 2**32  # 500 s off
        sigs = {
            "ACME_TIME": {"TimeStamp": stamp},
            "ACME_HEADING": {
                "Valid_Heading": 0 if faults.get(k) == "heading_invalid" else 1,
                "Heading": ypr[k, 0] % 360,
            },
            "ACME_RATES": {
                "Counter": k % 16,
                "Valid_Rates": 1,
                "B7": 1,
                "RollRate": rates[k, 0],
                "PitchRate": rates[k, 1],
                "YawRate": rates[k, 2],
            },
            "ACME_PITCH_ROLL": {
                "Counter": k % 16,
                "Valid_Pitch": 0 if faults.get(k) == "pitch_invalid" else 1,
                "Valid_Roll": 1,
                "Pitch": ypr[k, 1],
                "Roll": ypr[k, 2],
                "Accuracy_Attitude": 0.1,
            },
        }
        # receive lateness up to 20 ms (a loaded host), frames still in sending order
        bus = max(bus + 1e-4, t[k] + BUS_OFFSET + rng.uniform(0, 0.02))
        for name, values in sigs.items():
            if name == "ACME_HEADING" and faults.get(k) == "heading_lost":
                continue
            out.append(
                can.Message(
                    timestamp=bus,
                    arbitration_id=m[name].frame_id,
                    is_extended_id=False,
                    data=m[name].encode(values),
                )
            )
            bus += 1e-4
    return FrameBatch.from_messages(out, origin="acme")


def _truth_rotation(ypr):
    return Rotation.from_euler("ZYX", ypr, degrees=True)


def test_split_heading_and_timestamp_message_joined(tmp_path):
    mapping = _mapping(tmp_path)
    t, ypr, rates = _drive()
    res = decode_frames(_frames(t, ypr, rates), mapping)
    rep = res.report
    assert rep.read == 4 * N and rep.n_rejected == 0
    assert rep.decoded == {"ACME_TIME": N, "ACME_HEADING": N, "ACME_RATES": N, "ACME_PITCH_ROLL": N}
    att = res.orientations["imu"]
    # sensor time, unwrapped across the 2^32 µs wrap, not the bus time (1000 s later + jitter);
    # microsecond ticks, so equal to float rounding of t
    np.testing.assert_allclose(att.times, t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.rates["gyro"].times, t, rtol=0, atol=1e-9)
    assert np.max((att.rotations * _truth_rotation(ypr).inv()).magnitude()) < 1e-9
    np.testing.assert_allclose(res.rates["gyro"].rates, np.deg2rad(rates), atol=1e-12)


def test_invalid_lost_and_implausible_frames_rejected_alone(tmp_path):
    mapping = _mapping(tmp_path)
    t, ypr, rates = _drive()
    faults = {5: "pitch_invalid", 7: "heading_invalid", 10: "heading_lost", 20: "garbage_time"}
    batch = _frames(t, ypr, rates, faults=faults)
    res = decode_frames(batch, mapping)
    rep = res.report
    assert rep.read == 4 * N - 1 == rep.n_decoded + rep.n_rejected
    assert rep.decoded == {
        "ACME_TIME": N,
        "ACME_HEADING": N - 1,
        "ACME_RATES": N - 1,
        "ACME_PITCH_ROLL": N - 4,
    }
    assert rep.rejected == {
        ("ACME_PITCH_ROLL", Reason.FLAGGED_INVALID): 2,
        ("ACME_PITCH_ROLL", Reason.NO_COMPANION): 1,
        ("ACME_PITCH_ROLL", Reason.SENSOR_TIME_IMPLAUSIBLE): 1,
        ("ACME_RATES", Reason.SENSOR_TIME_IMPLAUSIBLE): 1,
    }
    details = {(e.message, e.reason): e.detail for e in rep.examples}
    assert details[("ACME_PITCH_ROLL", Reason.NO_COMPANION)] == (
        "no ACME_HEADING frame since the previous ACME_PITCH_ROLL frame"
    )
    flagged = [e.detail for e in rep.examples if e.reason == Reason.FLAGGED_INVALID]
    assert flagged == [
        "Valid_Pitch=0, valid: non-zero",
        "ACME_HEADING.Valid_Heading=0, valid: non-zero",
    ]
    assert details[("ACME_RATES", Reason.SENSOR_TIME_IMPLAUSIBLE)].endswith(
        "s is +500 s off the bus clock (max_skew 10 s)"
    )
    keep = np.setdiff1d(np.arange(N), [5, 7, 10, 20])
    np.testing.assert_allclose(res.orientations["imu"].times, t[keep], rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        res.rates["gyro"].times, t[np.setdiff1d(np.arange(N), [20])], rtol=0, atol=1e-9
    )


@pytest.mark.parametrize("chunk", [1, 3, 7, 50])
def test_batches_decode_like_one(tmp_path, chunk):
    """Companion tails, clock wraps and counters carry over between live batches."""
    mapping = _mapping(tmp_path)
    t, ypr, rates = _drive()
    faults = {5: "pitch_invalid", 10: "heading_lost", 20: "garbage_time"}
    batch = _frames(t, ypr, rates, faults=faults)
    whole = decode_frames(batch, mapping)
    dec = Decoder(mapping)
    parts = [
        dec.decode(batch.select(np.arange(i, min(i + chunk, len(batch)))))
        for i in range(0, len(batch), chunk)
    ]
    joined = DecodeResult.concatenate(parts)
    assert joined.report.decoded == whole.report.decoded
    assert joined.report.rejected == whole.report.rejected
    np.testing.assert_array_equal(joined.orientations["imu"].times, whole.orientations["imu"].times)
    np.testing.assert_array_equal(joined.rates["gyro"].times, whole.rates["gyro"].times)


def test_stale_companion_rejected(tmp_path):
    mapping = _mapping(
        tmp_path,
        MAPPING.replace('valid = ["Valid_Pitch"', 'join_max_age = 0.00005\nvalid = ["Valid_Pitch"'),
    )
    t, ypr, rates = _drive()
    res = decode_frames(_frames(t, ypr, rates), mapping)
    # ACME_HEADING is sent 2e-4 s before ACME_PITCH_ROLL: older than 5e-5 s
    assert res.report.rejected[("ACME_PITCH_ROLL", Reason.NO_COMPANION)] == N
    ex = next(e for e in res.report.examples if e.reason == Reason.NO_COMPANION)
    assert ex.detail.startswith("latest ACME_") and ex.detail.endswith("s old > 5e-05 s")


def test_receive_timestamps_option(tmp_path):
    mapping = _mapping(tmp_path, MAPPING.replace('timestamps = "sensor"', 'timestamps = "receive"'))
    assert mapping.messages["ACME_RATES"].sensor_time is None
    t, ypr, rates = _drive()
    batch = _frames(t, ypr, rates)
    res = decode_frames(batch, mapping)
    assert res.report.n_rejected == 0
    rate_frames = batch.arbitration_id == 1282
    np.testing.assert_array_equal(res.rates["gyro"].times, batch.timestamps[rate_frames])


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            'signals = ["ACME_HEADING.Heading"',
            'signals = ["ACME_NOPE.Heading"',
            "[messages.ACME_PITCH_ROLL]: `signals` 'ACME_NOPE.Heading': no message 'ACME_NOPE' in"
            " the DBC",
        ),
        (
            'signals = ["ACME_HEADING.Heading"',
            'signals = ["ACME_HEADING.Course"',
            "[messages.ACME_PITCH_ROLL]: `signals` signal 'Course' is not in DBC message"
            " ACME_HEADING (Valid_Heading, Heading)",
        ),
        (
            'units = "us", wrap = true }}\n\n[messages.ACME_RATES]',
            'units = "us", wrap = 1 }}\n\n[messages.ACME_RATES]',
            "[messages.ACME_PITCH_ROLL]: `sensor_time` wrap must be true or false, got 1",
        ),
        (
            'valid = ["Valid_Rates"]',
            'valid = [{ signal = "Valid_Rates" }]',
            "[messages.ACME_RATES]: `valid` entries must be a signal name or { signal = NAME,"
            " values = [...] }, got {'signal': 'Valid_Rates'}",
        ),
    ],
)
def test_join_mapping_errors(tmp_path, old, new, message):
    text = MAPPING
    old, new = old.replace("}}", "}"), new.replace("}}", "}")
    assert old in text
    p = tmp_path / "acme.toml"
    p.write_text(text.replace(old, new), encoding="utf-8")
    with pytest.raises(MappingError) as e:
        load_mapping(p)
    assert str(e.value) == f"{p} {message}"


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_lost_frames_never_mix_cycles(tmp_path, seed):
    """Drop 15 % of all frames at random: every sample that survives carries its own cycle's
    heading, pitch/roll and sensor time (yaw, pitch and roll change every cycle)."""
    mapping = _mapping(tmp_path)
    n = 400
    t = T0 + 0.01 * np.arange(n)
    k = np.arange(n)
    ypr = np.column_stack([(k * 0.37) % 340 - 170, (k * 0.11) % 80 - 40, (k * 0.23) % 300 - 150])
    ypr = np.round(ypr, 2)
    rates = np.column_stack([k * 0.01, -k * 0.02, k * 0.03]) % 250
    rates = np.round(rates, 2)
    full = _frames(t, ypr, rates)
    rng = np.random.default_rng(seed)
    keep = np.flatnonzero(rng.random(len(full)) >= 0.15)
    batch = full.select(keep)
    res = decode_frames(batch, mapping)
    rep = res.report
    assert rep.read == len(batch) == rep.n_decoded + rep.n_rejected
    att = res.orientations["imu"]
    assert len(att) > n // 3  # enough survived for the check to mean something
    cycle = np.rint((att.times - T0) / 0.01).astype(int)
    np.testing.assert_allclose(att.times, t[cycle], rtol=0, atol=1e-9)  # times are cycle times
    want = _truth_rotation(ypr[cycle])
    assert np.max((att.rotations * want.inv()).magnitude()) < 1e-9
    gyro = res.rates["gyro"]
    cycle = np.rint((gyro.times - T0) / 0.01).astype(int)
    np.testing.assert_allclose(gyro.rates, np.deg2rad(rates[cycle]), atol=1e-12)


def test_join_counter_keeps_time_frames_with_their_samples():
    """Shipped set: a time frame with another counter than its sample frame is not joined."""
    from fusion import OrientationSamples
    from ingest import default_mapping
    from replay.encode import encode_orientations, encode_signals, merge_batches

    sensor, receive = default_mapping(timestamps="sensor"), default_mapping()
    assert sensor.messages["IMU_QUAT"].join_counter
    n = 20
    t = 50.0 + 0.01 * np.arange(n)
    quat = encode_orientations(
        OrientationSamples(t, Rotation.identity(n), "imu"), receive, "IMU_QUAT"
    )
    time_frames = encode_signals(
        sensor, "IMU_QUAT_TIME", t - 1e-4, {"T": t * 1e6}, counters=(np.arange(n) + 1) % 16
    )
    res = decode_frames(merge_batches([time_frames, quat]), sensor)
    assert res.report.rejected == {("IMU_QUAT", Reason.NO_COMPANION): n}
    ex = next(e for e in res.report.examples if e.reason == Reason.NO_COMPANION)
    assert ex.detail == "latest IMU_QUAT_TIME frame has counter 1, this frame 0"
