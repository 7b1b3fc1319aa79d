"""``nearcubic synth``: golden output, determinism, every log format read back, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_cli_golden import check_error, check_golden, run_cli

from nearcubic import pipeline
from replay.synth import read_truth_csv

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_synth_golden_and_round_trip(workdir, capsys):
    code, out, err = run_cli(
        capsys, "synth", "-o", "d.log", "--duration", "2", "--seed", "3", "--truth", "t.csv"
    )
    assert code == 0, err
    check_golden("synth_2s.txt", out)
    decoded = pipeline.decode_logs(["d.log"], pipeline.message_set())
    rep = decoded.report
    assert rep.read == rep.n_decoded == 860 and rep.n_rejected == 0
    truth = read_truth_csv("t.csv")
    assert truth.times.size == 201 and truth.times[-1] == 2.0
    # same arguments, same bytes
    assert run_cli(capsys, "synth", "-o", "e.log", "--duration", "2", "--seed", "3")[0] == 0
    assert Path("e.log").read_bytes() == Path("d.log").read_bytes()
    # the IMU attitude decoded from the log is the truth plus the sensor noise (σ 0.2°/axis);
    # truth slerped to the IMU times: its error, ~α·dt²/8 ≈ 1e-4° at 100 Hz, is negligible
    from scipy.spatial.transform import Slerp

    imu = decoded.orientations["imu"]
    inside = (imu.times >= truth.times[0]) & (imu.times <= truth.times[-1])
    ref = Slerp(truth.times, truth.rotations)(imu.times[inside])
    err_deg = np.degrees((ref.inv() * imu.rotations[inside]).magnitude())
    # |noise| of 3 axes of σ 0.2°: RMS √3·0.2 = 0.35°; ±30 % covers 400 samples' scatter
    assert 0.24 < np.sqrt(np.mean(err_deg**2)) < 0.46


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".csv", ".trc", ".mf4"])
def test_every_format_reads_back(workdir, capsys, suffix):
    if suffix == ".mf4":
        pytest.importorskip("asammdf")
    code, _, err = run_cli(capsys, "synth", "-o", f"d{suffix}", "--duration", "1")
    assert code == 0, err
    rep = pipeline.decode_logs([f"d{suffix}"], pipeline.message_set()).report
    assert rep.read == rep.n_decoded == 430, rep.format()


def test_fd_and_fast_suite(workdir, capsys):
    code, out, err = run_cli(
        capsys, "synth", "-o", "fd.blf", "--fd", "--suite", "fast", "--duration", "1",
        "--profile", "aggressive",
    )  # fmt: skip
    assert code == 0, err
    assert "fast suite (imu 1000, gyro 200, camera 30 samples), 1230 CAN FD frames" in out
    decoded = pipeline.decode_logs(["fd.blf"], pipeline.message_set(fd=True))
    assert decoded.report.n_decoded == 1230 and decoded.report.n_rejected == 0


def test_error_unknown_suffix(workdir, capsys):
    check_error(capsys, "error_synth_suffix.txt", "synth", "-o", "d.xyz")


def test_error_fd_in_csv(workdir, capsys):
    code, _, err = run_cli(capsys, "synth", "-o", "d.csv", "--fd", "--duration", "1")
    assert code == 2 and err.count("\n") == 1
    check_golden("error_synth_fd_csv.txt", err)


def test_standard_suite_rebuilds_the_bundled_recording(workdir, capsys):
    # The command of recordings/README.md: the standard suite (and the drive) must not change
    # when sensor models are added, or every bundled recording and golden would drift.
    code, _, err = run_cli(
        capsys, "synth", "-o", "city_30s.log", "--duration", "30", "--seed", "0",
        "--profile", "city", "--suite", "standard",
    )  # fmt: skip
    assert code == 0, err
    assert Path("city_30s.log").read_bytes() == (ROOT / "recordings" / "city_30s.log").read_bytes()


@pytest.mark.parametrize("suite", ["drifting_mild", "drifting_severe", "fast_imu"])
def test_every_registered_suite(workdir, capsys, suite):
    code, out, err = run_cli(
        capsys, "synth", "-o", "d.blf", "--suite", suite, "--duration", "12", "--seed", "4"
    )
    assert code == 0, err
    assert f"{suite} suite (imu " in out
    decoded = pipeline.decode_logs(["d.blf"], pipeline.message_set())
    assert decoded.report.n_rejected == 0
    cam = decoded.orientations["camera"]
    if suite.startswith("drifting"):
        # In view ~60 % in segments of seconds: over 12 s fewer samples than 30 Hz·12 s
        # (P(no hidden segment in 12 s) is tiny) and at least one gap of a second or more
        # (it may be at the start or the end of the drive).
        gaps = np.diff(np.concatenate(([0.0], cam.times, [12.0])))
        assert len(cam) < 0.97 * 360 and gaps.max() > 1.0
    else:
        assert len(cam) == 360


@pytest.mark.parametrize("suite", ["fast_imu", "drifting_mild"])
def test_synth_and_validate_build_the_same_drive(workdir, capsys, suite):
    # One seed rule (replay.synth.simulate): `synth` and `validate` with the same seed,
    # profile, suite and duration replay the same truth and the same sensor samples.
    from ingest import default_mapping, read_log
    from replay.validate import drive_frames

    args = ["--duration", "2", "--seed", "1", "--profile", "highway", "--suite", suite]
    code, _, err = run_cli(capsys, "synth", "-o", "s.log", "--truth", "t.csv", *args)
    assert code == 0, err
    drive, _, messages = drive_frames(2.0, 1, "highway", default_mapping(), suite)
    truth = read_truth_csv("t.csv")
    # 17 significant digits in the truth CSV: the same drive to rounding
    err_rad = (drive.evaluate(truth.times).rotations.inv() * truth.rotations).magnitude()
    assert err_rad.max() < 1e-12
    # the same frames: ids and payloads exact, times to the candump format's 1 µs
    logged = read_log("s.log").to_messages()
    assert [m.arbitration_id for m in logged] == [m.arbitration_id for m in messages]
    assert [bytes(m.data) for m in logged] == [bytes(m.data) for m in messages]
    dt = np.array([a.timestamp - b.timestamp for a, b in zip(logged, messages, strict=True)])
    assert np.abs(dt).max() <= 1e-6
    # and a different seed is a different drive
    other, _, _ = drive_frames(2.0, 2, "highway", default_mapping(), suite)
    assert (other.evaluate(truth.times).rotations.inv() * truth.rotations).magnitude().max() > 1e-3
