"""``nearcubic demo``: the paper's Example 6.1, nearly cubic vs chart-based energy table."""

from __future__ import annotations

import argparse
from pathlib import Path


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


def run(args: argparse.Namespace) -> int:
    from ..demo import energy_table, format_table

    print(format_table(energy_table()))
    if not args.no_plot:
        from ..plot import example_6_1_figure, save_figure

        save_figure(example_6_1_figure(), args.plot, dpi=110)
        print(f"plot written to {args.plot}")
    return 0
