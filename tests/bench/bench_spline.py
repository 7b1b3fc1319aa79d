"""Benchmark: NearlyCubicSpline fit and evaluation against Euclidean and scipy baselines.

Run: ``python tests/bench/bench_spline.py [--max-n 1000000] [--repeat 3]``

Every row times both sides in this process, interleaved, best of `--repeat`, and prints the
ratio (ours / baseline): < 1 means we are faster. A quality table follows: median energy J of
the chart-based interpolant and of scipy's RotationSpline divided by J of the nearly cubic
spline, over seeded random near-geodesic data sets.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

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


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def peak_memory(fn) -> float:
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def speed_table(max_n: int, repeat: int) -> None:
    print("| N | ours fit (s) | CubicSpline(rotvec) | ratio | ours, given γ | ratio "
          "| RotationSpline | speed-up | peak MB ours/CubicSpline |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    n = 1000
    while n <= max_n:
        t, x = drive(n)
        geo = Geodesic.fit(t, x)

        def euclid(t=t, x=x):
            CubicSpline(t, x.as_rotvec(), bc_type="natural")

        ours = best(lambda t=t, x=x: NearlyCubicSpline(t, x), repeat)
        given = best(lambda t=t, x=x, g=geo: NearlyCubicSpline(t, x, g), repeat)
        base = best(euclid, repeat)
        if n <= 100_000:
            rs = best(lambda t=t, x=x: RotationSpline(t, x), 1)
            rs_cells = f"{rs:.4f} | {rs / ours:.1f}×"
        else:
            rs_cells = "– | –"
        mem = peak_memory(lambda t=t, x=x: NearlyCubicSpline(t, x)) / peak_memory(euclid)
        print(f"| {n:.0e} | {ours:.4f} | {base:.4f} | {ours / base:.2f} | {given:.4f} | "
              f"{given / base:.2f} | {rs_cells} | {mem:.2f} |")  # fmt: skip
        n *= 10


def eval_table(repeat: int) -> None:
    t, x = drive(10_000)
    spline = NearlyCubicSpline(t, x)
    cubic = CubicSpline(t, x.as_rotvec(), bc_type="natural")
    tt = np.sort(np.random.default_rng(1).uniform(t[0], t[-1], 1_000_000))
    print("\n| evaluation of 1e6 points | ours (s) | CubicSpline + from_rotvec (s) | ratio |")
    print("|---|---|---|---|")
    for order in (0, 1, 2):
        if order == 0:
            base = best(lambda: Rotation.from_rotvec(cubic(tt)), repeat)
        else:
            base = best(lambda o=order: (Rotation.from_rotvec(cubic(tt)), cubic(tt, o)), repeat)
        ours = best(lambda o=order: spline(tt, o), repeat)
        print(f"| order {order} | {ours:.4f} | {base:.4f} | {ours / base:.2f} |")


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
    args = parser.parse_args()
    speed_table(args.max_n, args.repeat)
    eval_table(args.repeat)
    quality_table(args.sets)


if __name__ == "__main__":
    main()
