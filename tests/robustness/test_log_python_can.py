"""The fast readers read exactly what python-can's readers read, frame by frame.

* python-can's own test logs (real CANalyzer/CANoe .asc and .blf, PCAN-View .trc 1.0–2.1,
  a .asc.gz), read in place from ../shared (``external_data``);
* synthetic logs written by python-can's writers in every text format: CAN FD, extended ids,
  remote and error frames, TRC versions 1.0 and 2.1 (what TRCWriter writes).

Compared per frame: timestamp (bit-exact), id, extended/remote/error/FD/BRS/ESI/rx flags,
DLC and payload bytes.
"""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest
from can.io.trc import TRCFileVersion
from log_oracle import message_key

from ingest import Reason, iter_log, read_log, read_log_table


def _python_can(path: Path) -> list[tuple]:
    with can.LogReader(str(path)) as reader:
        return [message_key(m) for m in reader]


def assert_same_as_python_can(path: Path) -> None:
    want = _python_can(path)
    table = read_log_table(path)
    got = [message_key(m) for m in table.to_messages()]
    assert len(got) == len(want)
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        assert g == w, f"{path} frame {i} (line/frame {int(table.locations[i])}): {g} != {w}"
    # the streaming reader agrees too
    assert [message_key(m) for m, _ in iter_log(path)] == want
    batch = read_log(path)
    assert len(batch) == len(want)
    # every line accounted for
    if table.counts is not None:
        table.counts.check()
        assert table.counts.frames == len(want)


# --- python-can's own test logs --------------------------------------------------------------
#: python-can's test/data logs as found in ../shared/python_can_test_logs (see its README).
SHARED_LOGS = [
    "hist_logfile.blf",
    "hist_logfile_can_fd.asc",
    "hist_logfile_vector_fd.asc",
    "issue_1256.asc",
    "issue_1299.asc",
    "issue_1905.blf",
    "logfile.asc",
    "logfile_errorframes.asc",
    "single_frame.asc",
    "single_frame_us_locale.asc",
    "test_CanErrorFrameExt.blf",
    "test_CanErrorFrames.asc",
    "test_CanFdMessage.asc",
    "test_CanFdMessage.blf",
    "test_CanFdMessage64.asc",
    "test_CanFdMessage64.blf",
    "test_CanFdRemoteMessage.asc",
    "test_CanMessage.asc",
    "test_CanMessage.asc.gz",
    "test_CanMessage.blf",
    "test_CanMessage.trc",
    "test_CanMessage2.blf",
    "test_CanMessage_V1_0_BUS1.trc",
    "test_CanMessage_V1_1.trc",
    "test_CanMessage_V1_3.trc",
    "test_CanMessage_V2_0_BUS1.trc",
    "test_CanMessage_V2_1.trc",
    "test_CanRemoteMessage.asc",
]


@pytest.mark.external_data
@pytest.mark.parametrize("name", SHARED_LOGS)
def test_python_can_test_logs_frame_by_frame(name, shared):
    path = shared / "python_can_test_logs" / name
    if not path.exists():
        pytest.skip(f"{path} not in this copy of the shared data")
    assert_same_as_python_can(path)
    table = read_log_table(path)
    # real tool output that is no CAN frame is a non-data record, never "corrupt"
    assert {p.reason for p in table.problems} <= {Reason.NON_DATA_RECORD}


@pytest.mark.external_data
def test_real_tool_records_counted_as_non_data(shared):
    base = shared / "python_can_test_logs"
    asc = read_log_table(base / "logfile.asc")
    details = [p.detail for p in asc.problems]
    assert sum(d.startswith("J1939 transport-protocol message:") for d in details) == 2
    assert sum(d.startswith("bus statistics:") for d in details) == 6
    assert sum(d.startswith("CAN controller status:") for d in details) == 3
    assert asc.counts.lines == len(base.joinpath("logfile.asc").read_text().splitlines())
    for name, kind in [
        ("test_CanMessage_V1_0_BUS1.trc", "TRC bus information row:"),
        ("test_CanMessage_V1_1.trc", "TRC record of type 'Warng'"),
        ("test_CanMessage_V2_1.trc", "TRC record of type 'ST'"),
    ]:
        [p] = read_log_table(base / name).problems
        assert p.reason == Reason.NON_DATA_RECORD and p.detail.startswith(kind)


# --- synthetic logs through python-can's writers ---------------------------------------------
_FD_LENGTHS = [0, 1, 5, 8, 12, 16, 20, 24, 32, 48, 64]


def _messages(seed: int, fd: bool, remote: bool, error: bool, n: int = 300) -> list[can.Message]:
    rng = np.random.default_rng(seed)
    t = 1_700_000_000.0 + np.cumsum(rng.exponential(2e-3, n))
    out = []
    for i in range(n):
        kind = rng.choice(["data", "fd", "remote", "error"], p=[0.7, 0.15, 0.1, 0.05])
        ext = bool(rng.integers(2))
        ident = int(rng.integers(0, 1 << 29 if ext else 1 << 11))
        ts = float(np.round(t[i], 6))  # what the text formats carry (µs)
        if kind == "fd" and fd:
            n_bytes = int(rng.choice(_FD_LENGTHS))
            out.append(
                can.Message(
                    timestamp=ts,
                    arbitration_id=ident,
                    is_extended_id=ext,
                    is_fd=True,
                    bitrate_switch=bool(rng.integers(2)),
                    error_state_indicator=bool(rng.integers(2)),
                    data=rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes(),
                )
            )
        elif kind == "remote" and remote:
            out.append(
                can.Message(
                    timestamp=ts,
                    arbitration_id=ident,
                    is_extended_id=ext,
                    is_remote_frame=True,
                    dlc=int(rng.integers(0, 9)),
                )
            )
        elif kind == "error" and error:
            out.append(can.Message(timestamp=ts, is_error_frame=True))
        else:
            n_bytes = int(rng.integers(0, 9))
            out.append(
                can.Message(
                    timestamp=ts,
                    arbitration_id=ident,
                    is_extended_id=ext,
                    is_rx=bool(rng.integers(2)),
                    data=rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes(),
                )
            )
    return out


def _write(path: Path, msgs, trc_version=None) -> None:
    with can.Logger(str(path)) as w:
        if trc_version is not None:
            w.file_version = trc_version
        for m in msgs:
            w.on_message_received(m)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize(
    ("suffix", "fd", "remote", "error"),
    [
        (".asc", True, True, True),
        (".log", True, True, True),
        (".csv", True, True, True),
        (".asc.gz", True, True, True),
        (".log.gz", True, True, True),
    ],
)
def test_synthetic_logs_frame_by_frame(tmp_path, seed, suffix, fd, remote, error):
    path = tmp_path / f"drive{suffix}"
    msgs = _messages(seed, fd, remote, error)
    _write(path, msgs)
    assert_same_as_python_can(path)
    table = read_log_table(path)
    assert table.problems == []
    # the kernel reads data frames (CAN FD too); remote/error frames (and an empty FD frame,
    # which python-can's ASC reader reads as remote) go to python-can
    special = sum(m.is_remote_frame or m.is_error_frame or (m.is_fd and not m.data) for m in msgs)
    assert table.counts.slow <= special + table.counts.header


@pytest.mark.parametrize("version", [TRCFileVersion.V1_0, TRCFileVersion.V2_1])
def test_synthetic_trc_frame_by_frame(tmp_path, version):
    # TRCWriter writes classic data frames only (it drops FD, remote and error frames)
    path = tmp_path / "drive.trc"
    _write(path, _messages(4, fd=False, remote=False, error=False), trc_version=version)
    assert_same_as_python_can(path)
    table = read_log_table(path)
    assert table.problems == []
    # every data frame went through the compiled kernel (only header lines did not)
    assert table.counts.slow == table.counts.header


def test_asc_decimal_base_and_fd_without_symbolic_name(tmp_path):
    """Hand-written variants python-can reads: 'base dec', CAN FD lines with and without a
    symbolic name, a DLC/length mismatch (python-can warns), remote FD."""
    path = tmp_path / "variants.asc"
    path.write_text(
        "date Mon Jan 01 00:00:00.000 am 2024\n"
        "base dec  timestamps absolute\n"
        "internal events logged\n"
        "Begin Triggerblock Mon Jan 01 00:00:00.000 am 2024\n"
        "   0.000000 Start of measurement\n"
        "   0.010000 1  256             Rx   d 8 1 2 3 4 5 6 7 255\n"
        "   0.020000 1  1000x           Tx   d 2 10 20\n"
        "   0.030000 CANFD   1 Rx      300                                   1 0 9 12 1 2 3"
        " 4 5 6 7 8 9 10 11 12 0 0 0 0 0 0 0 0\n"
        "   0.040000 CANFD   2 Tx      301  Name_X                  0 1 8 8 1 2 3 4 5 6 7 8\n"
        "   0.050000 CANFD   2 Tx      302                         0 1 8 9 1 2 3 4 5 6 7 8 9\n"
        "   0.060000 CANFD   1 Rx      303                         1 0 5 0 140000 73\n"
        "   0.070000 1  258             Rx   r\n"
        "End TriggerBlock\n"
    )
    assert_same_as_python_can(path)
    batch = read_log(path)
    assert len(batch) == 7 and batch.problems == ()
    # python-can's DLC/length-mismatch warning went into the batch, not to stderr
    [(text, n)] = batch.warnings
    assert n == 1 and "DLC vs Data Length mismatch" in text
