"""Attack: outputs killed or failing mid-write (issue 10 item 5).

Every output the application writes goes through :func:`ingest.atomic_write`: a failure in
the writer (an exception, a full disk: ``OSError(ENOSPC)``), Ctrl-C or SIGKILL leaves the
previous file byte-identical and no partial file under the target's name. The signal tests
kill a real ``pipeline.write_table`` subprocess after it reported (on a pipe, not a timer)
that it is in the middle of writing.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ingest import atomic_path, atomic_write
from nearcubic import fleet, pipeline

ROOT = Path(__file__).resolve().parents[2]
OLD = b"previous good content\n"


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))  # temporaries


@pytest.mark.parametrize(
    "failure",
    [RuntimeError("writer bug"), OSError(errno.ENOSPC, "No space left on device"),
     KeyboardInterrupt()],
    ids=["exception", "enospc", "ctrl-c"],
)  # fmt: skip
def test_failing_writer_keeps_old_file(tmp_path, failure):
    target = tmp_path / "out.csv"
    target.write_bytes(OLD)
    with pytest.raises(type(failure)):
        with atomic_write(target, "wb") as f:
            f.write(b"x" * 100_000)  # a partial new file exists, under a hidden name
            assert _leftovers(tmp_path)
            raise failure
    assert target.read_bytes() == OLD
    assert _leftovers(tmp_path) == []


def test_success_replaces_and_cleans(tmp_path):
    target = tmp_path / "out.csv"
    target.write_bytes(OLD)
    with atomic_write(target, encoding="ascii") as f:
        f.write("new\n")
    assert target.read_text() == "new\n" and _leftovers(tmp_path) == []
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".")
        tmp.write_text("newer\n")
    assert target.read_text() == "newer\n" and _leftovers(tmp_path) == []


def test_writer_that_writes_nothing_fails_clearly(tmp_path):
    target = tmp_path / "out.csv"
    target.write_bytes(OLD)
    with pytest.raises(FileNotFoundError, match="did not create the temporary file"):
        with atomic_path(target):
            pass
    assert target.read_bytes() == OLD


@pytest.fixture(scope="module")
def run():
    mapping = pipeline.message_set()
    decoded = pipeline.decode_logs([pipeline.bundled_recording()[0]], mapping)
    return pipeline.smooth(decoded, mapping, pipeline.smoother_options(), rate=100.0)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_write_table_full_disk_mid_write_keeps_old_file(tmp_path, monkeypatch, run, suffix):
    """A disk that fills on the third chunk of a real output: the old file survives."""
    if suffix == ".parquet":
        pytest.importorskip("pyarrow")
    target = tmp_path / f"out{suffix}"
    target.write_bytes(OLD)
    monkeypatch.setattr(pipeline, "_ROWS_PER_STEP", 500)  # 6 chunks for 2999 rows
    calls = []
    real = type(run.result).to_structured

    def filling_disk(self, t):
        calls.append(len(t))
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, t)

    monkeypatch.setattr(type(run.result), "to_structured", filling_disk)
    with pytest.raises(OSError, match="No space left"):
        pipeline.write_table(run, target)
    assert len(calls) == 3
    assert target.read_bytes() == OLD
    assert _leftovers(tmp_path) == []


def test_plot_failure_keeps_old_file(tmp_path, monkeypatch, run):
    import matplotlib.figure

    target = tmp_path / "p.png"
    target.write_bytes(OLD)

    def failing_savefig(self, fname, **kw):
        fname.write(b"\x89PNG partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", failing_savefig)
    with pytest.raises(OSError):
        pipeline.plot_run(run, target)
    assert target.read_bytes() == OLD and _leftovers(tmp_path) == []


#: A real write_table in a subprocess; after its second chunk it prints "MID" and waits on
#: stdin, so the parent kills it exactly mid-write (no timing involved).
_KILLED_WRITER = textwrap.dedent(
    """
    import sys
    from nearcubic import pipeline
    mapping = pipeline.message_set()
    decoded = pipeline.decode_logs([pipeline.bundled_recording()[0]], mapping)
    run = pipeline.smooth(decoded, mapping, pipeline.smoother_options(), rate=100.0)
    pipeline._ROWS_PER_STEP = 500
    real = type(run.result).to_structured
    calls = []
    def pausing(self, t):
        calls.append(1)
        if len(calls) == 3:
            print("MID", flush=True)
            sys.stdin.readline()  # killed while blocked here
        return real(self, t)
    type(run.result).to_structured = pausing
    pipeline.write_table(run, sys.argv[1])
    print("DONE", flush=True)
    """
)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_killed_mid_write_keeps_old_file(tmp_path, sig, suffix):
    if suffix == ".parquet":
        pytest.importorskip("pyarrow")
    target = tmp_path / f"out{suffix}"
    target.write_bytes(OLD)
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_WRITER, str(target)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert proc.stdout.readline().strip() == "MID", proc.stderr.read()
        assert _leftovers(tmp_path)  # the partial file exists, hidden
        proc.send_signal(sig)
        proc.wait(timeout=120)
    finally:
        proc.kill()
        proc.communicate()
    assert proc.returncode != 0
    assert target.read_bytes() == OLD
    if sig == signal.SIGINT:  # KeyboardInterrupt: the temporary file is removed too
        assert _leftovers(tmp_path) == []


def test_fleet_summary_never_contradicts_partitions(tmp_path, monkeypatch):
    """A rerun killed after it cleared a log's partition leaves that log "pending" in
    summary.parquet, not "ok" from the previous run."""
    pq = pytest.importorskip("pyarrow.parquet")
    from fusion import AttitudeSmoother
    from nearcubic import _fleet_tasks

    log = ROOT / "recordings" / "city_30s.log"
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    a.write_bytes(log.read_bytes())
    b.write_bytes(log.read_bytes())
    mapping = pipeline.message_set()
    smoother = AttitudeSmoother(**pipeline.smoother_options())
    out = tmp_path / "ds"
    first = fleet.run_serial([a, b], mapping=mapping, smoother=smoother, output=out)
    assert first.ok
    real = _fleet_tasks.write_chunk
    seen = []

    def killed_on_second_log(cr, ids, output):
        seen.append(cr.meta.log)
        if cr.meta.log == "b.log":
            raise KeyboardInterrupt
        return real(cr, ids, output)

    monkeypatch.setattr(_fleet_tasks, "write_chunk", killed_on_second_log)
    with pytest.raises(KeyboardInterrupt):
        fleet.run_serial([a, b], mapping=mapping, smoother=smoother, output=out)
    assert "b.log" in seen
    table = pq.read_table(out / "summary.parquet").to_pydict()
    for name, status in zip(table["log"], table["status"], strict=True):
        has_partition = (out / "estimates" / f"log={name}").is_dir()
        assert status != "ok" or has_partition, (name, status)
    assert dict(zip(table["log"], table["status"], strict=True))["b.log"] == fleet.PENDING
    assert not (out / "estimates" / "log=b.log").exists()
    # the numbers of the good partition are whole (every row readable)
    est = pq.read_table(out / "estimates" / "log=a.log")
    assert est.num_rows == first.logs[0].rows and np.isfinite(est["t_s"].to_numpy()).all()
