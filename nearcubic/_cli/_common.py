"""Helpers shared by the subcommand modules (private: not a subcommand)."""

from __future__ import annotations

import sys
from collections.abc import Callable


def progress_factory() -> Callable[..., object]:
    """``tqdm`` bound to stderr, disabled when stderr is not a terminal (pipes, CI, tests)."""
    from tqdm import tqdm

    disable = not sys.stderr.isatty()

    def make(iterable=None, **kwargs):
        return tqdm(iterable, file=sys.stderr, disable=disable, leave=False, **kwargs)

    return make
