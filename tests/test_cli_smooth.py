"""``nearcubic smooth``: golden output on the bundled recording, accuracy against its truth,
every error path (one ``error:`` line, exit 2), ``--debug`` tracebacks."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_cli_golden import check_error, check_golden, run_cli

from ingest import LogReadError
from nearcubic import pipeline, schema
from replay.synth import read_truth_csv

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = ROOT / "recordings"
FILES = Path(__file__).parent / "files" / "cli"

#: Attitude error allowed against the truth (degrees). Measured: RMS 0.030°, max 0.063° (30 s
#: city drive, IMU σ 0.2°/axis at 200 Hz + gyro + camera). The raw IMU samples are off by
#: 0.35° RMS (√3 · 0.2°), the camera by 1.7°: an RMS below 0.06° shows the smoother averages
#: the IMU over many samples and fuses the gyro; 2× headroom for the smoother being retuned.
ATTITUDE_RMS_TOLERANCE_DEG = 0.06
ATTITUDE_MAX_TOLERANCE_DEG = 0.15


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """Run in an empty folder so paths in outputs are short and relative."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_bundled_recording_is_the_recordings_copy():
    for name in (pipeline.BUNDLED_RECORDING, pipeline.BUNDLED_TRUTH):
        shipped = (ROOT / "nearcubic" / "data" / name).read_bytes()
        assert shipped == (RECORDINGS / name).read_bytes(), name
    log_path, truth = pipeline.bundled_recording()
    assert log_path.read_bytes() == (RECORDINGS / pipeline.BUNDLED_RECORDING).read_bytes()
    assert truth.is_file()


def test_smooth_bundled_golden_and_accuracy(workdir, capsys):
    code, out, err = run_cli(capsys, "smooth", "-o", "out.csv")
    assert code == 0, err
    # Decode report and sample counts are exact; from "smoother:" on, numbers depend on the
    # smoother's tuning and are compared within 1 % (test_cli_golden).
    check_golden("smooth_bundled.txt", out, loose_from="smoother:")
    m = re.search(r"read (\d+) frames: decoded (\d+), rejected (\d+)", out)
    read, decoded, rejected = map(int, m.groups())
    assert read == decoded + rejected == 12900
    header = (workdir / "out.csv").read_text().split("\n", 1)[0]
    assert header.split(",") == schema.column_names(
        pipeline.smooth(
            pipeline.decode_logs([pipeline.bundled_recording()[0]], pipeline.message_set()),
            pipeline.message_set(),
            pipeline.smoother_options(),
        )
        .result.to_structured([1.0])
        .dtype.names
    )
    assert header.startswith("t_s,track,qx,qy,qz,qw,omega_body_x_dps,")
    table = np.loadtxt(workdir / "out.csv", delimiter=",", skiprows=1)
    truth = read_truth_csv(RECORDINGS / pipeline.BUNDLED_TRUTH)
    # Both on the 100 Hz grid k/100: match rows by grid index.
    k_out = np.rint(table[:, 0] * 100).astype(int)
    k_truth = np.rint(truth.times * 100).astype(int)
    common, i_out, i_truth = np.intersect1d(k_out, k_truth, return_indices=True)
    assert common.size >= 2990  # the track covers all but the first/last few ms
    est = Rotation.from_quat(table[i_out, 2:6])
    err_deg = np.degrees((est.inv() * truth.rotations[i_truth]).magnitude())
    assert np.sqrt(np.mean(err_deg**2)) < ATTITUDE_RMS_TOLERANCE_DEG
    assert err_deg.max() < ATTITUDE_MAX_TOLERANCE_DEG


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_formats_decode_like_the_log(suffix):
    """The .asc and .blf copies hold the same frames as the .log, times up to one shift.

    python-can reads .asc times relative to the first frame, and .blf times before 1980
    (these start at 0 s) without the file's start time (python-can 4.6: a 1970 SYSTEMTIME
    reads back as 0, ms-truncated): either way every time moves by the same constant, at most
    the first frame's time (2.265 ms here).
    """
    mapping = pipeline.message_set()
    ref = pipeline.decode_logs([RECORDINGS / "city_30s.log"], mapping)
    other = pipeline.decode_logs([RECORDINGS / f"city_30s{suffix}"], mapping)
    assert other.report.format() == ref.report.format()
    first = min(o.times[0] for o in ref.orientations.values() if len(o))
    shift = ref.orientations["imu"].times[0] - other.orientations["imu"].times[0]
    assert 0 <= shift <= first
    for src, o in ref.orientations.items():
        # .log and .asc store 1 µs, .blf 1 ns: times agree to the coarser resolution
        np.testing.assert_allclose(
            other.orientations[src].times + shift, o.times, rtol=0, atol=1.01e-6
        )
        assert np.array_equal(other.orientations[src].rotations.as_quat(), o.rotations.as_quat())


def test_two_logs_are_two_drives_and_options(workdir, capsys):
    """Several logs are several drives: each decoded and smoothed on its own (issue 10 item 2:
    the same drive given twice must not be merged into duplicates); options reach the
    smoother."""
    shutil.copy(RECORDINGS / "city_30s.blf", "a.blf")
    shutil.copy(RECORDINGS / "city_30s.log", "b.log")
    code, out, err = run_cli(
        capsys, "smooth", "a.blf", "b.log", "--window", "3", "--overlap", "1",
        "--noise", "camera=2", "--robust", "cauchy", "--rate", "10",
    )  # fmt: skip
    assert code == 0, err
    assert out.count("read 12900 frames: decoded 12900, rejected 0") == 2, out
    assert "read 25800" not in out
    assert out.count("window=3.0, overlap=1.0, robust=cauchy; σ camera 2°, imu 0.2°") == 2
    assert "duplicates" not in out, out


def test_corrupt_log_every_frame_accounted(workdir, capsys):
    """A log with corrupt and foreign frames: the report counts each by reason."""
    lines = (RECORDINGS / "city_30s.log").read_text().splitlines(keepends=True)[:2000]
    lines[10] = "(0.050000) vcan0 100#ZZ\n"  # bad hex: corrupt record
    lines[20] = "(0.060000) vcan0 7FF#0011223344556677 R\n"  # unknown id
    lines[30] = "(0.072265) vcan0 100#1122 R\n"  # IMU_QUAT with 2 bytes: wrong length
    Path("bad.log").write_text("".join(lines))
    code, out, err = run_cli(capsys, "smooth", "bad.log")
    assert code == 0, err
    check_golden("smooth_corrupt.txt", out, loose_from="smoother:")
    m = re.search(r"read (\d+) frames: decoded (\d+), rejected (\d+)", out)
    read, decoded, rejected = map(int, m.groups())
    assert read == decoded + rejected == 2000 and rejected >= 2


def test_parquet_matches_csv(workdir, capsys):
    pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    shutil.copy(RECORDINGS / "city_30s.blf", "a.blf")
    assert run_cli(capsys, "smooth", "a.blf", "--rate", "20", "-o", "out.parquet")[0] == 0
    assert run_cli(capsys, "smooth", "a.blf", "--rate", "20", "-o", "out.csv")[0] == 0
    table = pq.read_table("out.parquet")
    csv = np.loadtxt("out.csv", delimiter=",", skiprows=1)
    assert table.column_names == Path("out.csv").read_text().split("\n", 1)[0].split(",")
    assert table.column_names[:6] == ["t_s", "track", "qx", "qy", "qz", "qw"]
    got = np.column_stack([table[c].to_numpy() for c in table.column_names])
    np.testing.assert_allclose(got, csv, rtol=1e-9, atol=1e-11)  # CSV keeps 12 digits


def test_plot(workdir, capsys):
    shutil.copy(RECORDINGS / "city_30s.blf", "a.blf")
    code, _, err = run_cli(capsys, "smooth", "a.blf", "--plot", "p.png", "--rate", "20")
    assert code == 0, err
    assert Path("p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- error paths: one line on stderr, exit 2 ------------------------------------------------


def test_error_missing_log(workdir, capsys):
    check_error(capsys, "error_missing_log.txt", "smooth", "missing.log")


def test_error_unknown_suffix(workdir, capsys):
    Path("drive.xyz").write_text("")
    check_error(capsys, "error_unknown_suffix.txt", "smooth", "drive.xyz")


def test_error_bad_dbc(workdir, capsys):
    shutil.copy(FILES / "bad.dbc", "bad.dbc")
    shutil.copy(FILES / "bad_dbc.toml", "bad_dbc.toml")
    check_error(capsys, "error_bad_dbc.txt", "smooth", "x.log", "--mapping", "bad_dbc.toml")
    # --dbc alone: the shipped mapping on a bad DBC; the message names the DBC too
    code, _, err = run_cli(capsys, "smooth", "x.log", "--dbc", "bad.dbc")
    assert code == 2 and err.count("\n") == 1
    assert "cannot parse DBC 'bad.dbc'" in err


def test_error_bad_mapping(workdir, capsys):
    shutil.copy(ROOT / "ingest" / "data" / "nearcubic.dbc", "nearcubic.dbc")
    shutil.copy(FILES / "bad_mapping.toml", "bad_mapping.toml")
    check_error(capsys, "error_bad_mapping.txt", "smooth", "x.log", "--mapping",
                "bad_mapping.toml")  # fmt: skip


def test_error_missing_mapping(workdir, capsys):
    check_error(capsys, "error_missing_mapping.txt", "smooth", "x.log", "--mapping", "no.toml")


def test_error_output_suffix(workdir, capsys):
    check_error(capsys, "error_output_suffix.txt", "smooth", "-o", "out.txt")


def test_error_parquet_without_pyarrow(workdir, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # makes `import pyarrow` fail
    check_error(capsys, "error_no_pyarrow.txt", "smooth", "-o", "out.parquet")


def test_error_no_orientation(workdir, capsys):
    lines = (RECORDINGS / "city_30s.log").read_text().splitlines(keepends=True)
    Path("gyro.log").write_text("".join(ln for ln in lines[:500] if " 101#" in ln))
    check_error(capsys, "error_no_orientation.txt", "smooth", "gyro.log")


def test_debug_raises(workdir, capsys):
    from nearcubic.__main__ import main

    with pytest.raises(LogReadError, match=r"missing\.log"):
        main(["--debug", "smooth", "missing.log"])


def test_debug_prints_traceback(workdir):
    proc = subprocess.run(
        [sys.executable, "-m", "nearcubic", "--debug", "smooth", "missing.log"],
        capture_output=True,
        text=True,
        cwd=workdir,
        env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
    )
    assert proc.returncode != 0
    assert proc.stderr.startswith("Traceback (most recent call last):")
    assert proc.stderr.rstrip().endswith("cannot open log file 'missing.log': no such file")


def test_default_sigma_has_one_source(capsys):
    # The default sensor σ's live in fusion.smoother; the smoother, the pipeline's options,
    # the CLI help and the shipped message set all state those numbers.
    import math

    from fusion import AttitudeSmoother
    from fusion.smoother import DEFAULT_GYRO_NOISE, DEFAULT_ORIENTATION_NOISE

    assert AttitudeSmoother().config.orientation_noise == dict(DEFAULT_ORIENTATION_NOISE)
    assert AttitudeSmoother().config.gyro_noise == DEFAULT_GYRO_NOISE
    assert pipeline.smoother_options()["orientation_noise"] == dict(DEFAULT_ORIENTATION_NOISE)
    assert "gyro_noise" not in pipeline.smoother_options()  # the smoother's default applies
    with pytest.raises(TypeError):  # read-only: a caller cannot change everyone's default
        DEFAULT_ORIENTATION_NOISE["imu"] = 1.0
    code, out, _ = run_cli(capsys, "smooth", "--help")
    assert code == 0
    help_text = " ".join(out.split())
    assert "default camera=1 imu=0.2," in help_text and "(default 0.01," in help_text
    # The shipped message sets state the same σ's, to the 2 significant digits of the TOML
    # (0.0035 rad for 0.2° = 0.00349 rad: 0.3 %; 0.0175 for 1° = 0.01745: 0.3 %).
    for fd in (False, True):
        mapping = pipeline.message_set(fd=fd)
        inputs = [
            mm for mm in mapping.messages.values() if mm.kind in pipeline.SMOOTHER_INPUT_KINDS
        ]
        stated = {mm.source: mm.noise_sigma for mm in inputs if mm.noise_sigma is not None}
        for source, sigma in DEFAULT_ORIENTATION_NOISE.items():
            assert math.isclose(stated[source], sigma, rel_tol=5e-3), (fd, source)
        assert math.isclose(stated["gyro"], DEFAULT_GYRO_NOISE, rel_tol=5e-3)


def test_pipeline_docstring_example_runs(workdir, capsys):
    # The usage example of nearcubic.pipeline's docstring, on the bundled recording.
    for name, to in ((pipeline.BUNDLED_RECORDING, "drive.log"),
                     (pipeline.BUNDLED_TRUTH, "drive_truth.csv")):  # fmt: skip
        shutil.copy(RECORDINGS / name, workdir / to)
    doc = pipeline.__doc__
    code = "\n".join(
        line[4:] for line in doc[doc.index("::\n") + 3 :].splitlines() if line.startswith("    ")
    )
    assert "pipeline.smooth(decoded, mapping," in code
    exec(compile(code, "nearcubic.pipeline docstring", "exec"), {})
    out = capsys.readouterr().out
    assert "against truth" in out and "orientation imu" in out
    header = (workdir / "drive_smoothed.csv").read_text().split("\n", 1)[0]
    assert header.startswith("t_s,track,qx,qy,qz,qw,")
