"""``nearcubic tags``: the bundled AprilTag video → samples CSV and camera-pose CAN log."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_cli_golden import check_error, check_golden, run_cli

from nearcubic import pipeline, schema

APRILTAG = Path(__file__).resolve().parents[1] / "recordings" / "apriltag"


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("tags.avi", "tags.avi.times.csv", "camera.toml"):
        shutil.copy(APRILTAG / name, name)
    return tmp_path


def test_tags_csv_and_log_agree(workdir, capsys):
    code, out, err = run_cli(capsys, "tags", "tags.avi", "--config", "camera.toml", "-o", "s.csv")
    assert code == 0, err
    check_golden("tags_csv.txt", out)
    header = Path("s.csv").read_text().split("\n", 1)[0].split(",")
    # the schema's time and quaternion columns (scalar last), then the tag diagnostics
    assert header == list(pipeline.TAG_SAMPLE_COLUMNS)
    assert header[:5] == [schema.TIME_COLUMN, *schema.QUATERNION_COLUMNS]
    table = np.loadtxt("s.csv", delimiter=",", skiprows=1, ndmin=2)
    as_truth = schema.read_truth("s.csv")
    assert as_truth.layout == "nearcubic schema"
    np.testing.assert_array_equal(as_truth.times, table[:, 0])
    code, out, err = run_cli(capsys, "tags", "tags.avi", "--config", "camera.toml", "-o", "c.log")
    assert code == 0, err
    decoded = pipeline.decode_logs(["c.log"], pipeline.message_set())
    assert decoded.report.n_rejected == 0
    cam = decoded.orientations["camera"]
    assert len(cam) == table.shape[0] > 0
    np.testing.assert_allclose(cam.times, table[:, 0], atol=1e-6)  # candump stores 1 µs
    csv_rot = Rotation.from_quat(table[:, 1:5])
    err_deg = np.degrees((csv_rot.inv() * cam.rotations).magnitude())
    # 16-bit quaternion components (resolution 3.05e-5): angle error ≤ 2·√3·1.5e-5 rad ≈ 0.003°
    assert err_deg.max() < 0.005
    info = decoded.extras["CAM_POSE_INFO"]
    np.testing.assert_array_equal(info["TagId"], table[:, 5])


def test_error_missing_config(workdir, capsys):
    check_error(capsys, "error_tags_config.txt", "tags", "tags.avi", "--config", "nope.toml")


def test_error_missing_video(workdir, capsys):
    check_error(capsys, "error_tags_video.txt", "tags", "none.avi", "--config", "camera.toml")


def test_error_bad_output_suffix(workdir, capsys):
    check_error(capsys, "error_tags_suffix.txt", "tags", "tags.avi", "--config", "camera.toml",
                "-o", "x.xyz")  # fmt: skip
