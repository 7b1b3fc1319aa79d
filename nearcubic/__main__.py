"""`nearcubic` command line: one module per subcommand under `nearcubic._cli`.

The parser, the one-line error reporting and :func:`main` live in the CLI package
(``nearcubic._cli``, the one home of argument parsing); this module is the entry point of
``python -m nearcubic`` and of the ``nearcubic`` script.
"""

from __future__ import annotations

import sys

from ._cli._main import build_parser, describe_error, main

__all__ = ["build_parser", "describe_error", "main"]

if __name__ == "__main__":
    sys.exit(main())
