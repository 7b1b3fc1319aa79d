"""Helpers shared by the subcommand modules (private: not a subcommand)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable


def progress_factory() -> Callable[..., object]:
    """``tqdm`` bound to stderr, disabled when stderr is not a terminal (pipes, CI, tests)."""
    from tqdm import tqdm

    disable = not sys.stderr.isatty()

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
