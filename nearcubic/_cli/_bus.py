"""Bus options of the subcommands, as python-can's own tools spell them (``can.logger``).

``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``, ``--data-bitrate``,
``--timing``, ``--bus-kwargs`` come from :func:`can.cli.add_bus_arguments` (python-can ≥
4.5), so ``nearcubic listen -i socketcan -c can0 -b 500000`` reads like ``can.logger``;
``--bus-context`` picks a section of the python-can config file. Options left out come
from python-can's configuration (environment, ``can.rc``). The bus is opened by
:func:`ingest.make_bus` (one-line :class:`ingest.BusError` on failure).
"""

from __future__ import annotations

import argparse

import can
import can.cli

from ingest import make_bus

__all__ = ["add_bus_arguments", "bus_from_args", "bus_options"]

#: Namespace attributes :func:`can.cli.add_bus_arguments` may set (unset ones are absent).
_BUS_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "can_filters")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's bus options plus ``--bus-context``."""
    can.cli.add_bus_arguments(
        parser, group_title="CAN bus (python-can; unset options come from can.rc/env)"
    )
    parser.add_argument("--bus-context", help="section of the python-can config file to use")


def bus_options(args: argparse.Namespace) -> dict:
    """The :class:`can.Bus` keyword arguments the user gave (``--bus-kwargs`` merged in)."""
    out = {k: getattr(args, k) for k in _BUS_KEYS if getattr(args, k, None) is not None}
    out.update(getattr(args, "bus_kwargs", None) or {})
    return out


def bus_from_args(args: argparse.Namespace) -> can.BusABC:
    """Open the bus the options describe (:func:`ingest.make_bus`)."""
    return make_bus(config_context=getattr(args, "bus_context", None), **bus_options(args))
