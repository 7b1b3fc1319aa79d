"""Attack suite, issue 10 item 3: DBC mappings that used to give wrong answers with no error.

Each test builds its input with cantools from a DBC written here, as a user's would be.
"""

from __future__ import annotations

import math

import can
import cantools
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ingest import FrameBatch, MappingError, Reason, decode_frames, load_mapping

MUX_DBC = """VERSION ""

NS_ :

BS_:

BU_: INS

BO_ 2304273698 INS_MUX: 8 INS
 SG_ Mux M : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ Attitude_Yaw m0 : 16|16@1- (0.01,0) [-360|360] "degrees" Vector__XXX
 SG_ Attitude_Pitch m0 : 32|16@1- (0.01,0) [-360|360] "degrees" Vector__XXX
 SG_ Attitude_Roll m0 : 48|16@1- (0.01,0) [-360|360] "degrees" Vector__XXX
 SG_ Gyro_Rate_Yaw m1 : 16|16@1- (0.01,0) [-327|327] "degrees/s" Vector__XXX
 SG_ Gyro_Rate_Pitch m1 : 32|16@1- (0.01,0) [-327|327] "degrees/s" Vector__XXX
 SG_ Gyro_Rate_Roll m1 : 48|16@1- (0.01,0) [-327|327] "degrees/s" Vector__XXX
"""

#: The mapping a user writes for the attitude of that message: no multiplexer, no units.
USER_MAPPING = """format = "nearcubic-mapping"
version = 1
dbc = "ins.dbc"

[messages.INS_MUX]
kind = "attitude"
signals = ["Attitude_Yaw", "Attitude_Pitch", "Attitude_Roll"]
euler_convention = "ZYX"
"""


def _write(tmp_path, dbc: str, mapping: str):
    (tmp_path / "ins.dbc").write_text(dbc, encoding="utf-8")
    (tmp_path / "m.toml").write_text(mapping, encoding="utf-8")
    return tmp_path / "m.toml"


def test_multiplexed_rates_are_not_read_as_attitude_and_degrees_are_degrees(tmp_path):
    mapping = load_mapping(_write(tmp_path, MUX_DBC, USER_MAPPING))
    db = cantools.database.load_file(str(tmp_path / "ins.dbc"))
    msg = db.get_message_by_name("INS_MUX")
    yaw = np.round(np.linspace(-90, 90, 50), 2)  # on the DBC's 0.01° grid
    ypr = np.column_stack([yaw, np.full(50, 3.0), np.full(50, -2.0)])
    frames = []
    for k in range(50):
        frames.append(
            can.Message(
                timestamp=0.02 * k,
                arbitration_id=msg.frame_id,
                is_extended_id=True,
                data=msg.encode(
                    {
                        "Mux": 0,
                        "Attitude_Yaw": ypr[k, 0],
                        "Attitude_Pitch": 3.0,
                        "Attitude_Roll": -2.0,
                    }
                ),
            )
        )
        frames.append(
            can.Message(
                timestamp=0.02 * k + 0.01,
                arbitration_id=msg.frame_id,
                is_extended_id=True,
                data=msg.encode(
                    {
                        "Mux": 1,
                        "Gyro_Rate_Yaw": 250.0,
                        "Gyro_Rate_Pitch": -100.0,
                        "Gyro_Rate_Roll": 77.0,
                    }
                ),
            )
        )
    res = decode_frames(FrameBatch.from_messages(frames), mapping)
    att = res.orientations["imu"]
    # before: 100 attitudes, half of them gyro rates read as angles, all in "rad"
    assert len(att) == 50
    assert res.report.rejected == {("INS_MUX", Reason.MUX_UNMAPPED): 50}
    want = Rotation.from_euler("ZYX", ypr, degrees=True)
    # 0.01° steps: exact values were encoded, so only float rounding remains
    assert np.max((att.rotations * want.inv()).magnitude()) < 1e-9


def test_units_from_the_dbc_not_silently_rad(tmp_path):
    mapping = load_mapping(_write(tmp_path, MUX_DBC, USER_MAPPING))
    assert mapping.messages["INS_MUX"].unit_scale == pytest.approx(math.pi / 180)


def test_mapping_that_cannot_be_honoured_is_refused(tmp_path):
    body = USER_MAPPING.replace('"Attitude_Roll"]', '"Gyro_Rate_Roll"]')
    p = _write(tmp_path, MUX_DBC, body)
    with pytest.raises(MappingError) as e:
        load_mapping(p)
    assert str(e.value) == (
        f"{p} [messages.INS_MUX]: signals of different multiplexer values never share a frame:"
        " Attitude_Yaw (Mux = [0]), Attitude_Pitch (Mux = [0]), Gyro_Rate_Roll (Mux = [1])"
    )


def test_two_messages_on_one_id_refused(tmp_path):
    dbc = MUX_DBC + (
        "\nBO_ 2304273698 INS_ATTITUDE: 8 INS\n"
        ' SG_ Yaw : 16|16@1- (0.01,0) [-360|360] "degrees" Vector__XXX\n'
    )
    p = _write(tmp_path, dbc, USER_MAPPING)
    with pytest.raises(MappingError) as e:
        load_mapping(p)
    assert str(e.value) == (
        f"{p}: DBC '{tmp_path / 'ins.dbc'}': DBC messages INS_MUX and INS_ATTITUDE share frame"
        " id 0x9586D22 (extended); a frame could not be told apart"
    )
