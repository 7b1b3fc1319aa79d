"""Mapping kind ``speed``: units, errors, decoding with the frame accounting, encoding, the
shipped ``VEH_SPEED`` messages, and ``nearcubic map`` on a speed signal. Real DBCs through
cantools, real frames; no mocks."""

from __future__ import annotations

import math
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from test_cli_golden import run_cli

from fusion import SpeedSamples
from ingest import (
    UNIT_SPELLINGS,
    DecodeResult,
    FrameBatch,
    MappingError,
    Reason,
    decode_frames,
    default_mapping,
    encode_signals,
    encode_speed,
    encode_vectors,
    load_mapping,
    propose_mapping,
    unit_scale,
)
from ingest._reference import decode_frames_reference
from nearcubic import pipeline

DATA = Path(__file__).resolve().parents[1] / "ingest" / "data"

#: A vehicle's DBC: speed in km/h (int16 at 0.01 km/h, with a counter), in mph, and a float32
#: speed in m/s (which can carry NaN).
SPEED_DBC = """VERSION ""

NS_ :

BS_:

BU_: ABS

BO_ 100 WHEEL_SPEED: 8 ABS
 SG_ VehicleSpeed : 0|16@1- (0.01,0) [-300|300] "km/h" Vector__XXX
 SG_ Cnt : 16|4@1+ (1,0) [0|15] "" Vector__XXX

BO_ 101 SPEED_F: 8 ABS
 SG_ SpeedMps : 0|32@1- (1,0) [-100|100] "m/s" Vector__XXX

BO_ 102 SPEED_MPH: 8 ABS
 SG_ SpeedMph : 0|16@1+ (0.01,0) [0|600] "mph" Vector__XXX

SIG_VALTYPE_ 101 SpeedMps : 1;
"""

MAPPING = """format = "nearcubic-mapping"
version = 1
dbc = "speed.dbc"

[messages.WHEEL_SPEED]
kind = "speed"
signals = ["VehicleSpeed"]  # units from the DBC: km/h
counter = "Cnt"
noise_sigma = 0.36  # km/h

[messages.SPEED_F]
kind = "speed"
source = "speed_f"
signals = ["SpeedMps"]

[messages.SPEED_MPH]
kind = "speed"
source = "speed_mph"
units = "mph"
signals = ["SpeedMph"]
"""


@pytest.fixture
def vehicle(tmp_path):
    """(cantools database, mapping) of `SPEED_DBC` / `MAPPING` written to files."""
    (tmp_path / "speed.dbc").write_text(SPEED_DBC, encoding="utf-8")
    (tmp_path / "speed.toml").write_text(MAPPING, encoding="utf-8")
    db = cantools.database.load_file(str(tmp_path / "speed.dbc"))
    return db, load_mapping(tmp_path / "speed.toml")


def _frames(db, name: str, rows: list[dict], t0: float = 0.0) -> list[can.Message]:
    msg = db.get_message_by_name(name)
    return [
        can.Message(
            timestamp=t0 + 0.02 * k,
            arbitration_id=msg.frame_id,
            is_extended_id=False,
            data=msg.encode(row, strict=False),
        )
        for k, row in enumerate(rows)
    ]


def test_unit_spellings_of_speed():
    assert unit_scale("m/s", "speed") == 1.0
    assert unit_scale("km/h", "speed") == unit_scale("KPH", "speed") == 1 / 3.6
    assert unit_scale("mph", "speed") == 1609.344 / 3600  # the international mile
    assert unit_scale("km/h", "angular_rate") is None  # a speed unit is no other dimension
    assert {d for d, _ in UNIT_SPELLINGS.values()} >= {"speed", "time", "angle"}


def test_decode_scales_km_h_and_mph_exactly(vehicle):
    db, mapping = vehicle
    kmh = [0.0, 36.0, -12.34, 250.0]  # multiples of the 0.01 km/h resolution; reversing < 0
    mph = [0.0, 60.0, 12.5, 0.01]
    frames = _frames(db, "WHEEL_SPEED", [{"VehicleSpeed": v, "Cnt": k} for k, v in enumerate(kmh)])
    frames += _frames(db, "SPEED_MPH", [{"SpeedMph": v} for v in mph], t0=0.01)
    res = decode_frames(FrameBatch.from_messages(frames), mapping)
    assert res.report.n_rejected == 0 and res.report.decoded["WHEEL_SPEED"] == 4
    v = res.speeds["speed"]
    assert isinstance(v, SpeedSamples) and v.source == "speed"
    # raw × 0.01 km/h ÷ 3.6: to the last bits of the two multiplications
    np.testing.assert_allclose(v.speed, np.array(kmh) / 3.6, rtol=1e-14, atol=0)
    assert v.speed[1] == pytest.approx(10.0, rel=1e-15)
    # 60 mph = 26.8224 m/s by definition
    np.testing.assert_allclose(res.speeds["speed_mph"].speed[1], 26.8224, rtol=1e-14)
    np.testing.assert_allclose(res.speeds["speed_mph"].times, 0.01 + 0.02 * np.arange(4))
    # the noise σ of the message in SI: 0.36 km/h = 0.1 m/s, as the smoother's speed_noise
    assert pipeline.smoother_options(mapping)["speed_noise"] == pytest.approx(0.1, rel=1e-15)
    # no float frame arrived: an empty container, not a missing one
    assert len(res.speeds["speed_f"]) == 0


def test_bad_speed_frames_are_rejected_and_counted(vehicle):
    db, mapping = vehicle
    rows = [{"SpeedMps": x} for x in (5.0, math.nan, 150.0, -math.inf, -7.5)]
    res = decode_frames(FrameBatch.from_messages(_frames(db, "SPEED_F", rows)), mapping)
    rep = res.report
    assert rep.read == 5 and rep.decoded["SPEED_F"] == 2
    assert rep.rejected[("SPEED_F", Reason.NON_FINITE)] == 2  # NaN and -inf
    assert rep.rejected[("SPEED_F", Reason.OUT_OF_RANGE)] == 1  # 150 m/s > the DBC's 100
    np.testing.assert_array_equal(res.speeds["speed_f"].speed, [5.0, -7.5])
    text = rep.format()
    assert "SpeedMps=150.0 outside [-100.0, 100.0]" in text and "SpeedMps=nan" in text


def test_fast_decoder_equals_the_cantools_reference_on_speed(vehicle):
    """The vectorised decoder and the frame-by-frame cantools oracle agree on speed frames,
    good and bad (km/h with a counter that repeats and jumps, a float with NaN and range)."""
    db, mapping = vehicle
    counters = [0, 1, 1, 2, 7, 8]  # a repeat and a jump
    kmh = [10.0, -20.5, 30.0, 327.0, 1.0, 0.01]  # 327 km/h > the DBC's 300
    frames = _frames(db, "WHEEL_SPEED", [{"VehicleSpeed": v, "Cnt": c}
                                         for v, c in zip(kmh, counters, strict=True)])  # fmt: skip
    floats = [{"SpeedMps": x} for x in (1.0, math.nan, -101.0, 2.0)]
    frames += _frames(db, "SPEED_F", floats, t0=0.005)
    batch = FrameBatch.from_messages(sorted(frames, key=lambda m: m.timestamp))
    fast, slow = decode_frames(batch, mapping), decode_frames_reference(batch, mapping)
    assert fast.report.decoded == slow.report.decoded
    assert fast.report.rejected == slow.report.rejected
    assert fast.report.rejected[("WHEEL_SPEED", Reason.COUNTER_REPEAT)] == 1
    assert fast.report.rejected[("WHEEL_SPEED", Reason.COUNTER_JUMP)] == 1
    assert fast.report.rejected[("WHEEL_SPEED", Reason.OUT_OF_RANGE)] == 1
    for source in ("speed", "speed_f"):
        np.testing.assert_array_equal(fast.speeds[source].times, slow.speeds[source].times)
        np.testing.assert_allclose(fast.speeds[source].speed, slow.speeds[source].speed,
                                   rtol=1e-15)  # fmt: skip


def test_shipped_speed_message_round_trips_and_rejects_out_of_range():
    for fd, name, resolution in ((False, "VEH_SPEED", 0.01), (True, "FD_VEH_SPEED", 1e-5)):
        mapping = default_mapping(fd=fd)
        mm = mapping.messages[name]
        assert (mm.kind, mm.family, mm.source, mm.unit_scale) == ("speed", "speed", "speed", 1.0)
        t = 0.02 * np.arange(6)
        v = np.array([0.0, 13.456789, -2.5, 99.99, 0.004999, -99.0])
        batch = encode_speed(SpeedSamples(t, v), mapping, name)
        # the payload is what cantools decodes from the shipped DBC (counter and CRC filled)
        db = cantools.database.load_file(str(mapping.dbc_path))
        dbc_msg = db.get_message_by_name(name)
        got = [dbc_msg.decode(bytes(row[: mm.length]))["Speed"] for row in batch.data]
        np.testing.assert_allclose(got, np.round(v / resolution) * resolution, atol=1e-12)
        res = decode_frames(batch, mapping)
        assert res.report.n_rejected == 0
        # half a resolution step at most, rounded half to even as cantools does
        np.testing.assert_allclose(res.speeds["speed"].speed, got, rtol=0, atol=1e-12)
        assert np.abs(res.speeds["speed"].speed - v).max() <= resolution / 2 + 1e-12
        np.testing.assert_allclose(res.speeds["speed"].times, t, atol=1e-6)
    # 120 m/s fits the classic signal's 16 bits but not the DBC's [-100, 100]: rejected
    mapping = default_mapping()
    batch = encode_signals(mapping, "VEH_SPEED", np.array([0.0, 0.02]), {"Speed": [1.0, 120.0]})
    res = decode_frames(batch, mapping)
    assert res.report.rejected[("VEH_SPEED", Reason.OUT_OF_RANGE)] == 1
    assert res.report.decoded["VEH_SPEED"] == 1


def test_batches_concatenate_and_encoder_errors():
    mapping = default_mapping()
    s = SpeedSamples(0.02 * np.arange(10), np.linspace(0, 9, 10))
    batch = encode_speed(s, mapping, "VEH_SPEED")
    first, second = batch.select(np.arange(10) < 4), batch.select(np.arange(10) >= 4)
    both = DecodeResult.concatenate([decode_frames(first, mapping), decode_frames(second, mapping)])
    np.testing.assert_allclose(both.speeds["speed"].speed, s.speed, atol=1e-12)
    with pytest.raises(ValueError) as exc:
        encode_speed(s, mapping, "IMU_RATE")
    assert str(exc.value) == "Expected a speed message, got 'IMU_RATE' of kind 'angular_rate'"
    with pytest.raises(ValueError, match="Expected a rate/acceleration message, got 'VEH_SPEED'"):
        encode_vectors(s.times, np.zeros((10, 3)), mapping, "VEH_SPEED")


def _load(tmp_path: Path, entry: str) -> None:
    path = tmp_path / "m.toml"
    path.write_text(
        f'format = "nearcubic-mapping"\nversion = 1\ndbc = "{DATA / "nearcubic.dbc"}"\n\n'
        f"[messages.VEH_SPEED]\n{entry}",
        encoding="utf-8",
    )
    load_mapping(path)


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        (
            'kind = "speed"\nsignals = ["Speed", "CNT"]\n',
            "kind 'speed' needs 1 signal (the forward speed), got 2",
        ),
        (
            'kind = "speed"\nsignals = ["Speed"]\nunits = "knots"\n',
            "`units` must be one of m/s, km/h, mph (or a spelling in ingest.UNIT_SPELLINGS) for "
            "'speed', got 'knots'",
        ),
        (
            'kind = "speed"\nsignals = ["Speed"]\nunits = "rad/s"\n',
            "`units` must be one of m/s, km/h, mph (or a spelling in ingest.UNIT_SPELLINGS) for "
            "'speed', got 'rad/s'",
        ),
        (
            'kind = "speed"\nsignals = ["Speed"]\nmounting = { quaternion = [1, 0, 0, 0] }\n',
            "`mounting` does not apply to speed messages",
        ),
        (
            'kind = "speed"\nsignals = ["Speed"]\nquaternion_order = "xyz"\n',
            "`quaternion_order` only applies to attitude kinds, not 'speed'",
        ),
    ],
)
def test_mapping_errors_name_file_table_and_value(tmp_path, entry, message):
    with pytest.raises(MappingError) as exc:
        _load(tmp_path, entry)
    assert str(exc.value) == f"{tmp_path / 'm.toml'} [messages.VEH_SPEED]: {message}"


def test_mapping_error_without_units_on_a_unitless_signal(tmp_path):
    (tmp_path / "u.dbc").write_text(
        SPEED_DBC.replace('[-300|300] "km/h"', '[-300|300] ""'), encoding="utf-8"
    )
    path = tmp_path / "u.toml"
    path.write_text(
        'format = "nearcubic-mapping"\nversion = 1\ndbc = "u.dbc"\n\n[messages.WHEEL_SPEED]\n'
        'kind = "speed"\nsignals = ["VehicleSpeed"]\n',
        encoding="utf-8",
    )
    with pytest.raises(MappingError) as exc:
        load_mapping(path)
    assert str(exc.value) == (
        f"{path} [messages.WHEEL_SPEED]: `units` missing and signal 'VehicleSpeed' has DBC unit"
        " '', not a known speed unit; add units = one of m/s, km/h, mph"
    )


def test_one_speed_source_for_the_smoother(vehicle):
    db, mapping = vehicle
    frames = _frames(db, "WHEEL_SPEED", [{"VehicleSpeed": 36.0, "Cnt": k} for k in range(3)])
    one = decode_frames(FrameBatch.from_messages(frames), mapping)
    assert pipeline.speed_input(one, mapping) is one.speeds["speed"]
    frames += _frames(db, "SPEED_MPH", [{"SpeedMph": 1.0}] * 2, t0=0.01)
    two = decode_frames(FrameBatch.from_messages(frames), mapping)
    with pytest.raises(ValueError) as exc:
        pipeline.speed_input(two, mapping)
    assert str(exc.value) == (
        "Expected samples of one speed source for the smoother, got 2: 'speed' (3), 'speed_mph' (2)"
    )
    # the shipped mapping states no speed σ: the smoother's own default applies
    assert "speed_noise" not in pipeline.smoother_options(default_mapping())


def test_map_proposes_the_vehicle_speed(tmp_path, capsys):
    dbc = tmp_path / "car.dbc"
    rates = (
        "BO_ 103 RATES: 8 ABS\n"
        ' SG_ RollRate : 0|16@1- (0.01,0) [-300|300] "deg/s" Vector__XXX\n'
        ' SG_ PitchRate : 16|16@1- (0.01,0) [-300|300] "deg/s" Vector__XXX\n'
        ' SG_ YawRate : 32|16@1- (0.01,0) [-300|300] "deg/s" Vector__XXX\n\n'
    )
    counter = ' SG_ Cnt : 16|4@1+ (1,0) [0|15] "" Vector__XXX\n'
    wheel = ' SG_ WheelSpeed_FL : 32|16@1- (0.01,0) [-300|300] "km/h" Vector__XXX\n'
    text = SPEED_DBC.replace("BO_ 101 SPEED_F", rates + "BO_ 101 SPEED_F")
    dbc.write_text(text.replace(counter, counter + wheel), encoding="utf-8")
    proposal = propose_mapping(dbc)
    speed = [e for e in proposal.entries if e.kind == "speed"]
    assert [(e.message, e.signals, e.units, e.counter) for e in speed] == [
        ("WHEEL_SPEED", ["VehicleSpeed"], "km/h", "Cnt")  # the vehicle's beats a wheel's
    ]
    alternatives = {(e.message, e.signals[0]) for e in proposal.alternatives if e.kind == "speed"}
    assert alternatives == {("WHEEL_SPEED", "WheelSpeed_FL"), ("SPEED_F", "SpeedMps"),
                            ("SPEED_MPH", "SpeedMph")}  # fmt: skip
    out = tmp_path / "car.toml"
    code, text, err = run_cli(capsys, "map", str(dbc), "-o", str(out))
    assert code == 0, err
    assert "  speed         WHEEL_SPEED: forward speed [VehicleSpeed]; units 'km/h'" in text
    # the written proposal decodes real frames of the DBC into m/s
    mapping = load_mapping(out)
    db = cantools.database.load_file(str(dbc))
    frames = _frames(db, "WHEEL_SPEED", [{"VehicleSpeed": 72.0, "Cnt": k, "WheelSpeed_FL": 0.0}
                                         for k in range(4)])  # fmt: skip
    res = decode_frames(FrameBatch.from_messages(frames), mapping)
    np.testing.assert_allclose(res.speeds["speed"].speed, 20.0, rtol=1e-14)
