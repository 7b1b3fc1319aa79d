"""Attack: the command line as a new user types it (issue 10 items 2 and 11, issue 12 item 5).

Every error is exactly one ``error: …`` line on stderr with exit code 2 (argparse errors
too, with a hint instead of the usage block); options are spelled as python-can's tools
spell them; several logs are several drives.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nearcubic.__main__ import build_parser, describe_error, main
from nearcubic._cli import subcommand_modules

ROOT = Path(__file__).resolve().parents[2]


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


# --- argparse errors: one line and a hint --------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["smooth", "--rate", "-1"],
         "error: nearcubic smooth: argument --rate: expected a positive number, got '-1' "
         "(see 'nearcubic smooth --help')"),
        (["smooth", "--noise", "imu"],
         "error: nearcubic smooth: argument --noise: expected SOURCE=DEGREES with a positive "
         "number, e.g. imu=0.2, got 'imu' (see 'nearcubic smooth --help')"),
        (["validate", "--fault", "nope"],
         "error: nearcubic validate: argument --fault: invalid choice: 'nope' (choose from "
         "'drop', 'corrupt', 'time-offset') (see 'nearcubic validate --help')"),
        (["frobnicate"],
         "error: nearcubic: argument COMMAND: invalid choice: 'frobnicate' (choose from "
         + ", ".join(
             repr(m.__name__.rsplit(".", 1)[1].replace("_", "-")) for m in subcommand_modules()
         )
         + ") (see 'nearcubic --help')"),
        ([], "error: nearcubic: the following arguments are required: COMMAND "
             "(see 'nearcubic --help')"),
        (["smooth", "--workers", "0"],
         "error: nearcubic smooth: argument --workers: expected at least 1, got 0 "
         "(see 'nearcubic smooth --help')"),
    ],
)  # fmt: skip
def test_argparse_errors_are_one_line(capsys, argv, line):
    code, out, err = _run(capsys, *argv)
    assert code == 2 and out == ""
    assert err == line + "\n"


def test_argparse_error_in_a_subprocess_is_one_line(workdir):
    proc = subprocess.run(
        [sys.executable, "-m", "nearcubic", "smooth", "--window", "abc"],
        capture_output=True, text=True, cwd=workdir, timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: nearcubic smooth:")


# --- -v / -q / --debug before or after the subcommand -------------------------------------


def test_verbose_before_or_after_the_subcommand():
    p = build_parser()
    assert p.parse_args(["-v", "smooth"]).verbose == 1
    assert p.parse_args(["smooth", "-v"]).verbose == 1
    assert p.parse_args(["smooth", "-vv"]).verbose == 2
    assert p.parse_args(["smooth"]).verbose == 0
    assert p.parse_args(["smooth", "-q"]).quiet and not p.parse_args(["smooth"]).quiet
    assert p.parse_args(["validate", "--debug"]).debug
    assert p.parse_args(["--debug", "validate"]).debug


def test_debug_after_the_subcommand_raises(workdir):
    from ingest import LogReadError

    with pytest.raises(LogReadError, match=r"missing\.log"):
        main(["smooth", "missing.log", "--debug"])


# --- python-can's bus options ----------------------------------------------------------------


def test_bus_options_as_python_can_spells_them():
    from nearcubic._cli._bus import bus_options

    args = build_parser().parse_args(
        ["validate", "-i", "virtual", "-c", "vcan7", "-b", "500000", "--fd",
         "--data-bitrate", "2000000", "--bus-kwargs", "receive_own_messages=True"]
    )  # fmt: skip
    assert bus_options(args) == {
        "interface": "virtual", "channel": "vcan7", "bitrate": 500000, "fd": True,
        "data_bitrate": 2000000, "receive_own_messages": True,
    }  # fmt: skip
    assert bus_options(build_parser().parse_args(["validate"])) == {}


def test_bus_from_args_opens_a_real_virtual_bus():
    import can

    from nearcubic._cli._bus import bus_from_args

    args = build_parser().parse_args(["validate", "-i", "virtual", "-c", "h7-bus-test"])
    with bus_from_args(args) as rx, can.Bus(interface="virtual", channel="h7-bus-test") as tx:
        tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        msg = rx.recv(timeout=5)
    assert msg is not None and msg.arbitration_id == 0x123


def test_unknown_interface_is_one_line(capsys):
    code, _, err = _run(capsys, "validate", "-i", "nosuchinterface", "--duration", "1")
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("error: nearcubic validate: argument -i/--interface: invalid choice: ")


# --- --noise: the source must exist ---------------------------------------------------------


def test_noise_typo_of_a_source_is_rejected(workdir, capsys):
    code, out, err = _run(capsys, "smooth", "--noise", "camra=0.5")
    assert code == 2 and out == ""
    assert err == (
        "error: --noise camra=…: unknown source 'camra'; the message set's orientation "
        "sources are camera, imu, imu_euler\n"
    )


# --- errors of the code itself name type and place ---------------------------------------


def _lookup(table: dict, key: str) -> object:
    return table[key]


def _ratio(a: float, b: float) -> float:
    return a / b


def test_bare_keyerror_and_zero_division_say_what_and_where():
    try:
        _lookup({"QX": 1}, "CRC")
    except KeyError as exc:
        text = describe_error(exc)
    line = _lookup.__code__.co_firstlineno + 1
    assert text == (
        f"KeyError: missing key 'CRC' in _lookup() at tests/robustness/test_app_cli.py:{line} "
        "(an unexpected failure: rerun with --debug for the traceback and report it)"
    )
    try:
        _ratio(1.0, 0.0)
    except ZeroDivisionError as exc:
        text = describe_error(exc)
    assert text.startswith("ZeroDivisionError: float division by zero in _ratio() at ")
    # precise errors stay as they are
    assert describe_error(ValueError("Expected `rate` > 0, got -1")) == (
        "Expected `rate` > 0, got -1"
    )


def test_signal_used_twice_in_a_mapping_is_one_line(workdir, capsys):
    """A mapping that names the checksum signal as a quaternion component: whatever layer
    catches it, the user gets one line that names the signal (a KeyError from the decoder
    today; a MappingError once the mapping refuses it)."""
    text = (ROOT / "ingest" / "data" / "nearcubic.toml").read_text()
    (workdir / "nearcubic.dbc").write_bytes(
        (ROOT / "ingest" / "data" / "nearcubic.dbc").read_bytes()
    )
    (workdir / "m.toml").write_text(text.replace('["QX", "QY", "QZ"]', '["QX", "QY", "CRC"]', 1))
    log = str(ROOT / "recordings" / "city_30s.log")
    code, _, err = _run(capsys, "smooth", log, "--mapping", "m.toml")
    assert code == 2 and err.count("\n") == 1 and err.startswith("error: ")
    assert "CRC" in err and err != "error: 'CRC'\n"


# --- several logs are several drives (issue 10 item 2) --------------------------------------


@pytest.fixture(scope="module")
def two_drives(tmp_path_factory):
    """Two different drives made by ``nearcubic synth`` (a real CLI run each)."""
    d = tmp_path_factory.mktemp("drives")
    for seed in (1, 2):
        assert main(["synth", "-o", str(d / f"drive{seed}.blf"), "--duration", "6",
                     "--seed", str(seed), "--truth", str(d / f"truth{seed}.csv")]) == 0  # fmt: skip
    return d


def test_glob_without_workers_smooths_each_drive_alone(two_drives, workdir, capsys):
    code, out, err = _run(capsys, "smooth", str(two_drives / "drive*.blf"), "-o", "x.csv")
    assert code == 0, err
    assert out.count("== ") == 2 and "duplicates" not in out
    a, b = workdir / "x_drive1.blf.csv", workdir / "x_drive2.blf.csv"
    assert a.is_file() and b.is_file() and not (workdir / "x.csv").exists()
    # Each output equals a run on that log alone.
    for seed, path in ((1, a), (2, b)):
        assert main(["smooth", str(two_drives / f"drive{seed}.blf"), "-o", f"alone{seed}.csv"]) == 0
        capsys.readouterr()
        assert path.read_bytes() == (workdir / f"alone{seed}.csv").read_bytes()
    # ... and is accurate against its own drive's truth (a merged stream would not be).
    from nearcubic import schema

    for seed, path in ((1, a), (2, b)):
        truth = schema.read_truth(two_drives / f"truth{seed}.csv")
        table = np.loadtxt(path, delimiter=",", skiprows=1)
        k = np.searchsorted(truth.times, table[:, 0]).clip(0, truth.times.size - 1)
        keep = np.abs(truth.times[k] - table[:, 0]) < 1e-6
        from scipy.spatial.transform import Rotation

        err_deg = np.degrees(
            (Rotation.from_quat(table[keep, 2:6]).inv() * truth.rotations[k[keep]]).magnitude()
        )
        # 0.2° IMU at 200 Hz smoothed: RMS ≈ 0.03° (tests/test_cli_smooth.py); a second drive
        # interleaved would give errors of tens of degrees.
        assert keep.sum() > 500 and np.sqrt(np.mean(err_deg**2)) < 0.1


def test_glob_with_output_dataset_without_workers(two_drives, workdir, capsys):
    pq = pytest.importorskip("pyarrow.parquet")
    code, out, err = _run(capsys, "smooth", str(two_drives / "drive*.blf"),
                          "--output-dataset", "ds")  # fmt: skip
    assert code == 0, err
    assert "2 logs, 0 failed" in out
    for name in ("drive1.blf", "drive2.blf"):
        assert (workdir / "ds" / "estimates" / f"log={name}").is_dir()
    summary = pq.read_table(workdir / "ds" / "summary.parquet").to_pydict()
    assert summary["status"] == ["ok", "ok"]
    assert summary["log"] == ["drive1.blf", "drive2.blf"]


# --- progress bar on a terminal only (issue 12 item 4) --------------------------------------


def _stderr_on_a_terminal(argv: list[str], cwd: Path) -> tuple[int, str]:
    """Run the CLI with stderr on a pseudo-terminal (stdout a pipe); (exit code, stderr)."""
    import fcntl
    import pty
    import struct
    import termios

    leader, follower = pty.openpty()
    # a real terminal has a size; tqdm draws nothing into a 0-column one
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(
        [sys.executable, "-m", "nearcubic", *argv], stdout=subprocess.PIPE,
        stderr=follower, cwd=cwd, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    proc.communicate(timeout=300)
    os.close(leader)
    return proc.returncode, b"".join(chunks).decode("utf-8", "replace")


def test_progress_bar_on_a_terminal_and_quiet_with_q(workdir):
    code, err = _stderr_on_a_terminal(["smooth", "-o", "out.csv"], workdir)
    assert code == 0, err
    for stage in ("decoding", "smoothing", "writing"):
        assert f"city_30s.log: {stage}" in err, err
    code, err = _stderr_on_a_terminal(["smooth", "-q", "-o", "out.csv"], workdir)
    assert code == 0 and err == "", err


def test_no_progress_bar_when_not_a_terminal(workdir):
    proc = subprocess.run(
        [sys.executable, "-m", "nearcubic", "smooth", "-o", "out.csv"],
        capture_output=True, text=True, cwd=workdir, timeout=300,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    assert proc.returncode == 0 and proc.stderr == ""


@pytest.mark.parametrize("command", [["listen"], ["play", "x.log"]])
def test_dash_b_is_the_bitrate_everywhere(command):
    args = build_parser().parse_args([*command, "-i", "virtual", "-c", "c0", "-b", "500000"])
    assert (args.interface, args.channel, args.bitrate) == ("virtual", "c0", 500000)


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["smooth", "--gyro-noise", "1e-300"],
         "error: nearcubic smooth: argument --gyro-noise: expected a noise σ between 1e-150 and "
         "1e+150 (the smoother weighs by 1/σ²), got '1e-300' (see 'nearcubic smooth --help')"),
        (["smooth", "--noise", "imu=1e-300"],
         "error: nearcubic smooth: argument --noise: expected a σ between 1e-150 and 1e+150 "
         "degrees (the smoother weighs by 1/σ²), got 'imu=1e-300' "
         "(see 'nearcubic smooth --help')"),
    ],
)  # fmt: skip
def test_degenerate_sigma_is_refused_naming_the_option(capsys, argv, line):
    """1e-300 made the smoother divide by σ² = 0 (`error: float division by zero`)."""
    code, _, err = _run(capsys, *argv)
    assert code == 2 and err == line + "\n"


def test_one_bad_drive_of_several_fails_alone(two_drives, workdir, capsys):
    (workdir / "empty.blf").write_bytes(b"")  # not a BLF file: its read fails
    code, out, err = _run(
        capsys, "smooth", str(two_drives / "drive1.blf"), "empty.blf",
        str(two_drives / "drive2.blf"), "-o", "x.csv",
    )  # fmt: skip
    assert code == 1 and err == "", err
    assert out.count("FAILED empty.blf: ") == 1 and "1 of 3 logs failed: empty.blf" in out
    assert (workdir / "x_drive1.blf.csv").is_file() and (workdir / "x_drive2.blf.csv").is_file()
    assert not (workdir / "x_empty.blf.csv").exists()
