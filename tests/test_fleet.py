"""Fleet post-processing on a real Dask LocalCluster: chunking equals the serial run.

Logs are synthetic drives (seeded `replay.synth`) encoded with the shipped DBC and written by
python-can (`replay.write_log`) to .log/.blf/.mf4. One cluster of two worker processes (one
thread each) is shared by the module.
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")
pa_ds = pytest.importorskip("pyarrow.dataset")

from fusion import AttitudeSmoother  # noqa: E402
from ingest import Reason, decode_log, default_mapping  # noqa: E402
from nearcubic import fleet, pipeline, schema  # noqa: E402
from replay import write_log  # noqa: E402
from replay.synth import SensorSuite, make_drive  # noqa: E402

FILES = Path(__file__).parent / "files" / "fleet"
#: The value columns of the estimates (nearcubic.schema names), compared with a serial run.
COLUMNS = tuple(c for c in schema.column_names() if c != "track")
#: Chunked vs serial: the blocks are solved from identical samples by identical code, so the
#: numbers agree to rounding; 1e-9 is the bound the design promises (measured: 0 exactly).
TOL = 1e-9
#: Owned seconds per chunk in the tests: 8 blocks of 1.5 s; a 50 s log gives 5 chunks.
CHUNK = 12.0


def _write_drive(path: Path, duration: float, seed: int) -> Path:
    drive = make_drive(duration, seed=seed, profile="city")
    rec = SensorSuite.standard().sample(drive, seed=seed + 100)
    batch = pipeline.encode_recording([*rec.orientations, *rec.rates], default_mapping())
    write_log(batch.to_messages(), path)
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet_logs")
    out = {
        "long": _write_drive(d / "long.log", 50.0, 1),
        "long_blf": _write_drive(d / "long_blf.blf", 40.0, 2),
        "small_a": _write_drive(d / "small_a.log", 8.0, 3),
        "small_b": _write_drive(d / "small_b.blf", 8.0, 4),
        "small_c": _write_drive(d / "small_c.mf4", 6.0, 5),
    }
    # a candump log with garbage lines in the middle: counted as corrupt records
    lines = out["small_a"].read_text().splitlines(keepends=True)
    for i in (100, 101, 700):
        lines[i] = "(12x.5) can0 123#zz\n"
    bad = d / "garbled.log"
    bad.write_text("".join(lines))
    out["garbled"] = bad
    return out


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def setup():
    mapping = default_mapping()
    # block-local smoother: chunks are exact (the default track-level pass makes a log one
    # chunk: test_track_level_smoother_is_one_chunk_per_log)
    opts = {**pipeline.smoother_options(), "track_level": False}
    return mapping, opts, AttitudeSmoother(**opts)


def _serial(path: Path, mapping, opts) -> tuple[np.ndarray, pipeline.SmoothRun]:
    run = pipeline.smooth(decode_log(path, mapping), mapping, opts)
    return run.result.to_structured(run.times), run


def _estimates(output: Path, name: str) -> np.ndarray:
    t = pa_ds.dataset(output / "estimates", partitioning="hive").to_table()
    t = t.filter(pa_ds.field("log") == name).sort_by("t_s")
    return {c: t[c].to_numpy() for c in (*COLUMNS, "track")}


def _check_equal(got, want) -> None:
    want = schema.to_table(want)  # serial structured rows → the dataset's columns
    assert got["t_s"].size == want["t_s"].size
    assert np.unique(got["t_s"]).size == got["t_s"].size  # no duplicates
    for c in COLUMNS:
        np.testing.assert_allclose(got[c], want[c], rtol=0, atol=TOL, err_msg=c)
    np.testing.assert_array_equal(got["track"], want["track"])


def test_one_long_log_in_chunks_equals_serial(logs, client, setup, tmp_path):
    mapping, opts, smoother = setup
    s = fleet.run_fleet(
        [logs["long"], logs["long_blf"]], mapping=mapping, smoother=smoother, scheduler=client,
        output=tmp_path, progress=False, chunk_duration=CHUNK,
    )  # fmt: skip
    assert s.ok, s.format()
    for key in ("long", "long_blf"):
        want, run = _serial(logs[key], mapping, opts)
        info = next(x for x in s.logs if x.path == str(logs[key]))
        assert info.chunks >= 4
        _check_equal(_estimates(tmp_path, info.name), want)
        # decode report and residual statistics add up to the serial ones
        assert info.report.read == run.decoded.report.read
        assert info.report.decoded == run.decoded.report.decoded
        for src in ("imu", "camera"):
            _, r, flag = run.result.residuals(src)
            ok = np.isfinite(r) & ~flag
            # sums of squares over chunks vs one sum: rounding only (≲ 1e-12 relative)
            assert info.rms(src) == pytest.approx(math.sqrt(np.mean(r[ok] ** 2)), rel=1e-9)
            assert info.sources[src].outliers == int(flag.sum())
        blocks = pa_ds.dataset(tmp_path / "blocks", partitioning="hive").to_table()
        blocks = blocks.filter(pa_ds.field("log") == info.name).sort_by("start")
        np.testing.assert_allclose(
            blocks["start"].to_numpy(), [b.start for b in run.result.blocks], rtol=0, atol=TOL
        )
        np.testing.assert_allclose(
            blocks["mu"].to_numpy(), [b.mu for b in run.result.blocks], rtol=0, atol=TOL
        )
    summary = pa_ds.dataset(tmp_path / "summary.parquet").to_table()
    assert summary.num_rows == 2 and set(summary["status"].to_pylist()) == {"ok"}


def test_many_small_logs_and_a_corrupt_one(logs, client, setup, tmp_path):
    mapping, opts, smoother = setup
    corrupt = FILES / "corrupt.blf"
    missing = tmp_path / "missing.log"
    paths = [logs["small_a"], corrupt, logs["small_b"], logs["small_c"], missing]
    paths.append(logs["garbled"])
    s = fleet.run_fleet(
        paths, mapping=mapping, smoother=smoother, scheduler=client, output=tmp_path / "out",
        progress=False,
    )  # fmt: skip
    assert not s.ok
    failed = {f.path: f.error for f in s.failures}
    assert set(failed) == {str(corrupt), str(missing)}
    assert "corrupt record" in failed[str(corrupt)] and "no such file" in failed[str(missing)]
    names = {x.path: x.name for x in s.logs}
    present = {p.name for p in (tmp_path / "out" / "estimates").iterdir()}
    assert present == {f"log={names[str(p)]}" for p in paths if str(p) not in failed}
    for p in (logs["small_a"], logs["small_b"], logs["small_c"], logs["garbled"]):
        want, _ = _serial(p, mapping, opts)
        _check_equal(_estimates(tmp_path / "out", names[str(p)]), want)
    garbled = next(x for x in s.logs if x.path == str(logs["garbled"]))
    assert garbled.report.by_reason()[Reason.CORRUPT_RECORD] == 3
    assert "FAILED" in s.format() and str(corrupt) in s.format()


def test_garbled_long_log_chunked_report_equals_serial(logs, setup, tmp_path):
    """Corrupt records are counted once, by the chunk owning the frame before them."""
    mapping, _, smoother = setup
    lines = logs["long"].read_text().splitlines(keepends=True)
    for i in (50, 9000, 9001, 20000):  # spread over several chunks
        lines[i] = lines[i][:-4] + "Z\n"
    path = tmp_path / "garbled_long.log"
    path.write_text("".join(lines))
    s = fleet.run_serial(
        [path], mapping=mapping, smoother=smoother, output=tmp_path / "o", chunk_duration=CHUNK
    )
    serial = decode_log(path, mapping).report
    got = s.logs[0].report
    assert s.logs[0].chunks >= 4
    assert (got.read, got.rejected, got.decoded) == (serial.read, serial.rejected, serial.decoded)


def test_killed_worker_is_retried_without_duplicates_or_holes(logs, client, setup, tmp_path):
    mapping, opts, smoother = setup
    pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    out = tmp_path / "out"
    killed = threading.Event()

    def kill_when_running():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # bounded wait for the first written chunk
            if list(out.glob("estimates/*/*.parquet")):
                os.kill(victim, signal.SIGKILL)
                killed.set()
                return
            time.sleep(0.02)

    th = threading.Thread(target=kill_when_running, daemon=True)
    th.start()
    # 3 s chunks: ≈ 17 tasks of the 50 s log, so work remains when the first one lands
    s = fleet.run_fleet(
        [logs["long"]], mapping=mapping, smoother=smoother, scheduler=client, output=out,
        progress=False, chunk_duration=3.0,
    )  # fmt: skip
    th.join()
    assert killed.is_set()
    assert s.ok, s.format()
    want, _ = _serial(logs["long"], mapping, opts)
    _check_equal(_estimates(out, s.logs[0].name), want)
    assert not list(out.glob("**/.*.tmp-*"))  # no half-written files left
    client.wait_for_workers(2, timeout=60)  # the nanny restarts it for the next tests


def test_cli_arguments():
    import argparse

    p = argparse.ArgumentParser()
    from nearcubic._cli._fleet import add_fleet_arguments, fleet_requested

    add_fleet_arguments(p)
    a = p.parse_args(["--workers", "3", "--output-dataset", "d", "--chunk-duration", "60"])
    assert fleet_requested(a) and a.workers == 3 and a.output_dataset == Path("d")
    assert not fleet_requested(p.parse_args([]))
    with pytest.raises(SystemExit):
        p.parse_args(["--workers", "0"])


def test_missing_dask_names_the_extra(monkeypatch, setup, tmp_path):
    mapping, _, smoother = setup
    monkeypatch.setitem(__import__("sys").modules, "distributed", None)  # import fails
    with pytest.raises(ModuleNotFoundError, match=r"nearcubic\[dask\]"):
        fleet.run_fleet([tmp_path / "x.log"], mapping=mapping, smoother=smoother, workers=1)


def test_gaps_across_chunk_boundaries_keep_serial_tracks(logs, setup, tmp_path):
    """Tracks split by gaps (one gap across a chunk boundary) get the serial track ids."""
    mapping, opts, smoother = setup
    lines = logs["long"].read_text().splitlines(keepends=True)
    t = np.array([float(s[1 : s.index(")")]) for s in lines])
    # gaps > max_gap (0.5 s): one inside a chunk, one over the boundary at 24 s (16 blocks)
    keep = ~(((t > 5.0) & (t < 6.2)) | ((t > 23.5) & (t < 24.8)))
    path = tmp_path / "gaps.log"
    path.write_text("".join(np.array(lines, dtype=object)[keep]))
    s = fleet.run_serial(
        [path], mapping=mapping, smoother=smoother, output=tmp_path / "o", chunk_duration=CHUNK
    )
    want, run = _serial(path, mapping, opts)
    assert len(run.result.tracks) == 3 and s.logs[0].chunks >= 4
    _check_equal(_estimates(tmp_path / "o", s.logs[0].name), want)


def test_track_level_smoother_is_one_chunk_per_log(logs, tmp_path):
    """The default smoother couples a whole track: one chunk per log, equal to serial."""
    mapping, opts = default_mapping(), pipeline.smoother_options()
    s = fleet.run_serial(
        [logs["long"]], mapping=mapping, smoother=AttitudeSmoother(**opts),
        output=tmp_path / "o", chunk_duration=CHUNK,
    )  # fmt: skip
    assert s.ok and s.logs[0].chunks == 1
    want, _ = _serial(logs["long"], mapping, opts)
    _check_equal(_estimates(tmp_path / "o", s.logs[0].name), want)
