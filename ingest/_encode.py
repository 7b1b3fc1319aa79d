"""Samples → CAN frames: the inverse of :class:`ingest.Decoder`, over the same mapping.

Builds payload arrays with numpy (bit insertion, counters, vectorised E2E CRC) and only then
makes one :class:`can.Message` per row. Every quantity is expressed in the sensor frame of the
mapping entry (the inverse of the mounting the decoder applies), in the signal units, and
raw values are rounded half-to-even like cantools; a value that does not fit raises
``ValueError`` (never clipped).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples, RateSamples, SpeedSamples

from ._bits import SignalLayout, insert_raw, physical_to_raw
from ._crc import e2e_crc_rows
from ._frames import FrameBatch
from ._mapping import Mapping, MessageMapping

__all__ = [
    "encode_orientations",
    "encode_rates",
    "encode_signals",
    "encode_speed",
    "encode_vectors",
    "merge_batches",
]


def _entry(mapping: Mapping, message: str) -> MessageMapping:
    try:
        return mapping.messages[message]
    except KeyError:
        raise ValueError(
            f"Expected `message` to be one of {', '.join(mapping.messages)}, got {message!r}"
        ) from None


def encode_signals(
    mapping: Mapping,
    message: str,
    times: np.ndarray,
    values: dict[str, np.ndarray],
    start_counter: int = 0,
    counters: np.ndarray | None = None,
) -> FrameBatch:
    """Encode physical signal values of one mapping entry into a frame batch.

    Parameters
    ----------
    mapping : Mapping
    message : str
        Mapping entry name (the DBC message name unless the entry says otherwise).
    times : array_like, shape (N,)
        Bus timestamps of the frames (and sensor time, if the entry has one and `values`
        does not give it).
    values : dict of str to array_like, shape (N,)
        Physical values by signal name (``"MESSAGE.SIGNAL"`` for companion signals); the
        counter, checksum, sensor time, validity signals (set valid) and multiplexer (the
        entry's first value) are filled in when absent. Signals not given are zero (raw).
    start_counter : int
        Counter value of the first frame; it then increments modulo its range.
    counters : array_like of int, shape (N,), optional
        Explicit counter values (to make gaps or repeats in tests).

    Returns
    -------
    FrameBatch
        One frame per sample; an entry with companion signals gets, before each of its
        frames, one frame of every companion message (same timestamp), as the decoder joins.
    """
    mm = _entry(mapping, message)
    t = np.asarray(times, dtype=np.float64)
    vals = dict(values)
    if mm.sensor_time is not None and mm.sensor_time not in vals:
        st = t / mm.sensor_time_scale
        if mm.sensor_time_wrap is not None:
            st = np.mod(st, mm.sensor_time_wrap / mm.sensor_time_scale)
        vals[mm.sensor_time] = st
    for sig, accepted in mm.valid:
        if sig not in vals:
            vals[sig] = np.full(t.size, 1.0 if accepted is None else min(accepted))
    own = {k: v for k, v in vals.items() if k not in mm.companions}
    main = _encode_entry(mm, t, own, start_counter, counters, message)
    if not mm.companions:
        return main
    parts = []
    for msg in mm.companion_messages:
        reader = mapping.companion_readers[msg]
        cvals = {
            sig: vals[ref] for ref, (m, sig) in mm.companions.items() if m == msg and ref in vals
        }
        parts.append(_encode_entry(reader, t, cvals, start_counter, counters, msg))
    parts.append(main)
    return _interleave(parts)


def _concatenated(batches: list[FrameBatch], order: np.ndarray, origin: str) -> FrameBatch:
    """The frames of `batches` one after the other, then rows `order` of that (payloads
    zero-padded to the widest), located 0, 1, … in the new order."""
    width = max(b.data.shape[1] for b in batches)
    data = np.concatenate([np.pad(b.data, ((0, 0), (0, width - b.data.shape[1]))) for b in batches])
    cat = lambda attr: np.concatenate([getattr(b, attr) for b in batches])[order]  # noqa: E731
    return FrameBatch(
        timestamps=cat("timestamps"),
        arbitration_id=cat("arbitration_id"),
        is_extended=cat("is_extended"),
        length=cat("length"),
        data=data[order],
        is_remote=cat("is_remote"),
        is_error=cat("is_error"),
        locations=np.arange(order.size, dtype=np.int64),
        origin=origin,
    )


def _interleave(parts: list[FrameBatch]) -> FrameBatch:
    """Row k of every part, in part order, then row k + 1 ...: companions precede their frame."""
    n = len(parts[0])
    order = np.arange(n * len(parts)).reshape(len(parts), n).T.ravel()
    return _concatenated(parts, order, parts[-1].origin)


def _encode_entry(
    mm: MessageMapping,
    t: np.ndarray,
    vals: dict[str, np.ndarray],
    start_counter: int,
    counters: np.ndarray | None,
    label: str,
) -> FrameBatch:
    n = t.size
    data = np.zeros((n, max(8, mm.length)), dtype=np.uint8)
    vals = dict(vals)
    if mm.counter is not None and mm.counter not in vals:
        c = (
            np.asarray(counters, dtype=np.int64)
            if counters is not None
            else (start_counter + np.arange(n)) % mm.counter_modulus
        )
        vals[mm.counter] = c
    if mm.multiplexer is not None and mm.multiplexer not in vals:
        vals[mm.multiplexer] = np.full(n, float(min(mm.mux_values)))
    for sig in mm.message.signals:
        if sig.name not in vals or sig.name == mm.checksum:
            continue
        lay = mm.layouts.get(sig.name) or SignalLayout.from_cantools(sig)
        v = np.asarray(vals[sig.name], dtype=np.float64)
        if v.shape != (n,):
            raise ValueError(f"Expected values of `{sig.name}` to have shape ({n},), got {v.shape}")
        insert_raw(data, lay, physical_to_raw(v, lay))
    if mm.checksum is not None:
        lay = mm.layouts[mm.checksum]
        data[:, lay.first_byte] = e2e_crc_rows(data, mm.length, lay.first_byte, mm.crc_data_id)
    return FrameBatch(
        timestamps=t,
        arbitration_id=np.full(n, mm.frame_id, dtype=np.int64),
        is_extended=np.full(n, mm.is_extended),
        length=np.full(n, mm.length, dtype=np.int64),
        data=data,
        is_remote=np.zeros(n, dtype=bool),
        is_error=np.zeros(n, dtype=bool),
        locations=np.arange(n, dtype=np.int64),
        origin=f"<encoded {label}>",
    )


def _sensor_quaternion_values(mm: MessageMapping, rot_sensor: Rotation) -> dict[str, np.ndarray]:
    q = rot_sensor.as_quat()  # x, y, z, w
    if q.ndim == 1:
        q = q[None]
    if mm.quaternion_order == "xyz":
        q = np.where(q[:, 3:4] < 0, -q, q)  # the decoder rebuilds w ≥ 0
        cols = q[:, :3]
    elif mm.quaternion_order == "wxyz":
        cols = q[:, [3, 0, 1, 2]]
    else:
        cols = q
    return {s: cols[:, k] for k, s in enumerate(mm.signals)}


def encode_orientations(
    samples: OrientationSamples, mapping: Mapping, message: str, **kwargs
) -> FrameBatch:
    """Encode vehicle-frame attitudes into an attitude/camera/smoother message.

    The sensor attitude sent is ``R_ws = R_wv M`` (M: sensor→vehicle mounting).
    Keyword arguments go to :func:`encode_signals`.
    """
    mm = _entry(mapping, message)
    if mm.family != "orientation":
        raise ValueError(f"Expected an attitude message, got {message!r} of kind {mm.kind!r}")
    rot_s = samples.rotations * mm.mounting
    if mm.quaternion_order is not None:
        vals = _sensor_quaternion_values(mm, rot_s)
    else:
        ang = rot_s.as_euler(mm.euler_convention) / mm.unit_scale
        vals = {s: ang[:, k] for k, s in enumerate(mm.signals)}
    vals.update(kwargs.pop("extra", {}))
    return encode_signals(mapping, message, samples.times, vals, **kwargs)


def encode_vectors(
    times: np.ndarray, vectors: np.ndarray, mapping: Mapping, message: str, **kwargs
) -> FrameBatch:
    """Encode vehicle-frame rates (rad/s) or accelerations (rad/s²), shape (N, 3).

    Sent in the sensor frame: ``ω_s = M⁻¹ ω_v``, in the message's units.
    """
    mm = _entry(mapping, message)
    if mm.family not in ("rate", "acceleration"):
        raise ValueError(f"Expected a rate/acceleration message, got {message!r} ({mm.kind!r})")
    v = np.asarray(vectors, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"Expected `vectors` to have shape (N, 3), got {v.shape}")
    vs = mm.mounting.inv().apply(v) / mm.unit_scale if len(v) else v
    vals = {s: vs[:, k] for k, s in enumerate(mm.signals)}
    vals.update(kwargs.pop("extra", {}))
    return encode_signals(mapping, message, times, vals, **kwargs)


def encode_rates(samples: RateSamples, mapping: Mapping, message: str, **kwargs) -> FrameBatch:
    """Encode :class:`fusion.RateSamples` into a rate message (see :func:`encode_vectors`)."""
    return encode_vectors(samples.times, samples.rates, mapping, message, **kwargs)


def encode_speed(samples: SpeedSamples, mapping: Mapping, message: str, **kwargs) -> FrameBatch:
    """Encode :class:`fusion.SpeedSamples` (m/s) into a ``speed`` message, in its units.

    Keyword arguments go to :func:`encode_signals` (``extra``: more signal values).
    """
    mm = _entry(mapping, message)
    if mm.family != "speed":
        raise ValueError(f"Expected a speed message, got {message!r} of kind {mm.kind!r}")
    if not isinstance(samples, SpeedSamples):
        raise TypeError(f"Expected `samples` to be SpeedSamples, got {type(samples).__name__}")
    (signal,) = mm.signals
    vals = {signal: samples.speed / mm.unit_scale}
    vals.update(kwargs.pop("extra", {}))
    return encode_signals(mapping, message, samples.times, vals, **kwargs)


def merge_batches(batches: list[FrameBatch]) -> FrameBatch:
    """Interleave batches by timestamp (stable), as frames would appear on one bus."""
    order = np.argsort(np.concatenate([b.timestamps for b in batches]), kind="stable")
    return _concatenated(batches, order, "<encoded>")
