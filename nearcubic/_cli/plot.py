"""``nearcubic plot``: redraw a saved estimate table (and a truth) as a PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

#: Figure formats matplotlib's Agg canvas writes, by suffix.
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "plot",
        help="redraw a saved estimate CSV/Parquet (and a truth) as a figure",
        description="Draw attitude (roll, pitch, yaw; unwrapped), body angular velocity and "
        "body angular acceleration from the output of `nearcubic smooth -o` with legends "
        "and units, ±1σ bands when the table has σ columns, gaps between tracks shaded, "
        "and with --truth the truth traces and the attitude and ω errors. Columns are read "
        "by name (t, track, qx…qw, wx…wz, ax…az, or unit-labelled names such as "
        "omega_body_x_dps), so any column order works.",
    )
    parser.add_argument(
        "result", type=Path, metavar="RESULT", help="estimate table (.csv, .parquet)"
    )
    parser.add_argument("--truth", type=Path, help="truth table (quaternion or roll/pitch/yaw)")
    parser.add_argument(
        "-o", "--output", type=Path, default=Path("plot.png"), help="figure (default plot.png)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from nearcubic.plot import plot_files

    if args.output.suffix.lower() not in FIGURE_SUFFIXES:
        raise ValueError(
            f"Expected -o to end in one of {', '.join(FIGURE_SUFFIXES)}, got {str(args.output)!r}"
        )
    for name, path in (("RESULT", args.result), ("--truth", args.truth)):
        if path is not None and not path.is_file():
            raise FileNotFoundError(f"cannot open {name} {str(path)!r}: no such file")
    out = plot_files(args.result, args.output, truth=args.truth)
    print(f"plot written to {out}")
    return 0
