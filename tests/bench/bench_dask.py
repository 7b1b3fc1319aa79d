"""Benchmark: fleet smoothing on Dask with 1 vs 2 workers, and the Dask path's overhead.

Run from the repository root: ``python tests/bench/bench_dask.py [--logs 4] [--duration 120]``.
Prints wall times side by side (cluster start-up is timed separately, not in the runs):

* in-process pipeline (decode_log + smooth + to_structured) for one log — the baseline;
* `fleet.run_serial` (the chunked tasks, in this process) for the same log;
* `fleet.run_fleet` on a LocalCluster of 1 and of 2 worker processes, for one log (chunked)
  and for N logs.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import distributed

from fusion import AttitudeSmoother
from ingest import decode_log, default_mapping
from nearcubic import fleet, pipeline
from replay import write_log
from replay.synth import SensorSuite, make_drive


def _write(path: Path, duration: float, seed: int) -> Path:
    drive = make_drive(duration, seed=seed, profile="city")
    rec = SensorSuite.standard().sample(drive, seed=seed + 100)
    batch = pipeline.encode_recording([*rec.orientations, *rec.rates], default_mapping())
    write_log(batch.to_messages(), path)
    return path


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--logs", type=int, default=4)
    ap.add_argument("--duration", type=float, default=120.0, help="seconds per log")
    ap.add_argument("--chunk", type=float, default=30.0, help="chunk_duration (s)")
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_dask_"))
    try:
        logs = [_write(tmp / f"drive_{i}.log", a.duration, i) for i in range(a.logs)]
        mapping = default_mapping()
        opts = pipeline.smoother_options()
        smoother = AttitudeSmoother(**opts)
        one = logs[:1]

        def baseline():
            run = pipeline.smooth(decode_log(one[0], mapping), mapping, opts)
            run.result.to_structured(run.times)

        rows = []
        t_base = _best(baseline, a.repeat)
        rows.append(("1 log, in-process pipeline (baseline)", t_base))
        for chunk in (float("inf"), a.chunk):
            t = _best(
                lambda chunk=chunk: fleet.run_serial(
                    one, mapping=mapping, smoother=smoother, output=tmp / "s",
                    chunk_duration=chunk,
                ),
                a.repeat,
            )  # fmt: skip
            rows.append((f"1 log, run_serial, chunk {chunk:g} s", t))
        for n in (1, 2):
            t0 = time.perf_counter()
            cluster = distributed.LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
            )
            client = distributed.Client(cluster)
            rows.append((f"  (LocalCluster start, {n} workers)", time.perf_counter() - t0))
            try:
                for label, paths, chunk in (
                    ("1 log, one task", one, float("inf")),
                    (f"1 log, chunk {a.chunk:g} s", one, a.chunk),
                    (f"{a.logs} logs, one task each", logs, float("inf")),
                ):
                    t = _best(
                        lambda paths=paths, chunk=chunk, client=client: fleet.run_fleet(
                            paths, mapping=mapping, smoother=smoother, scheduler=client,
                            output=tmp / "f", progress=False, chunk_duration=chunk,
                        ),
                        a.repeat,
                    )  # fmt: skip
                    rows.append((f"{label}, Dask {n} worker(s)", t))
            finally:
                client.close()
                cluster.close()
        print(f"{a.logs} synthetic city drives of {a.duration:g} s (.log), best of {a.repeat}")
        for label, t in rows:
            print(f"  {label:<48} {t:7.3f} s   ×{t / t_base:5.2f} of baseline")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
