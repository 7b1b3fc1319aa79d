"""The output schema: see :mod:`ingest.schema` (one source for every package)."""

from ingest.schema import *  # noqa: F403
from ingest.schema import __all__  # noqa: F401
