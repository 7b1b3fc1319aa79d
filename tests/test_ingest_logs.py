"""Log files: python-can's own writers in every format, hand-made corrupt fixtures, errors."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import can
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples
from ingest import (
    LOG_READERS,
    LogFormatError,
    LogReadError,
    Reason,
    decode_frames,
    decode_log,
    default_mapping,
    encode_orientations,
    encode_vectors,
    merge_batches,
    read_log,
)

FILES = Path(__file__).parent / "files" / "ingest"
CANDUMP_MSG = "not a candump -L record '(<seconds>) <channel> <3 or 8 hex id>#<hex byte pairs>'"


def _drive(mapping, n=40):
    p = "FD_" if "FD_IMU_QUAT" in mapping.messages else ""
    rng = np.random.default_rng(7)
    t = 1.0 + np.arange(n) * 0.004  # whole milliseconds: TRC stores ms with 3 decimals
    rot = Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.3)
    w = rng.normal(size=(n, 3)) * 0.5
    ori = OrientationSamples(t, rot)
    return merge_batches(
        [
            encode_orientations(ori, mapping, p + "IMU_QUAT"),
            encode_orientations(ori, mapping, p + "CAM_POSE"),
            encode_vectors(t, w, mapping, p + "IMU_RATE"),
        ]
    )


def _write(path: Path, batch) -> None:
    with can.Logger(str(path)) as writer:  # python-can's own writer for the suffix
        for msg in batch.to_messages():
            writer.on_message_received(msg)


# Formats whose python-can writer/reader pair carries CAN FD frames (64-byte payloads).
FD_FORMATS = [".asc", ".blf", ".log", ".mf4"]


@pytest.mark.parametrize(
    ("suffix", "fd"),
    [(s, False) for s in sorted(LOG_READERS)] + [(s, True) for s in FD_FORMATS],
)
def test_round_trip_through_python_can_writer(tmp_path, suffix, fd):
    mapping = default_mapping(fd)
    batch = _drive(mapping)
    path = tmp_path / f"drive{suffix}"
    _write(path, batch)
    got = read_log(path)
    assert got.problems == ()
    assert len(got) == len(batch)
    # Payloads and ids bit-exact; times relative to the first frame within 1 µs (ASC and TRC
    # write microseconds as decimal text; BLF stores ns; MF4 float64).
    assert np.array_equal(got.arbitration_id, batch.arbitration_id)
    assert np.array_equal(got.length, batch.length)
    assert np.array_equal(got.data[:, : batch.data.shape[1]], batch.data)
    rel = (got.timestamps - got.timestamps[0]) - (batch.timestamps - batch.timestamps[0])
    assert np.abs(rel).max() < 1e-6
    res, direct = decode_frames(got, mapping), decode_frames(batch, mapping)
    res.report.check()
    assert res.report.n_decoded == len(batch) and res.report.n_rejected == 0
    for src in ("imu", "camera"):
        a, b = res.orientations[src].rotations, direct.orientations[src].rotations
        assert np.array_equal(a.as_quat(), b.as_quat())
    assert np.array_equal(res.rates["gyro"].rates, direct.rates["gyro"].rates)


def test_candump_fixture_exact_report():
    path = FILES / "corrupt.log"
    r = decode_log(path).report
    r.check()
    assert (r.read, r.n_decoded, r.n_rejected) == (13, 4, 9)
    assert dict(r.rejected) == {
        ("(log)", Reason.CORRUPT_RECORD): 2,
        ("IMU_RATE", Reason.WRONG_LENGTH): 2,
        ("IMU_RATE", Reason.CHECKSUM): 1,
        ("IMU_RATE", Reason.COUNTER_JUMP): 1,
        ("IMU_RATE", Reason.COUNTER_REPEAT): 1,
        ("IMU_RATE", Reason.TIMESTAMP_BACKWARDS): 1,
        ("0x7FF", Reason.UNKNOWN_ID): 1,
    }
    assert r.frames_lost["IMU_RATE"] == 4
    p = str(path)
    assert sorted(str(e) for e in r.examples) == sorted(
        [
            f"{p}:3: (log): corrupt record: {CANDUMP_MSG}: '(0.030000) vcan0 101#E602E80330F8Z80B'",
            f"{p}:9: (log): corrupt record: {CANDUMP_MSG}: '(0.090000) vcan0 10'",
            f"{p}:4: IMU_RATE: wrong length: 3 bytes, DBC says 8",
            f"{p}:5: IMU_RATE: wrong length: 10 bytes, DBC says 8",
            f"{p}:6: IMU_RATE: checksum failure: CRC 0x00, expected 0x68",
            f"{p}:7: IMU_RATE: counter jump: counter 1 -> 6 (4 frames lost)",
            f"{p}:12: IMU_RATE: counter repeat: counter 7 again",
            f"{p}:13: IMU_RATE: timestamp backwards: t=0.05 s after 0.08 s",
            f"{p}:10: 0x7FF: unknown id: 1 bytes",
        ]
    )
    # The decoded frames are those of lines 1, 2, 8 and 14.
    assert np.allclose(
        decode_log(path).rates["gyro"].times, [0.01, 0.02, 0.08, 0.12], rtol=0, atol=0
    )


def test_asc_fixture_exact_report():
    path = FILES / "corrupt.asc"
    r = decode_log(path).report
    r.check()
    # 9 frames, 2 corrupt lines and 1 bus-statistics line (a non-data record, its own reason)
    assert (r.read, r.n_decoded, r.n_rejected) == (12, 4, 8)
    p = str(path)
    assert sorted(str(e) for e in r.examples) == sorted(
        [
            f"{p}:9: (log): corrupt record: cannot parse Vector ASC record "
            "(ValueError: invalid literal for int() with base 16: 'G0'): "
            "'0.030000 1  101             Rx   d 8 E6 02 E8 03 30 F8 B8 G0'",
            f"{p}:10: (log): corrupt record: not a Vector ASC record: '0.040000 1  1'",
            f"{p}:15: (log): non-data record: bus statistics: "
            "'0.090000 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%'",
            f"{p}:11: IMU_RATE: wrong length: 3 bytes, DBC says 8",
            f"{p}:12: IMU_RATE: checksum failure: CRC 0x00, expected 0x35",
            f"{p}:13: IMU_RATE: counter jump: counter 1 -> 5 (3 frames lost)",
            f"{p}:17: IMU_RATE: counter repeat: counter 6 again",
            f"{p}:16: 0x7FF: unknown id: 1 bytes",
        ]
    )
    # Reading resumed after the bad line with the header state intact (hex base): the
    # frames after line 9 decode.
    assert read_log(path).locations.tolist() == [7, 8, 11, 12, 13, 14, 16, 17, 18]


def test_trc_skipped_line_and_csv_bad_line_counted(tmp_path):
    mapping = default_mapping()
    batch = _drive(mapping, n=5)
    for suffix in (".trc", ".csv"):
        path = tmp_path / f"d{suffix}"
        _write(path, batch)
        lines = path.read_text().splitlines(keepends=True)
        records = [i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith(";")]
        k = records[3]  # a record line in the middle (CSV: index 0 is the header)
        lines[k] = lines[k][: len(lines[k]) // 3] + "\n"  # truncate it
        path.write_text("".join(lines))
        got = read_log(path)
        assert len(got) == len(batch) - 1
        [prob] = got.problems
        assert prob.location == f"{path}:{k + 1}"
        # the position as numbers: the line, nothing else
        assert (prob.line, prob.frame, prob.byte, prob.position) == (k + 1, None, None, k + 1)
        res = decode_frames(got, mapping)
        res.report.check()
        assert res.report.rejected[("(log)", Reason.CORRUPT_RECORD)] == 1


def test_truncated_blf_reported(tmp_path):
    path = tmp_path / "d.blf"
    _write(path, _drive(default_mapping(), n=200))
    data = path.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: len(data) // 2])
    got = read_log(cut)
    [prob] = got.problems
    assert prob.location == f"{cut}@byte {len(data) // 2}"
    assert (prob.line, prob.frame, prob.byte) == (None, None, len(data) // 2)
    assert prob.position == math.inf  # a byte offset: after every frame read
    assert prob.detail.startswith(
        f"truncated: file has {len(data) // 2} bytes, its header says {len(data)};"
    )
    assert len(got) < 600


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(LogFormatError) as e:
        read_log(tmp_path / "x.pcap")
    assert str(e.value) == (
        f"no reader for log file '{tmp_path / 'x.pcap'}': suffix '.pcap' is not one of "
        ".asc, .blf, .csv, .log, .mf4, .trc"
    )
    with pytest.raises(LogReadError) as e:
        read_log(tmp_path / "missing.log")
    assert str(e.value) == f"cannot open log file '{tmp_path / 'missing.log'}': no such file"
    assert isinstance(e.value, OSError)
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"not a blf file at all" * 10)
    with pytest.raises(LogReadError, match="cannot read Vector BLF file"):
        read_log(bad)


def test_suffix_is_case_insensitive(tmp_path):
    shutil.copy(FILES / "corrupt.log", tmp_path / "UPPER.LOG")
    assert len(read_log(tmp_path / "UPPER.LOG")) == 11


def test_gz_logs_read_like_the_plain_file(tmp_path):
    import gzip

    plain = FILES / "corrupt.log"
    gz = tmp_path / "corrupt.log.gz"
    gz.write_bytes(gzip.compress(plain.read_bytes()))
    a, b = read_log(plain), read_log(gz)
    assert a.locations.tolist() == b.locations.tolist()
    assert np.array_equal(a.data, b.data)
    assert [p.location.replace(str(plain), "X") for p in a.problems] == [
        p.location.replace(str(gz), "X") for p in b.problems
    ]
    # a broken .gz: what was readable is kept, the break is a counted problem
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(gz.read_bytes()[:-12])
    got = read_log(cut)
    assert got.problems[-1].detail.startswith("reading stopped: EOFError")
    assert got.problems[-1].line is not None and got.problems[-1].frame is None
    with pytest.raises(LogFormatError) as e:
        read_log(tmp_path / "x.pcap.gz")
    assert str(e.value) == (
        f"no reader for log file '{tmp_path / 'x.pcap.gz'}': suffix '.pcap' is not one of "
        ".asc, .blf, .csv, .log, .mf4, .trc (optionally followed by .gz)"
    )
