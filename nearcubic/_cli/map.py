"""``nearcubic map``: propose a mapping TOML for your own DBC."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ingest import MappingError, atomic_write, propose_mapping


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "map",
        help="propose a mapping TOML (which signals are attitude, rate, ...) for a DBC",
        description="Read a DBC and propose a nearcubic mapping from its messages, signal "
        "names, units and comments: quaternion, Euler-angle and angular-rate signals, rolling "
        "counters, validity bits and timestamps. Prints what matched and what did not; check "
        "the proposal (axes, units, mounting, noise_sigma) before use.",
    )
    parser.add_argument("dbc", type=Path, metavar="DBC", help="the DBC file")
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        help="write the mapping TOML here (default: print it to stdout, summary to stderr)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not args.dbc.is_file():
        raise MappingError(f"{args.dbc}: no such DBC file")
    try:
        proposal = propose_mapping(args.dbc)
    except MappingError:
        raise
    except Exception as exc:  # cantools raises several parse error types
        raise MappingError(f"{args.dbc}: cannot parse DBC ({exc})") from exc
    if not proposal.usable:  # nothing to smooth with: say what was seen
        print(proposal.summary(), file=sys.stderr)
        return 1
    if args.output is not None:
        out_dir = args.output.resolve().parent
        dbc_abs = args.dbc.resolve()
        # relative when the DBC sits at or below the mapping's folder, else absolute
        dbc_ref = (
            str(dbc_abs.relative_to(out_dir)) if dbc_abs.is_relative_to(out_dir) else str(dbc_abs)
        )
        text = proposal.toml(dbc_ref)
        proposal.mapping(dbc_ref, args.output)  # the proposal must load as written
        with atomic_write(args.output, "w", encoding="utf-8") as f:  # temp, fsync, rename
            f.write(text)
        print(proposal.summary())
        print(f"wrote {args.output}: check it, then use --mapping {args.output}")
    else:
        dbc_ref = str(args.dbc)
        text = proposal.toml(dbc_ref)
        proposal.mapping(dbc_ref)
        print(proposal.summary(), file=sys.stderr)
        sys.stdout.write(text)
    return 0
