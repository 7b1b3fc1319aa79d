"""Mapping files: which DBC message and signals carry which quantity.

A mapping is a TOML file (read with :mod:`tomllib`) next to a DBC::

    format = "nearcubic-mapping"
    version = 1
    dbc = "my_car.dbc"                  # path relative to the mapping file (or absolute)

    [messages.IMU_QUAT]                 # DBC message name
    kind = "attitude"                   # see KINDS below
    source = "imu"                      # name of the sample source (default per kind)
    signals = ["QX", "QY", "QZ"]        # quantity signals, in the order given below
    quaternion_order = "xyz"            # "wxyz", "xyzw", or "xyz" (vector part, w = +√(1-|v|²))
    # euler_convention = "ZYX"          # instead of quaternion_order: scipy sequence; the
    #                                   # signals are the angles in that sequence's order
    units = "rad"                       # attitude: rad|deg; rates: rad/s|deg/s;
    #                                   # accelerations: rad/s^2|deg/s^2 (quaternions: none);
    #                                   # speed: m/s|km/h|mph
    mounting = { quaternion = [1, 0, 0, 0], order = "wxyz" }   # sensor → vehicle rotation M
    # mounting = { euler = [0, 0, 90], convention = "xyz", units = "deg" }
    noise_sigma = 0.002                 # 1σ noise in `units` (rad for quaternions)
    counter = "CNT"                     # rolling counter signal (optional)
    max_counter_delta = 1               # counter steps accepted; larger jumps are rejected
    checksum = "CRC"                    # E2E CRC-8 signal (optional; needs crc_data_id)
    crc_data_id = 0x100                 # 16-bit data ID folded into the CRC (see ingest._crc)
    sensor_time = { signal = "T", units = "s" }   # optional: s|ms|us; else bus timestamps
    extra_signals = ["TagId"]           # decoded and returned as arrays, not converted
    norm_tolerance = 1e-3               # quaternion norm tolerance (default below)

Additions (version 1, all optional; older files mean what they meant before)::

    timestamps = "sensor"               # top level: "sensor" (default) stamps samples with their
    #                                   # `sensor_time` where one is mapped; "receive" ignores
    #                                   # every `sensor_time` and uses bus timestamps

    [messages.INS_RATES]                # table name = entry name (report, sources)
    message = "RT_SB_INS_MUX"           # DBC message, when the table name is not one: several
    #                                   # entries may read one message (several quantities, or
    #                                   # one entry per multiplexer value)
    multiplexer = 1                     # multiplexed messages: the multiplexer value(s) this
    #                                   # entry reads (an int or a list; default: the values
    #                                   # its signals are defined for, from the DBC)
    signals = ["Gyro_Rate_Roll", "Gyro_Rate_Pitch", "Gyro_Rate_Yaw"]
    units = "degrees/s"                 # any spelling in UNIT_SPELLINGS; omitted: the DBC's
    #                                   # unit (an unknown or missing one is an error)
    valid = ["Validity_Gyro_Rate_Roll", { signal = "INS_Status", values = [2, 3] }]
    #                                   # a sample is used only when every listed signal is
    #                                   # non-zero (string) or one of `values` (table)
    sensor_time = { signal = "SBG_ECAN_MSG_EKF_INFO.SBG_EFK_TIME_STAMP", units = "us",
                    wrap = true, max_skew = 10.0 }
    join_max_age = 0.01                 # seconds, for "MESSAGE.SIGNAL" companion signals
    join_counter = true                 # companions must carry this entry's counter value

Error models of the orientation sources for the smoother (optional; `SOURCE_KINDS`,
`SOURCE_KEYS`; physical units, defaults from ``fusion.smoother.DEFAULT_SOURCE_MODELS``)::

    [sources.imu]                       # the samples' `source` name
    kind = "drifting"                   # "drifting" (AHRS/INS output) or "absolute" (tags)
    sigma_deg = 0.1                     # white σ per axis (default: the message's noise_sigma)
    heading_random_walk_deg_per_sqrt_min = 0.5   # drifting only, each optional
    heading_initial_deg = 10.0
    tilt_sigma_deg = 2.0
    tilt_time_constant_s = 3.0

Any signal name (in `signals`, `valid`, `sensor_time`) may be ``"MESSAGE.SIGNAL"``: a signal
of another DBC message (a *companion*), e.g. heading in one message and pitch/roll in another,
or a timestamp message. Join rule: a frame of the entry's message takes the values of the
latest accepted companion frame received before it (stream order) and after the previous
frame of the entry's message (its own cycle), no older than `join_max_age` seconds, not used
by an earlier frame of the entry (each companion frame serves one), and with `join_counter`
carrying the same counter value; a frame without such a companion frame is rejected as
"no companion frame". Companion
frames are checked as the entry mapping that message declares (if any; it must list the
joined signals), else for length, finiteness and DBC range, and counted as decoded under
their message name. Companion signals must not be multiplexed; joins do not chain.

Sensor time wrap-around (`wrap = true`, unsigned integer signals with offset 0): the clock
counts modulo ``M = 2**length × scale`` seconds; a step back by more than ``M/2`` is a wrap
(+M), a step forward by more than ``M/2`` an unwrap of a late frame (-M). A sensor time whose
offset from the bus timestamp differs from the reference offset by more than `max_skew`
seconds (default :data:`DEFAULT_MAX_SKEW`) is rejected as "implausible sensor time"; the
reference is the median offset over the batch's frames and the 15 frames before them.

Kinds: ``attitude``, ``camera_pose``, ``smoother_attitude`` (→ OrientationSamples),
``angular_rate``, ``smoother_rate`` (→ RateSamples), ``smoother_acceleration``
(→ AccelerationSamples), ``speed`` (one signal: the signed forward speed, e.g. a wheel or
vehicle speed → SpeedSamples, m/s; no `mounting`), ``auxiliary`` (only `signals` as extra
arrays).

Frames: the mounting ``M`` maps sensor-frame vectors to vehicle-frame vectors. A sensor's
attitude ``R_ws`` (sensor → world) becomes the vehicle attitude ``R_wv = R_ws M⁻¹``; a
sensor-frame rate ``ω_s`` becomes ``ω_v = M ω_s``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import cantools
import numpy as np
from scipy.spatial.transform import Rotation

from fusion.smoother import DriftModel

from ._bits import SignalLayout
from .exceptions import MappingError

__all__ = [
    "DEFAULT_JOIN_MAX_AGE",
    "DEFAULT_MAX_SKEW",
    "DEFAULT_NORM_TOLERANCE",
    "KINDS",
    "UNIT_SPELLINGS",
    "Mapping",
    "MessageMapping",
    "SOURCE_KEYS",
    "SOURCE_KINDS",
    "SourceSettings",
    "default_mapping",
    "load_dbc",
    "load_mapping",
    "unit_scale",
]

log = logging.getLogger(__name__)

#: Largest accepted deviation of a decoded quaternion's norm from 1 (or, for vector-part-only
#: quaternions, of |v|² above 1). A correctly encoded unit quaternion, quantised to 16 bits
#: (resolution 3.05e-5), has a norm error below 4 × 1.53e-5 ≈ 6e-5; a corrupted or mis-mapped
#: frame is off by far more. 1e-3 (≈ 0.06° of attitude ambiguity) separates the two with a
#: factor ~16 margin on either side and also passes senders that normalise in float32.
DEFAULT_NORM_TOLERANCE = 1e-3

#: Oldest companion frame (seconds before the entry's frame) a join accepts. Vendors send a
#: cycle's messages back to back (microseconds apart on a logger's clock); 20 ms also covers
#: a loaded host's receive jitter. Frames of an earlier cycle are excluded by the cycle rule
#: (a companion must follow the previous frame of the entry's message) and by use (each serves
#: one frame); the age limit only matters when that previous frame was lost as well.
DEFAULT_JOIN_MAX_AGE = 0.02

#: Largest accepted change (seconds) of the offset sensor time − bus time against the
#: reference offset. Bus latency stays in milliseconds and even an overloaded player's
#: lateness in seconds, while a corrupted or garbage timestamp is off by far more; a 100 ppm
#: clock drifts 10 s only after 28 h (and the reference follows it from batch to batch).
DEFAULT_MAX_SKEW = 10.0

#: kind → (output family, default source)
KINDS: dict[str, tuple[str, str]] = {
    "attitude": ("orientation", "imu"),
    "camera_pose": ("orientation", "camera"),
    "smoother_attitude": ("orientation", "smoother"),
    "angular_rate": ("rate", "gyro"),
    "smoother_rate": ("rate", "smoother"),
    "smoother_acceleration": ("acceleration", "smoother"),
    "speed": ("speed", "speed"),
    "auxiliary": ("auxiliary", ""),
}

_DEG = math.pi / 180
#: Unit spellings (compared case-insensitively, spaces removed) → (dimension, factor to SI).
#: Dimensions: angle (rad), angular_rate (rad/s), angular_acceleration (rad/s²), time (s),
#: speed (m/s).
#: DBCs spell units many ways ("degrees/s" Race Technology, "rad.s-1" SBG, "°/s", "dps").
UNIT_SPELLINGS: dict[str, tuple[str, float]] = {
    **dict.fromkeys(("rad", "radian", "radians"), ("angle", 1.0)),
    **dict.fromkeys(("mrad", "milliradian", "milliradians"), ("angle", 1e-3)),
    **dict.fromkeys(("deg", "degree", "degrees", "°", "º"), ("angle", _DEG)),
    **dict.fromkeys(
        (
            "rad/s",
            "rad.s-1",
            "rads-1",
            "rad/sec",
            "rads/s",
            "radian/s",
            "radians/s",
            "radians/second",
            "radian/second",
            "r/s",
        ),
        ("angular_rate", 1.0),
    ),
    **dict.fromkeys(("mrad/s", "mrad.s-1"), ("angular_rate", 1e-3)),
    **dict.fromkeys(
        (
            "deg/s",
            "deg.s-1",
            "degs-1",
            "deg/sec",
            "degree/s",
            "degrees/s",
            "degrees/sec",
            "degree/second",
            "degrees/second",
            "°/s",
            "°/sec",
            "º/s",
            "dps",
            "deg/s.",
        ),
        ("angular_rate", _DEG),
    ),
    **dict.fromkeys(("mdps", "mdeg/s"), ("angular_rate", 1e-3 * _DEG)),
    **dict.fromkeys(
        ("rad/s^2", "rad/s2", "rad/s²", "rad.s-2", "rads-2", "rad/sec^2", "radians/s^2"),
        ("angular_acceleration", 1.0),
    ),
    **dict.fromkeys(
        (
            "deg/s^2",
            "deg/s2",
            "deg/s²",
            "deg.s-2",
            "degs-2",
            "degrees/s^2",
            "degrees/s2",
            "degrees/s²",
            "°/s^2",
            "°/s2",
            "°/s²",
            "dps/s",
            "deg/sec^2",
        ),
        ("angular_acceleration", _DEG),
    ),
    **dict.fromkeys(
        ("m/s", "m.s-1", "mps", "m/sec", "meter/s", "metres/s", "meters/s"), ("speed", 1.0)
    ),
    **dict.fromkeys(("km/h", "kph", "kmh", "km/hr", "kmph", "km.h-1"), ("speed", 1.0 / 3.6)),
    # international mile (1609.344 m) per hour
    **dict.fromkeys(("mph", "mi/h", "mile/h", "miles/h"), ("speed", 1609.344 / 3600.0)),
    **dict.fromkeys(("s", "sec", "second", "seconds"), ("time", 1.0)),
    **dict.fromkeys(("ms", "msec", "millisecond", "milliseconds"), ("time", 1e-3)),
    **dict.fromkeys(("us", "µs", "μs", "usec", "microsecond", "microseconds"), ("time", 1e-6)),
    **dict.fromkeys(("ns", "nsec", "nanosecond", "nanoseconds"), ("time", 1e-9)),
}
_FAMILY_DIMENSION = {
    "orientation": "angle",
    "rate": "angular_rate",
    "acceleration": "angular_acceleration",
    "speed": "speed",
}
#: Signals a vector or scalar family takes, and what they are (the message of a wrong count).
_FAMILY_SIGNALS = {
    "rate": (3, "x, y, z"),
    "acceleration": (3, "x, y, z"),
    "speed": (1, "the forward speed"),
}
#: Families of scalar quantities: a sensor-to-vehicle rotation does not apply to them.
_NO_MOUNTING = ("auxiliary", "speed")
_CANONICAL_UNITS = {
    "angle": ("rad", "deg"),
    "angular_rate": ("rad/s", "deg/s"),
    "angular_acceleration": ("rad/s^2", "deg/s^2"),
    "time": ("s", "ms", "us", "ns"),
    "speed": ("m/s", "km/h", "mph"),
}
_QUAT_ORDERS = ("wxyz", "xyzw", "xyz")
_TOP_KEYS = {"format", "version", "dbc", "messages", "timestamps", "sources"}

#: Kinds of orientation-source error model (`SourceSettings.kind`).
SOURCE_KINDS = ("drifting", "absolute")
#: Drift parameters of a drifting source: the `fusion.smoother.DriftModel` fields (physical
#: units in their names).
DRIFT_KEYS = tuple(f.name for f in dataclasses.fields(DriftModel))
#: Keys of a ``[sources.NAME]`` table (and of the CLI's ``--source``), besides ``kind``.
SOURCE_KEYS = ("sigma_deg", *DRIFT_KEYS)
_TIMESTAMPS = ("sensor", "receive")
_MSG_KEYS = {
    "kind",
    "message",
    "multiplexer",
    "source",
    "signals",
    "quaternion_order",
    "euler_convention",
    "units",
    "mounting",
    "noise_sigma",
    "counter",
    "max_counter_delta",
    "checksum",
    "crc_data_id",
    "sensor_time",
    "extra_signals",
    "norm_tolerance",
    "valid",
    "join_max_age",
    "join_counter",
}
_SENSOR_TIME_KEYS = {"signal", "units", "wrap", "max_skew"}


def unit_scale(unit: str | None, dimension: str) -> float | None:
    """Factor from `unit` to SI for `dimension`, or None when `unit` is not a known spelling.

    Parameters
    ----------
    unit : str or None
        A unit as written in a DBC or mapping (``"degrees/s"``, ``"°"``, ``"rad.s-1"``...).
    dimension : str
        ``"angle"``, ``"angular_rate"``, ``"angular_acceleration"``, ``"time"`` or ``"speed"``.
    """
    if not unit:
        return None
    hit = UNIT_SPELLINGS.get(unit.strip().replace(" ", "").lower())
    if hit is None or hit[0] != dimension:
        return None
    return hit[1]


def load_dbc(path: str | Path) -> Any:
    """Load a DBC with cantools (strict), as UTF-8 or, failing that, as cp1252.

    Vendors ship both encodings (SBG's "µs" is UTF-8, Race Technology's file cp1252);
    cantools' default cp1252 would turn UTF-8 "µs" into "Âµs".
    """
    try:
        return cantools.database.load_file(str(path), encoding="utf-8", strict=True)
    except UnicodeDecodeError:
        return cantools.database.load_file(str(path), encoding="cp1252", strict=True)


@dataclass(frozen=True, eq=False)
class MessageMapping:
    """One mapped DBC message, validated against the DBC.

    Attributes
    ----------
    name : str
        DBC message name.
    frame_id : int
    is_extended : bool
    length : int
        Payload length in bytes the DBC declares; frames of another length are rejected.
    kind, family, source : str
        Mapping kind, its output family (orientation, rate, acceleration, speed, auxiliary),
        source.
    signals : tuple of str
        Quantity signals in mapping order.
    quaternion_order : str or None
        ``"wxyz"``, ``"xyzw"``, ``"xyz"`` for quaternion attitude, else None.
    euler_convention : str or None
    unit_scale : float
        Factor from signal units to SI (rad, rad/s, rad/s², m/s); 1 for quaternions.
    mounting : Rotation
        Sensor → vehicle rotation.
    noise_sigma : float or None
        1σ noise in SI units.
    counter, checksum, sensor_time : str or None
    crc_data_id : int or None
    counter_modulus : int
        2**(counter length).
    max_counter_delta : int
    sensor_time_scale : float
        Seconds per unit of the sensor time signal.
    extra_signals : tuple of str
    norm_tolerance : float
    layouts : dict of str to SignalLayout
        Layout of every signal of this message used (quantities, counter, checksum, time,
        extras, validity, multiplexer); companion signals are not here.
    message : cantools Message
    message_name : str
        DBC message name (the table name unless the table gives `message`).
    multiplexer : str or None
        Multiplexer signal name when the entry reads only some multiplexer values.
    mux_values : frozenset of int or None
        Multiplexer values the entry reads (None: every frame).
    companions : dict of str to (str, str)
        ``"MESSAGE.SIGNAL"`` → (message name, signal name) for signals of other messages.
    valid : tuple of (str, frozenset or None)
        Validity gates: signal (or ``"MESSAGE.SIGNAL"``) and accepted values (None: non-zero).
    sensor_time_wrap : float or None
        Wrap period of the sensor time in seconds (None: no wrap-around).
    sensor_time_max_skew : float
    join_max_age : float
    join_counter : bool
        Companion frames must carry this entry's counter value (in their reader's counter).
    implicit : bool
        True for an entry made only to read companion frames (no samples of its own).
    dormant_companions : dict of str to (str, str)
        Companion signals declared but unused (a `sensor_time` under ``timestamps =
        "receive"``): their messages are still read and counted.
    """

    name: str
    frame_id: int
    is_extended: bool
    length: int
    kind: str
    family: str
    source: str
    signals: tuple[str, ...]
    quaternion_order: str | None
    euler_convention: str | None
    unit_scale: float
    mounting: Rotation
    noise_sigma: float | None
    counter: str | None
    checksum: str | None
    crc_data_id: int | None
    counter_modulus: int
    max_counter_delta: int
    sensor_time: str | None
    sensor_time_scale: float
    extra_signals: tuple[str, ...]
    norm_tolerance: float
    layouts: dict[str, SignalLayout] = field(repr=False)
    message: Any = field(repr=False)
    message_name: str = ""
    multiplexer: str | None = None
    mux_values: frozenset[int] | None = None
    companions: dict[str, tuple[str, str]] = field(default_factory=dict, repr=False)
    valid: tuple[tuple[str, frozenset[float] | None], ...] = ()
    sensor_time_wrap: float | None = None
    sensor_time_max_skew: float = DEFAULT_MAX_SKEW
    join_max_age: float = DEFAULT_JOIN_MAX_AGE
    join_counter: bool = False
    implicit: bool = False
    dormant_companions: dict[str, tuple[str, str]] = field(default_factory=dict, repr=False)

    @property
    def key(self) -> int:
        """Frame key: arbitration id, with bit 31 set for extended ids."""
        return frame_key(self.frame_id, self.is_extended)

    @property
    def checked_signals(self) -> tuple[str, ...]:
        """Signals of this message whose values are range- and finiteness-checked."""
        t = (self.sensor_time,) if self.sensor_time else ()
        return tuple(s for s in self.signals + t + self.extra_signals if s not in self.companions)

    @property
    def companion_messages(self) -> tuple[str, ...]:
        """DBC names of the other messages this entry joins, in first-use order."""
        return tuple(dict.fromkeys(m for m, _ in self.companions.values()))


def frame_key(frame_id: int | np.ndarray, is_extended: bool | np.ndarray) -> int | np.ndarray:
    """Key that tells an 11-bit id from the same 29-bit id: ``id | is_extended << 31``."""
    if isinstance(frame_id, np.ndarray):
        return frame_id.astype(np.int64) | (np.asarray(is_extended, dtype=np.int64) << 31)
    return int(frame_id) | (int(bool(is_extended)) << 31)


@dataclass(frozen=True)
class SourceSettings:
    """Error-model settings of one orientation source, as written (``[sources.NAME]``).

    Attributes
    ----------
    kind : str or None
        ``"drifting"``, ``"absolute"`` or None (not given: the smoother's default for the name).
    values : dict of str to float
        Given `SOURCE_KEYS` entries, in their physical units (deg, deg/√min, s).
    """

    kind: str | None = None
    values: dict[str, float] = field(default_factory=dict)


def parse_source_settings(tbl: Any, where: str) -> SourceSettings:
    """Validate one source's settings (a ``[sources.NAME]`` table or a CLI ``--source``).

    Raises `MappingError` naming `where`, the key and the value: unknown keys, a kind not in
    `SOURCE_KINDS`, values that are not positive finite numbers, drift keys on an absolute
    source.
    """
    if not isinstance(tbl, dict):
        raise _fail(where, f"must be a table of settings, got {tbl!r}")
    allowed = ("kind", *SOURCE_KEYS)
    unknown = [k for k in tbl if k not in allowed]
    if unknown:
        raise _fail(where, f"unknown key {unknown[0]!r} (allowed: {', '.join(allowed)})")
    kind = tbl.get("kind")
    if kind is not None and kind not in SOURCE_KINDS:
        raise _fail(where, f"`kind` must be one of {', '.join(SOURCE_KINDS)}, got {kind!r}")
    values = {}
    for key in SOURCE_KEYS:
        if key not in tbl:
            continue
        v = tbl[key]
        if not (_is_num(v) and math.isfinite(v) and v > 0):
            raise _fail(where, f"`{key}` must be a positive finite number, got {v!r}")
        values[key] = float(v)
    if kind == "absolute":
        drift = [k for k in DRIFT_KEYS if k in values]
        if drift:
            raise _fail(where, f"`{drift[0]}` is a drift parameter: not allowed with kind = "
                        '"absolute"')  # fmt: skip
    return SourceSettings(kind, values)


def _parse_sources(doc: Any, where: str) -> dict[str, SourceSettings]:
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise _fail(where, f"`sources` must be a table of [sources.NAME] tables, got {doc!r}")
    return {
        str(name): parse_source_settings(tbl, f"{where} [sources.{name}]")
        for name, tbl in doc.items()
    }


@dataclass(frozen=True, eq=False)
class Mapping:
    """A validated mapping: DBC database plus mapped messages.

    Attributes
    ----------
    path : Path or None
        The mapping file.
    dbc_path : Path
    database : cantools Database
    messages : dict of str to MessageMapping
        By DBC message name, in file order.
    by_key : dict of int to MessageMapping
        By :func:`frame_key`: the first entry reading that frame id.
    entries_by_key : dict of int to tuple of MessageMapping
        By :func:`frame_key`: every entry reading that frame id (several quantities of one
        message, one entry per multiplexer value, implicit companion readers), file order.
    companion_readers : dict of str to MessageMapping
        By DBC message name: the entry whose accepted frames feed joins of that message.
    timestamps : str
        ``"sensor"`` or ``"receive"`` (see the module docstring).
    sources : dict of str to SourceSettings
        The ``[sources.NAME]`` tables, by source name, in file order.
    """

    path: Path | None
    dbc_path: Path
    database: Any = field(repr=False)
    messages: dict[str, MessageMapping] = field(repr=False)
    by_key: dict[int, MessageMapping] = field(repr=False)
    entries_by_key: dict[int, tuple[MessageMapping, ...]] = field(default_factory=dict, repr=False)
    companion_readers: dict[str, MessageMapping] = field(default_factory=dict, repr=False)
    timestamps: str = "sensor"
    sources: dict[str, SourceSettings] = field(default_factory=dict, repr=False)

    def noise(self) -> dict[str, float]:
        """1σ noise by source, SI units, for messages that state one."""
        return {m.source: m.noise_sigma for m in self.messages.values() if m.noise_sigma}


def _fail(where: str, what: str) -> MappingError:
    return MappingError(f"{where}: {what}")


def _get_str(tbl: dict, key: str, where: str, default: str | None = None) -> str | None:
    v = tbl.get(key, default)
    if v is not None and not isinstance(v, str):
        return _raise(_fail(where, f"`{key}` must be a string, got {v!r}"))
    return v


def _raise(exc: Exception):
    raise exc


def _rotation_from(spec: Any, where: str) -> Rotation:
    where = f"{where} `mounting`"
    if not isinstance(spec, dict):
        raise _fail(where, f"must be a table, got {spec!r}")
    if "quaternion" in spec:
        extra = set(spec) - {"quaternion", "order"}
        if extra:
            raise _fail(where, f"unknown keys {sorted(extra)} (allowed: quaternion, order)")
        q = spec["quaternion"]
        order = spec.get("order", "wxyz")
        if order not in ("wxyz", "xyzw"):
            raise _fail(where, f"`order` must be 'wxyz' or 'xyzw', got {order!r}")
        if not (isinstance(q, list) and len(q) == 4 and all(_is_num(x) for x in q)):
            raise _fail(where, f"`quaternion` must be 4 numbers, got {q!r}")
        q = np.asarray(q, dtype=float)
        if abs(np.linalg.norm(q) - 1) > DEFAULT_NORM_TOLERANCE:
            raise _fail(where, f"`quaternion` must have unit norm, got norm {np.linalg.norm(q)}")
        return Rotation.from_quat(q[[1, 2, 3, 0]] if order == "wxyz" else q)
    if "euler" in spec:
        extra = set(spec) - {"euler", "convention", "units"}
        if extra:
            raise _fail(where, f"unknown keys {sorted(extra)} (allowed: euler, convention, units)")
        e = spec["euler"]
        if not (isinstance(e, list) and len(e) == 3 and all(_is_num(x) for x in e)):
            raise _fail(where, f"`euler` must be 3 numbers, got {e!r}")
        units = spec.get("units", "rad")
        scale = unit_scale(units, "angle") if isinstance(units, str) else None
        if scale is None:
            raise _fail(where, f"`units` must be 'rad' or 'deg' (or a spelling), got {units!r}")
        conv = spec.get("convention", "xyz")
        _check_convention(conv, where)
        return Rotation.from_euler(conv, np.asarray(e, dtype=float) * scale)
    raise _fail(where, f"needs `quaternion` or `euler`, got keys {sorted(spec)}")


def _is_num(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _check_convention(conv: Any, where: str) -> None:
    ok = (
        isinstance(conv, str)
        and len(conv) == 3
        and (set(conv) <= set("xyz") or set(conv) <= set("XYZ"))
        and conv[0] != conv[1]
        and conv[1] != conv[2]
    )
    if not ok:
        raise _fail(
            where,
            f"Euler convention must be 3 axes, all lower case (extrinsic) or all upper case "
            f"(intrinsic), no axis twice in a row, e.g. 'ZYX'; got {conv!r}",
        )


def _signal_layout(message: Any, name: Any, where: str, key: str) -> SignalLayout:
    if not isinstance(name, str):
        raise _fail(where, f"`{key}` must name a signal (string), got {name!r}")
    try:
        sig = message.get_signal_by_name(name)
    except KeyError:
        names = ", ".join(s.name for s in message.signals)
        raise _fail(
            where, f"`{key}` signal {name!r} is not in DBC message {message.name} ({names})"
        ) from None
    return SignalLayout.from_cantools(sig)


#: Roles a signal can hold only once per entry: a signal that is both a quaternion component
#: and the checksum (say) cannot be decoded as both, and failed deep in the decoder with a bare
#: ``KeyError: 'CRC'`` (issue 10). `valid` and `extra_signals` may name any signal.
EXCLUSIVE_ROLES = frozenset({"signals", "counter", "checksum", "sensor_time"})


class _Signals:
    """Resolves the signal names of one entry: local ones, and ``MESSAGE.SIGNAL`` companions."""

    def __init__(self, message: Any, db: Any, where: str) -> None:
        self.message, self.db, self.where = message, db, where
        self.roles: dict[str, str] = {}  # signal → its exclusive role
        self.layouts: dict[str, SignalLayout] = {}
        self.companions: dict[str, tuple[str, str]] = {}
        self.dbc_signals: dict[str, Any] = {}  # name → cantools Signal (local and companion)

    def add(self, name: Any, key: str, companion_ok: bool = True) -> str:
        if not isinstance(name, str):
            raise _fail(self.where, f"`{key}` must name a signal (string), got {name!r}")
        if key in EXCLUSIVE_ROLES:
            previous = self.roles.setdefault(name, key)
            if previous != key:
                raise _fail(
                    self.where,
                    f"`{key}` names {name!r}, which is also `{previous}`: a signal has one role",
                )
        local = {sig.name for sig in self.message.signals}
        if name in local or "." not in name:
            self.layouts[name] = _signal_layout(self.message, name, self.where, key)
            self.dbc_signals[name] = self.message.get_signal_by_name(name)
            return name
        if not companion_ok:
            raise _fail(
                self.where, f"`{key}` must be a signal of {self.message.name}, got {name!r}"
            )
        msg_name, sig_name = name.split(".", 1)
        try:
            other = self.db.get_message_by_name(msg_name)
        except KeyError:
            raise _fail(
                self.where, f"`{key}` {name!r}: no message {msg_name!r} in the DBC"
            ) from None
        if other.name == self.message.name:
            raise _fail(self.where, f"`{key}` {name!r}: write a signal of the own message plainly")
        try:
            sig = other.get_signal_by_name(sig_name)
        except KeyError:
            names = ", ".join(x.name for x in other.signals)
            raise _fail(
                self.where,
                f"`{key}` signal {sig_name!r} is not in DBC message {other.name} ({names})",
            ) from None
        if sig.multiplexer_ids:
            raise _fail(
                self.where,
                f"`{key}` {name!r}: a companion signal must not be multiplexed"
                f" (it is defined for {sig.multiplexer_signal} = {list(sig.multiplexer_ids)})",
            )
        self.companions[name] = (other.name, sig_name)
        self.dbc_signals[name] = sig
        return name


def _multiplexing(
    message: Any, sigs: _Signals, spec: Any, where: str
) -> tuple[str | None, frozenset[int] | None]:
    """Multiplexer signal and values an entry reads, from its signals and `multiplexer`."""
    if not message.is_multiplexed():
        if spec is not None:
            raise _fail(
                where, f"`multiplexer` given, but DBC message {message.name} is not multiplexed"
            )
        return None, None
    muxers = [s for s in message.signals if s.is_multiplexer]
    if len(muxers) != 1 or any(s.multiplexer_ids for s in muxers):
        raise _fail(
            where,
            f"DBC message {message.name} has nested or several multiplexers"
            f" ({', '.join(s.name for s in muxers)}); only one plain multiplexer is supported",
        )
    mux = muxers[0].name
    allowed: set[int] | None = None
    for name in sigs.layouts:
        ids = sigs.dbc_signals[name].multiplexer_ids
        if ids:
            allowed = set(ids) if allowed is None else allowed & set(ids)
            if not allowed:
                per = ", ".join(
                    f"{n} ({mux} = {list(sigs.dbc_signals[n].multiplexer_ids)})"
                    for n in sigs.layouts
                    if sigs.dbc_signals[n].multiplexer_ids
                )
                raise _fail(
                    where, f"signals of different multiplexer values never share a frame: {per}"
                )
    if spec is not None:
        values = [spec] if not isinstance(spec, list) else spec
        if not (values and all(isinstance(v, int) and not isinstance(v, bool) for v in values)):
            raise _fail(where, f"`multiplexer` must be an integer or a list of them, got {spec!r}")
        outside = sorted(set(values) - allowed) if allowed is not None else []
        if outside:
            raise _fail(
                where,
                f"`multiplexer` {outside} selects frames without the mapped signals"
                f" ({mux} values they are defined for: {sorted(allowed)})",
            )
        allowed = set(values)
    sigs.layouts[mux] = SignalLayout.from_cantools(message.get_signal_by_name(mux))
    sigs.dbc_signals[mux] = message.get_signal_by_name(mux)
    return (mux, frozenset(allowed)) if allowed is not None else (None, None)


def _units_scale(tbl: dict, family: str, kind: str, sigs: _Signals, signals: list, where: str):
    """Factor to SI from `units`, or from the DBC units of the signals when `units` is absent."""
    dim = _FAMILY_DIMENSION[family]
    canonical = ", ".join(_CANONICAL_UNITS[dim])
    units = tbl.get("units")
    if units is not None:
        scale = unit_scale(units, dim) if isinstance(units, str) else None
        if scale is None:
            raise _fail(
                where,
                f"`units` must be one of {canonical} (or a spelling in ingest.UNIT_SPELLINGS)"
                f" for {kind!r}, got {units!r}",
            )
        for n in signals:
            dbc_unit = sigs.dbc_signals[n].unit
            dbc_scale = unit_scale(dbc_unit, dim)
            if dbc_scale is not None and not math.isclose(dbc_scale, scale):
                log.warning(
                    "%s: `units` %r overrides the DBC unit %r of signal %s",
                    where,
                    units,
                    dbc_unit,
                    n,
                )
        return scale
    found = {}
    for n in signals:
        dbc_unit = sigs.dbc_signals[n].unit
        scale = unit_scale(dbc_unit, dim)
        if scale is None:
            raise _fail(
                where,
                f"`units` missing and signal {n!r} has DBC unit {dbc_unit or ''!r}, not a known"
                f" {dim.replace('_', ' ')} unit; add units = one of {canonical}",
            )
        found[n] = (dbc_unit, scale)
    scales = {sc for _, sc in found.values()}
    if len(scales) > 1:
        per = ", ".join(f"{n} {u!r}" for n, (u, _) in found.items())
        raise _fail(where, f"`units` missing and the signals' DBC units differ: {per}")
    return scales.pop()


def _validity(spec: Any, sigs: _Signals, where: str) -> tuple:
    if not isinstance(spec, list):
        raise _fail(where, f"`valid` must be a list of signal names or tables, got {spec!r}")
    out = []
    for item in spec:
        if isinstance(item, str):
            out.append((sigs.add(item, "valid"), None))
        elif isinstance(item, dict) and set(item) == {"signal", "values"}:
            vals = item["values"]
            if not (isinstance(vals, list) and vals and all(_is_num(v) for v in vals)):
                raise _fail(where, f"`valid` values must be a list of numbers, got {vals!r}")
            out.append((sigs.add(item["signal"], "valid"), frozenset(float(v) for v in vals)))
        else:
            raise _fail(
                where,
                f"`valid` entries must be a signal name or {{ signal = NAME, values = [...] }},"
                f" got {item!r}",
            )
    return tuple(out)


def _sensor_time(st: Any, sigs: _Signals, where: str) -> tuple:
    if not (isinstance(st, dict) and set(st) <= _SENSOR_TIME_KEYS and "signal" in st):
        raise _fail(
            where,
            "`sensor_time` must be { signal = NAME, units = s|ms|us|ns, wrap = true|false,"
            f" max_skew = SECONDS }}, got {st!r}",
        )
    name = sigs.add(st["signal"], "sensor_time")
    u = st.get("units", "s")
    scale = unit_scale(u, "time") if isinstance(u, str) else None
    if scale is None:
        raise _fail(
            where,
            f"`sensor_time` units must be one of {', '.join(_CANONICAL_UNITS['time'])}, got {u!r}",
        )
    wrap = st.get("wrap", False)
    if not isinstance(wrap, bool):
        raise _fail(where, f"`sensor_time` wrap must be true or false, got {wrap!r}")
    period = None
    if wrap:
        sig = sigs.dbc_signals[name]
        if sig.is_signed or sig.is_float or sig.offset != 0 or sig.scale <= 0:
            raise _fail(
                where,
                f"`sensor_time` wrap needs an unsigned integer signal with offset 0; {name!r} is"
                f" {'signed' if sig.is_signed else 'float' if sig.is_float else 'offset'}",
            )
        period = (2 ** int(sig.length)) * float(sig.scale) * scale
    skew = st.get("max_skew", DEFAULT_MAX_SKEW)
    if not (_is_num(skew) and skew > 0):
        raise _fail(where, f"`sensor_time` max_skew must be a positive number, got {skew!r}")
    return name, scale, period, float(skew)


def _parse_message(
    name: str, tbl: Any, db: Any, where: str, timestamps: str, own_dbc: bool = False
) -> MessageMapping:
    if not isinstance(tbl, dict):
        raise _fail(where, f"must be a table, got {tbl!r}")
    unknown = set(tbl) - _MSG_KEYS
    if unknown:
        raise _fail(
            where, f"unknown keys {sorted(unknown)} (allowed: {', '.join(sorted(_MSG_KEYS))})"
        )
    msg_name = tbl.get("message", name)
    if not isinstance(msg_name, str):
        raise _fail(where, f"`message` must be a DBC message name, got {msg_name!r}")
    try:
        message = db.get_message_by_name(msg_name)
    except KeyError:
        names = ", ".join(m.name for m in db.messages)
        hint = (
            "; for your own DBC, propose a mapping with `nearcubic map DBC -o mapping.toml`"
            if own_dbc
            else ""
        )
        raise _fail(
            where, f"no message {msg_name!r} in the DBC (messages: {names}){hint}"
        ) from None
    kind = tbl.get("kind")
    if kind not in KINDS:
        raise _fail(where, f"`kind` must be one of {', '.join(KINDS)}; got {kind!r}")
    family, default_source = KINDS[kind]
    source = _get_str(tbl, "source", where, default_source or name)
    sigs = _Signals(message, db, where)

    signals = tbl.get("signals")
    if not (isinstance(signals, list) and signals and all(isinstance(s, str) for s in signals)):
        raise _fail(where, f"`signals` must be a non-empty list of signal names, got {signals!r}")
    for s in signals:
        sigs.add(s, "signals", companion_ok=family != "auxiliary")
    _multiplexing(message, sigs, tbl.get("multiplexer"), where)  # mux conflicts first

    qorder = tbl.get("quaternion_order")
    conv = tbl.get("euler_convention")
    if family == "orientation":
        if (qorder is None) == (conv is None):
            raise _fail(
                where, "an attitude needs exactly one of `quaternion_order`, `euler_convention`"
            )
        if qorder is not None:
            if qorder not in _QUAT_ORDERS:
                raise _fail(
                    where, f"`quaternion_order` must be one of {_QUAT_ORDERS}, got {qorder!r}"
                )
            if len(signals) != len(qorder):
                raise _fail(
                    where,
                    f"quaternion order {qorder!r} needs {len(qorder)} signals, got {len(signals)}",
                )
        else:
            _check_convention(conv, f"{where} `euler_convention`")
            if len(signals) != 3:
                raise _fail(where, f"Euler angles need 3 signals, got {len(signals)}")
    else:
        for key, val in (("quaternion_order", qorder), ("euler_convention", conv)):
            if val is not None:
                raise _fail(where, f"`{key}` only applies to attitude kinds, not {kind!r}")
        count, what = _FAMILY_SIGNALS.get(family, (len(signals), ""))
        if len(signals) != count:
            plural = "s" if count > 1 else ""
            raise _fail(
                where, f"kind {kind!r} needs {count} signal{plural} ({what}), got {len(signals)}"
            )

    if family == "auxiliary" or qorder is not None:
        if tbl.get("units") is not None:
            raise _fail(
                where, f"`units` does not apply here (kind {kind!r}, quaternion or auxiliary)"
            )
        scale = 1.0
    else:
        scale = _units_scale(tbl, family, kind, sigs, signals, where)

    mounting = _rotation_from(tbl["mounting"], where) if "mounting" in tbl else Rotation.identity()
    if "mounting" in tbl and family in _NO_MOUNTING:
        raise _fail(where, f"`mounting` does not apply to {family} messages")

    sigma = tbl.get("noise_sigma")
    if sigma is not None and not (_is_num(sigma) and sigma > 0):
        raise _fail(where, f"`noise_sigma` must be a positive number, got {sigma!r}")

    counter = tbl.get("counter")
    modulus = 0
    if counter is not None:
        lay = _signal_layout(message, counter, where, "counter")
        if lay.is_signed or lay.is_float or lay.scale != 1 or lay.offset != 0 or lay.length > 16:
            raise _fail(
                where,
                f"`counter` {counter!r} must be an unsigned integer signal of at most 16 bits"
                " with scale 1 and offset 0",
            )
        sigs.add(counter, "counter", companion_ok=False)
        modulus = 1 << lay.length
    max_delta = tbl.get("max_counter_delta", 1)
    if (
        not (isinstance(max_delta, int) and not isinstance(max_delta, bool))
        or max_delta < 1
        or (modulus and max_delta >= modulus)
    ):
        raise _fail(
            where,
            "`max_counter_delta` must be an integer from 1 to counter modulus - 1,"
            f" got {max_delta!r}",
        )

    checksum = tbl.get("checksum")
    data_id = tbl.get("crc_data_id")
    if checksum is not None:
        lay = _signal_layout(message, checksum, where, "checksum")
        if (
            lay.length != 8
            or lay.shift != 0
            or lay.n_bytes != 1
            or lay.is_signed
            or lay.is_float
            or lay.scale != 1
            or lay.offset != 0
        ):
            raise _fail(
                where,
                f"`checksum` {checksum!r} must be a whole byte-aligned unsigned 8-bit signal"
                " (CRC-8)",
            )
        sigs.add(checksum, "checksum", companion_ok=False)
        if not (
            isinstance(data_id, int) and not isinstance(data_id, bool) and 0 <= data_id <= 0xFFFF
        ):
            raise _fail(
                where,
                "`crc_data_id` must be an integer 0..0xFFFF when `checksum` is set,"
                f" got {data_id!r}",
            )
    elif data_id is not None:
        raise _fail(where, "`crc_data_id` given without `checksum`")

    st = tbl.get("sensor_time")
    dormant: dict[str, tuple[str, str]] = {}
    st_name, st_scale, st_wrap, st_skew = None, 1.0, None, DEFAULT_MAX_SKEW
    if st is not None:
        st_name, st_scale, st_wrap, st_skew = _sensor_time(st, sigs, where)
        if timestamps == "receive":
            # declared (its frames are still read and counted) but bus timestamps are used
            if st_name in sigs.companions:
                dormant[st_name] = sigs.companions.pop(st_name)
            st_name = None

    extras = tbl.get("extra_signals", [])
    if not (isinstance(extras, list) and all(isinstance(s, str) for s in extras)):
        raise _fail(where, f"`extra_signals` must be a list of signal names, got {extras!r}")
    for s in extras:
        sigs.add(s, "extra_signals", companion_ok=False)
    if family == "auxiliary":
        extras, signals = list(signals), []

    valid = _validity(tbl["valid"], sigs, where) if "valid" in tbl else ()

    age = tbl.get("join_max_age", DEFAULT_JOIN_MAX_AGE)
    if not (_is_num(age) and age >= 0):
        raise _fail(where, f"`join_max_age` must be a non-negative number of seconds, got {age!r}")

    join_counter = tbl.get("join_counter", False)
    if not isinstance(join_counter, bool):
        raise _fail(where, f"`join_counter` must be true or false, got {join_counter!r}")
    if join_counter and counter is None:
        raise _fail(where, "`join_counter` needs this entry's `counter`")

    tol = tbl.get("norm_tolerance", DEFAULT_NORM_TOLERANCE)
    if not (_is_num(tol) and 0 < tol < 1):
        raise _fail(where, f"`norm_tolerance` must be a number in (0, 1), got {tol!r}")

    mux, mux_values = _multiplexing(message, sigs, tbl.get("multiplexer"), where)

    return MessageMapping(
        name=name,
        frame_id=int(message.frame_id),
        is_extended=bool(message.is_extended_frame),
        length=int(message.length),
        kind=kind,
        family=family,
        source=source,
        signals=tuple(signals),
        quaternion_order=qorder,
        euler_convention=conv,
        unit_scale=scale,
        mounting=mounting,
        noise_sigma=None if sigma is None else float(sigma) * scale,
        counter=counter,
        checksum=checksum,
        crc_data_id=data_id,
        counter_modulus=modulus,
        max_counter_delta=max_delta,
        sensor_time=st_name,
        sensor_time_scale=st_scale,
        extra_signals=tuple(extras),
        norm_tolerance=float(tol),
        layouts=sigs.layouts,
        message=message,
        message_name=message.name,
        multiplexer=mux,
        mux_values=mux_values,
        companions=sigs.companions,
        valid=valid,
        sensor_time_wrap=st_wrap,
        sensor_time_max_skew=st_skew,
        join_max_age=float(age),
        join_counter=join_counter,
        dormant_companions=dormant,
    )


def _implicit_reader(db: Any, msg_name: str, signal_names: list[str]) -> MessageMapping:
    """Entry that only reads companion frames: length, range and finiteness checks."""
    message = db.get_message_by_name(msg_name)
    layouts = {
        n: SignalLayout.from_cantools(message.get_signal_by_name(n))
        for n in dict.fromkeys(signal_names)
    }
    return MessageMapping(
        name=msg_name,
        frame_id=int(message.frame_id),
        is_extended=bool(message.is_extended_frame),
        length=int(message.length),
        kind="auxiliary",
        family="auxiliary",
        source=msg_name,
        signals=(),
        quaternion_order=None,
        euler_convention=None,
        unit_scale=1.0,
        mounting=Rotation.identity(),
        noise_sigma=None,
        counter=None,
        checksum=None,
        crc_data_id=None,
        counter_modulus=0,
        max_counter_delta=1,
        sensor_time=None,
        sensor_time_scale=1.0,
        extra_signals=tuple(layouts),
        norm_tolerance=DEFAULT_NORM_TOLERANCE,
        layouts=layouts,
        message=message,
        message_name=msg_name,
        implicit=True,
    )


def _check_unique_ids(db: Any, where: str) -> None:
    seen: dict[int, str] = {}
    for m in db.messages:
        key = frame_key(m.frame_id, m.is_extended_frame)
        if key in seen:
            raise _fail(
                where,
                f"DBC messages {seen[key]} and {m.name} share frame id"
                f" 0x{m.frame_id:X}{' (extended)' if m.is_extended_frame else ''};"
                " a frame could not be told apart",
            )
        seen[key] = m.name


def load_mapping(
    path: str | Path, dbc: str | Path | None = None, timestamps: str | None = None
) -> Mapping:
    """Read and validate a mapping file.

    Parameters
    ----------
    path : str or Path
        TOML mapping file.
    dbc : str or Path, optional
        DBC to use instead of the file's ``dbc`` key.
    timestamps : {"sensor", "receive"}, optional
        Overrides the file's ``timestamps``: stamp samples with their mapped ``sensor_time``
        or with bus (receive) timestamps.

    Returns
    -------
    Mapping

    Raises
    ------
    MappingError
        Naming the file, the table and key, and the offending value.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MappingError(f"{path}: cannot read mapping file ({exc.strerror or exc})") from exc
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MappingError(f"{path}: not valid TOML ({exc})") from exc
    return mapping_from_dict(doc, path, dbc, timestamps)


def mapping_from_dict(
    doc: dict,
    path: Path | None = None,
    dbc: str | Path | None = None,
    timestamps: str | None = None,
) -> Mapping:
    """Validate an already parsed mapping document (see :func:`load_mapping`)."""
    where = str(path) if path else "<mapping>"
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise _fail(
            where,
            f"unknown top-level keys {sorted(unknown)} (allowed: {', '.join(sorted(_TOP_KEYS))})",
        )
    if doc.get("format") != "nearcubic-mapping":
        raise _fail(where, f'`format` must be "nearcubic-mapping", got {doc.get("format")!r}')
    if doc.get("version") != 1:
        raise _fail(where, f"`version` must be 1, got {doc.get('version')!r}")
    if timestamps is None:
        timestamps = doc.get("timestamps", "sensor")
        if timestamps not in _TIMESTAMPS:
            raise _fail(where, f"`timestamps` must be 'sensor' or 'receive', got {timestamps!r}")
    elif timestamps not in _TIMESTAMPS:
        raise ValueError(f"Expected `timestamps` to be 'sensor' or 'receive', got {timestamps!r}")
    own_dbc = dbc is not None  # a DBC given for this mapping file (``--dbc``)
    if dbc is None:
        dbc = doc.get("dbc")
        if not isinstance(dbc, str):
            raise _fail(where, f"`dbc` must be a path string, got {dbc!r}")
        dbc_path = Path(dbc)
        if not dbc_path.is_absolute() and path is not None:
            dbc_path = path.parent / dbc_path
    else:
        dbc_path = Path(dbc)
    try:
        db = load_dbc(dbc_path)
    except OSError as exc:
        raise _fail(where, f"cannot read DBC {str(dbc_path)!r} ({exc.strerror or exc})") from exc
    except Exception as exc:  # cantools raises several parse error types
        raise _fail(where, f"cannot parse DBC {str(dbc_path)!r} ({exc})") from exc
    _check_unique_ids(db, f"{where}: DBC {str(dbc_path)!r}")
    msgs = doc.get("messages")
    if not (isinstance(msgs, dict) and msgs):
        raise _fail(where, "needs at least one [messages.NAME] table")
    parsed: dict[str, MessageMapping] = {}
    seen_sources: dict[tuple[str, str], str] = {}
    for name, tbl in msgs.items():
        m = _parse_message(name, tbl, db, f"{where} [messages.{name}]", timestamps, own_dbc)
        if m.family != "auxiliary":
            prev = seen_sources.get((m.family, m.source))
            if prev:
                raise _fail(
                    f"{where} [messages.{name}]",
                    f"source {m.source!r} already used by [messages.{prev}] for {m.family} samples",
                )
            seen_sources[(m.family, m.source)] = name
        parsed[name] = m
    sources = _parse_sources(doc.get("sources"), where)
    known = sorted({m.source for m in parsed.values() if m.kind in ("attitude", "camera_pose")})
    for name in sources:
        if name not in known:
            raise _fail(
                f"{where} [sources.{name}]",
                f"no orientation message has source {name!r} (sources: {', '.join(known)})",
            )
    readers = _companion_readers(parsed, db, where)
    entries: dict[int, list[MessageMapping]] = {}
    for m in list(parsed.values()) + [r for r in readers.values() if r.implicit]:
        entries.setdefault(m.key, []).append(m)
    return Mapping(
        path=path,
        dbc_path=dbc_path,
        database=db,
        messages=parsed,
        by_key={k: v[0] for k, v in entries.items()},
        entries_by_key={k: tuple(v) for k, v in entries.items()},
        companion_readers=readers,
        timestamps=timestamps,
        sources=sources,
    )


def _companion_readers(
    parsed: dict[str, MessageMapping], db: Any, where: str
) -> dict[str, MessageMapping]:
    """Which entry reads each companion message: a mapped one that has the signals, else new."""
    wanted: dict[str, list[str]] = {}
    for m in parsed.values():
        for msg, sig in (*m.companions.values(), *m.dormant_companions.values()):
            wanted.setdefault(msg, []).append(sig)
        for other in m.companion_messages:
            user = next((e for e in parsed.values() if e.message_name == other), None)
            if user is not None and user.companions:
                raise _fail(
                    f"{where} [messages.{m.name}]",
                    f"companion message {other} is read by [messages.{user.name}], which joins"
                    " companions itself; joins do not chain",
                )
    readers: dict[str, MessageMapping] = {}
    for msg, names in wanted.items():
        explicit = [e for e in parsed.values() if e.message_name == msg]
        fit = next((e for e in explicit if set(names) <= set(e.layouts)), None)
        if fit is not None:
            readers[msg] = fit
        elif explicit:
            missing = sorted(set(names) - set(explicit[0].layouts))
            raise _fail(
                f"{where} [messages.{explicit[0].name}]",
                f"is joined by other entries for signals {missing}; add them to its"
                " `extra_signals`",
            )
        else:
            readers[msg] = _implicit_reader(db, msg, names)
    for m in parsed.values():
        for msg in m.companion_messages if m.join_counter else ():
            if readers[msg].counter is None:
                raise _fail(
                    f"{where} [messages.{m.name}]",
                    f"`join_counter` needs a [messages] entry for {msg} with its `counter`",
                )
    return readers


def default_mapping(fd: bool = False, timestamps: str | None = None) -> Mapping:
    """The shipped message set: ``nearcubic.toml`` (classic CAN) or ``nearcubic_fd.toml``.

    Parameters
    ----------
    fd : bool
        CAN FD message set.
    timestamps : {"sensor", "receive"}, optional
        ``"sensor"`` stamps the IMU's samples with the sensor time carried in the frames
        (classic set: the ``IMU_QUAT_TIME`` / ``IMU_RATE_TIME`` companion messages, which the
        encoder then sends too; FD set: the ``SensorTime`` signals). Default: the file's own
        setting (classic: receive time, so older logs decode unchanged; FD: sensor time).
    """
    name = "nearcubic_fd.toml" if fd else "nearcubic.toml"
    with resources.as_file(resources.files("ingest") / "data" / name) as p:
        return load_mapping(p, timestamps=timestamps)
