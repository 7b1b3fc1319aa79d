"""Mapping proposals on real vendor DBCs (../shared/peer_vendor_dbc/, read in place): they
find the attitude and rate signals, load, and decode frames cantools encodes from those DBCs."""

from __future__ import annotations

import can
import cantools
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ingest import FrameBatch, Reason, decode_frames, load_dbc, propose_mapping

pytestmark = pytest.mark.external_data


def _dbc(shared, name: str):
    path = shared / "peer_vendor_dbc" / name
    if not path.is_file():
        pytest.skip(f"external data not available: {path}")
    return path


def _load(proposal, tmp_path):
    p = tmp_path / "proposal.toml"
    p.write_text(proposal.toml(str(proposal.dbc_path)), encoding="utf-8")
    return proposal.mapping(str(proposal.dbc_path), p)


def _frame(msg, t, values):
    return can.Message(
        timestamp=t,
        arbitration_id=msg.frame_id,
        is_extended_id=msg.is_extended_frame,
        data=msg.encode(values, strict=False),
    )


def test_race_technology(tmp_path, shared):
    prop = propose_mapping(_dbc(shared, "racetech_vehicle.dbc"))
    att, rate, speed = prop.entries
    assert (att.kind, att.message, att.signals) == (
        "attitude",
        "RT_SB_INS_Attitude",
        ["Attitude_Yaw", "Attitude_Pitch", "Attitude_Roll"],
    )
    assert att.euler_convention == "ZYX" and att.units == "degrees"
    assert set(att.valid) == {"Validity_Yaw", "Validity_Pitch", "Validity_Roll"}
    assert (rate.kind, rate.message, rate.signals) == (
        "angular_rate",
        "RT_IMU06_Gyro_Rates",
        ["Gyro_Rate_Roll", "Gyro_Rate_Pitch", "Gyro_Rate_Yaw"],
    )
    # the data logger's signed speed, the first of the DBC's speed signals (its INS speed,
    # GPS and trigger speeds are the alternatives; the user picks)
    assert (speed.kind, speed.message, speed.signals, speed.units, speed.valid) == (
        "speed",
        "RT_DL1MK3_Speed",
        ["Speed"],
        "m/s",
        ["Validity_Speed"],
    )
    assert {e.message for e in prop.alternatives if e.kind != "speed"} == {
        "RT_SB_RTK_Attitude",
        "RT_SB_Gyro_Rates",
    }
    assert "RT_SB_Speed" in {e.message for e in prop.alternatives if e.kind == "speed"}
    mapping = _load(prop, tmp_path)
    db = load_dbc(prop.dbc_path)
    ma = db.get_message_by_name("RT_SB_INS_Attitude")
    mr = db.get_message_by_name("RT_IMU06_Gyro_Rates")
    ypr = np.array([[30.0 + k, -5.0, 2.5] for k in range(20)])
    frames = []
    for k in range(20):
        valid = 0 if k == 4 else 1
        frames.append(
            _frame(
                ma,
                0.01 * k,
                {
                    "Attitude_Yaw": ypr[k, 0],
                    "Attitude_Pitch": ypr[k, 1],
                    "Attitude_Roll": ypr[k, 2],
                    "Accuracy_Attitude": 10,
                    "Validity_Yaw": valid,
                    "Validity_Pitch": 1,
                    "Validity_Roll": 1,
                },
            )
        )
        frames.append(
            _frame(
                mr,
                0.01 * k + 0.005,
                {
                    "Gyro_Rate_Roll": 1.5,
                    "Gyro_Rate_Pitch": -2.0,
                    "Gyro_Rate_Yaw": 45.0,
                    "Accuracy_Gyro_Rates": 0,
                    "Validity_Gyro_Rate_Roll": 1,
                    "Validity_Gyro_Rate_Pitch": 1,
                    "Validity_Gyro_Rate_Yaw": 1,
                },
            )
        )
    ms = db.get_message_by_name("RT_DL1MK3_Speed")
    v = [12.34567, -1.5, 0.0]  # m/s; reversing is negative (a signed signal)
    frames += [
        _frame(ms, 0.2 + 0.01 * k, {"Speed": x, "Validity_Speed": 1, "Accuracy_Speed": 0})
        for k, x in enumerate(v)
    ]
    res = decode_frames(FrameBatch.from_messages(frames), mapping)
    assert res.report.rejected == {("RT_SB_INS_Attitude", Reason.FLAGGED_INVALID): 1}
    # to half the signal's 1e-5 m/s resolution
    np.testing.assert_allclose(res.speeds["speed"].speed, v, rtol=0, atol=5e-6 + 1e-12)
    keep = np.delete(np.arange(20), 4)
    want = Rotation.from_euler("ZYX", ypr[keep], degrees=True)
    assert np.max((res.orientations["imu"].rotations * want.inv()).magnitude()) < 1e-9
    np.testing.assert_allclose(res.rates["gyro"].rates, np.deg2rad([[1.5, -2.0, 45.0]] * 20))


def test_sbg_excerpt(tmp_path, shared):
    prop = propose_mapping(_dbc(shared, "sbg_ecan.dbc"))
    att, rate = prop.entries
    assert (att.message, att.signals, att.quaternion_order) == (
        "SBG_ECAN_MSG_EKF_QUAT",
        ["Q0", "Q1", "Q2", "Q3"],
        "wxyz",
    )
    assert att.sensor_time == {
        "signal": "SBG_ECAN_MSG_EKF_INFO.SBG_EFK_TIME_STAMP",
        "units": "us",
        "wrap": True,
    }
    assert (rate.message, rate.units) == ("SBG_ECAN_MSG_IMU_GYRO", "rad.s-1")
    assert "SBG_ECAN_MSG_EKF_EULER" in {e.message for e in prop.alternatives}
    mapping = _load(prop, tmp_path)
    db = load_dbc(prop.dbc_path)
    info = db.get_message_by_name("SBG_ECAN_MSG_EKF_INFO")
    quat = db.get_message_by_name("SBG_ECAN_MSG_EKF_QUAT")
    gyro = db.get_message_by_name("SBG_ECAN_MSG_IMU_GYRO")
    rots = Rotation.from_rotvec(np.outer(np.linspace(0, 1, 30), [0.2, 0.1, 1.0]))
    q = rots.as_quat()  # x, y, z, w
    frames = []
    for k in range(30):
        t_bus = 100.0 + 0.02 * k
        frames.append(_frame(info, t_bus, {"SBG_EFK_TIME_STAMP": 5_000_000 + 20_000 * k}))
        frames.append(
            _frame(quat, t_bus + 1e-4, {"Q0": q[k, 3], "Q1": q[k, 0], "Q2": q[k, 1], "Q3": q[k, 2]})
        )
        frames.append(
            _frame(
                gyro,
                t_bus + 2e-4,
                {"SBG_IMU_GYRO_X": 0.1, "SBG_IMU_GYRO_Y": 0.2, "SBG_IMU_GYRO_Z": -0.3},
            )
        )
    res = decode_frames(FrameBatch.from_messages(frames), mapping)
    assert res.report.n_rejected == 0
    # stamped with the EKF's own clock (5 s + 20 ms steps), not the bus clock (100 s + ...)
    np.testing.assert_allclose(res.orientations["imu"].times, 5.0 + 0.02 * np.arange(30))
    # int16 / 32767 quantisation of each component: < 1e-4 rad
    assert np.max((res.orientations["imu"].rotations * rots.inv()).magnitude()) < 1e-4
    np.testing.assert_allclose(res.rates["gyro"].rates, [[0.1, 0.2, -0.3]] * 30)


def test_made_up_multiplexed_variant(tmp_path, shared):
    prop = propose_mapping(_dbc(shared, "mux_MODIFIED.dbc"))
    att, rate = prop.entries
    assert (att.message, att.mux, rate.message, rate.mux) == (
        "RT_SB_INS_MUX",
        0,
        "RT_SB_INS_MUX",
        1,
    )
    mapping = _load(prop, tmp_path)
    db = cantools.database.load_file(str(prop.dbc_path))
    msg = db.get_message_by_name("RT_SB_INS_MUX")
    frames = []
    for k in range(10):
        frames.append(
            _frame(
                msg,
                0.02 * k,
                {"Mux": 0, "Attitude_Yaw": 90.0, "Attitude_Pitch": 1.0, "Attitude_Roll": -1.0},
            )
        )
        frames.append(
            _frame(
                msg,
                0.02 * k + 0.01,
                {"Mux": 1, "Gyro_Rate_Yaw": 10.0, "Gyro_Rate_Pitch": 0.0, "Gyro_Rate_Roll": 0.0},
            )
        )
    res = decode_frames(FrameBatch.from_messages(frames), mapping)
    assert res.report.n_rejected == 0
    assert len(res.orientations["imu"]) == 10 and len(res.rates["gyro"]) == 10
    want = Rotation.from_euler("ZYX", [90.0, 1.0, -1.0], degrees=True)
    assert np.max((res.orientations["imu"].rotations * want.inv()).magnitude()) < 1e-9
    np.testing.assert_allclose(res.rates["gyro"].rates, np.deg2rad([[0.0, 0.0, 10.0]] * 10))
