"""Bus options of the subcommands, as python-can's own tools spell them (``can.logger``).

The one home of the command line's bus options (python-can keeps them in ``can/cli.py``); the
library opens buses from typed parameters with :func:`ingest.make_bus`.

``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``, ``--data-bitrate`` (and, with
python-can's own group, ``--timing``, ``--bus-kwargs``), so ``nearcubic listen -i socketcan -c
can0 -b 500000`` reads like ``can.logger``; ``--bus-context`` picks a section of the
python-can config file. Options left out come from python-can's configuration (environment,
``can.rc``). The bus is opened by :func:`ingest.make_bus` (one-line :class:`ingest.BusError`
on failure).
"""

from __future__ import annotations

import argparse

import can
import can.cli

from ingest import make_bus

__all__ = ["add_bus_arguments", "bus_from_args", "bus_options"]

#: Namespace attributes the bus options may set (unset ones are absent or None).
_BUS_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "can_filters")

_GROUP_TITLE = "CAN bus (python-can; unset options come from can.rc/env)"


def add_bus_arguments(parser: argparse.ArgumentParser, *, python_can_group: bool = True) -> None:
    """The bus options plus ``--bus-context``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    python_can_group : bool
        True: python-can's :func:`can.cli.add_bus_arguments` (``-i`` checked against
        python-can's interface names at parse time, ``--timing``, ``--bus-kwargs``; ``validate``).
        False: the plain group of ``listen`` and ``play`` (any ``-i`` name; an unknown one is
        reported when the bus is opened, as their golden error messages pin).
    """
    if python_can_group:
        can.cli.add_bus_arguments(parser, group_title=_GROUP_TITLE)
        parser.add_argument("--bus-context", help="section of the python-can config file to use")
        return
    g = parser.add_argument_group(_GROUP_TITLE)
    g.add_argument("--interface", "-i", help="python-can interface, e.g. socketcan, virtual, pcan")
    g.add_argument("--channel", "-c", help="channel, e.g. can0, vcan0, PCAN_USBBUS1")
    g.add_argument("--bitrate", "-b", type=int, help="nominal bitrate in bit/s (as can.logger -b)")
    g.add_argument("--fd", action="store_true", default=None, help="open the bus in CAN FD mode")
    g.add_argument("--data-bitrate", type=int, help="CAN FD data-phase bitrate in bit/s")
    g.add_argument("--bus-context", help="section of the python-can config file to use")


def bus_options(args: argparse.Namespace) -> dict:
    """The :class:`can.Bus` keyword arguments the user gave (``--bus-kwargs`` merged in)."""
    out = {k: getattr(args, k) for k in _BUS_KEYS if getattr(args, k, None) is not None}
    out.update(getattr(args, "bus_kwargs", None) or {})
    return out


def bus_from_args(args: argparse.Namespace) -> can.BusABC:
    """Open the bus the options describe (:func:`ingest.make_bus`)."""
    return make_bus(config_context=getattr(args, "bus_context", None), **bus_options(args))
