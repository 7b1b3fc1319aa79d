"""Time windows of real logs (`ingest.read_log_window`), written by python-can's writers.

A window equals the same slice of the whole read (frames, payloads, locations, problems);
every frame read outside the window is counted; problems keep their whole-file positions.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples
from ingest import (
    STREAM_STOP_SLACK,
    ReadProblem,
    default_mapping,
    encode_orientations,
    encode_vectors,
    log_time_range,
    log_timestamps,
    merge_batches,
    read_log,
    read_log_window,
    write_log,
)

#: 10 s of a 100 Hz attitude + gyro pair from t = 1000 s: windows cut it in several places.
N_SAMPLES, STEP, T0 = 1000, 0.01, 1000.0

#: Windows: inside, open at the start, open at the end.
WINDOWS = [(1002.0, 1005.0), (-math.inf, 1001.0), (1003.5, math.inf)]


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    mapping = default_mapping()
    rng = np.random.default_rng(11)
    t = T0 + np.arange(N_SAMPLES) * STEP
    rot = Rotation.from_rotvec(rng.normal(size=(N_SAMPLES, 3)) * 0.3)
    batch = merge_batches(
        [
            encode_orientations(OrientationSamples(t, rot), mapping, "IMU_QUAT"),
            encode_vectors(t, rng.normal(size=(N_SAMPLES, 3)) * 0.5, mapping, "IMU_RATE"),
        ]
    )
    d = tmp_path_factory.mktemp("window_logs")
    out = {}
    for suffix in (".log", ".blf", ".mf4", ".asc"):
        out[suffix] = d / f"drive{suffix}"
        write_log(batch, out[suffix])
    # garbage lines at the start, inside and after the window of a candump log
    lines = out[".log"].read_text().splitlines(keepends=True)
    for i in (3, 700, 1500):
        lines[i] = "(12x.5) can0 123#zz\n"
    out["garbled"] = d / "garbled.log"
    out["garbled"].write_text("".join(lines))
    return out


@pytest.mark.parametrize("suffix", [".log", ".blf", ".mf4", ".asc"])
def test_window_equals_slice_of_whole_read_and_counts_the_rest(logs, suffix):
    path = logs[suffix]
    full = read_log(path)
    t = full.timestamps
    for a, b in WINDOWS:
        w = read_log_window(path, a, b)
        assert w.method == ("seek" if suffix == ".log" else "stream")
        sel = (t >= a) & (t <= b)
        np.testing.assert_array_equal(w.batch.timestamps, t[sel])
        np.testing.assert_array_equal(w.batch.data, full.data[sel])
        np.testing.assert_array_equal(w.batch.locations, full.locations[sel])
        if w.method == "seek":  # only the window's lines are read: nothing outside it
            assert (w.n_before, w.n_after) == (0, 0)
        else:  # streamed from the start; stops at the first frame past stop + slack
            assert w.n_before == np.count_nonzero(t < a)
            past = t > b + STREAM_STOP_SLACK
            assert w.n_after == np.count_nonzero((t > b) & ~past) + int(past.any())
        assert w.n_read == len(w.batch) + w.n_before + w.n_after


def test_whole_window_is_the_whole_read(logs):
    w = read_log_window(logs[".blf"], -math.inf, math.inf)
    full = read_log(logs[".blf"])
    assert w.method == "whole" and (w.n_before, w.n_after) == (0, 0)
    np.testing.assert_array_equal(w.batch.timestamps, full.timestamps)


def test_seek_window_problems_have_whole_file_lines(logs):
    path = logs["garbled"]
    full = read_log(path)
    assert [p.line for p in full.problems] == [4, 701, 1501]
    # frames of lines 4 … 1501 lie in [T0, T0 + 7.5 s): a window over most of it
    a, b = float(full.timestamps[10]), float(full.timestamps[1400])
    w = read_log_window(path, a, b)
    assert w.method == "seek"
    # the problem on line 701 is inside the byte range read; lines 4 and 1501 are not
    [p] = w.batch.problems
    assert (p.line, p.position, p.location) == (701, 701.0, f"{path}:701")
    assert p == full.problems[1]  # same origin, detail (no temporary file name), reason
    sel = (full.timestamps >= a) & (full.timestamps <= b)
    np.testing.assert_array_equal(w.batch.locations, full.locations[sel])


def test_time_scans_agree_with_the_whole_read(logs):
    for suffix in (".log", ".blf", ".mf4"):
        full = read_log(logs[suffix]).timestamps
        times, how = log_timestamps(logs[suffix])
        np.testing.assert_array_equal(times, full)
        assert how == {".log": "timestamp scan", ".mf4": "MDF4 master channels"}.get(
            suffix, "full pass"
        )
        t0, t1, _ = log_time_range(logs[suffix])
        assert (t0, t1) == (full.min(), full.max())


def test_window_errors(logs, tmp_path):
    with pytest.raises(ValueError) as e:
        read_log_window(logs[".log"], 5.0, 4.0)
    assert str(e.value) == "Expected `start` ≤ `stop`, got start = 5.0, stop = 4.0"
    with pytest.raises(ValueError, match="Expected `start` ≤ `stop`, got start = nan"):
        read_log_window(logs[".log"], math.nan, 4.0)


def test_read_problem_position_is_one_number():
    assert ReadProblem("f.blf", "x", frame=7).location == "f.blf@frame 7"
    assert ReadProblem("f.blf", "x", frame=7).position == 7.0
    assert ReadProblem("f.log", "x").position == math.inf
    assert ReadProblem("f.log", "x").location == "f.log"
    assert str(ReadProblem("f.log", "bad", line=3)) == "f.log:3: bad"
    with pytest.raises(ValueError) as e:
        ReadProblem("f.log", "x", line=3, byte=10)
    assert str(e.value) == "Expected at most one of `line`, `frame`, `byte`, got line, byte"
