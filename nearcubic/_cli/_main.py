"""The `nearcubic` command line: the top-level parser, error reporting and `main`.

Private (not a subcommand); ``python -m nearcubic`` and the ``nearcubic`` script run
:func:`main` through :mod:`nearcubic.__main__`.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from .. import __version__
from . import subcommand_modules
from ._common import OneLineErrorParser, add_common_arguments

__all__ = ["build_parser", "describe_error", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered by its module.

    ``-v``, ``-q`` and ``--debug`` are accepted before or after the subcommand (as in
    ``can.logger -v``); argparse errors are one ``error:`` line with a hint (exit 2).
    """
    parser = OneLineErrorParser(
        prog="nearcubic",
        description="Smooth vehicle attitude, angular velocity and angular acceleration "
        "from CAN-bus orientation samples with nearly cubic splines in SO(3).",
    )
    parser.add_argument("--version", action="version", version=f"nearcubic {__version__}")
    add_common_arguments(parser, top_level=True)
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, parser_class=OneLineErrorParser
    )
    for module in subcommand_modules():
        module.add_subparser(subparsers)
    for sub in subparsers.choices.values():
        add_common_arguments(sub, top_level=False)
    return parser


#: Exception types that mean "a lookup or computation failed inside the code", not "your
#: input is wrong in this way": the one-line message adds the type and where it happened.
_INTERNAL_ERRORS = (KeyError, IndexError, ZeroDivisionError, AttributeError, TypeError)


def describe_error(exc: BaseException) -> str:
    """The one-line message of an error (without the ``error: `` prefix).

    Precise library errors (``ValueError``, ``ingest.IngestError``, ``OSError`` …) are their
    own message. A bare ``KeyError('CRC')`` or ``ZeroDivisionError`` says nothing by itself:
    it gets its type, the innermost source line of this project that raised it and a hint.
    """
    text = str(exc)
    if not isinstance(exc, _INTERNAL_ERRORS):
        return text or type(exc).__name__
    where = ""
    frames = traceback.extract_tb(exc.__traceback__)
    root = Path(__file__).resolve().parents[2]  # holds fusion/, ingest/, replay/, nearcubic/
    ours = [f for f in frames if Path(f.filename).resolve().is_relative_to(root)] or frames
    if ours:
        f = ours[-1]
        path = Path(f.filename).resolve()
        shown = path.relative_to(root) if path.is_relative_to(root) else path
        where = f" in {f.name}() at {shown}:{f.lineno}"
    what = {
        KeyError: f"missing key {text}",
        ZeroDivisionError: text,
    }.get(type(exc), text)
    return (
        f"{type(exc).__name__}: {what}{where} (an unexpected failure: rerun with --debug for "
        "the traceback and report it)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 check failed, 2 error)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) or a usage error (2, already printed)
        return int(exc.code or 0)
    if args.quiet:
        level = logging.ERROR
    else:
        level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` & co. (Python docs' recipe)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except Exception as exc:  # the CLI's single place that turns errors into one line
        if args.debug:
            raise
        message = " ".join(describe_error(exc).split())  # one line, whatever the message
        print(f"error: {message}", file=sys.stderr)
        return 2
