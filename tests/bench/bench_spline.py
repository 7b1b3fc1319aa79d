"""Benchmark: NearlyCubicSpline fit and evaluation against Euclidean and scipy baselines.

Run: ``python tests/bench/bench_spline.py [--max-n 1000000] [--repeat 3] [--points 1000000]``

Every row times both sides in this process, interleaved, best of `--repeat`, and prints the
ratio (ours / baseline): < 1 means we are faster. The fit rows use multi-turn data (9.5
turns, so `Geodesic.fit` must unwrap) on uniform and jittered knots. The compiled kernels'
first-call cost (numba compile, or cache load) is measured first, in fresh interpreters,
and is kept out of every steady-state row (each side is warmed up by `best`'s repeats).
A quality table follows: median energy J of the chart-based interpolant and of scipy's
RotationSpline divided by J of the nearly cubic spline, over seeded random near-geodesic
data sets.
"""

from __future__ import annotations

import os

# One BLAS thread, so that CPU time (the default clock) is the work of one core on both sides.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from fusion import Geodesic, NearlyCubicSpline
from fusion._quadrature import segment_energy
from fusion.baselines import CayleyChartSpline


def drive(n: int, seed: int = 0) -> tuple[np.ndarray, Rotation]:
    """n samples over 2 s wandering around a 0.6 rad/s turn (offsets ~0.02 rad).

    The window stays near one geodesic whatever n is (denser sampling, same motion), which is
    the regime the spline is for; long drives go through the windowed smoother instead.
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2.0, n)
    geo = Geodesic(t.mean(), Rotation.random(random_state=rng), np.array([0.05, 0.1, 0.6]))
    wobble = 0.02 * np.sin(np.outer(t, [0.7, 1.3, 0.4]) + rng.uniform(0, 6, 3))
    return t, geo(t) * Rotation.from_rotvec(wobble + 1e-4 * rng.normal(size=(n, 3)))


def multi_turn_drive(
    n: int, knots: str = "uniform", seed: int = 0, duration: float = 100.0
) -> tuple[np.ndarray, Rotation]:
    """n samples over 100 s turning at 0.6 rad/s (≈ 9.5 turns) with a 0.02 rad wobble.

    Total angle 60 rad, but µ ≈ 0.03 rad from the unwrapped geodesic: inside the nearly
    cubic regime. ``knots="jittered"`` moves each knot uniformly by up to ±40 % of the
    spacing (the natural CubicSpline's and our tridiagonal systems then vary per row).
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, duration, n)
    if knots == "jittered":
        t[1:-1] += rng.uniform(-0.4, 0.4, n - 2) * (duration / (n - 1))
    geo = Geodesic(t.mean(), Rotation.random(random_state=rng), np.array([0.05, 0.1, 0.6]))
    wobble = 0.02 * np.sin(np.outer(t, [0.07, 0.13, 0.04]) + rng.uniform(0, 6, 3))
    return t, geo(t) * Rotation.from_rotvec(wobble + 1e-4 * rng.normal(size=(n, 3)))


#: The clock of every timing: this process's CPU time by default, so that other jobs on a
#: shared machine (which deschedule us) do not land in one side of a ratio and not the other;
#: ``--clock wall`` for an idle machine. Every timed call here is single-threaded.
CLOCK = {"cpu": time.process_time, "wall": time.perf_counter}
clock = CLOCK["cpu"]


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = clock()
        fn()
        times.append(clock() - start)
    return min(times)


def peak_memory(fn) -> float:
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def speed_table(max_n: int, repeat: int) -> None:
    print("fit on multi-turn data (100 s at 0.6 rad/s, µ ≈ 0.03 rad; ratio = ours / baseline)")
    print("| N | knots | ours fit (s) | CubicSpline(rotvec) | ratio | ours, given γ | ratio "
          "| RotationSpline | speed-up | peak MB ours/CubicSpline |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    n = 1000
    while n <= max_n:
        for knots in ("uniform", "jittered"):
            t, x = multi_turn_drive(n, knots)
            geo = Geodesic.fit(t, x)

            def euclid(t=t, x=x):
                CubicSpline(t, x.as_rotvec(), bc_type="natural")

            ours = best(lambda t=t, x=x: NearlyCubicSpline(t, x), repeat)
            given = best(lambda t=t, x=x, g=geo: NearlyCubicSpline(t, x, g), repeat)
            base = best(euclid, repeat)
            if n <= 100_000:
                rs = best(lambda t=t, x=x: RotationSpline(t, x), repeat)
                rs_cells = f"{rs:.4f} | {rs / ours:.1f}×"
            else:
                rs_cells = "– | –"
            mem = peak_memory(lambda t=t, x=x: NearlyCubicSpline(t, x)) / peak_memory(euclid)
            print(f"| {n:.0e} | {knots} | {ours:.4f} | {base:.4f} | {ours / base:.2f} | "
                  f"{given:.4f} | {given / base:.2f} | {rs_cells} | {mem:.2f} |")  # fmt: skip
        n *= 10


def eval_table(repeat: int, points: int) -> None:
    print(f"\nevaluation of {points:.0e} sorted random points on 1e4 knots (near-geodesic data)")
    print("| knots | order | ours (s) | CubicSpline + from_rotvec (s) | ratio "
          "| CubicSpline(t, order) alone (s) | ratio |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for knots in ("uniform", "jittered"):
        t, x = multi_turn_drive(10_000, knots, duration=2.0)
        spline = NearlyCubicSpline(t, x)
        cubic = CubicSpline(t, x.as_rotvec(), bc_type="natural")
        tt = np.sort(np.random.default_rng(1).uniform(t[0], t[-1], points))
        for order in (0, 1, 2):
            ours, base, alone = eval_row(spline, cubic, tt, order, repeat)
            print(f"| {knots} | {order} | {ours:.4f} | {base:.4f} | {ours / base:.2f} | "
                  f"{alone:.4f} | {ours / alone:.2f} |")  # fmt: skip


def eval_row(spline, cubic, tt, order: int, repeat: int) -> tuple[float, float, float]:
    """Best times of ours, CubicSpline + from_rotvec (+ the derivative), CubicSpline alone."""
    if order == 0:
        base = best(lambda: Rotation.from_rotvec(cubic(tt)), repeat)
    else:
        base = best(lambda: (Rotation.from_rotvec(cubic(tt)), cubic(tt, order)), repeat)
    alone = best(lambda: cubic(tt, order), repeat)
    ours = best(lambda: spline(tt, order), repeat)
    return ours, base, alone


_COMPILE_PROBE = """
import time
start = time.perf_counter()
import numpy as np
from scipy.spatial.transform import Rotation
from fusion import NearlyCubicSpline
imported = time.perf_counter()
t = np.linspace(0.0, 10.0, 101)
x = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 1.0]))
spline = NearlyCubicSpline(t, x)
for order in (0, 1, 2):
    spline(t, order)
spline(t, 1, "world")
first = time.perf_counter()
spline = NearlyCubicSpline(t, x)
for order in (0, 1, 2):
    spline(t, order)
spline(t, 1, "world")
second = time.perf_counter()
print(imported - start, (first - imported) - (second - first))
"""


def compile_table() -> None:
    """First-call cost of the numba kernels: a fresh NUMBA_CACHE_DIR (cold), then reused (warm).

    Each run is its own interpreter: import time, then (first fit + evaluation) minus the same
    calls repeated, i.e. the compile or cache-load time alone.
    """
    print("\nfirst-call cost of the compiled kernels (fresh interpreter each, seconds)")
    print("| numba cache | import fusion | first fit + evaluations, beyond steady state |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        for label in ("cold (empty cache)", "warm (cache filled by the run above)"):
            out = subprocess.run(
                [sys.executable, "-c", _COMPILE_PROBE], env=env, capture_output=True,
                text=True, check=True, cwd=cache,
            ).stdout.split()  # fmt: skip
            print(f"| {label} | {float(out[0]):.3f} | {float(out[1]):.3f} |")


def quality_table(sets: int) -> None:
    rng = np.random.default_rng(2024)
    ratios_chart, ratios_rs = [], []
    for _ in range(sets):
        n = int(rng.integers(5, 30))
        t = np.cumsum(rng.uniform(0.05, 0.3, n + 1))
        t *= 2.0 / (t[-1] - t[0])  # a 2 s window: 3 rad of turn, inside the fit's half-turn
        axis = rng.normal(size=3)
        geo = Geodesic(
            t.mean(), Rotation.random(random_state=rng), 1.5 * axis / np.linalg.norm(axis)
        )
        x = geo(t) * Rotation.from_rotvec(0.05 * rng.normal(size=(n + 1, 3)))
        ours = NearlyCubicSpline(t, x).energy()
        ratios_chart.append(CayleyChartSpline(t, x).energy() / ours)
        rs = RotationSpline(t, x)
        ratios_rs.append(segment_energy(t, lambda s, rs=rs: rs(s, 2)).sum() / ours)
    print(f"\nquality over {sets} seeded near-geodesic sets (offset 0.05 rad, ω = 1.5 rad/s):")
    print("| interpolant | median J / J(nearly cubic) | fraction of sets where ours is lower |")
    print("|---|---|---|")
    for name, r in [("Cayley chart (base x₀)", ratios_chart), ("scipy RotationSpline", ratios_rs)]:
        r = np.asarray(r)
        print(f"| {name} | {np.median(r):.3f} | {np.mean(r > 1):.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-n", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--sets", type=int, default=200)
    parser.add_argument("--points", type=int, default=1_000_000, help="evaluation points")
    parser.add_argument("--skip-compile", action="store_true", help="no compile-time table")
    parser.add_argument("--clock", choices=sorted(CLOCK), default="cpu")
    args = parser.parse_args()
    global clock
    clock = CLOCK[args.clock]
    print(f"clock: {args.clock} time, best of {args.repeat}")
    if not args.skip_compile:
        compile_table()
    speed_table(args.max_n, args.repeat)
    eval_table(args.repeat, args.points)
    quality_table(args.sets)


if __name__ == "__main__":
    main()
