"""Exceptions raised by :mod:`ingest`.

Every error in what :mod:`ingest` reads derives from :class:`IngestError`, so a caller can
catch one class. Each also derives from the closest built-in exception, so code written against the
built-ins keeps working (python-can does the same with ``CanError``)::

    Exception
     +-- IngestError
          +-- MappingError      (ValueError)  mapping file or DBC does not fit together
          +-- LogFormatError    (ValueError)  log file suffix has no registered reader
          +-- LogReadError      (OSError)     log file missing, unreadable or unparseable at once
          +-- BusError          (OSError)     a python-can bus could not be opened or read
          +-- AprilTagConfigError        (ValueError)  AprilTag config (TOML, dict or
               |                                       constructor) has a bad or missing value
               +-- AprilTagConfigTypeError (TypeError) … a value of the wrong type

Which class a problem raises (one rule for every ingest module): a problem in what ingest
*reads* — a mapping, a DBC, a log, a bus, an AprilTag config — raises an :class:`IngestError`
subclass. Where the matching built-in would be ``TypeError`` (a config value of the wrong
type: a string where a number goes, a list where a table goes) the subclass also derives from
``TypeError`` (:class:`AprilTagConfigTypeError`, as ``numpy.exceptions.AxisError`` is both a
``ValueError`` and an ``IndexError``), so ``except TypeError`` and ``except
AprilTagConfigError`` both still catch it. A bad *argument* of a function call (a programming
error such as ``timeout <= 0`` or an unknown ``choose=`` option) raises the plain built-in
``ValueError``/``TypeError``, as numpy and scipy do. Messages name the key and the value.
Not yet in the tree: the AprilTag frame readers (``ingest.apriltag.attitudes_from_images`` /
``_video``) raise ``FileNotFoundError`` for missing images or video and ``ValueError`` for an
unreadable image, video or times sidecar.

Corrupt *records* inside a readable log (a bad line, a truncated block) are not exceptions:
they are counted in the :class:`ingest.DecodeReport` with file and line/offset, and reading
continues where the format allows.
"""

from __future__ import annotations

__all__ = [
    "AprilTagConfigError",
    "AprilTagConfigTypeError",
    "BusError",
    "IngestError",
    "LogFormatError",
    "LogReadError",
    "MappingError",
]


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


class AprilTagConfigError(IngestError, ValueError):
    """An AprilTag configuration (``ingest.apriltag.AprilTagConfig``) is invalid.

    Raised while loading or validating the TOML file, its parsed dict, or the constructor's
    arrays; the message names the key (e.g. ``tags.placement[0].id``) and the offending value.
    """


class AprilTagConfigTypeError(AprilTagConfigError, TypeError):
    """An AprilTag configuration value has the wrong type (e.g. a string where a number goes)."""
