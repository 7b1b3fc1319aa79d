"""The worked examples of L. Noakes' paper, as data: public for tests, benchmarks and the demo.

Re-exports :mod:`fusion._paper_examples` (see its docstring for the conventions): the times,
points and geodesics of Example 1.1 (the sphere S²) and Example 6.1 (bi-invariant SO(3)),
:func:`example_1_1` / :func:`example_6_1` building them, and the reference numbers the paper
prints (``*_PRINTED``). Nothing here computes a spline.
"""

from ._paper_examples import (
    EXAMPLE_1_1_J_CHART_PRINTED,
    EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED,
    EXAMPLE_1_1_J_NORMALISED_PRINTED,
    EXAMPLE_1_1_OMEGA,
    EXAMPLE_1_1_POINTS_PRINTED,
    EXAMPLE_1_1_TIMES,
    EXAMPLE_1_1_Y1_PRINTED,
    EXAMPLE_1_1_Y2_PRINTED,
    EXAMPLE_6_1_J_CHART_PRINTED,
    EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED,
    EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED,
    EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED,
    EXAMPLE_6_1_MATRICES_PRINTED,
    EXAMPLE_6_1_OMEGA,
    EXAMPLE_6_1_OMEGA_PRINTED,
    EXAMPLE_6_1_TIMES,
    Example11,
    Example61,
    example_1_1,
    example_6_1,
    nearest_rotation_matrix,
)

__all__ = [
    "EXAMPLE_1_1_J_CHART_PRINTED",
    "EXAMPLE_1_1_J_NEARLY_CUBIC_PRINTED",
    "EXAMPLE_1_1_J_NORMALISED_PRINTED",
    "EXAMPLE_1_1_OMEGA",
    "EXAMPLE_1_1_POINTS_PRINTED",
    "EXAMPLE_1_1_TIMES",
    "EXAMPLE_1_1_Y1_PRINTED",
    "EXAMPLE_1_1_Y2_PRINTED",
    "EXAMPLE_6_1_J_CHART_PRINTED",
    "EXAMPLE_6_1_J_CHART_SEGMENTS_PRINTED",
    "EXAMPLE_6_1_J_NEARLY_CUBIC_PRINTED",
    "EXAMPLE_6_1_J_NEARLY_CUBIC_SEGMENTS_PRINTED",
    "EXAMPLE_6_1_MATRICES_PRINTED",
    "EXAMPLE_6_1_OMEGA",
    "EXAMPLE_6_1_OMEGA_PRINTED",
    "EXAMPLE_6_1_TIMES",
    "Example11",
    "Example61",
    "example_1_1",
    "example_6_1",
    "nearest_rotation_matrix",
]
