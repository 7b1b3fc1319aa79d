"""Attack: wild frame times in real log files (issue 10, item 6).

A NaN/inf time must reject that frame alone (counted, with file:line) instead of aborting the
decode; a 1e300 time mid-log, or a first frame at 0 before Unix times, must reject that frame
alone instead of making every later frame "timestamp backwards".
"""

from __future__ import annotations

import can
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ingest._log_text as log_text
from fusion import OrientationSamples
from ingest import Reason, decode_log, default_mapping, iter_log, read_log
from ingest._logs import MAX_TIMESTAMP_JUMP, TIMESTAMP_WINDOW, implausible_times
from replay.encode import encode_orientations, encode_vectors, merge_batches


def _messages(n=60, t0=1.0):
    mapping = default_mapping()
    rng = np.random.default_rng(3)
    t = t0 + np.arange(n) * 0.01
    ori = OrientationSamples(t, Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.3))
    batch = merge_batches(
        [
            encode_orientations(ori, mapping, "IMU_QUAT"),
            encode_vectors(t, rng.normal(size=(n, 3)) * 0.5, mapping, "IMU_RATE"),
        ]
    )
    return batch.to_messages()


def _write(path, msgs):
    with can.Logger(str(path)) as w:  # python-can's own writer for the suffix
        for m in msgs:
            w.on_message_received(m)


def _log_rejects(report):
    return {r: n for (name, r), n in report.rejected.items() if name == "(log)"}


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_time_rejects_one_frame_with_its_line(tmp_path, bad):
    msgs = _messages()
    msgs[37].timestamp = bad
    path = tmp_path / "drive.csv"  # CSVWriter writes repr(timestamp): 'nan', 'inf'
    _write(path, msgs)
    res = decode_log(path)  # used to raise "Expected `times` to be finite ... index 37"
    rep = res.report
    rep.check()
    assert rep.read == len(msgs)
    # the frame after the rejected one of that id then shows a counter gap (decoder's rule)
    assert dict(rep.by_reason()) == {Reason.NON_FINITE_TIMESTAMP: 1, Reason.COUNTER_JUMP: 1}
    [ex] = [e for e in rep.examples if e.reason == Reason.NON_FINITE_TIMESTAMP]
    assert ex.location == f"{path}:{37 + 2}"  # header line + 1-based
    assert ex.detail == f"t={bad!r}"


def test_huge_time_mid_log_rejected_alone(tmp_path):
    msgs = _messages()
    k = 50
    msgs[k].timestamp = 1e300
    path = tmp_path / "drive.csv"
    _write(path, msgs)
    rep = decode_log(path).report
    rep.check()
    assert _log_rejects(rep) == {Reason.IMPLAUSIBLE_TIMESTAMP: 1}
    # before: every later frame of the id "timestamp backwards"; now only the counter gap
    assert dict(rep.by_reason()) == {Reason.IMPLAUSIBLE_TIMESTAMP: 1, Reason.COUNTER_JUMP: 1}
    [ex] = [e for e in rep.examples if e.reason == Reason.IMPLAUSIBLE_TIMESTAMP]
    assert ex.location == f"{path}:{k + 2}"
    assert ex.detail.startswith("t=1e+300 s is 1e+300 s from the median")


def test_huge_time_in_candump_line(tmp_path):
    msgs = _messages()
    path = tmp_path / "drive.log"
    _write(path, msgs)
    lines = path.read_text().splitlines(keepends=True)
    k = 20
    rest = lines[k].split(")", 1)[1]
    lines[k] = f"({10**300}.000000){rest}"  # what a logger with a broken clock writes
    path.write_text("".join(lines))
    batch = read_log(path)
    assert len(batch) == len(msgs) - 1
    [p] = batch.problems
    assert (p.location, p.reason) == (f"{path}:{k + 1}", Reason.IMPLAUSIBLE_TIMESTAMP)
    rep = decode_log(path).report
    assert Reason.TIMESTAMP_BACKWARDS not in rep.by_reason()


def test_first_frame_at_zero_before_unix_times(tmp_path):
    msgs = _messages(t0=1.7e9)
    msgs[0].timestamp = 0.0
    path = tmp_path / "drive.csv"
    _write(path, msgs)
    batch = read_log(path)
    [p] = batch.problems
    assert (p.location, p.reason) == (f"{path}:2", Reason.IMPLAUSIBLE_TIMESTAMP)
    assert batch.timestamps.min() >= 1.7e9


def test_clock_step_is_kept(tmp_path):
    """A step of the clock (many frames at the new time) is data, not a wild frame."""
    msgs = _messages()
    for m in msgs[len(msgs) // 2 :]:
        m.timestamp += 3600.0
    path = tmp_path / "drive.csv"
    _write(path, msgs)
    batch = read_log(path)
    assert batch.problems == () and len(batch) == len(msgs)


def test_two_frames_far_apart_are_both_kept(tmp_path):
    """With no majority there is no telling which time is wrong: nothing is rejected."""
    path = tmp_path / "two.log"
    path.write_text("(0.000000) vcan0 100#\n(601.000000) vcan0 100#\n")
    assert len(read_log(path)) == 2


def _oracle(t, half, limit):
    """The rule literally, one position at a time."""
    bad = []
    for i in range(t.size):
        w = t[max(0, i - half) : i + half + 1]
        med = np.median(w)
        if abs(t[i] - med) > limit and 2 * np.sum(np.abs(w - med) <= limit) > w.size:
            bad.append(i)
    return bad


@pytest.mark.parametrize("seed", range(6))
def test_rule_matches_literal_oracle(seed):
    rng = np.random.default_rng(seed)
    n = 400
    t = np.cumsum(rng.exponential(0.01, n))
    wild = rng.choice(n, size=12, replace=False)
    t[wild] += rng.choice([-1, 1], 12) * 10 ** rng.uniform(2, 300, 12)
    t[n // 2 :] += 5000.0  # and one clock step
    got, _ = implausible_times(t)
    assert got.tolist() == _oracle(t, TIMESTAMP_WINDOW, MAX_TIMESTAMP_JUMP)


def test_streaming_matches_whole_log(tmp_path, monkeypatch):
    """iter_log decides across small blocks exactly what read_log decides on the whole log."""
    rng = np.random.default_rng(5)
    msgs = _messages(n=400)
    for k in rng.choice(len(msgs), size=10, replace=False):
        msgs[k].timestamp = float(rng.choice([1e300, 0.0, 1e9]))
    path = tmp_path / "drive.csv"
    _write(path, msgs)
    whole = read_log(path)
    monkeypatch.setattr(log_text, "BLOCK_BYTES", 700)  # ~10 lines per block
    problems = []
    streamed = list(iter_log(path, problems))
    assert [loc for _, loc in streamed] == whole.locations.tolist()
    assert [m.timestamp for m, _ in streamed] == whole.timestamps.tolist()
    assert sorted(p.location for p in problems) == sorted(p.location for p in whole.problems)
    assert {p.reason for p in whole.problems} == {Reason.IMPLAUSIBLE_TIMESTAMP}


@pytest.mark.parametrize(
    ("suffix", "text"),
    [
        (".log", "(0.01) vcan0 101#00\n(nan) vcan0 101#01\n(0.03) vcan0 101#02\n"),
        (".log", "(0.01) vcan0 101#00\n(inf) vcan0 101#01\n(0.03) vcan0 101#02\n"),
        (
            ".trc",
            ";$FILEVERSION=2.1\n;$STARTTIME=45000.5\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n"
            "      1        10.000 DT 1      0101 Rx -  1    00\n"
            "      2           nan DT 1      0101 Rx -  1    01\n"
            "      3        30.000 DT 1      0101 Rx -  1    02\n",
        ),
    ],
)
def test_non_finite_time_in_hand_written_lines(tmp_path, suffix, text):
    path = tmp_path / f"d{suffix}"
    path.write_text(text)
    batch = read_log(path)
    assert len(batch) == 2
    [p] = batch.problems
    assert p.reason == Reason.NON_FINITE_TIMESTAMP
    assert p.location == f"{path}:{text.count(chr(10)) - 1}"
