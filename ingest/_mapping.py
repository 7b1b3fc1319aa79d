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
    #                                   # accelerations: rad/s^2|deg/s^2 (quaternions: none)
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

Kinds: ``attitude``, ``camera_pose``, ``smoother_attitude`` (→ OrientationSamples),
``angular_rate``, ``smoother_rate`` (→ RateSamples), ``smoother_acceleration``
(→ AccelerationSamples), ``auxiliary`` (only `signals` as extra arrays).

Frames: the mounting ``M`` maps sensor-frame vectors to vehicle-frame vectors. A sensor's
attitude ``R_ws`` (sensor → world) becomes the vehicle attitude ``R_wv = R_ws M⁻¹``; a
sensor-frame rate ``ω_s`` becomes ``ω_v = M ω_s``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import cantools
import numpy as np
from scipy.spatial.transform import Rotation

from ._bits import SignalLayout
from .exceptions import MappingError

__all__ = [
    "DEFAULT_NORM_TOLERANCE",
    "KINDS",
    "Mapping",
    "MessageMapping",
    "default_mapping",
    "load_mapping",
]

#: Largest accepted deviation of a decoded quaternion's norm from 1 (or, for vector-part-only
#: quaternions, of |v|² above 1). A correctly encoded unit quaternion, quantised to 16 bits
#: (resolution 3.05e-5), has a norm error below 4 × 1.53e-5 ≈ 6e-5; a corrupted or mis-mapped
#: frame is off by far more. 1e-3 (≈ 0.06° of attitude ambiguity) separates the two with a
#: factor ~16 margin on either side and also passes senders that normalise in float32.
DEFAULT_NORM_TOLERANCE = 1e-3

#: kind → (output family, default source)
KINDS: dict[str, tuple[str, str]] = {
    "attitude": ("orientation", "imu"),
    "camera_pose": ("orientation", "camera"),
    "smoother_attitude": ("orientation", "smoother"),
    "angular_rate": ("rate", "gyro"),
    "smoother_rate": ("rate", "smoother"),
    "smoother_acceleration": ("acceleration", "smoother"),
    "auxiliary": ("auxiliary", ""),
}

_UNITS = {
    "orientation": {"rad": 1.0, "deg": math.pi / 180},
    "rate": {"rad/s": 1.0, "deg/s": math.pi / 180},
    "acceleration": {"rad/s^2": 1.0, "deg/s^2": math.pi / 180},
}
_DEFAULT_UNITS = {"orientation": "rad", "rate": "rad/s", "acceleration": "rad/s^2"}
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_QUAT_ORDERS = ("wxyz", "xyzw", "xyz")
_TOP_KEYS = {"format", "version", "dbc", "messages"}
_MSG_KEYS = {
    "kind",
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
}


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
        Mapping kind, its output family (orientation, rate, acceleration, auxiliary), source.
    signals : tuple of str
        Quantity signals in mapping order.
    quaternion_order : str or None
        ``"wxyz"``, ``"xyzw"``, ``"xyz"`` for quaternion attitude, else None.
    euler_convention : str or None
    unit_scale : float
        Factor from signal units to SI (rad, rad/s, rad/s²); 1 for quaternions.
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
        Layout of every signal used (quantities, counter, checksum, time, extras).
    message : cantools Message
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

    @property
    def key(self) -> int:
        """Frame key: arbitration id, with bit 31 set for extended ids."""
        return frame_key(self.frame_id, self.is_extended)

    @property
    def checked_signals(self) -> tuple[str, ...]:
        """Signals whose values are range- and finiteness-checked."""
        t = (self.sensor_time,) if self.sensor_time else ()
        return self.signals + t + self.extra_signals


def frame_key(frame_id: int | np.ndarray, is_extended: bool | np.ndarray) -> int | np.ndarray:
    """Key that tells an 11-bit id from the same 29-bit id: ``id | is_extended << 31``."""
    if isinstance(frame_id, np.ndarray):
        return frame_id.astype(np.int64) | (np.asarray(is_extended, dtype=np.int64) << 31)
    return int(frame_id) | (int(bool(is_extended)) << 31)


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
        By :func:`frame_key`.
    """

    path: Path | None
    dbc_path: Path
    database: Any = field(repr=False)
    messages: dict[str, MessageMapping] = field(repr=False)
    by_key: dict[int, MessageMapping] = field(repr=False)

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
        if units not in ("rad", "deg"):
            raise _fail(where, f"`units` must be 'rad' or 'deg', got {units!r}")
        conv = spec.get("convention", "xyz")
        _check_convention(conv, where)
        return Rotation.from_euler(conv, e, degrees=units == "deg")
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


def _parse_message(name: str, tbl: Any, db: Any, where: str) -> MessageMapping:
    if not isinstance(tbl, dict):
        raise _fail(where, f"must be a table, got {tbl!r}")
    unknown = set(tbl) - _MSG_KEYS
    if unknown:
        raise _fail(
            where, f"unknown keys {sorted(unknown)} (allowed: {', '.join(sorted(_MSG_KEYS))})"
        )
    try:
        message = db.get_message_by_name(name)
    except KeyError:
        names = ", ".join(m.name for m in db.messages)
        raise _fail(where, f"no message {name!r} in the DBC (messages: {names})") from None
    kind = tbl.get("kind")
    if kind not in KINDS:
        raise _fail(where, f"`kind` must be one of {', '.join(KINDS)}; got {kind!r}")
    family, default_source = KINDS[kind]
    source = _get_str(tbl, "source", where, default_source or name)
    layouts: dict[str, SignalLayout] = {}

    signals = tbl.get("signals")
    if not (isinstance(signals, list) and signals and all(isinstance(s, str) for s in signals)):
        raise _fail(where, f"`signals` must be a non-empty list of signal names, got {signals!r}")
    for s in signals:
        layouts[s] = _signal_layout(message, s, where, "signals")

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
        if family in ("rate", "acceleration") and len(signals) != 3:
            raise _fail(where, f"kind {kind!r} needs 3 signals (x, y, z), got {len(signals)}")

    units = tbl.get("units")
    if family == "auxiliary" or qorder is not None:
        if units is not None:
            raise _fail(
                where, f"`units` does not apply here (kind {kind!r}, quaternion or auxiliary)"
            )
        unit_scale = 1.0
    else:
        units = units if units is not None else _DEFAULT_UNITS[family]
        allowed = _UNITS[family]
        if units not in allowed:
            raise _fail(
                where, f"`units` must be one of {', '.join(allowed)} for {kind!r}, got {units!r}"
            )
        unit_scale = allowed[units]

    mounting = _rotation_from(tbl["mounting"], where) if "mounting" in tbl else Rotation.identity()
    if "mounting" in tbl and family in ("auxiliary",):
        raise _fail(where, "`mounting` does not apply to auxiliary messages")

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
        layouts[counter] = lay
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
        layouts[checksum] = lay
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
    st_name, st_scale = None, 1.0
    if st is not None:
        if not (isinstance(st, dict) and set(st) <= {"signal", "units"} and "signal" in st):
            raise _fail(
                where, f"`sensor_time` must be {{ signal = NAME, units = s|ms|us|ns }}, got {st!r}"
            )
        st_name = st["signal"]
        layouts[st_name] = _signal_layout(message, st_name, where, "sensor_time")
        u = st.get("units", "s")
        if u not in _TIME_UNITS:
            raise _fail(
                where, f"`sensor_time` units must be one of {', '.join(_TIME_UNITS)}, got {u!r}"
            )
        st_scale = _TIME_UNITS[u]

    extras = tbl.get("extra_signals", [])
    if not (isinstance(extras, list) and all(isinstance(s, str) for s in extras)):
        raise _fail(where, f"`extra_signals` must be a list of signal names, got {extras!r}")
    for s in extras:
        layouts[s] = _signal_layout(message, s, where, "extra_signals")
    if family == "auxiliary":
        extras, signals = list(signals), []

    tol = tbl.get("norm_tolerance", DEFAULT_NORM_TOLERANCE)
    if not (_is_num(tol) and 0 < tol < 1):
        raise _fail(where, f"`norm_tolerance` must be a number in (0, 1), got {tol!r}")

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
        unit_scale=unit_scale,
        mounting=mounting,
        noise_sigma=None if sigma is None else float(sigma) * unit_scale,
        counter=counter,
        checksum=checksum,
        crc_data_id=data_id,
        counter_modulus=modulus,
        max_counter_delta=max_delta,
        sensor_time=st_name,
        sensor_time_scale=st_scale,
        extra_signals=tuple(extras),
        norm_tolerance=float(tol),
        layouts=layouts,
        message=message,
    )


def load_mapping(path: str | Path, dbc: str | Path | None = None) -> Mapping:
    """Read and validate a mapping file.

    Parameters
    ----------
    path : str or Path
        TOML mapping file.
    dbc : str or Path, optional
        DBC to use instead of the file's ``dbc`` key.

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
    return mapping_from_dict(doc, path, dbc)


def mapping_from_dict(
    doc: dict, path: Path | None = None, dbc: str | Path | None = None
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
        db = cantools.database.load_file(str(dbc_path), strict=True)
    except OSError as exc:
        raise _fail(where, f"cannot read DBC {str(dbc_path)!r} ({exc.strerror or exc})") from exc
    except Exception as exc:  # cantools raises several parse error types
        raise _fail(where, f"cannot parse DBC {str(dbc_path)!r} ({exc})") from exc
    msgs = doc.get("messages")
    if not (isinstance(msgs, dict) and msgs):
        raise _fail(where, "needs at least one [messages.NAME] table")
    parsed: dict[str, MessageMapping] = {}
    by_key: dict[int, MessageMapping] = {}
    seen_sources: dict[tuple[str, str], str] = {}
    for name, tbl in msgs.items():
        m = _parse_message(name, tbl, db, f"{where} [messages.{name}]")
        if m.family != "auxiliary":
            prev = seen_sources.get((m.family, m.source))
            if prev:
                raise _fail(
                    f"{where} [messages.{name}]",
                    f"source {m.source!r} already used by [messages.{prev}] for {m.family} samples",
                )
            seen_sources[(m.family, m.source)] = name
        parsed[name] = m
        by_key[m.key] = m
    return Mapping(path=path, dbc_path=dbc_path, database=db, messages=parsed, by_key=by_key)


def default_mapping(fd: bool = False) -> Mapping:
    """The shipped message set: ``nearcubic.toml`` (classic CAN) or ``nearcubic_fd.toml``."""
    name = "nearcubic_fd.toml" if fd else "nearcubic.toml"
    with resources.as_file(resources.files("ingest") / "data" / name) as p:
        return load_mapping(p)
