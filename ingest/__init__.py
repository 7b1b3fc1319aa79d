"""The CAN codec both ways, logs and buses: bytes ↔ sample containers.

Main entry points:

* :func:`default_mapping`, :func:`load_mapping` — message set (DBC + TOML mapping);
  :func:`propose_mapping` — a mapping proposal for your own DBC (``nearcubic map``).
* :func:`read_log`, :func:`decode_log` — log files (:data:`LOG_READERS`, ``.gz`` too): fast
  compiled readers for the text formats with python-can's semantics, python-can's for BLF/MF4;
  :func:`read_log_table` gives every flag and the line accounting, :func:`log_format` the
  format of a path; :func:`write_log` writes frames in any format of :data:`LOG_WRITERS`
  (python-can's writers, atomically), each format's reader and writer in one :class:`LogFormat`.
* :func:`read_log_window` — the frames of one time window of a log (:class:`LogWindow`:
  seeks in candump logs, streams others; frames read outside the window are counted),
  :func:`log_time_range`, :func:`log_timestamps` — cheap time scans to plan windows.
* :class:`Decoder`, :func:`decode_frames` — vectorised decoding with a :class:`DecodeReport`.
* :func:`encode_orientations`, :func:`encode_vectors`, :func:`encode_rates`,
  :func:`encode_speed`, :func:`encode_signals` — the inverse: samples → frames of the same
  message set (counters, E2E CRC, the sensor frame of the mounting); :func:`merge_batches`
  interleaves the batches of several messages by time, as on one bus.
* :class:`BusReader`, :func:`make_bus` — live buses from typed parameters (the command
  line's bus options live in ``nearcubic``'s CLI);
  :func:`set_receive_buffer`, :func:`receive_drops` — kernel receive buffer and drop counter
  of socket-based buses; :class:`LoopbackBus` — a test/bench link between two processes
  over 127.0.0.1.
* :mod:`ingest.apriltag` — AprilTag camera poses from images and video (imports OpenCV, so it
  is a submodule you import explicitly: ``from ingest import apriltag``).

Public namespaces besides this one: :mod:`ingest.exceptions` (the exception tree, all
re-exported here), :mod:`ingest.schema` (the column schema of estimate and truth files),
:mod:`ingest.apriltag`, :mod:`ingest.data` (the shipped DBC and mapping files, package
data). Every other module is private (``_name.py``); what it offers is re-exported here.
"""

from __future__ import annotations

from pathlib import Path

from ._atomic import atomic_path, atomic_write
from ._bits import SignalLayout, extract_physical, extract_raw
from ._bus import (
    DEFAULT_RECEIVE_BUFFER,
    BusReader,
    make_bus,
    receive_drops,
    set_receive_buffer,
)
from ._crc import crc8, e2e_crc, e2e_crc_rows
from ._decode import AccelerationSamples, Decoder, DecodeResult, decode_frames
from ._encode import (
    encode_orientations,
    encode_rates,
    encode_signals,
    encode_speed,
    encode_vectors,
    merge_batches,
)
from ._frames import FrameBatch, ReadProblem
from ._log_window import (
    STREAM_STOP_SLACK,
    LogWindow,
    log_time_range,
    log_timestamps,
    read_log_window,
)
from ._logs import (
    LOG_COMPRESSIONS,
    LOG_READERS,
    LOG_WRITERS,
    MAX_TIMESTAMP_JUMP,
    TIMESTAMP_WINDOW,
    LogFormat,
    LogTable,
    iter_log,
    log_format,
    read_log,
    read_log_table,
    register_log_format,
    write_log,
)
from ._loopback import LOOPBACK_HOST, LoopbackBus, LoopbackListener
from ._mapping import (
    DEFAULT_JOIN_MAX_AGE,
    DEFAULT_MAX_SKEW,
    DEFAULT_NORM_TOLERANCE,
    KINDS,
    SOURCE_KEYS,
    SOURCE_KINDS,
    UNIT_SPELLINGS,
    Mapping,
    MessageMapping,
    SourceSettings,
    default_mapping,
    load_dbc,
    load_mapping,
    parse_source_settings,
    unit_scale,
)
from ._propose import SIGNAL_PATTERNS, Proposal, SignalPattern, propose_mapping
from ._report import DecodeReport, Reason, RejectExample
from .exceptions import (
    AprilTagConfigError,
    AprilTagConfigTypeError,
    AprilTagFileNotFoundError,
    AprilTagReadError,
    BusError,
    IngestError,
    LogFormatError,
    LogReadError,
    MappingError,
)


def decode_log(path: str | Path, mapping: Mapping | None = None) -> DecodeResult:
    """Read and decode a log file (default: the shipped classic-CAN message set)."""
    return decode_frames(read_log(path), mapping if mapping is not None else default_mapping())


__all__ = [
    "DEFAULT_JOIN_MAX_AGE",
    "DEFAULT_MAX_SKEW",
    "DEFAULT_NORM_TOLERANCE",
    "DEFAULT_RECEIVE_BUFFER",
    "KINDS",
    "LOG_COMPRESSIONS",
    "LOG_READERS",
    "LOG_WRITERS",
    "LOOPBACK_HOST",
    "SIGNAL_PATTERNS",
    "SOURCE_KEYS",
    "SOURCE_KINDS",
    "STREAM_STOP_SLACK",
    "UNIT_SPELLINGS",
    "MAX_TIMESTAMP_JUMP",
    "TIMESTAMP_WINDOW",
    "AccelerationSamples",
    "AprilTagConfigError",
    "AprilTagConfigTypeError",
    "AprilTagFileNotFoundError",
    "AprilTagReadError",
    "BusError",
    "BusReader",
    "DecodeReport",
    "SourceSettings",
    "DecodeResult",
    "Decoder",
    "FrameBatch",
    "IngestError",
    "LogFormat",
    "LogFormatError",
    "LogReadError",
    "LogTable",
    "LogWindow",
    "LoopbackBus",
    "LoopbackListener",
    "Mapping",
    "MappingError",
    "MessageMapping",
    "Proposal",
    "ReadProblem",
    "Reason",
    "RejectExample",
    "SignalLayout",
    "SignalPattern",
    "atomic_path",
    "atomic_write",
    "crc8",
    "decode_frames",
    "decode_log",
    "default_mapping",
    "encode_orientations",
    "encode_rates",
    "encode_signals",
    "encode_speed",
    "encode_vectors",
    "e2e_crc",
    "e2e_crc_rows",
    "extract_physical",
    "extract_raw",
    "iter_log",
    "load_dbc",
    "load_mapping",
    "parse_source_settings",
    "merge_batches",
    "make_bus",
    "propose_mapping",
    "log_format",
    "log_time_range",
    "log_timestamps",
    "read_log",
    "read_log_window",
    "read_log_table",
    "receive_drops",
    "register_log_format",
    "set_receive_buffer",
    "unit_scale",
    "write_log",
]
