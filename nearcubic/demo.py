"""The paper's Example 6.1 as a table: nearly cubic vs Cayley-chart energy J per interval
(``nearcubic demo``; the figure is :func:`nearcubic.plot.example_6_1_figure`)."""

from __future__ import annotations

import numpy as np

from fusion import Geodesic, NearlyCubicSpline
from fusion.baselines import CayleyChartSpline
from fusion.paper_examples import (
    EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED,
    EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED,
    example_6_1,
)

__all__ = ["energy_table", "format_table"]


def energy_table() -> dict[str, np.ndarray]:
    """Per-interval J of both interpolants on Example 6.1 (ω = 1.8, see README), beside the
    paper's printed figures."""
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
    """`energy_table` as the text ``nearcubic demo`` prints: one row per interval, a total."""
    ex = example_6_1()
    names = list(table)
    header = f"{'interval':<16}" + "".join(f"{n:>26}" for n in names)
    lines = ["Example 6.1 (L. Noakes), energy J per interval", header]
    for i in range(ex.times.size - 1):
        label = f"[{ex.times[i]:g}, {ex.times[i + 1]:g}]"
        lines.append(f"{label:<16}" + "".join(f"{table[n][i]:>26.6g}" for n in names))
    lines.append(f"{'total':<16}" + "".join(f"{table[n].sum():>26.6g}" for n in names))
    return "\n".join(lines)
