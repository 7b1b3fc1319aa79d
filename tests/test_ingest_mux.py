"""Multiplexed DBC messages, units from the DBC, and one frame id per message.

Frames are encoded with cantools itself (``Message.encode``) from the fixture DBCs under
tests/files/dbc/, so the decoder is checked against the reference implementation of the
layout, not against our own encoder.
"""

from __future__ import annotations

import math
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ingest import (
    UNIT_SPELLINGS,
    FrameBatch,
    MappingError,
    Reason,
    decode_frames,
    load_mapping,
    unit_scale,
)

DBC = Path(__file__).parent / "files" / "dbc"
MUX_DBC = DBC / "acme_mux.dbc"
HEADER = 'format = "nearcubic-mapping"\nversion = 1\ndbc = "{dbc}"\n'
ATTITUDE = (
    '[messages.ATT]\nkind = "attitude"\nmessage = "ACME_PAGED"\n'
    'signals = ["QX", "QY", "QZ"]\nquaternion_order = "xyz"\n'
)
RATES = (
    '[messages.RATES]\nkind = "angular_rate"\nmessage = "ACME_PAGED"\n'
    'signals = ["GyroX", "GyroY", "GyroZ"]\n'
)


def _mapping(tmp_path, body: str, dbc: Path = MUX_DBC):
    p = tmp_path / "m.toml"
    p.write_text(HEADER.format(dbc=dbc) + body, encoding="utf-8")
    return p


def _paged_frames(n: int, seed: int = 0, extra_pages: dict[int, int] | None = None):
    """Alternating page 0 (attitude) / page 1 (rates) frames encoded by cantools.

    Returns the batch, the true rotations of page 0 and the true rates of page 1.
    """
    db = cantools.database.load_file(str(MUX_DBC), encoding="utf-8")
    msg = db.get_message_by_name("ACME_PAGED")
    rng = np.random.default_rng(seed)
    rots = Rotation.random(n, random_state=seed)
    q = rots.as_quat()
    q = np.where(q[:, 3:4] < 0, -q, q)
    rates = rng.uniform(-3, 3, (n, 3))
    frames = []
    t = 0.0
    for k in range(n):
        qx, qy, qz = (round(float(v) / 3.0519e-05) * 3.0519e-05 for v in q[k, :3])
        page0 = {"Page": 0, "QX": qx, "QY": qy, "QZ": qz, "Status": 0}
        page1 = {"Page": 1, "GyroX": rates[k, 0], "GyroY": rates[k, 1], "GyroZ": rates[k, 2]}
        page1["Status"] = 0
        for sig in (page0, page1):
            frames.append(
                can.Message(
                    timestamp=t,
                    arbitration_id=msg.frame_id,
                    is_extended_id=True,
                    data=msg.encode(sig, strict=False),
                )
            )
            t += 0.005
    for page, count in (extra_pages or {}).items():
        for _ in range(count):
            data = bytes([page, 0, 0, 0, 0, 0, 0, 0])  # a page the DBC does not define
            frames.append(
                can.Message(
                    timestamp=t, arbitration_id=msg.frame_id, is_extended_id=True, data=data
                )
            )
            t += 0.005
    return FrameBatch.from_messages(frames, origin="paged"), rots, rates


def test_each_entry_reads_only_its_multiplexer_value(tmp_path):
    mapping = load_mapping(_mapping(tmp_path, ATTITUDE + RATES))
    assert mapping.messages["ATT"].mux_values == frozenset({0})  # from the DBC's m0
    assert mapping.messages["RATES"].mux_values == frozenset({1})
    batch, rots, rates = _paged_frames(50, extra_pages={7: 3})
    res = decode_frames(batch, mapping)
    rep = res.report
    assert rep.read == 103
    assert rep.decoded["ACME_PAGED"] == 100
    assert rep.rejected[("ACME_PAGED", Reason.MUX_UNMAPPED)] == 3
    assert not res.entry_rejected  # the other page's frames are not losses of an entry
    ex = next(e for e in rep.examples if e.reason == Reason.MUX_UNMAPPED)
    assert ex.detail == "Page=7, mapped: [0, 1]"
    got = res.orientations["imu"].rotations
    # 16-bit quantisation (3e-5 per component) bounds the angle error well below 1e-3 rad
    assert np.max((got * rots.inv()).magnitude()) < 1e-3
    # rates in rad/s (DBC unit), quantised to 1e-3: half a step is the largest error
    np.testing.assert_allclose(res.rates["gyro"].rates, rates, atol=0.5e-3 + 1e-12)


def test_old_behaviour_gone_unselected_pages_are_not_attitudes(tmp_path):
    """Mapping only the attitude page: the rate pages must not turn into attitudes."""
    mapping = load_mapping(_mapping(tmp_path, ATTITUDE))
    batch, rots, _ = _paged_frames(40)
    res = decode_frames(batch, mapping)
    assert len(res.orientations["imu"]) == 40  # not 80: half the frames are rates
    assert res.report.rejected[("ACME_PAGED", Reason.MUX_UNMAPPED)] == 40
    assert np.max((res.orientations["imu"].rotations * rots.inv()).magnitude()) < 1e-3


def test_explicit_multiplexer_value_and_refusals(tmp_path):
    m = load_mapping(_mapping(tmp_path, ATTITUDE + "multiplexer = 0\n"))
    assert m.messages["ATT"].mux_values == frozenset({0})
    cases = [
        (
            ATTITUDE + "multiplexer = 1\n",
            "[messages.ATT]: `multiplexer` [1] selects frames without the mapped signals "
            "(Page values they are defined for: [0])",
        ),
        (
            ATTITUDE.replace('"QZ"]', '"GyroZ"]'),
            "[messages.ATT]: signals of different multiplexer values never share a frame: "
            "QX (Page = [0]), QY (Page = [0]), GyroZ (Page = [1])",
        ),
        (
            ATTITUDE + 'multiplexer = "zero"\n',
            "[messages.ATT]: `multiplexer` must be an integer or a list of them, got 'zero'",
        ),
    ]
    for body, message in cases:
        p = _mapping(tmp_path, body)
        with pytest.raises(MappingError) as e:
            load_mapping(p)
        assert str(e.value) == f"{p} {message}"


def test_unmultiplexed_signal_of_multiplexed_message_reads_every_frame(tmp_path):
    body = '[messages.STATUS]\nkind = "auxiliary"\nmessage = "ACME_PAGED"\nsignals = ["Status"]\n'
    mapping = load_mapping(_mapping(tmp_path, body))
    batch, _, _ = _paged_frames(10)
    res = decode_frames(batch, mapping)
    assert res.report.decoded["ACME_PAGED"] == 20
    assert res.extras["STATUS"]["Status"].size == 20


def test_two_messages_on_one_frame_id_refused(tmp_path):
    body = '[messages.RATES]\nkind = "angular_rate"\nsignals = ["WX", "WY", "WZ"]\n'
    p = _mapping(tmp_path, body, dbc=DBC / "duplicate_id.dbc")
    with pytest.raises(MappingError) as e:
        load_mapping(p)
    assert str(e.value) == (
        f"{p}: DBC '{DBC / 'duplicate_id.dbc'}': DBC messages ATTITUDE and RATES share frame id"
        " 0x100; a frame could not be told apart"
    )


def test_units_taken_from_the_dbc(tmp_path):
    """No `units`: the DBC says "degrees" / "°/s" and that is what the values mean."""
    body = (
        '[messages.ACME_RATES]\nkind = "angular_rate"\n'
        'signals = ["RollRate", "PitchRate", "YawRate"]\n'
    )
    m = load_mapping(_mapping(tmp_path, body, dbc=DBC / "acme_ins.dbc"))
    assert m.messages["ACME_RATES"].unit_scale == pytest.approx(math.pi / 180)
    db = cantools.database.load_file(str(DBC / "acme_ins.dbc"), encoding="utf-8")
    msg = db.get_message_by_name("ACME_RATES")
    frames = [
        can.Message(
            timestamp=0.01 * k,
            arbitration_id=msg.frame_id,
            is_extended_id=False,
            data=msg.encode(
                {
                    "Counter": k % 16,
                    "Valid_Rates": 1,
                    "B7": 1,
                    "RollRate": 90.0,
                    "PitchRate": -45.0,
                    "YawRate": 1.5,
                }
            ),
        )
        for k in range(5)
    ]
    res = decode_frames(FrameBatch.from_messages(frames), m)
    np.testing.assert_allclose(res.rates["gyro"].rates[0], np.deg2rad([90.0, -45.0, 1.5]))


@pytest.mark.parametrize(
    ("signal_unit", "message"),
    [
        (
            "furlong/s",
            "`units` missing and signal 'WX' has DBC unit 'furlong/s', not a known angular "
            "rate unit; add units = one of rad/s, deg/s",
        ),
        (
            "",
            "`units` missing and signal 'WX' has DBC unit '', not a known angular rate unit; "
            "add units = one of rad/s, deg/s",
        ),
    ],
)
def test_missing_units_without_a_known_dbc_unit_fail(tmp_path, signal_unit, message):
    dbc = tmp_path / "u.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: IMU\n\nBO_ 257 RATE: 6 IMU\n'
        + "".join(
            f' SG_ W{a} : {16 * k}|16@1- (0.001,0) [-32|32] "{signal_unit}" Vector__XXX\n'
            for k, a in enumerate("XYZ")
        ),
        encoding="utf-8",
    )
    p = _mapping(
        tmp_path, '[messages.RATE]\nkind = "angular_rate"\nsignals = ["WX", "WY", "WZ"]\n', dbc
    )
    with pytest.raises(MappingError) as e:
        load_mapping(p)
    assert str(e.value) == f"{p} [messages.RATE]: {message}"


@pytest.mark.parametrize(
    ("unit", "dimension", "factor"),
    [
        ("deg", "angle", math.pi / 180),
        ("Degrees", "angle", math.pi / 180),
        ("°", "angle", math.pi / 180),
        ("rad", "angle", 1.0),
        ("DEG/S", "angular_rate", math.pi / 180),
        ("°/s", "angular_rate", math.pi / 180),
        ("dps", "angular_rate", math.pi / 180),
        ("degrees/s", "angular_rate", math.pi / 180),
        ("rad/s", "angular_rate", 1.0),
        ("rad.s-1", "angular_rate", 1.0),
        ("rad/s^2", "angular_acceleration", 1.0),
        ("°/s²", "angular_acceleration", math.pi / 180),
        ("µs", "time", 1e-6),
        ("ms", "time", 1e-3),
    ],
)
def test_unit_spellings(unit, dimension, factor):
    assert unit_scale(unit, dimension) == pytest.approx(factor)


def test_unit_of_the_wrong_dimension_is_not_accepted():
    assert unit_scale("deg", "angular_rate") is None
    assert unit_scale("rad/s", "angle") is None
    assert unit_scale("furlong", "angle") is None
    # every registry entry is already in its lookup form (lower case, no spaces)
    assert all(k == k.lower().replace(" ", "") for k in UNIT_SPELLINGS)


def test_several_quantities_from_one_message_count_each_frame_once(tmp_path):
    """Two entries read IMU_QUAT: a frame is decoded if either used it, rejected once else."""
    from ingest import default_mapping
    from replay.encode import encode_signals

    shipped = default_mapping()
    body = (
        '[messages.IMU_QUAT]\nkind = "attitude"\nsignals = ["QX", "QY", "QZ"]\n'
        'quaternion_order = "xyz"\n'
        '[messages.QUAT_COUNTER]\nkind = "auxiliary"\nmessage = "IMU_QUAT"\nsignals = ["CNT"]\n'
    )
    mapping = load_mapping(_mapping(tmp_path, body, dbc=shipped.dbc_path))
    n = 20
    qx = np.zeros(n)
    qx[[3, 4]] = 0.9  # with qy = 0.9 below: |v|² = 1.62 > 1, not a quaternion
    qy = np.where(qx > 0, 0.9, 0.0)
    batch = encode_signals(
        mapping, "IMU_QUAT", 0.01 * np.arange(n), {"QX": qx, "QY": qy, "QZ": np.zeros(n)}
    )
    batch.length[7] = 5  # both entries reject it
    res = decode_frames(batch, mapping)
    rep = res.report
    assert rep.read == n == rep.n_decoded + rep.n_rejected
    assert rep.decoded == {"IMU_QUAT": n - 1}  # frames 3 and 4 still gave a counter value
    assert rep.rejected == {("IMU_QUAT", Reason.WRONG_LENGTH): 1}
    assert len(res.orientations["imu"]) == n - 3
    # the attitude entry's own losses are not silent
    assert res.entry_rejected == {("IMU_QUAT", Reason.QUATERNION_NORM): 2}
    assert res.extras["QUAT_COUNTER"]["CNT"].size == n - 1
