"""The offline workflow behind ``nearcubic smooth`` / ``synth`` / ``tags``: logs → decoded
samples → smoother → outputs, and synthetic drives / AprilTag samples → frames.

It puts :mod:`ingest` (decoding, encoding, the output schema), :mod:`fusion` (the smoother)
and :mod:`replay` (synthetic drives, errors against a truth) to work; every function here is
usable without the command line::

    from nearcubic import pipeline
    mapping = pipeline.message_set()
    decoded = pipeline.decode_logs(["drive.log"], mapping)
    run = pipeline.smooth(decoded, mapping, pipeline.smoother_options())
    print(pipeline.format_summary(run))
    print(pipeline.compare_truth(run, "drive_truth.csv"))
    pipeline.write_table(run, "drive_smoothed.csv")
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Iterable, Sequence
from collections.abc import Mapping as MappingABC
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from fusion import AttitudeSmoother, OrientationSamples, RateSamples, SmootherResult, SpeedSamples
from fusion.smoother import DEFAULT_ORIENTATION_NOISE
from ingest import (
    DecodeResult,
    FrameBatch,
    Mapping,
    atomic_write,
    decode_frames,
    default_mapping,
    load_mapping,
    log_format,
    read_log,
    schema,
)
from replay.accuracy import error_summary

__all__ = [
    "BUNDLED_RECORDING",
    "BUNDLED_TRUTH",
    "DEFAULT_OUTPUT_RATE",
    "SMOOTHER_INPUT_KINDS",
    "TAG_SAMPLE_COLUMNS",
    "SmoothRun",
    "bundled_recording",
    "check_log_suffix",
    "check_output",
    "compare_truth",
    "decode_logs",
    "encode_recording",
    "encode_tag_attitudes",
    "fit_smoother",
    "format_summary",
    "message_set",
    "output_times",
    "plot_run",
    "smooth",
    "smoother_inputs",
    "smoother_options",
    "speed_input",
    "synthesize",
    "write_table",
    "write_tag_samples",
]

log = logging.getLogger(__name__)

#: File names (inside ``nearcubic/data``) of the recording `nearcubic smooth` runs on by default
#: and of its truth (same bytes as ``recordings/``; see recordings/README.md).
BUNDLED_RECORDING = "city_30s.log"
BUNDLED_TRUTH = "city_30s_truth.csv"

#: Default output grid (Hz): 100 Hz resolves vehicle attitude dynamics (body modes ≲ 3 Hz,
#: road noise ≲ 3 Hz in the synthetic drives) with margin, at a file size one can open.
DEFAULT_OUTPUT_RATE = 100.0

#: Mapping kinds whose samples feed the smoother. ``smoother_*`` kinds are the smoother's own
#: output sent back on the bus: feeding them in again would fit the result to itself.
SMOOTHER_INPUT_KINDS = ("attitude", "camera_pose", "angular_rate", "speed")

#: Output rows evaluated per progress step (bounded memory and a responsive progress bar).
_ROWS_PER_STEP = 20_000

ProgressFactory = Callable[..., object]


def bundled_recording() -> tuple[Path, Path]:
    """Paths of the bundled recording and its truth CSV (inside the installed package)."""
    base = resources.files("nearcubic") / "data"
    log_path = Path(str(base / BUNDLED_RECORDING))
    truth = Path(str(base / BUNDLED_TRUTH))
    if not log_path.is_file():
        raise FileNotFoundError(
            f"bundled recording {log_path} is missing: the package was installed without its "
            "data files (package-data `nearcubic/data/*`)"
        )
    return log_path, truth


def message_set(
    dbc: str | os.PathLike | None = None,
    mapping: str | os.PathLike | None = None,
    fd: bool = False,
) -> Mapping:
    """The message set: a mapping file (with its DBC, or `dbc` instead), or the shipped one.

    Parameters
    ----------
    dbc : path, optional
        DBC to use. Without `mapping`, the shipped mapping is applied to this DBC (it must
        define the shipped message names and signals).
    mapping : path, optional
        TOML mapping file (see :func:`ingest.load_mapping`).
    fd : bool
        Without `mapping`: use the shipped CAN FD message set.

    Raises
    ------
    ingest.MappingError
        The mapping or DBC cannot be read or do not fit together.
    """
    if mapping is not None:
        return load_mapping(mapping, dbc=dbc)
    if dbc is None:
        return default_mapping(fd=fd)
    name = "nearcubic_fd.toml" if fd else "nearcubic.toml"
    with resources.as_file(resources.files("ingest") / "data" / name) as p:
        return load_mapping(p, dbc=dbc)


def decode_logs(
    paths: Sequence[str | os.PathLike],
    mapping: Mapping,
    progress: ProgressFactory | None = None,
) -> DecodeResult:
    """Read and decode log files, in the order given, into one result with one report.

    Each file is decoded on its own (counters and timestamps restart per file, so the
    boundary between two files is not a counter jump); the samples are then concatenated as
    consecutive pieces of one recording.

    Parameters
    ----------
    paths : sequence of path
        Log files of any suffix in :data:`ingest.LOG_READERS`.
    mapping : Mapping
    progress : callable, optional
        ``progress(iterable, desc=..., unit=...)`` wrapping the file loop (e.g. ``tqdm``).

    Raises
    ------
    ingest.LogFormatError, ingest.LogReadError
        An unknown suffix or an unreadable file (nothing is decoded then).
    """
    if not paths:
        raise ValueError("Expected at least one log file in `paths`, got none")
    for p in paths:  # check every suffix first: fail before minutes of reading
        check_log_suffix(p)
    it: Iterable = paths
    if progress is not None and len(paths) > 1:
        it = progress(paths, desc="decoding", unit="log")
    results = [decode_frames(read_log(p), mapping) for p in it]
    out = DecodeResult.concatenate(results)
    out.report.check()
    return out


def smoother_inputs(
    decoded: DecodeResult, mapping: Mapping
) -> tuple[list[OrientationSamples], list[RateSamples]]:
    """Non-empty orientation and rate samples of the kinds in `SMOOTHER_INPUT_KINDS`."""
    sources = {mm.source for mm in mapping.messages.values() if mm.kind in SMOOTHER_INPUT_KINDS}
    orient = [o for k, o in decoded.orientations.items() if k in sources and len(o)]
    rates = [r for k, r in decoded.rates.items() if k in sources and len(r)]
    return orient, rates


def speed_input(decoded: DecodeResult, mapping: Mapping) -> SpeedSamples | None:
    """The forward-speed samples for the smoother's levelling model, or None when none decoded.

    Raises
    ------
    ValueError
        Samples of more than one speed source were decoded: the smoother takes one (map one
        speed message, e.g. the vehicle speed rather than each wheel's).
    """
    sources = {mm.source for mm in mapping.messages.values() if mm.kind == "speed"}
    found = [v for k, v in decoded.speeds.items() if k in sources and len(v)]
    if len(found) > 1:
        names = ", ".join(f"{v.source!r} ({len(v)})" for v in found)
        raise ValueError(
            f"Expected samples of one speed source for the smoother, got {len(found)}: {names}"
        )
    return found[0] if found else None


def smoother_options(
    mapping: Mapping | None = None,
    noise: MappingABC[str, float] | None = None,
    **options: object,
) -> dict:
    """Keyword arguments for :class:`fusion.AttitudeSmoother`, with per-source noise.

    Noise σ per orientation source (rad), lowest to highest priority: the smoother's defaults
    (:data:`fusion.smoother.DEFAULT_ORIENTATION_NOISE`: IMU 0.2°, camera 1°), the
    ``noise_sigma`` of every message in `mapping` (pass a user's mapping here; the shipped
    mapping states the same defaults, so the CLI passes None for it), then `noise`.
    ``gyro_noise`` (rad/s) likewise from the mapping's rate message and ``speed_noise`` (m/s)
    from its speed message, unless given in `options` (defaults
    :data:`fusion.smoother.DEFAULT_GYRO_NOISE`, ``fusion.smoother.DEFAULT_SPEED_NOISE``).
    """
    orient = dict(DEFAULT_ORIENTATION_NOISE)
    scalar: dict[str, float] = {}  # gyro_noise, speed_noise from the mapping
    if mapping is not None:
        for mm in mapping.messages.values():
            if mm.noise_sigma is None or mm.kind not in SMOOTHER_INPUT_KINDS:
                continue
            if mm.family == "orientation":
                orient[mm.source] = mm.noise_sigma
            elif mm.family in _NOISE_OPTIONS:
                scalar[_NOISE_OPTIONS[mm.family]] = mm.noise_sigma
    orient.update(noise or {})
    out = {k: v for k, v in options.items() if v is not None}
    out["orientation_noise"] = orient
    for key, sigma in scalar.items():
        out.setdefault(key, sigma)
    return out


#: Mapping family → the `fusion.AttitudeSmoother` option its message's ``noise_sigma`` sets
#: (orientation sources go into ``orientation_noise`` by name).
_NOISE_OPTIONS = {"rate": "gyro_noise", "speed": "speed_noise"}


@dataclass
class SmoothRun:
    """Everything one smoothing run produced.

    Attributes
    ----------
    decoded : DecodeResult
        Samples and the decode report.
    orientations, rates : list
        The smoother's inputs (non-empty containers).
    result : SmootherResult
    times : ndarray, shape (M,)
        Output grid (inside tracks only).
    options : dict
        Arguments the smoother was built with.
    speed : SpeedSamples or None
        The forward speed the smoother's levelling model was given (None: none decoded).
    """

    decoded: DecodeResult
    orientations: list[OrientationSamples]
    rates: list[RateSamples]
    result: SmootherResult
    times: np.ndarray
    options: dict
    speed: SpeedSamples | None = None

    @property
    def inputs(self) -> list[OrientationSamples | RateSamples | SpeedSamples]:
        """Every input container: orientations, rates, then the speed (if any)."""
        return [*self.orientations, *self.rates, *([self.speed] if self.speed is not None else [])]


def output_times(result: SmootherResult, rate: float = DEFAULT_OUTPUT_RATE) -> np.ndarray:
    """The absolute grid ``k / rate`` restricted to the tracks (no output in gaps), (M,)."""
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"Expected `rate` to be a positive number of Hz, got {rate!r}")
    parts = []
    for t0, t1 in result.tracks:
        k0, k1 = math.ceil(t0 * rate - 1e-9), math.floor(t1 * rate + 1e-9)
        k = np.arange(k0, k1 + 1)
        t = k / rate
        parts.append(t[(t >= t0) & (t <= t1)])
    return np.concatenate(parts) if parts else np.empty(0)


def smooth(
    decoded: DecodeResult,
    mapping: Mapping,
    options: dict,
    rate: float = DEFAULT_OUTPUT_RATE,
) -> SmoothRun:
    """Run :class:`fusion.AttitudeSmoother` on decoded samples.

    Raises
    ------
    ValueError
        No orientation samples were decoded (naming what was decoded instead).
    """
    orient, rates = smoother_inputs(decoded, mapping)
    speed = speed_input(decoded, mapping)
    if not orient:
        got = decoded.report.n_decoded
        raise ValueError(
            f"no orientation samples to smooth: {got} frames decoded, none of an attitude or "
            "camera-pose message (check the mapping)"
        )
    result = fit_smoother(AttitudeSmoother(**options), orient, rates, speed)
    return SmoothRun(decoded, orient, rates, result, output_times(result, rate), options, speed)


def fit_smoother(
    smoother: AttitudeSmoother,
    orientations: list[OrientationSamples],
    rates: list[RateSamples],
    speed: SpeedSamples | None,
) -> SmootherResult:
    """``smoother.fit`` with the forward speed when there is one: the one smoother call of the
    offline workflow (`smooth` and the fleet's chunks), so a log without a speed message
    fits exactly as before."""
    if speed is None:
        return smoother.fit(orientations, rates)
    return smoother.fit(orientations, rates, speed=speed)


def format_summary(run: SmoothRun) -> str:
    """Multi-line summary: span, samples per source, tracks, outliers, residuals, bias."""
    res = run.result
    lines = []
    starts = [s.times[0] for s in run.inputs]
    ends = [s.times[-1] for s in run.inputs]
    lines.append(
        f"samples: {min(starts):.3f} s to {max(ends):.3f} s ({max(ends) - min(starts):.3f} s)"
    )
    for s in run.orientations:
        lines.append(f"  orientation {s.source:<12} {len(s):>8}  {_rate_hz(s.times)}")
    for s in run.rates:
        lines.append(f"  rate        {s.source:<12} {len(s):>8}  {_rate_hz(s.times)}")
    if run.speed is not None:
        s = run.speed
        lines.append(f"  speed       {s.source:<12} {len(s):>8}  {_rate_hz(s.times)}")
    opts = run.options
    white = {
        **opts["orientation_noise"],
        **{k: m.sigma for k, m in opts.get("sources", {}).items()},
    }
    noise = ", ".join(f"{k} {math.degrees(v):.3g}°" for k, v in sorted(white.items()))
    shown = {k: v for k, v in opts.items() if k not in ("orientation_noise", "sources")}
    lines.append(f"smoother: {_options_text(shown)}; σ {noise}")
    for name, model in opts.get("sources", {}).items():
        drift = model.drift
        how = "absolute" if drift is None else (
            f"drifting: heading {drift.heading_random_walk_deg_per_sqrt_min:g}°/√min, initial "
            f"{drift.heading_initial_deg:g}°; tilt {drift.tilt_sigma_deg:g}°, "
            f"τ {drift.tilt_time_constant_s:g} s"
        )  # fmt: skip
        lines.append(f"  source {name}: σ {math.degrees(model.sigma):.3g}°, {how}")
    covered = sum(b - a for a, b in res.tracks)
    lines.append(f"  tracks: {len(res.tracks)} covering {covered:.3f} s")
    for i, (a, b) in enumerate(res.tracks[:10]):
        lines.append(f"    track {i}: {a:.3f} s to {b:.3f} s")
    if len(res.tracks) > 10:
        lines.append(f"    ... {len(res.tracks) - 10} more")
    lines.append(f"  blocks: {len(res.blocks)} ({res.report.get('split_blocks', 0)} split)")
    if res.rate_segments:
        refined = sum(seg.end - seg.start for seg in res.rate_segments)
        lines.append(
            f"  ω and α: rate refinement on {len(res.rate_segments)} gyro segment(s) covering "
            f"{refined:.3f} s (the blocks' elsewhere)"
        )
    names = list(res.config.source_models)  # the track level's source indices
    for i, span in enumerate(res.slow_states[:10]):
        for lv in span.solution.levelling:
            roll, pitch, heading = np.degrees(lv.misalignment)
            s_roll, s_pitch = np.degrees(lv.tilt_sigma)
            speed = f"{lv.speed_samples} speed samples" if lv.speed_samples else "no speed input"
            mount = f" heading {heading:+.3f}°" if np.isfinite(heading) else ""
            lines.append(
                f"  levelling of {names[lv.source]} (span {i}): gain {lv.gain:.3g}, "
                f"τ {lv.time_constant:g} s, misalignment roll {roll:+.3f}° pitch {pitch:+.3f}°"
                f"{mount}, tilt σ {s_roll:.3f}°/{s_pitch:.3f}°, {speed}"
            )
    skipped = res.report.get("skipped_tracks", [])
    if skipped:
        lines.append(f"  skipped tracks (too few samples): {len(skipped)}")
    outside = res.report.get("gyro_outside_tracks", 0)
    if outside:
        lines.append(f"  gyro samples outside tracks: {outside}")
    for what in ("duplicates", "unsorted"):
        counts = {k: v for k, v in res.report.get(what, {}).items() if v}
        if counts:
            lines.append(f"  {what}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    lines.append("  orientation residuals (inliers), outliers:")
    for s in run.orientations:
        _, r, flag = res.residuals(s.source)
        ok = np.isfinite(r) & ~flag
        rms = math.degrees(math.sqrt(np.mean(r[ok] ** 2))) if ok.any() else math.nan
        p95 = math.degrees(float(np.quantile(r[ok], 0.95))) if ok.any() else math.nan
        n_out = int(np.sum(flag))
        lines.append(
            f"    {s.source:<12} RMS angle {rms:.4f}°  p95 {p95:.4f}°  outliers {n_out}"
            f" ({100 * n_out / max(1, r.size):.2f} %)"
        )
    if run.rates and run.times.size:
        bias = res.gyro_bias(run.times)
        mean = bias.mean(axis=0)
        lines.append(
            "  gyro bias (mean over output grid): "
            + ", ".join(f"{c} {math.degrees(v):+.4f}" for c, v in zip("xyz", mean, strict=True))
            + " °/s"
        )
    lines.append(f"  output grid: {run.times.size} rows")
    return "\n".join(lines)


def compare_truth(run: SmoothRun, truth_csv: str | os.PathLike) -> str:
    """Errors of the estimate against a truth CSV (any layout :func:`schema.read_truth` reads).

    Compared at the truth times inside the tracks, by :func:`replay.accuracy.error_summary`
    (the rule ``nearcubic validate`` uses): attitude angle error (°, RMS and max), body ω
    error norm (°/s, RMS) and body α error norm (°/s², RMS) when the truth has them.
    Returns the line to print.
    """
    truth = schema.read_truth(truth_csv)
    t = truth.times
    inside = np.zeros(t.size, dtype=bool)
    for a, b in run.result.tracks:
        inside |= (t >= a) & (t <= b)
    if not inside.any():
        raise ValueError(f"no truth time of {str(truth_csv)!r} lies inside a smoothed track")
    ti = t[inside]
    res = run.result
    w = (None, None)
    if truth.angular_velocity is not None:
        w = (res.angular_velocity(ti), truth.angular_velocity[inside])
    a = (None, None)
    if truth.angular_acceleration is not None:
        a = (res.angular_acceleration(ti), truth.angular_acceleration[inside])
    summary, _ = error_summary(res.attitude(ti), truth.rotations[inside], *w, *a)
    att = summary["attitude_deg"]
    parts = [f"attitude RMS {att['rms']:.4f}° max {att['max']:.4f}°"]
    if "rate_dps" in summary:
        parts.append(f"ω RMS {summary['rate_dps']['rms']:.4f}°/s")
    if "accel_dps2" in summary:
        parts.append(f"α RMS {summary['accel_dps2']['rms']:.3f}°/s²")
    return (
        f"against truth ({int(inside.sum())} of {t.size} truth times inside tracks): "
        + ", ".join(parts)
    )


def _rate_hz(t: np.ndarray) -> str:
    if t.size < 2:
        return ""
    return f"~{(t.size - 1) / (t[-1] - t[0]):.1f} Hz"


def _options_text(options: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in options.items()) or "defaults"


def check_log_suffix(path: str | os.PathLike) -> None:
    """Raise `ingest.LogFormatError` (naming the known suffixes) for an unreadable suffix."""
    log_format(path)  # LogFormatError naming the known suffixes; `.asc.gz` etc. are fine


def check_output(path: str | os.PathLike) -> str:
    """The output's suffix (.csv or .parquet), checked before any work is done.

    Raises `ValueError` for another suffix and `ModuleNotFoundError` naming the extra when
    .parquet is asked for without pyarrow.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise ValueError(f"Expected an output file ending in .csv or .parquet, got {str(p)!r}")
    if suffix == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ModuleNotFoundError(
                "writing .parquet needs pyarrow, which is not installed: "
                "pip install 'nearcubic[parquet]' (or write .csv)"
            ) from None
    return suffix


def write_table(
    run: SmoothRun,
    path: str | os.PathLike,
    progress: ProgressFactory | None = None,
    euler: bool = False,
) -> int:
    """Write the output grid to ``.csv`` or ``.parquet`` (needs pyarrow), atomically; rows.

    Columns and units: :mod:`nearcubic.schema` (``t_s, track, qx, qy, qz, qw`` — vehicle →
    world, scalar last — then body ω in °/s, body α in °/s², gyro bias in °/s, and the σ
    columns the smoother provides; ``roll_deg, pitch_deg, yaw_deg`` when `euler`). The file
    appears complete or not at all: a temporary file beside `path` is renamed over it (see
    :func:`ingest.atomic_write`); on an error or Ctrl-C a previous file stays as it was.

    Raises
    ------
    ValueError
        Unknown suffix.
    ModuleNotFoundError
        ``.parquet`` without pyarrow installed.
    """
    p = Path(path)
    suffix = check_output(p)
    t = run.times
    steps = range(0, max(1, t.size), _ROWS_PER_STEP)
    if progress is not None and t.size > _ROWS_PER_STEP:
        steps = progress(steps, desc="writing", unit="chunk")
    if suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        with atomic_write(p, "wb") as f:
            writer = None
            try:
                for i in steps:  # one row group per step: bounded memory for long drives
                    cols = schema.to_table(run.result.to_structured(t[i : i + _ROWS_PER_STEP]),
                                           euler)  # fmt: skip
                    table = pa.table(cols)
                    if writer is None:
                        writer = pq.ParquetWriter(f, table.schema)
                    writer.write_table(table)
            finally:
                if writer is not None:
                    writer.close()
        return int(t.size)
    with atomic_write(p, "w", encoding="ascii", newline="") as f:
        for i in steps:
            cols = schema.to_table(run.result.to_structured(t[i : i + _ROWS_PER_STEP]), euler)
            if i == 0:
                f.write(",".join(cols) + "\n")
            fmt = [_CSV_FORMATS.get(n, "%.12g") for n in cols]
            np.savetxt(f, np.column_stack(list(cols.values())), fmt=fmt, delimiter=",")
    return int(t.size)


#: CSV number formats: ns-resolution times, integer tracks; 12 significant digits elsewhere
#: (1e-12 relative: far below any sensor's resolution).
_CSV_FORMATS = {"t_s": "%.9f", "track": "%d"}


#: Columns of the AprilTag samples CSV (``nearcubic tags -o samples.csv``): the schema's time
#: and vehicle → world quaternion (scalar last, :mod:`nearcubic.schema`), then the per-sample
#: diagnostics of `ingest.apriltag.TagAttitudes` (σ in degrees, reprojection error in pixels).
TAG_SAMPLE_COLUMNS = (
    schema.TIME_COLUMN,
    *schema.QUATERNION_COLUMNS,
    "tag_id",
    "frame",
    "sigma_deg",
    "ambiguity_ratio",
    "ambiguous",
    "reprojection_error_px",
)


def write_tag_samples(path: str | os.PathLike, tags: object) -> int:
    """Write :class:`ingest.apriltag.TagAttitudes` as CSV (`TAG_SAMPLE_COLUMNS`), atomically;
    returns the rows written."""
    n = len(tags)  # type: ignore[arg-type]
    q = tags.rotations.as_quat() if n else np.empty((0, 4))  # type: ignore[attr-defined]
    table = np.column_stack(
        [
            tags.times,  # type: ignore[attr-defined]
            q,
            tags.tag_ids,  # type: ignore[attr-defined]
            tags.frame_indices,  # type: ignore[attr-defined]
            np.degrees(tags.sigmas),  # type: ignore[attr-defined]
            tags.ambiguity_ratios,  # type: ignore[attr-defined]
            np.asarray(tags.ambiguous).astype(int),  # type: ignore[attr-defined]
            tags.reprojection_errors,  # type: ignore[attr-defined]
        ]
    )
    fmt = ["%.9f"] + ["%.12g"] * 4 + ["%d", "%d"] + ["%.6g"] * 2 + ["%d", "%.6g"]
    with atomic_write(path, "w", encoding="ascii", newline="") as f:
        f.write(",".join(TAG_SAMPLE_COLUMNS) + "\n")
        np.savetxt(f, table, fmt=fmt, delimiter=",")
    return n


def plot_run(run: SmoothRun, path: str | os.PathLike, truth=None) -> None:
    """Figure of the run (and a truth CSV), saved atomically: see :mod:`nearcubic.plot`."""
    from .plot import plot_run as _plot_run

    _plot_run(run, path, truth)


# --- samples → frames (synth, tags) -------------------------------------------------------


def synthesize(
    duration: float,
    seed: int = 0,
    profile: str = "city",
    suite: str = "standard",
    fd: bool = False,
) -> tuple[object, FrameBatch]:
    """A synthetic drive and its frames: ``(recording, batch)``.

    The drive and samples are :func:`replay.synth.simulate` of (`duration`, `seed`,
    `profile`, `suite`), the seed rule ``nearcubic validate`` uses too; the batch encodes
    every sensor's samples with the shipped message set (`fd`: the CAN FD one), bus-ordered.
    ``recording.trajectory`` is the truth.
    """
    from replay.synth import simulate

    rec = simulate(duration, seed, profile, suite)
    return rec, encode_recording(rec.samples.values(), message_set(fd=fd))


def _message_for(mapping: Mapping, source: str, family: str) -> str:
    for mm in mapping.messages.values():
        if mm.source == source and mm.family == family and mm.kind in SMOOTHER_INPUT_KINDS:
            return mm.name
    have = sorted(
        f"{mm.name} ({mm.source})" for mm in mapping.messages.values() if mm.family == family
    )
    raise ValueError(
        f"the message set has no {family} message for source {source!r}; it has: "
        + (", ".join(have) or "none")
    )


def _encoders() -> dict[type, tuple[str, Callable[..., FrameBatch]]]:
    """Sample container type → (mapping family, ``ingest`` encoder) of `encode_recording`."""
    import ingest

    return {
        OrientationSamples: ("orientation", ingest.encode_orientations),
        RateSamples: ("rate", ingest.encode_rates),
        SpeedSamples: ("speed", ingest.encode_speed),
    }


def encode_recording(
    samples: Iterable[OrientationSamples | RateSamples | SpeedSamples], mapping: Mapping
) -> FrameBatch:
    """Encode sample containers into one bus-ordered batch (message chosen by ``source``)."""
    import ingest as encode

    encoders = _encoders()
    batches = []
    for s in samples:
        if type(s) not in encoders:
            raise TypeError(
                "Expected OrientationSamples, RateSamples or SpeedSamples to encode, got "
                f"{type(s).__name__}"
            )
        family, encoder = encoders[type(s)]
        batches.append(encoder(s, mapping, _message_for(mapping, s.source, family)))
    if not batches:
        raise ValueError("Expected at least one sample container to encode, got none")
    return encode.merge_batches(batches)


def encode_tag_attitudes(tags: object, mapping: Mapping) -> FrameBatch:
    """Encode :class:`ingest.apriltag.TagAttitudes` as camera-pose (+ info) frames.

    The attitude goes to the mapping's ``camera_pose`` message for source ``"camera"``;
    when the message set has an auxiliary ``CAM_POSE_INFO``-like message with ``TagId``,
    ``Ambiguity`` and ``ReprojError`` signals, those go there at the same times.
    ``Ambiguity`` is sent as the *inverse* ambiguity ratio e₁/e₂ ∈ (0, 1] (1: both IPPE
    branches fit equally well), which fits the shipped signal's [0, 1.3107] range; the
    ratio itself is unbounded.
    """
    import ingest as encode

    samples = tags.samples  # type: ignore[attr-defined]
    name = _message_for(mapping, samples.source, "orientation")
    batches = [encode.encode_orientations(samples, mapping, name)]
    for mm in mapping.messages.values():
        if mm.kind == "auxiliary" and {"TagId", "Ambiguity", "ReprojError"} <= set(mm.layouts):
            vals = {
                "TagId": np.asarray(tags.tag_ids, dtype=float),  # type: ignore[attr-defined]
                "Ambiguity": 1.0 / np.asarray(tags.ambiguity_ratios),  # type: ignore[attr-defined]
                "ReprojError": np.asarray(tags.reprojection_errors),  # type: ignore[attr-defined]
            }
            batches.append(encode.encode_signals(mapping, mm.name, samples.times, vals))
            break
    return encode.merge_batches(batches)
