"""``nearcubic demo``: the paper's Example 6.1, nearly cubic vs chart-based energy table."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fusion import Geodesic, NearlyCubicSpline
from fusion._paper_examples import (
    EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED,
    EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED,
    example_6_1,
)
from fusion.baselines import CayleyChartSpline


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="fit the paper's Example 6.1 and print the J table",
        description="Fit L. Noakes' Example 6.1 (five rotations near a geodesic) with the "
        "nearly cubic spline and the Cayley-chart spline, print the energy J per interval "
        "beside the paper's printed figures, and plot the curves.",
    )
    parser.add_argument(
        "--plot", type=Path, default=Path("demo.png"), help="PNG to write (default demo.png)"
    )
    parser.add_argument("--no-plot", action="store_true", help="skip the plot")
    parser.set_defaults(func=run)


def energy_table() -> dict[str, np.ndarray]:
    """Per-interval J of both interpolants on Example 6.1 (ω = 1.8, see README)."""
    ex = example_6_1()
    geodesic = Geodesic(ex.t_ref, ex.start, ex.rate)
    nearly = NearlyCubicSpline(ex.times, ex.rotations, geodesic)
    fitted = NearlyCubicSpline(ex.times, ex.rotations)
    chart = CayleyChartSpline(ex.times, ex.rotations, base=ex.start)
    return {
        "nearly cubic (paper's γ)": nearly.energy(per_segment=True),
        "nearly cubic (fitted γ)": fitted.energy(per_segment=True),
        "Cayley chart": chart.energy(per_segment=True),
        "paper: nearly cubic": np.asarray(EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED),
        "paper: chart": np.asarray(EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED),
    }


def format_table(table: dict[str, np.ndarray]) -> str:
    ex = example_6_1()
    names = list(table)
    header = f"{'interval':<16}" + "".join(f"{n:>26}" for n in names)
    lines = ["Example 6.1 (L. Noakes), energy J per interval", header]
    for i in range(ex.times.size - 1):
        label = f"[{ex.times[i]:g}, {ex.times[i + 1]:g}]"
        lines.append(f"{label:<16}" + "".join(f"{table[n][i]:>26.6g}" for n in names))
    lines.append(f"{'total':<16}" + "".join(f"{table[n].sum():>26.6g}" for n in names))
    return "\n".join(lines)


def plot(path: Path) -> None:
    """The curves and |ω̇| of Example 6.1, saved atomically (`nearcubic.plot.save_figure`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from nearcubic.plot import save_figure

    ex = example_6_1()
    geodesic = Geodesic(ex.t_ref, ex.start, ex.rate)
    nearly = NearlyCubicSpline(ex.times, ex.rotations, geodesic)
    chart = CayleyChartSpline(ex.times, ex.rotations, base=ex.start)
    t = np.linspace(ex.times[0], ex.times[-1], 400)
    ref = np.array([0.0, 1.0, 0.0])  # the paper's reference point p_r
    fig = Figure(figsize=(10, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for curve, label, style in [
        (geodesic(t), "geodesic γ", "r-"),
        (nearly(t), "nearly cubic", "k-"),
        (chart(t), "Cayley chart", "g-"),
    ]:
        p = curve.apply(ref)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], style, label=label)
    knots = ex.rotations.apply(ref)
    ax.plot(knots[:, 0], knots[:, 1], knots[:, 2], "bo")
    ax.set_title("x(t)·(0, 1, 0) on S²")
    ax.legend(loc="lower left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.semilogy(t, np.linalg.norm(nearly(t, 2), axis=1), "k-", label="nearly cubic")
    ax2.semilogy(t, np.linalg.norm(chart(t, 2), axis=1), "g-", label="Cayley chart")
    ax2.set_xlabel("t")
    ax2.set_ylabel("|ω̇| (rad/s²)")
    ax2.set_title("angular acceleration")
    ax2.legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def run(args: argparse.Namespace) -> int:
    print(format_table(energy_table()))
    if not args.no_plot:
        plot(args.plot)
        print(f"plot written to {args.plot}")
    return 0
