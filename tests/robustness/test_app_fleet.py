"""Attack: the fleet (Dask) path on hostile logs and dying workers (issue 10 item 8).

Real local Dask clusters (processes); every run is bounded by dask's own timeout
(``run_fleet(timeout=…)``: ``as_completed(timeout=)``), never by a wall-clock assertion. Every
result is compared with the serial path on the same log: same frame counts, same numbers.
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

distributed = pytest.importorskip("distributed", reason="the dask extra is part of .[test]")
pa_ds = pytest.importorskip("pyarrow.dataset")

from fusion import AttitudeSmoother  # noqa: E402
from ingest import decode_log, default_mapping  # noqa: E402
from nearcubic import _fleet_tasks, fleet, pipeline, schema  # noqa: E402
from replay import write_log  # noqa: E402
from replay.synth import SensorSuite, make_drive  # noqa: E402

#: Owned seconds per chunk: 4 blocks of 1.5 s, so a 30 s log is 5 chunks.
CHUNK = 6.0
#: Seconds dask may wait for the next task of a run (generous for a loaded 2-core machine;
#: a hang — the 1e30 s log before the fix — fails with TimeoutError instead of blocking).
RUN_TIMEOUT = 300.0
#: Chunked vs serial: the same blocks from the same samples: equal to rounding (measured 0).
TOL = 1e-9


def _lines(duration: float, seed: int, tmp: Path) -> list[str]:
    drive = make_drive(duration, seed=seed, profile="city")
    rec = SensorSuite.standard().sample(drive, seed=seed + 100)
    batch = pipeline.encode_recording([*rec.orientations, *rec.rates], default_mapping())
    path = tmp / f"base{seed}.log"
    write_log(batch.to_messages(), path)
    return path.read_text().splitlines(keepends=True)


def _stamp(line: str) -> float:
    return float(line[1 : line.index(")")])


def _restamp(line: str, t: float) -> str:
    return f"({t:.6f})" + line[line.index(")") + 1 :]


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile")
    lines = _lines(30.0, 11, d)
    out = {}
    # the last frame 1e30 s (a corrupt timestamp that parses)
    out["last_1e30"] = d / "last_1e30.log"
    out["last_1e30"].write_text("".join(lines[:-1]) + _restamp(lines[-1], 1e30))
    # the first frame at 0 s, the rest at Unix time (a logger that set its clock late)
    out["unix"] = d / "unix.log"
    out["unix"].write_text(
        "".join([_restamp(lines[0], 0.0)] + [_restamp(s, _stamp(s) + 1.7e9) for s in lines[1:]])
    )
    # out of order: pairs of lines swapped every 500 lines, and one block 4 s late
    shuffled = list(lines)
    for i in range(100, len(shuffled) - 1, 500):
        shuffled[i], shuffled[i + 1] = shuffled[i + 1], shuffled[i]
    late = shuffled[3000:3200]
    del shuffled[3000:3200]
    shuffled[5000:5000] = late
    out["unordered"] = d / "unordered.log"
    out["unordered"].write_text("".join(shuffled))
    out["good"] = d / "good.log"
    out["good"].write_text("".join(lines))
    return out


@pytest.fixture(scope="module")
def setup():
    """The default (track-level) smoother: one exact chunk per log."""
    mapping = default_mapping()
    opts = pipeline.smoother_options()
    return mapping, opts, AttitudeSmoother(**opts)


@pytest.fixture(scope="module")
def local_setup():
    """A block-local smoother (track_level=False): logs are cut into chunks."""
    mapping = default_mapping()
    opts = {**pipeline.smoother_options(), "track_level": False}
    return mapping, opts, AttitudeSmoother(**opts)


def _cluster(n: int):
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": fleet.WORKER_LOSS_RETRIES}):
        cluster = distributed.LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
        )
    return cluster, distributed.Client(cluster)


@pytest.fixture(scope="module")
def client():
    cluster, c = _cluster(2)
    yield c
    c.close()
    cluster.close()


def _serial(path: Path, mapping, opts):
    decoded = decode_log(path, mapping)
    run = pipeline.smooth(decoded, mapping, opts)
    return schema.to_table(run.result.to_structured(run.times)), decoded.report


def _estimates(out: Path, name: str) -> dict[str, np.ndarray]:
    t = pa_ds.dataset(out / "estimates", partitioning="hive").to_table()
    t = t.filter(pa_ds.field("log") == name).sort_by("t_s")
    return {c: t[c].to_numpy() for c in t.column_names if c != "log"}


def _check_equal_to_serial(summary, out: Path, path: Path, mapping, opts) -> None:
    want, report = _serial(path, mapping, opts)
    s = next(x for x in summary.logs if x.path == str(path))
    assert s.status == "ok", s.error
    got_rep = s.report
    assert (got_rep.read, got_rep.n_decoded, got_rep.n_rejected) == (
        report.read, report.n_decoded, report.n_rejected,
    )  # fmt: skip
    assert got_rep.rejected == report.rejected
    got = _estimates(out, s.name)
    assert got["t_s"].size == want["t_s"].size
    for c, v in want.items():
        np.testing.assert_allclose(got[c], v, rtol=0, atol=TOL, err_msg=c)


@pytest.mark.parametrize("which", ["last_1e30", "unix", "unordered"])
def test_hostile_timestamps_chunked_equal_serial(hostile, client, setup, tmp_path, which):
    mapping, opts, smoother = setup
    out = tmp_path / "out"
    s = fleet.run_fleet(
        [hostile[which], hostile["good"]], mapping=mapping, smoother=smoother,
        scheduler=client, output=out, progress=False, chunk_duration=CHUNK,
        timeout=RUN_TIMEOUT,
    )  # fmt: skip
    assert s.ok, s.format()
    for p in (hostile[which], hostile["good"]):
        _check_equal_to_serial(s, out, p, mapping, opts)
    bad = next(x for x in s.logs if x.path == str(hostile[which]))
    assert bad.chunks == 1  # the track-level smoother: one exact chunk


def test_plans_of_hostile_logs(hostile, local_setup):
    """Chunks only where frames are: a handful, not (1e30 − 0) / 6 s."""
    _, _, smoother = local_setup
    for which in ("last_1e30", "unix"):
        plan = _fleet_tasks.plan_log(which, str(hostile[which]), smoother, CHUNK)
        assert 2 <= plan.n_chunks <= 8 and plan.why_whole == ""
    plan = _fleet_tasks.plan_log("u", str(hostile["unordered"]), smoother, CHUNK)
    assert plan.n_chunks == 1 and "out of order" in plan.why_whole
    plan = _fleet_tasks.plan_log("g", str(hostile["good"]), smoother, CHUNK)
    assert plan.n_chunks >= 5 and plan.why_whole == ""


def test_bounds_from_timestamps():
    step = 1.5
    # data at 0 s and at 1.7e9 s: boundaries only near the data, on the 6 s grid
    t = np.concatenate([[0.0], 1.7e9 + np.linspace(0, 20, 2001)])
    bounds, why = _fleet_tasks.chunk_bounds(t, step, CHUNK, 0.0)
    assert why == "" and len(bounds) - 1 <= 6
    inner = np.array(bounds[1:-1])
    assert np.allclose(np.round(inner / 6.0) * 6.0, inner, rtol=0, atol=1e-6)
    # disorder within the tolerance is cut; beyond it, one chunk with the reason
    t = np.linspace(0, 60, 6001)
    t[100], t[101] = t[101], t[100]
    assert len(_fleet_tasks.chunk_bounds(t, step, CHUNK, 0.5)[0]) > 2
    bounds, why = _fleet_tasks.chunk_bounds(t, step, CHUNK, 0.0)
    assert bounds == (-math.inf, math.inf) and "out of order by 0.01 s (frame 101" in why


def _kill_after_writes(out: Path, victims: list[int], client, done: threading.Event):
    """Kill each victim worker (SIGKILL) once another chunk file has appeared."""
    seen = 0
    deadline = time.monotonic() + RUN_TIMEOUT  # bounded wait, not an assertion
    for pid in victims:
        while time.monotonic() < deadline:
            n = len(list(out.glob("estimates/*/*.parquet")))
            if n > seen:
                seen = n
                os.kill(pid, signal.SIGKILL)
                break
            time.sleep(0.01)
    done.set()


@pytest.mark.parametrize("n_workers", [1, 2], ids=["only-worker", "both-one-after-the-other"])
def test_killed_workers_are_replaced_and_tasks_retried(hostile, local_setup, tmp_path, n_workers):
    mapping, opts, smoother = local_setup
    cluster, client = _cluster(n_workers)
    try:
        victims = sorted(client.run(os.getpid).values())
        out = tmp_path / "out"
        done = threading.Event()
        killer = threading.Thread(
            target=_kill_after_writes, args=(out, victims, client, done), daemon=True
        )
        killer.start()
        # 1.5 s chunks: 20 tasks for the 30 s log, so work remains after the first write
        s = fleet.run_fleet(
            [hostile["good"]], mapping=mapping, smoother=smoother, scheduler=client,
            output=out, progress=False, chunk_duration=1.5, timeout=RUN_TIMEOUT,
        )  # fmt: skip
        killer.join(RUN_TIMEOUT)
        assert done.is_set()
        alive = set(client.run(os.getpid).values())
        assert not alive & set(victims)  # every original worker died and was replaced
        assert s.ok, s.format()
        _check_equal_to_serial(s, out, hostile["good"], mapping, opts)
        assert not list(out.glob("**/.*.tmp-*"))
    finally:
        client.close()
        cluster.close()
