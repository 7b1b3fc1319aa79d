"""Fleet-scale post-processing on Dask: many drive logs, or long ones, smoothed in parallel.

Needs the optional extra ``nearcubic[dask]`` (``dask[distributed]`` and ``pyarrow``); Dask is
imported only when a fleet run starts, so the rest of the package works without it.

Work units
    Every log is planned (a cheap time scan, :func:`ingest.log_timestamps`) and cut into
    chunks of about `chunk_duration` seconds on the smoother's absolute block grid; a short
    log is one chunk. Each chunk reads its time window (:func:`ingest.read_log_window`:
    seeking in candump ``.log``, streaming and skipping in ``.blf``/``.mf4``/others),
    decodes it after a decoder lead-in, smooths a window padded by the smoother's window +
    max_gap, and keeps only the times it owns; the join is where the serial smoother
    blends, so the result equals one serial run (see :mod:`nearcubic._fleet_tasks` for the
    argument).

Output (one Parquet dataset, hive-partitioned by log)::

    OUTPUT/estimates/log=<name>/chunk-00000.parquet  columns of nearcubic.schema (t_s, …)
    OUTPUT/blocks/log=<name>/chunk-00000.parquet     per-block diagnostics
    OUTPUT/decode/log=<name>/chunk-00000.parquet     decode counts (kind, message, reason)
    OUTPUT/summary.parquet                           one row per log (status, error, ...)

Files have deterministic names and are written to a temporary name then renamed, so a task
retried after a lost worker rewrites the same file: no duplicates, no half files (names
starting with "." are ignored by ``pyarrow.dataset``). Read back with
``pyarrow.dataset.dataset(OUTPUT / "estimates", partitioning="hive")``.

Failures
    A log that cannot be read or decoded fails alone: its reason is in the summary, its
    partial outputs are removed, the other logs complete (:attr:`FleetSummary.failures`).
"""

from __future__ import annotations

import functools
import logging
import math
import os
import re
import shutil
import sys
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from fusion import AttitudeSmoother
from ingest import DecodeReport, Mapping, Reason

from . import _fleet_tasks as tasks
from .pipeline import DEFAULT_OUTPUT_RATE

__all__ = [
    "DASK_EXTRA",
    "DEFAULT_CHUNK_DURATION",
    "FleetSummary",
    "LogSummary",
    "run_fleet",
    "run_serial",
]

log = logging.getLogger(__name__)

#: The pip extra that brings Dask and pyarrow.
DASK_EXTRA = "nearcubic[dask]"

#: Retry policy. A task that raises is run again `TASK_RETRIES` more times (dask's
#: ``retries=``: a transient read error of a shared file system; a bad log fails the same way
#: again and fails alone). A task whose worker died (killed, OOM) is rescheduled on another or
#: restarted worker by the scheduler up to `WORKER_LOSS_RETRIES` times (dask's
#: ``distributed.scheduler.allowed-failures``, set on the LocalCluster this module starts;
#: a scheduler given by address keeps its own setting). Inputs (mapping, smoother) are tasks,
#: not scattered data, so the scheduler recomputes them when every worker holding them died.
TASK_RETRIES = 1
WORKER_LOSS_RETRIES = 3

#: Owned seconds per chunk of a long log. 300 s of 200 Hz IMU + camera + gyro smooths in
#: about 1.5 s here: long enough that the padding (≈ 2 windows) and task overhead are a few
#: per cent, short enough to spread one hour over many workers.
DEFAULT_CHUNK_DURATION = 300.0


def _require_pyarrow() -> None:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise ModuleNotFoundError(
            "writing a Parquet dataset needs pyarrow, which is not installed: "
            f"pip install '{DASK_EXTRA}' (or 'nearcubic[parquet]')"
        ) from None


def _require_dask():
    try:
        import distributed
        import pyarrow  # noqa: F401
    except ImportError as exc:
        raise ModuleNotFoundError(
            f"fleet processing needs Dask and pyarrow ({exc.name} is not installed): "
            f"pip install '{DASK_EXTRA}'"
        ) from None
    # distributed installs its own INFO-level handlers; keep them at our level (-v raises it).
    logging.getLogger("distributed").setLevel(
        max(logging.getLogger().getEffectiveLevel(), logging.WARNING)
    )
    return distributed


@dataclass
class LogSummary:
    """One log's outcome.

    Attributes
    ----------
    name : str
        Partition name (``log=<name>``).
    path : str
    status : str
        ``"ok"`` or ``"failed"``.
    error : str
        Why it failed (exception type and message), ``""`` if ok.
    chunks : int
    t_start, t_end, duration : float
        Owned frame timestamps (s); NaN if none.
    report : DecodeReport
        Frames read, decoded, rejected (by message and reason).
    sources : dict of str to SourceStats
        Per orientation source: samples, inliers, outliers, Σ residual².
    rows, blocks : int
        Output rows and smoother blocks written.
    read_method : str
        How chunks were read (``whole``, ``seek``, ``stream``).
    """

    name: str
    path: str
    status: str = "ok"
    error: str = ""
    chunks: int = 0
    t_start: float = math.nan
    t_end: float = math.nan
    report: DecodeReport = field(default_factory=DecodeReport)
    sources: dict = field(default_factory=dict)
    rows: int = 0
    blocks: int = 0
    read_method: str = ""

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start

    def rms(self, source: str) -> float:
        """RMS residual (rad) of a source's inlier samples."""
        s = self.sources[source]
        return math.sqrt(s.sum_sq / s.inliers) if s.inliers else math.nan


@dataclass
class FleetSummary:
    """What :func:`run_fleet` did: one :class:`LogSummary` per input log, in input order."""

    logs: list[LogSummary]
    output: Path
    elapsed: float = 0.0

    @property
    def failures(self) -> list[LogSummary]:
        return [s for s in self.logs if s.status != "ok"]

    @property
    def ok(self) -> bool:
        return not self.failures

    def table(self) -> dict[str, list]:
        """Columns of the summary table (what ``summary.parquet`` holds)."""
        sources = sorted({k for s in self.logs for k in s.sources})
        cols: dict[str, list] = {
            k: []
            for k in (
                "log", "path", "status", "error", "chunks", "t_start", "t_end", "duration",
                "frames_read", "frames_decoded", "frames_rejected", "frames_lost", "rows",
                "blocks",
            )
        }  # fmt: skip
        for r in Reason:
            cols[f"rejected_{r.name.lower()}"] = []
        for src in sources:
            for what in ("samples", "outliers", "rms_deg"):
                cols[f"{src}_{what}"] = []
        for s in self.logs:
            rep = s.report
            vals = [
                s.name, s.path, s.status, s.error, s.chunks, s.t_start, s.t_end, s.duration,
                rep.read, rep.n_decoded, rep.n_rejected, sum(rep.frames_lost.values()),
                s.rows, s.blocks,
            ]  # fmt: skip
            for k, v in zip(list(cols)[: len(vals)], vals, strict=True):
                cols[k].append(v)
            reasons = rep.by_reason()
            for r in Reason:
                cols[f"rejected_{r.name.lower()}"].append(int(reasons.get(r, 0)))
            for src in sources:
                st = s.sources.get(src)
                cols[f"{src}_samples"].append(st.samples if st else 0)
                cols[f"{src}_outliers"].append(st.outliers if st else 0)
                cols[f"{src}_rms_deg"].append(math.degrees(s.rms(src)) if st else math.nan)
        return cols

    def format(self) -> str:
        """Multi-line text: one line per log, then the failures with their reasons."""
        lines = [f"{len(self.logs)} logs, {len(self.failures)} failed, {self.elapsed:.1f} s"]
        for s in self.logs:
            if s.status != "ok":
                continue
            reasons = ", ".join(f"{r} {n}" for r, n in sorted(s.report.by_reason().items()))
            rms = ", ".join(
                f"{k} {math.degrees(s.rms(k)):.4f}° ({v.outliers} outliers)"
                for k, v in sorted(s.sources.items())
            )
            lines.append(
                f"  {s.name}: {s.duration:.1f} s, {s.chunks} chunks, {s.report.read} frames"
                f" ({s.report.n_rejected} rejected{': ' + reasons if reasons else ''}),"
                f" {s.rows} rows; RMS {rms}"
            )
        for s in self.failures:
            lines.append(f"  FAILED {s.name} ({s.path}): {s.error}")
        return "\n".join(lines)


# --- names and output housekeeping --------------------------------------------------------
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def log_names(paths: Sequence[str | os.PathLike]) -> list[str]:
    """Partition names: file names made path-safe, made unique by their parent folders."""
    names = [_UNSAFE.sub("_", Path(p).name) for p in paths]
    if len(set(names)) == len(names):
        return names
    out = []
    for p in paths:
        parts = Path(p).resolve().parts
        out.append(_UNSAFE.sub("_", "_".join(parts[-3:])))
    if len(set(out)) != len(out):
        dup = sorted({n for n in out if out.count(n) > 1})
        raise ValueError(f"Expected distinct log files in `logs`, got repeated {dup}")
    return out


def _clear_partition(output: Path, name: str) -> None:
    for table in ("estimates", "blocks", "decode"):
        d = output / table / f"log={name}"
        if d.exists():
            shutil.rmtree(d)


def _clear_temporaries(output: Path) -> None:
    for p in [*output.glob("*/log=*/.*.tmp-*"), *output.glob(".summary.parquet.tmp-*")]:
        p.unlink(missing_ok=True)


#: Status of a log in ``summary.parquet`` while its run is in progress: a run killed part-way
#: leaves these rows, never an "ok" row whose partition was already removed.
PENDING = "pending"


def _write_summary(summary: FleetSummary) -> None:
    import pyarrow as pa

    tasks.atomic_parquet(pa.table(summary.table()), summary.output / "summary.parquet")


def _mark_pending(out: Path, summaries: list[LogSummary]) -> None:
    """Before any partition is cleared: the summary says these logs are being redone."""
    out.mkdir(parents=True, exist_ok=True)
    pending = [
        LogSummary(s.name, s.path, status=PENDING, error="run started, not finished")
        for s in summaries
    ]
    _write_summary(FleetSummary(pending, out))


def _summarise(s: LogSummary, metas: list[tasks.ChunkMeta]) -> None:
    s.chunks = len(metas)
    s.report = tasks.merge_reports(metas)
    t0 = [m.frame_t0 for m in metas if not math.isnan(m.frame_t0)]
    t1 = [m.frame_t1 for m in metas if not math.isnan(m.frame_t1)]
    s.t_start, s.t_end = (min(t0), max(t1)) if t0 else (math.nan, math.nan)
    s.sources = {}
    for m in metas:
        for k, v in m.sources.items():
            s.sources.setdefault(k, tasks.SourceStats()).add(v)
    s.rows = sum(m.rows for m in metas)
    s.blocks = sum(m.blocks for m in metas)
    s.read_method = ",".join(sorted({m.read_method for m in metas}))
    if not s.sources:
        s.status = "failed"
        s.error = (
            f"no orientation samples to smooth: {s.report.n_decoded} frames decoded, none "
            "of an attitude or camera-pose message"
        )
        corrupt = [e for e in s.report.examples if e.reason == Reason.CORRUPT_RECORD]
        if corrupt:
            n = s.report.by_reason().get(Reason.CORRUPT_RECORD, 0)
            s.error += f"; {n} corrupt records, first {corrupt[0].location}: {corrupt[0].detail}"
        else:
            s.error += " (check the mapping)"


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


# --- in-process path (same tasks, no Dask) ------------------------------------------------
def run_serial(
    logs: Sequence[str | os.PathLike],
    *,
    mapping: Mapping,
    smoother: AttitudeSmoother,
    output: str | os.PathLike = "fleet_output",
    rate: float = DEFAULT_OUTPUT_RATE,
    chunk_duration: float = DEFAULT_CHUNK_DURATION,
) -> FleetSummary:
    """The fleet computation in this process, one chunk after another (same outputs)."""
    _require_pyarrow()
    if not logs:
        raise ValueError("Expected at least one log file in `logs`, got none")
    start = time.perf_counter()
    out = Path(output)
    names = log_names(logs)
    summaries = [LogSummary(n, str(p)) for n, p in zip(names, logs, strict=True)]
    _mark_pending(out, summaries)
    for s in summaries:
        _clear_partition(out, s.name)
        try:
            plan = tasks.plan_log(s.name, s.path, smoother, chunk_duration)
            results = [
                tasks.smooth_chunk(plan, c, mapping, smoother, rate) for c in range(plan.n_chunks)
            ]
            metas = [r.meta for r in results]
            ids = tasks.assign_tracks(metas)
            for r, i in zip(results, ids, strict=True):
                tasks.write_chunk(r, i, str(out))
            _summarise(s, metas)
        except Exception as exc:
            s.status, s.error = "failed", _describe(exc)
        if s.status != "ok":
            _clear_partition(out, s.name)
    summary = FleetSummary(summaries, out, time.perf_counter() - start)
    _write_summary(summary)
    return summary


# --- Dask path ----------------------------------------------------------------------------
def _client(distributed, scheduler, workers):
    """(client, cluster to close or None)."""
    if isinstance(scheduler, distributed.Client):
        return scheduler, None, False
    if scheduler is not None:
        return distributed.Client(scheduler), None, True
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ValueError(f"Expected `workers` ≥ 1, got {workers!r}")
    # Dask's own INFO chatter (nanny/scheduler start and stop) follows our log level.
    quiet = max(logging.getLogger().getEffectiveLevel(), logging.WARNING)
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": WORKER_LOSS_RETRIES}):
        cluster = distributed.LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=quiet,
        )
    return distributed.Client(cluster), cluster, True


def run_fleet(
    logs: Sequence[str | os.PathLike],
    *,
    mapping: Mapping,
    smoother: AttitudeSmoother,
    scheduler: object = None,
    workers: int | None = None,
    output: str | os.PathLike = "fleet_output",
    progress: bool = True,
    rate: float = DEFAULT_OUTPUT_RATE,
    chunk_duration: float = DEFAULT_CHUNK_DURATION,
    timeout: float | None = None,
) -> FleetSummary:
    """Smooth many logs (or long ones in chunks) on a Dask cluster into a Parquet dataset.

    Parameters
    ----------
    logs : sequence of path
        Log files (any suffix in :data:`ingest.LOG_READERS`), visible at the same paths
        to every worker (a shared file system on a real cluster).
    mapping : ingest.Mapping
        Message set.
    smoother : fusion.AttitudeSmoother
        Configured smoother (sent to the workers).
    scheduler : str or distributed.Client, optional
        Address of a running scheduler (``tcp://host:8786``) or a client; default: a
        `LocalCluster` of `workers` processes, one thread each, closed at the end.
    workers : int, optional
        Local worker processes (default: CPU count). Ignored with `scheduler`.
    output : path
        Dataset folder; the partitions of these logs are replaced.
    progress : bool
        tqdm bar over chunks on stderr.
    rate : float
        Output grid (Hz), as :func:`nearcubic.pipeline.output_times`.
    chunk_duration : float
        Owned seconds per chunk (rounded to whole blocks); ``inf``: one task per log.
    timeout : float, optional
        Seconds to wait for the next task to finish (dask's ``as_completed(timeout=)``);
        ``TimeoutError`` past it. Default: no limit.

    Returns
    -------
    FleetSummary
        Failed logs are in ``summary.failures`` (the CLI exits non-zero when any).

    Raises
    ------
    ModuleNotFoundError
        Dask or pyarrow missing (names the extra to install).
    """
    distributed = _require_dask()
    if not logs:
        raise ValueError("Expected at least one log file in `logs`, got none")
    if not (chunk_duration > 0):
        raise ValueError(f"Expected `chunk_duration` > 0 s, got {chunk_duration!r}")
    start = time.perf_counter()
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    names = log_names(logs)
    summaries = {n: LogSummary(n, str(p)) for n, p in zip(names, logs, strict=True)}
    _mark_pending(out, list(summaries.values()))
    for n in names:
        _clear_partition(out, n)
    client, cluster, own = _client(distributed, scheduler, workers)
    bar = None
    try:
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(names), desc="fleet", unit="chunk", disable=not _tty())
        run_id = uuid.uuid4().hex[:8]
        # tasks, not scattered data: recomputed if every worker holding them dies
        m_f = client.submit(_identity, mapping, key=f"mapping-{run_id}", pure=False)
        s_f = client.submit(_identity, smoother, key=f"smoother-{run_id}", pure=False)
        submit = functools.partial(client.submit, retries=TASK_RETRIES)
        plan_futs = {
            submit(
                tasks.plan_log, n, summaries[n].path, s_f, chunk_duration, key=f"plan-{n}-{run_id}"
            ): n
            for n in names
        }
        ac = distributed.as_completed(list(plan_futs), timeout=timeout)
        pending: dict[str, list] = {}  # log → write futures
        kind: dict = dict.fromkeys(plan_futs, "plan")
        owner: dict = dict(plan_futs)
        failed: set[str] = set()
        for fut in ac:
            n = owner[fut]
            if fut.status == "error":
                if n not in failed:
                    failed.add(n)
                    summaries[n].status = "failed"
                    summaries[n].error = _describe(fut.exception())
                # its other chunks run on: cancelling cannot stop a running write, and its
                # partition is removed once nothing of it runs any more
                if bar is not None and kind[fut] == "plan":
                    bar.update(1)
                continue
            if kind[fut] == "plan":
                plan = fut.result()
                chunks = [
                    submit(
                        tasks.smooth_chunk, plan, c, m_f, s_f, rate, key=f"smooth-{n}-{c}-{run_id}"
                    )
                    for c in range(plan.n_chunks)
                ]
                metas = [
                    submit(tasks.chunk_meta, f, key=f"meta-{n}-{c}-{run_id}")
                    for c, f in enumerate(chunks)
                ]
                ids = submit(tasks.assign_tracks, metas, key=f"tracks-{n}-{run_id}")
                writes = [
                    submit(_write_indexed, f, ids, c, str(out), key=f"write-{n}-{c}-{run_id}")
                    for c, f in enumerate(chunks)
                ]
                pending[n] = writes
                for w in writes:
                    kind[w], owner[w] = "write", n
                ac.update(writes)
                if bar is not None:
                    bar.total += plan.n_chunks
                    bar.update(1)
            elif bar is not None:
                bar.update(1)
        for n, writes in pending.items():
            if n in failed:
                continue
            _summarise(summaries[n], [w.result() for w in writes])
    finally:
        if bar is not None:
            bar.close()
        if own:
            client.close()
        if cluster is not None:
            cluster.close()
    for s in summaries.values():
        if s.status != "ok":
            _clear_partition(out, s.name)
    _clear_temporaries(out)
    summary = FleetSummary([summaries[n] for n in names], out, time.perf_counter() - start)
    _write_summary(summary)
    for s in summary.failures:
        log.error("log %s failed: %s", s.path, s.error)
    return summary


def _identity(x):
    return x


def _tty() -> bool:
    return sys.stderr.isatty()


def _write_indexed(cr: tasks.ChunkResult, ids: list[list[int]], c: int, output: str):
    return tasks.write_chunk(cr, ids[c], output)
