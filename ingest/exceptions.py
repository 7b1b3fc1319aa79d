"""Exceptions raised by :mod:`ingest`.

Every error that leaves :mod:`ingest` derives from :class:`IngestError`, so a caller can catch
one class. Each also derives from the closest built-in exception, so code written against the
built-ins keeps working (python-can does the same with ``CanError``)::

    Exception
     +-- IngestError
          +-- MappingError      (ValueError)  mapping file or DBC does not fit together
          +-- LogFormatError    (ValueError)  log file suffix has no registered reader
          +-- LogReadError      (OSError)     log file missing, unreadable or unparseable at once
          +-- BusError          (OSError)     a python-can bus could not be opened or read

Corrupt *records* inside a readable log (a bad line, a truncated block) are not exceptions:
they are counted in the :class:`ingest.DecodeReport` with file and line/offset, and reading
continues where the format allows.
"""

from __future__ import annotations

__all__ = ["BusError", "IngestError", "LogFormatError", "LogReadError", "MappingError"]


class IngestError(Exception):
    """Base class of every error raised by :mod:`ingest`."""


class MappingError(IngestError, ValueError):
    """A mapping file is malformed or does not match its DBC.

    The message names the file, the TOML table and key, and the offending value.
    """


class LogFormatError(IngestError, ValueError):
    """A log file's suffix has no registered reader (see ``ingest.LOG_READERS``)."""


class LogReadError(IngestError, OSError):
    """A log file is missing or cannot be read at all (not: a corrupt record inside it)."""


class BusError(IngestError, OSError):
    """A python-can bus could not be created or failed while receiving."""
