"""Exceptions raised by :mod:`ingest`.

Every error in what :mod:`ingest` reads derives from :class:`IngestError`, so a caller can
catch one class. Each also derives from the closest built-in exception, so code written
against the built-ins keeps working (python-can does the same with ``CanError``)::

    Exception
     +-- IngestError
          +-- MappingError      (ValueError)  mapping file or DBC does not fit together
          +-- LogFormatError    (ValueError)  log file suffix has no registered reader
          +-- LogReadError      (OSError)     log file missing, unreadable or unparseable at once
          +-- BusError          (OSError)     a python-can bus could not be opened or read
          +-- AprilTagConfigError (ValueError)  AprilTag config (TOML, dict or constructor)
          |    |                                has a bad or missing value
          |    +-- AprilTagConfigTypeError (TypeError)  … a value of the wrong type
          +-- AprilTagReadError (ValueError)    an image, video or times sidecar cannot be
               |                                decoded
               +-- AprilTagFileNotFoundError (FileNotFoundError)  … or does not exist

Which class a problem raises (one rule for every ingest module):

* A problem in what ingest *reads* — a mapping, a DBC, a log, a bus, an AprilTag config,
  camera images, video or their times — raises an :class:`IngestError` subclass, named after
  what was read, that derives from the built-in a caller would otherwise catch.
* Where that built-in is not ``ValueError`` for every case of the source — ``TypeError`` for
  a config value of the wrong type (a string where a number goes), ``FileNotFoundError`` for
  a missing image or video — a subclass adds it as a second base
  (:class:`AprilTagConfigTypeError`, :class:`AprilTagFileNotFoundError`), as
  ``numpy.exceptions.AxisError`` is both a ``ValueError`` and an ``IndexError``. So
  ``except TypeError``, ``except FileNotFoundError`` and ``except AprilTagConfigError`` all
  keep working.
* A bad *argument* of a function call (a programming error: ``timeout <= 0``, an unknown
  ``choose=`` option, frames that are not uint8 images) raises the plain built-in
  ``ValueError``/``TypeError``, as numpy and scipy do.

Messages name the key or file and the offending value.

Corrupt *records* inside a readable log (a bad line, a truncated block) are not exceptions:
they are counted in the :class:`ingest.DecodeReport` with file and line/offset, and reading
continues where the format allows.
"""

from __future__ import annotations

__all__ = [
    "AprilTagConfigError",
    "AprilTagConfigTypeError",
    "AprilTagFileNotFoundError",
    "AprilTagReadError",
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


class AprilTagReadError(IngestError, ValueError):
    """Camera frames or their times cannot be read (``ingest.apriltag`` readers).

    An image or video OpenCV cannot decode, a video without frames or frame rate, a times
    sidecar without a ``time`` column or with a non-number; the message names the file.
    """


class AprilTagFileNotFoundError(AprilTagReadError, FileNotFoundError):
    """An image folder or glob matches no image, or a video or times sidecar does not exist."""
