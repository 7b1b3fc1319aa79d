"""Subcommand modules: each defines ``add_subparser(subparsers)``, which sets ``func``.

Every module in this package is a subcommand (python-can's ``can.*`` scripts and cantools'
``subparsers/`` work the same way); `ORDER` fixes how they are listed in ``--help``.
"""

from __future__ import annotations

import importlib
import pkgutil
from types import ModuleType

#: Listing order in ``nearcubic --help``; modules not named here follow alphabetically.
ORDER = ["smooth", "listen", "play", "synth", "validate", "tags", "map", "demo"]


def subcommand_modules() -> list[ModuleType]:
    """Import every subcommand module of this package, in `ORDER`."""
    names = [m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")]
    names.sort(key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n))
    return [importlib.import_module(f"{__name__}.{n}") for n in names]
