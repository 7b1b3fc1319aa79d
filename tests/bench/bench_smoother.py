"""Throughput, memory and latency of fusion.AttitudeSmoother (batch and streaming).

Run: python tests/bench/bench_smoother.py [--duration 240] [--stream 120] [--lag 10]
         [--skip-compile]  (``--stream 0``: batch rows only)
     python tests/bench/bench_smoother.py --memory [--memory-durations 30 120 480]
         [--memory-stream drifting]

Stream: 1 kHz IMU attitude + 1 kHz gyro + 30 Hz camera (replay.synth sensors), city drive.

Default mode, side by side in one process: the whole batch fit with the block solve's
compiled kernels (`fusion.smoother._block_kernels`, the default) and with its numpy path
(``compiled=False``, the kernels' oracle), for the default track-level model and for the
blocks alone, at duration/4 and duration: samples/s by CPU time (time.process_time, less
sensitive to a shared machine) and wall time, best of 2 after a warm-up, and the ratio
compiled / numpy. Before that, the first call's numba compile (fresh cache) and cache-load
time in fresh interpreters, kept out of the steady-state figures. Then streaming (0.1 s
pushes): samples/s, tracemalloc peak at stream/4 and stream seconds (flat = bounded memory)
and latency (the lag of each emitted row behind the newest pushed sample). Target: 1e6
samples/s per core.

``--memory``: for the default smoother and the blocks alone, each duration in a fresh
subprocess (so one run's allocations do not hide another's): after a warm-up fit (imports,
kernels loaded), tracemalloc over one batch fit: the peak (the fit's transient
allocations), what the result still holds after the fit (gc collected), and the peak RSS
growth (ru_maxrss) of the fit, each relative to the input's bytes (orientation t +
quaternion 40 B, gyro t + rate 32 B per sample). With the track-level pass also the peak
inside the pass (`_prepass.prepare`; it solves a whole track at once, so this part grows
with the track) and the peak after it (the engine's blocks, fed in time slices, with the
pass's corrected inputs and solution alive). The peaks grow linearly in the duration: the
line through the measured sizes extrapolates them to 10⁷ samples. tracemalloc does not see
the quaternion buffers of scipy `Rotation` objects (its Cython backend allocates them
outside Python's allocator); the fit makes Rotation copies only of a slice or a chunk at a
time, and the RSS column is the check.
"""

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

# this checkout's packages, whatever the install points at
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from fusion import AttitudeSmoother
from fusion.smoother import _block, _engine, _smoother
from replay.synth import (
    SUITES,
    AttitudeSensor,
    CameraSensor,
    GyroSensor,
    SensorSuite,
    make_drive,
)

TARGET = 1e6  # samples/s per core
MEMORY_TARGET = 2.0  # peak ≤ 2× the input
MEMORY_AT = 1e7  # samples, where the memory target applies


def recording(duration, seed=0, stream="clean"):
    """The bench stream; ``stream="drifting"``: the `drifting_severe` suite (drifting AHRS,
    wandering gyro bias, camera in view 60 %) with the IMU attitude and the gyro at 1 kHz."""
    drive = make_drive(duration, seed=seed, profile="city")
    if stream == "drifting":
        sensors = tuple(
            dataclasses.replace(s, rate=1000.0)
            if isinstance(s, GyroSensor) or (isinstance(s, AttitudeSensor) and s.source == "imu")
            else s
            for s in SUITES["drifting_severe"]().sensors
        )
        return SensorSuite(sensors).sample(drive, seed=seed)
    suite = SensorSuite((AttitudeSensor(rate=1000.0), GyroSensor(rate=1000.0), CameraSensor()))
    return suite.sample(drive, seed=seed)


def input_bytes(rec):
    o = sum(len(s) * 40 for s in rec.orientations)
    g = sum(len(r) * 32 for r in rec.rates)
    return o + g


def use_compiled(flag):
    """Route the engine's block solves through the compiled kernels or the numpy path."""
    _engine.fit_blocks = lambda buf, specs, cfg: _block.fit_blocks(buf, specs, cfg, flag)


def best_of(n, fn):
    wall, cpu = np.inf, np.inf
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def stream(sm, rec, duration, push=0.1, lag=None):
    st = sm.stream(output_step=0.01, lag=lag)
    lags = []
    t0 = time.perf_counter()
    for lo in np.arange(0.0, duration, push):
        m = [(s.times >= lo) & (s.times < lo + push) for s in rec.orientations]
        g = (rec.rates[0].times >= lo) & (rec.rates[0].times < lo + push)
        out = st.push(
            [s.select(k) for s, k in zip(rec.orientations, m, strict=True)], rec.rates[0].select(g)
        )
        if out.size:
            lags.append(lo + push - out["t"].min())
    st.finish()
    return time.perf_counter() - t0, np.array(lags)


_COMPILE_PROBE = """
import sys, time
sys.path.insert(0, sys.argv[1])
start = time.perf_counter()
from fusion import AttitudeSmoother
sys.path.insert(0, sys.argv[2])
from bench_smoother import recording
imported = time.perf_counter()
rec = recording(5.0)
sm = AttitudeSmoother()
t0 = time.perf_counter()
sm.fit(rec.orientations, rec.rates)
t1 = time.perf_counter()
sm.fit(rec.orientations, rec.rates)
t2 = time.perf_counter()
print(imported - start, (t1 - t0) - (t2 - t1))
"""


def compile_table():
    """First-call cost of the numba kernels a fit uses (spline, track and block kernels): a
    fresh NUMBA_CACHE_DIR (cold: compile), then the same cache again (warm: load), each in its
    own interpreter; the first fit of a 5 s drive minus the same fit repeated."""
    print("first-call cost of the compiled kernels (fresh interpreter each, seconds)")
    print("| numba cache | import fusion | first fit beyond steady state |")
    print("|---|---|---|")
    here = Path(__file__).resolve()
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("cold (empty cache)", "warm (cache filled by the run above)"):
            out = subprocess.run(
                [sys.executable, "-c", _COMPILE_PROBE, str(here.parents[2]), str(here.parent)],
                env=env, capture_output=True, text=True, check=True, cwd=cache,
            ).stdout.split()  # fmt: skip
            print(f"| {label} | {float(out[0]):.3f} | {float(out[1]):.3f} |")


def throughput(args):
    if not args.skip_compile:
        compile_table()
    sm = AttitudeSmoother()
    warm = recording(5.0)
    sm.fit(warm.orientations, warm.rates)  # this process's kernels loaded: not in the rows
    setups = {
        "track-level": AttitudeSmoother(),
        "blocks alone": AttitudeSmoother(track_level=False),
    }
    for name, sm in setups.items():
        for dur in (args.duration / 4, args.duration):
            rec = recording(dur)
            n = sum(len(s) for s in rec.samples.values())
            rows = {}
            for flag in (False, True):
                use_compiled(flag)
                sm.fit(rec.orientations, rec.rates)  # warm-up
                rows[flag] = best_of(2, lambda sm=sm, rec=rec: sm.fit(rec.orientations, rec.rates))
            use_compiled(True)
            (w0, c0), (w1, c1) = rows[False], rows[True]
            print(f"batch [{name}] {dur:.0f} s, {n} samples: compiled {n / c1:.3g} samples/s "
                  f"CPU ({n / w1:.3g} wall, {n / c1 / TARGET:.2f} of target); numpy path "
                  f"{n / c0:.3g} CPU ({n / w0:.3g} wall); compiled/numpy {c0 / c1:.2f}× CPU, "
                  f"{w0 / w1:.2f}× wall")  # fmt: skip
    refinement_cost(args.duration)
    if args.stream <= 0:
        return
    for name, sm, lag in (
        ("blocks alone", setups["blocks alone"], None),
        (f"fixed lag {args.lag:g} s", setups["track-level"], args.lag),
    ):
        for dur in (args.stream / 4, args.stream):
            rec = recording(dur)
            n = sum(len(s) for s in rec.samples.values())
            tracemalloc.start()
            el, lags = stream(sm, rec, dur, lag=lag)
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            lat = (
                f"latency max {lags.max():.2f} s, median {np.median(lags):.2f} s"
                if lags.size
                else "no rows before the end (the lag covers the stream)"
            )
            print(f"streaming [{name}] {dur:.0f} s (0.1 s pushes): {n / el:.3g} samples/s "
                  f"under tracemalloc; tracemalloc peak {peak / 1e6:.1f} MB; {lat} (window "
                  f"{sm.config.window} s)")  # fmt: skip


def refinement_cost(duration):
    """The default fit without the rate refinement, with it (band spectra, the default) and
    with its parametric spectrum, side by side (alternating, best of 5 CPU times): what the
    refinement of ω and α costs."""
    rec = recording(duration)
    n = sum(len(s) for s in rec.samples.values())
    fits = {
        "off": AttitudeSmoother(rate_refinement=False),
        "on": AttitudeSmoother(),
        "parametric": AttitudeSmoother(rate_spectrum="parametric"),
    }
    best = dict.fromkeys(fits, np.inf)
    for _ in range(5):
        for name, sm in fits.items():
            best[name] = min(
                best[name], best_of(1, lambda sm=sm: sm.fit(rec.orientations, rec.rates))[1]
            )
    off = best["off"]
    print(f"rate refinement [track-level] {duration:.0f} s: off {off:.3f} s CPU "
          f"({n / off:.3g} samples/s), on {best['on']:.3f} s ({n / best['on']:.3g} "
          f"samples/s): +{best['on'] / off - 1:.0%}; rate_spectrum=\"parametric\" "
          f"{best['parametric']:.3f} s ({n / best['parametric']:.3g} samples/s): "
          f"+{best['parametric'] / off - 1:.0%}")  # fmt: skip


def memory_probe(duration, track_level, stream="clean"):
    """One measurement (runs in its own subprocess): JSON on stdout."""
    import gc

    sm = AttitudeSmoother(track_level=track_level)
    warm = recording(5.0, stream=stream)
    sm.fit(warm.orientations, warm.rates)  # imports, kernels, caches: not the fit's memory
    rec = recording(duration, stream=stream)
    n = sum(len(s) for s in rec.samples.values())
    nbytes = input_bytes(rec)
    del warm
    gc.collect()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    phase = {}
    prepare = _smoother.prepare

    def timed_prepare(*args, **kwargs):  # the peak inside the pass, then the rest's own
        tracemalloc.reset_peak()
        out = prepare(*args, **kwargs)
        phase["in_pass"] = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        return out

    _smoother.prepare = timed_prepare
    tracemalloc.start()
    try:
        res = sm.fit(rec.orientations, rec.rates)
        after = tracemalloc.get_traced_memory()[1]
        gc.collect()
        held, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        _smoother.prepare = prepare
    peak = max(after, phase.get("in_pass", 0))
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    del res
    return dict(
        duration=duration, samples=n, input=nbytes, peak=peak, held=held, rss=rss1 - rss0,
        in_pass=phase.get("in_pass"), after_pass=after if phase else None,
    )  # fmt: skip


def memory(args):
    for track_level in (True, False) if args.memory_stream == "clean" else (True,):
        memory_rows(args, track_level)


def memory_rows(args, track_level):
    name = "track-level" if track_level else "blocks alone"
    if args.memory_stream != "clean":
        name += f", {args.memory_stream} stream"
    rows = []
    for dur in args.memory_durations:
        probe = ["--memory-probe", str(dur), "--memory-stream", args.memory_stream]
        probe += [] if track_level else ["--blocks-alone"]
        out = subprocess.run(
            [sys.executable, __file__, *probe], capture_output=True, text=True, check=True
        ).stdout
        r = json.loads(out.strip().splitlines()[-1])
        rows.append(r)
        print(f"batch memory [{name}] {r['duration']:.0f} s, {r['samples']} samples, input "
              f"{r['input'] / 1e6:.1f} MB: tracemalloc peak {r['peak'] / 1e6:.1f} MB "
              f"({r['peak'] / r['input']:.2f}× input), held by the result "
              f"{r['held'] / 1e6:.1f} MB ({r['held'] / r['input']:.2f}×), RSS growth "
              f"{r['rss'] / 1e6:.1f} MB ({r['rss'] / r['input']:.2f}×)")  # fmt: skip
        if r["in_pass"] is not None:
            print(f"    peak inside the track-level pass {r['in_pass'] / 1e6:.1f} MB "
                  f"({r['in_pass'] / r['input']:.2f}×), after it {r['after_pass'] / 1e6:.1f} MB "
                  f"({r['after_pass'] / r['input']:.2f}×)")  # fmt: skip
    if len(rows) >= 2:
        n = np.array([r["samples"] for r in rows], float)
        keys = ("peak", "in_pass", "after_pass", "held") if rows[0]["in_pass"] else ("peak", "held")
        for key in keys:
            y = np.array([r[key] for r in rows], float)
            slope, icpt = np.polyfit(n, y, 1)
            at = slope * MEMORY_AT + icpt
            per_input = at / (MEMORY_AT * rows[-1]["input"] / rows[-1]["samples"])
            print(f"[{name}] {key} extrapolated linearly to {MEMORY_AT:.0e} samples: "
                  f"{at / 1e9:.2f} GB "
                  f"= {per_input:.2f}× input (target peak ≤ {MEMORY_TARGET:g}×)")  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=240.0)
    ap.add_argument("--stream", type=float, default=120.0, help="seconds; 0: no streaming rows")
    ap.add_argument("--lag", type=float, default=10.0, help="fixed lag of the streaming rows")
    ap.add_argument("--skip-compile", action="store_true", help="no compile-time table")
    ap.add_argument("--memory", action="store_true", help="batch memory against input size")
    ap.add_argument("--memory-durations", type=float, nargs="+", default=[30.0, 120.0, 480.0])
    ap.add_argument(
        "--memory-stream",
        choices=("clean", "drifting"),
        default="clean",
        help="the bench stream, or drifting_severe with a 1 kHz IMU and gyro (track level only)",
    )
    ap.add_argument("--memory-probe", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--blocks-alone", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_probe is not None:
        print(
            json.dumps(memory_probe(args.memory_probe, not args.blocks_alone, args.memory_stream))
        )
    elif args.memory:
        memory(args)
    else:
        throughput(args)


if __name__ == "__main__":
    main()
