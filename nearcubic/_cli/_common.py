"""Helpers shared by the subcommand modules (private: not a subcommand)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import NoReturn


class OneLineErrorParser(argparse.ArgumentParser):
    """An `argparse.ArgumentParser` whose usage errors are one ``error:`` line and a hint.

    argparse prints the whole usage block (11 lines for ``smooth``) before the message; a
    user reads the message, so it comes alone, naming the command, with where to look.
    """

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {self.prog}: {message} (see '{self.prog} --help')\n")


def add_common_arguments(parser: argparse.ArgumentParser, top_level: bool) -> None:
    """``-v``, ``-q``, ``--debug``: on the top-level parser and again on every subcommand.

    On the subcommands their default is ``SUPPRESS``, so ``nearcubic -v smooth`` and
    ``nearcubic smooth -v`` both work and one does not reset the other.
    """
    options = (
        (("-v", "--verbose"), {"action": "count", "help": "more log output (repeat: more)"}, 0),
        (("-q", "--quiet"), {"action": "store_true", "help": "no progress bar"}, False),
        (("--debug",), {"action": "store_true", "help": "show tracebacks on errors"}, False),
    )
    g = parser if top_level else parser.add_argument_group("general")
    for flags, kwargs, default in options:
        # a subcommand that defines one itself (listen's -q) keeps its own
        flags = tuple(f for f in flags if f not in parser._option_string_actions)
        if flags:
            g.add_argument(*flags, default=default if top_level else argparse.SUPPRESS, **kwargs)


def progress_factory(quiet: bool = False) -> Callable[..., object]:
    """``tqdm`` bound to stderr, disabled when stderr is not a terminal (pipes, CI, tests)
    or when `quiet` (``-q``)."""
    from tqdm import tqdm

    disable = quiet or not sys.stderr.isatty()

    def make(iterable=None, **kwargs):
        return tqdm(iterable, file=sys.stderr, disable=disable, leave=False, **kwargs)

    return make


def number_type(accept: Callable[[float], bool], expected: str) -> Callable[[str], float]:
    """An argparse ``type``: a finite float that `accept` allows, else "expected {expected}"."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and accept(value)):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


#: ``type=positive`` for lengths, rates and noise figures.
positive = number_type(lambda v: v > 0, "a positive number")


#: Bounds of a noise σ the CLI accepts: the smoother weighs by 1/σ², which must be a finite,
#: normal float (σ² underflows to 0 below ~1e-154); 1e-150 … 1e150 keeps both σ² and 1/σ²
#: normal whatever the unit, far outside any physical sensor.
SIGMA_BOUNDS = (1e-150, 1e150)

#: ``type=sigma`` for noise figures: positive, with σ² and 1/σ² finite (see `SIGMA_BOUNDS`).
sigma = number_type(
    lambda v: SIGMA_BOUNDS[0] <= v <= SIGMA_BOUNDS[1],
    f"a noise σ between {SIGMA_BOUNDS[0]:g} and {SIGMA_BOUNDS[1]:g} (the smoother weighs by 1/σ²)",
)
