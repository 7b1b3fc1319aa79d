"""``nearcubic map``: golden output on the fixture DBC, the proposal decodes real frames,
atomic output, exact errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import can
import cantools
import numpy as np
from test_cli_golden import check_error, check_golden, run_cli

from ingest import FrameBatch, decode_frames, load_mapping

DBC_DIR = Path(__file__).parent / "files" / "dbc"


def test_map_golden_and_file(tmp_path, capsys, monkeypatch):
    shutil.copy(DBC_DIR / "acme_ins.dbc", tmp_path / "acme_ins.dbc")
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, "map", "acme_ins.dbc", "-o", "acme.toml")
    assert code == 0, err
    check_golden("map_acme_ins.txt", out)
    check_golden("map_acme_ins.toml", (tmp_path / "acme.toml").read_text(encoding="utf-8"))
    # only the result is left in the folder: the temporary file was renamed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["acme.toml", "acme_ins.dbc"]
    mapping = load_mapping(tmp_path / "acme.toml")
    assert set(mapping.messages) == {"ACME_PITCH_ROLL", "ACME_RATES"}


def test_map_to_stdout_prints_toml_and_summary(capsys):
    code, out, err = run_cli(capsys, "map", str(DBC_DIR / "acme_mux.dbc"))
    assert code == 0
    assert out.startswith("# Mapping proposed by `nearcubic map` for acme_mux.dbc")
    assert "multiplexer = 0" in out and "multiplexer = 1" in out
    assert "attitude      ACME_PAGED (multiplexer 0): quaternion xyz [QX, QY, QZ]" in err


def test_proposal_decodes_cantools_frames(tmp_path, capsys):
    out = tmp_path / "mux.toml"
    code, _, _ = run_cli(capsys, "map", str(DBC_DIR / "acme_mux.dbc"), "-o", str(out))
    assert code == 0
    mapping = load_mapping(out)
    db = cantools.database.load_file(str(DBC_DIR / "acme_mux.dbc"), encoding="utf-8")
    msg = db.get_message_by_name("ACME_PAGED")
    frames = []
    for k in range(10):
        frames.append(
            can.Message(
                timestamp=0.02 * k,
                arbitration_id=msg.frame_id,
                is_extended_id=True,
                data=msg.encode({"Page": 0, "QX": 0.0, "QY": 0.0, "QZ": 0.6, "Status": 0}),
            )
        )
        frames.append(
            can.Message(
                timestamp=0.02 * k + 0.01,
                arbitration_id=msg.frame_id,
                is_extended_id=True,
                data=msg.encode({"Page": 1, "GyroX": 0.1, "GyroY": 0.2, "GyroZ": 0.3, "Status": 0}),
            )
        )
    res = decode_frames(FrameBatch.from_messages(frames), mapping)
    assert res.report.n_rejected == 0
    assert len(res.orientations["imu"]) == 10 and len(res.rates["gyro"]) == 10
    np.testing.assert_allclose(res.rates["gyro"].rates[0], [0.1, 0.2, 0.3])
    # QZ = 0.6 quantised by 3.0519e-05; w = 0.8: a rotation of 2·asin(0.6) about z
    angle = res.orientations["imu"].rotations[0].magnitude()
    np.testing.assert_allclose(angle, 2 * np.arcsin(0.6), atol=1e-4)


def test_map_keeps_the_old_file_when_the_dbc_fails(tmp_path, capsys):
    target = tmp_path / "m.toml"
    target.write_text("old\n")
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a DBC\n")
    code, _, err = run_cli(capsys, "map", str(bad), "-o", str(target))
    assert code == 2 and err.startswith(f"error: {bad}: cannot parse DBC")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.dbc", "m.toml"]


def test_map_errors(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    check_error(capsys, "error_map_missing.txt", "map", "nope.dbc")


def test_map_nothing_found_exits_1(tmp_path, capsys):
    dbc = tmp_path / "speed.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\nBO_ 100 SPEED: 2 ECU\n'
        ' SG_ VehicleSpeed : 0|16@1+ (0.01,0) [0|655] "km/h" Vector__XXX\n',
        encoding="utf-8",
    )
    code, out, err = run_cli(capsys, "map", str(dbc))
    assert out == ""
    assert code == 1
    # a speed alone is proposed, but is not enough for a mapping
    assert "  speed         SPEED: forward speed [VehicleSpeed]; units 'km/h'" in err
    assert "nothing: no attitude or angular-rate signals recognised" in err


def test_own_dbc_in_a_minute_map_then_smooth(tmp_path, capsys, monkeypatch):
    """`nearcubic map` → `nearcubic smooth --mapping`: a split-heading, sensor-timed IMU."""
    import test_ingest_join as acme

    monkeypatch.setattr(acme, "N", 400)
    t = acme.T0 + 0.01 * np.arange(acme.N)  # crosses the sensor clock's 2^32 µs wrap
    yaw = np.round((10.0 * (t - acme.T0) + 180.0) % 360.0 - 180.0, 2)  # 10 °/s, wrapping
    ypr = np.column_stack([yaw, np.zeros_like(t), np.zeros_like(t)])
    rates = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, 10.0)])
    log = tmp_path / "drive.log"
    with can.Logger(str(log)) as writer:
        for msg in acme._frames(t, ypr, rates).to_messages():
            writer.on_message_received(msg)
    mapping = tmp_path / "acme.toml"
    code, _, err = run_cli(capsys, "map", str(DBC_DIR / "acme_ins.dbc"), "-o", str(mapping))
    assert code == 0, err
    out_csv = tmp_path / "out.csv"
    code, out, err = run_cli(
        capsys, "smooth", str(log), "--mapping", str(mapping), "-o", str(out_csv)
    )
    assert code == 0, err
    assert "read 1600 frames: decoded 1600, rejected 0" in out
    rows = np.genfromtxt(out_csv, delimiter=",", names=True)
    # stamped with the sensor clock (unwrapped), not the bus clock 1000 s later
    assert abs(rows["t_s"][0] - t[0]) < 0.02 and abs(rows["t_s"][-1] - t[-1]) < 0.02
    # the smoothed yaw rate is the 10 °/s the sensor reported (tolerance: edge effects of
    # the spline over 4 s of noise-free data are far below 0.1 °/s)
    assert np.abs(rows["omega_body_z_dps"] - 10.0).max() < 0.1  # nearcubic.schema: °/s
