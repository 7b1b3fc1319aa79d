"""Attack: corrupt, foreign and pathological text logs (issue 10, items 6, 7 and 11).

Every line of a text log is a frame, a blank/header/comment line, or a counted problem with
its line number; nothing vanishes, random bytes are never "0 frames, 0 rejected", a
gigabyte line is skipped in bounded memory, and python-can's warnings end up in the report
instead of on stderr.
"""

from __future__ import annotations

import logging
import tracemalloc

import can
import numpy as np
import pytest

import ingest._log_text as log_text
from ingest import Reason, decode_frames, decode_log, default_mapping, read_log, read_log_table
from ingest._log_text import BLOCK_BYTES, MAX_RECORD_BYTES
from ingest._report import MAX_QUOTED_CHARS

HEADER_ASC = (
    "date Mon Jan 01 00:00:00.000 am 2024\n"
    "base hex  timestamps absolute\n"
    "internal events logged\n"
    "// version 9.0.0\n"
    "Begin Triggerblock Mon Jan 01 00:00:00.000 am 2024\n"
    "   0.000000 Start of measurement\n"
)


def _problems(table):
    return [(int(p.location.rsplit(":", 1)[1]), p.reason) for p in table.problems]


def test_asc_corrupt_lines_never_vanish(tmp_path):
    """python-can's ASCReader skips what its regex does not match; here each such line is a
    counted problem with its line number, or a non-data record when a tool wrote it."""
    body = [
        "   0.010000 1  101             Rx   d 8 5C 00 E8 03 30 F8 B8 0B",  # 7 frame
        "   0.0200#0 1  101             Rx   d 8 01 01 E8 03 30 F8 B8 0B",  # 8 corrupt
        "   0.030000 1  101             Qx   d 8 01 01 E8 03 30 F8 B8 0B",  # 9 corrupt
        "   0.040000 1  10X1            Rx   d 8 01 01 E8 03 30 F8 B8 0B",  # 10 corrupt
        "\x00\x17garbage\xff",  # 11 corrupt
        "   0.050000 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%",  # 12 non-data
        "   0.060000 1  J1939TP FEE3p  6 0 0 - Rx d 23 A0 0F A6 60 3B D1 40 1F",  # 13 non-data
        "   0.070000 CAN 1 Status:chip status error active",  # 14 non-data
        "",  # 15 blank
        "   0.080000 1  102             Tx   d 2 AA BB",  # 16 frame
        "End TriggerBlock",  # 17 header
    ]
    path = tmp_path / "bad.asc"
    path.write_bytes((HEADER_ASC + "\n".join(body) + "\n").encode("latin-1"))
    table = read_log_table(path)
    assert table.locations.tolist() == [7, 16]
    c, nd = Reason.CORRUPT_RECORD, Reason.NON_DATA_RECORD
    assert _problems(table) == [(8, c), (9, c), (10, c), (11, c), (12, nd), (13, nd), (14, nd)]
    table.counts.check()
    assert (table.counts.lines, table.counts.header, table.counts.blank) == (17, 7, 1)
    # python-can itself drops lines 8, 9, 11-14 silently and stops at line 10
    with path.open(errors="replace") as f, pytest.raises(ValueError, match="10X1"):
        list(can.ASCReader(f))
    rep = decode_log(path).report
    rep.check()
    assert rep.read == 2 + 7
    assert rep.rejected[("(log)", c)] == 4 and rep.rejected[("(log)", nd)] == 3


@pytest.mark.parametrize("suffix", [".asc", ".log", ".csv", ".trc"])
def test_random_bytes_are_reported_not_empty(tmp_path, suffix):
    rng = np.random.default_rng(11)
    path = tmp_path / f"random{suffix}"
    path.write_bytes(rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes())
    table = read_log_table(path)
    table.counts.check()
    assert len(table) == 0
    n_lines = path.read_bytes().count(b"\n") + 1
    assert table.counts.lines == n_lines
    # every line but blank and comment (';' in .trc) lines is a corrupt record
    c = table.counts
    assert c.problems[Reason.CORRUPT_RECORD] == n_lines - c.blank - c.header > 0
    rep = decode_frames(table.to_batch(), default_mapping()).report
    assert rep.read > 0 and rep.n_rejected == rep.read


def test_random_trc_warnings_go_to_report_not_stderr(tmp_path, capsys, caplog):
    rng = np.random.default_rng(2)
    path = tmp_path / "random.trc"
    # random bytes in lines of a few words: python-can logs "Failed to parse message" for
    # each (raw bytes on stderr) when it reads them
    words = [
        rng.integers(33, 256, rng.integers(1, 6), dtype=np.uint8).tobytes() for _ in range(300)
    ]
    lines = [b" ".join(words[i : i + 2]) for i in range(0, 300, 2)]
    path.write_bytes(b"\n".join(lines) + b"\n")
    with caplog.at_level(logging.WARNING, logger="can.io.trc"), path.open(errors="replace") as f:
        list(can.TRCReader(f))  # python-can alone: warnings are emitted
    assert any("Failed to parse message" in r.getMessage() for r in caplog.records)
    n_python_can = sum("Failed to parse message" in r.getMessage() for r in caplog.records)
    caplog.clear()
    capsys.readouterr()
    with caplog.at_level(logging.WARNING):
        batch = read_log(path)
        rep = decode_frames(batch, default_mapping()).report
    assert caplog.records == []
    assert capsys.readouterr().err == ""
    [(text, n)] = batch.warnings
    assert n == n_python_can
    assert text.startswith("can.io.trc: ") and "TRCReader: Failed to parse message" in text
    assert len(text) < 2 * MAX_QUOTED_CHARS  # quoted, cut
    assert sum(rep.reader_warnings.values()) == n
    assert "python-can reader warnings" in rep.format()
    c = read_log_table(path).counts  # all lines but ';' comments and blank ones are corrupt
    assert rep.rejected[("(log)", Reason.CORRUPT_RECORD)] == len(lines) - c.header - c.blank > 100


def _tracemalloc_peak(fn):
    tracemalloc.start()
    try:
        out = fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return out, peak


def test_sparse_endless_line_reads_in_bounded_memory(tmp_path):
    """A 50 MB sparse file (NUL bytes, no newline) used to be read as one line whole."""
    path = tmp_path / "sparse.log"
    size = 50_000_000
    with path.open("wb") as f:
        f.write(b"(0.010000) vcan0 101#00\n")
        f.truncate(size)
    table, peak = _tracemalloc_peak(lambda: read_log_table(path))
    assert len(table) == 1
    [p] = table.problems
    assert p.reason == Reason.RECORD_TOO_LONG and p.location == f"{path}:2"
    assert p.detail.startswith(f"line of {size - 24} bytes is longer than MAX_RECORD_BYTES")
    assert len(p.detail) < 200
    # a few blocks at most, never the line (50 MB)
    assert peak < 8 * BLOCK_BYTES, peak


def test_huge_line_between_frames(tmp_path):
    path = tmp_path / "huge.log"
    good = b"(0.010000) vcan0 101#0011\n"
    with path.open("wb") as f:
        f.write(good * 3)
        f.write(b"(0.020000) vcan0 101#" + b"AB" * 25_000_000 + b"\n")  # a 50 MB record
        f.write(good * 2)
    table, peak = _tracemalloc_peak(lambda: read_log_table(path))
    assert table.locations.tolist() == [1, 2, 3, 5, 6]
    [p] = table.problems
    assert (p.location, p.reason) == (f"{path}:4", Reason.RECORD_TOO_LONG)
    assert "'(0.020000) vcan0 101#ABABAB" in p.detail
    assert peak < 8 * BLOCK_BYTES, peak
    rep = decode_log(path).report
    assert rep.rejected[("(log)", Reason.RECORD_TOO_LONG)] == 1
    assert all(len(e.detail) <= 240 for e in rep.examples)


def test_long_line_inside_a_block(tmp_path, monkeypatch):
    """A line over the cap that fits in a block is rejected the same way."""
    monkeypatch.setattr(log_text, "MAX_RECORD_BYTES", 64)
    path = tmp_path / "d.log"
    path.write_text("(0.01) vcan0 101#00\n(0.02) vcan0 101#" + "00" * 40 + "\n(0.03) vcan0 101#\n")
    table = read_log_table(path)
    assert table.locations.tolist() == [1, 3]
    assert _problems(table) == [(2, Reason.RECORD_TOO_LONG)]
    assert MAX_RECORD_BYTES > 600  # the real cap leaves room for any real record


@pytest.mark.parametrize("block", [7, 64, 1000])
@pytest.mark.parametrize("suffix", [".asc", ".log", ".csv", ".trc"])
def test_block_boundaries_do_not_change_anything(tmp_path, monkeypatch, block, suffix):
    msgs = [
        can.Message(
            timestamp=1.0 + 0.001 * i,
            arbitration_id=0x100 + i,
            is_extended_id=bool(i % 3 == 0),
            data=bytes(range(i % 9)),
        )
        for i in range(120)
    ]
    path = tmp_path / f"d{suffix}"
    with can.Logger(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)
    whole = read_log_table(path)
    monkeypatch.setattr(log_text, "BLOCK_BYTES", block)
    part = read_log_table(path)
    assert part.locations.tolist() == whole.locations.tolist()
    assert part.timestamps.tolist() == whole.timestamps.tolist()
    assert np.array_equal(part.data, whole.data)
    assert part.counts == whole.counts and len(part) == len(msgs)
