"""The CAN codec both ways, logs and buses: bytes ↔ sample containers.

Main entry points:

* :func:`default_mapping`, :func:`load_mapping` — message set (DBC + TOML mapping);
  :func:`propose_mapping` — a mapping proposal for your own DBC (``nearcubic map``).
* :func:`read_log`, :func:`decode_log` — log files (:data:`LOG_READERS`, ``.gz`` too): fast
  compiled readers for the text formats with python-can's semantics, python-can's for BLF/MF4;
  :func:`read_log_table` gives every flag and the line accounting, :func:`log_format` the
  format of a path; :func:`write_log` writes frames in any format of :data:`LOG_WRITERS`
  (python-can's writers, atomically), each format's reader and writer in one :class:`LogFormat`.
* :class:`Decoder`, :func:`decode_frames` — vectorised decoding with a :class:`DecodeReport`.
* :func:`encode_orientations`, :func:`encode_vectors`, :func:`encode_rates`,
  :func:`encode_signals` — the inverse: samples → frames of the same message set (counters,
  E2E CRC, the sensor frame of the mounting); :func:`merge_batches` interleaves the batches of
  several messages by time, as on one bus.
* :class:`BusReader`, :func:`add_bus_arguments`, :func:`bus_from_args` — live buses;
  :func:`set_receive_buffer`, :func:`receive_drops` — kernel receive buffer and drop counter
  of socket-based buses; :class:`LoopbackBus` — a test/bench link between two processes
  over 127.0.0.1.
* :mod:`ingest.apriltag` — AprilTag camera poses from images and video (imports OpenCV, so it
  is a submodule you import explicitly: ``from ingest import apriltag``).
"""

from __future__ import annotations

from pathlib import Path

from ._atomic import atomic_path, atomic_write
from ._bits import SignalLayout, extract_physical, extract_raw
from ._bus import (
    DEFAULT_RECEIVE_BUFFER,
    BusReader,
    add_bus_arguments,
    bus_from_args,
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
    encode_vectors,
    merge_batches,
)
from ._frames import FrameBatch, ReadProblem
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
    "add_bus_arguments",
    "atomic_path",
    "atomic_write",
    "bus_from_args",
    "crc8",
    "decode_frames",
    "decode_log",
    "default_mapping",
    "encode_orientations",
    "encode_rates",
    "encode_signals",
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
    "read_log",
    "read_log_table",
    "receive_drops",
    "register_log_format",
    "set_receive_buffer",
    "unit_scale",
    "write_log",
]
