"""Subcommand modules; each defines ``add_subparser(subparsers)`` setting ``func``."""

from . import demo

SUBCOMMANDS = [demo]
