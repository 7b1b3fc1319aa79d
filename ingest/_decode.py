"""Decoding frames into sample containers, with full accounting.

Fast path: frames are grouped by arbitration id, and each id's payloads are decoded at once
from the ``(N, W)`` uint8 payload array (:mod:`ingest._bits`) — no cantools call per frame.
Every frame ends up either in the output or in the :class:`DecodeReport` under one
:class:`Reason` (checks in the order of :class:`Reason`).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples, RateSamples, SpeedSamples

from ._bits import extract_physical
from ._crc import e2e_crc_rows
from ._frames import FrameBatch
from ._mapping import Mapping, MessageMapping, frame_key
from ._report import MAX_EXAMPLES, DecodeReport, Reason

__all__ = ["AccelerationSamples", "DecodeResult", "Decoder", "decode_frames", "hex_id"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AccelerationSamples:
    """Angular-acceleration samples (smoother output), vehicle body frame, rad/s².

    Attributes
    ----------
    times : ndarray, shape (N,)
    accelerations : ndarray, shape (N, 3)
    source : str
    """

    times: np.ndarray
    accelerations: np.ndarray = field(repr=False)
    source: str = "smoother"

    def __len__(self) -> int:
        return self.times.size


@dataclass
class DecodeResult:
    """What decoding produced.

    Attributes
    ----------
    orientations : dict of str to OrientationSamples
        By source (``"imu"``, ``"camera"``, ``"smoother"``, ...), vehicle frame.
    rates : dict of str to RateSamples
        By source (``"gyro"``, ``"smoother"``), vehicle frame, rad/s.
    accelerations : dict of str to AccelerationSamples
    speeds : dict of str to SpeedSamples
        By source (``"speed"``): signed forward speed, m/s.
    extras : dict of str to dict of str to ndarray
        By message name: ``"times"`` and every extra signal's physical values, shape (N,).
    report : DecodeReport
    receive_times : dict of str to ndarray
        By mapping entry name: bus (receive) timestamps of the entry's samples, shape (N,),
        aligned with its samples; with a `sensor_time` the difference is the transport's
        lateness (sensor clock offset included).
    entry_rejected : Counter
        ``(entry name, Reason)`` → frames that an entry could not use although another entry
        reading the same frame id did (so the frame counts as decoded in `report`).
    """

    orientations: dict[str, OrientationSamples] = field(default_factory=dict)
    rates: dict[str, RateSamples] = field(default_factory=dict)
    accelerations: dict[str, AccelerationSamples] = field(default_factory=dict)
    speeds: dict[str, SpeedSamples] = field(default_factory=dict)
    extras: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    report: DecodeReport = field(default_factory=DecodeReport)
    receive_times: dict[str, np.ndarray] = field(default_factory=dict)
    entry_rejected: Counter = field(default_factory=Counter)

    @staticmethod
    def concatenate(results: list[DecodeResult]) -> DecodeResult:
        """Join results of consecutive batches (same mapping) in order; reports merged."""
        out = DecodeResult()
        for r in results:
            out.report.merge(r.report)
            out.entry_rejected.update(r.entry_rejected)
        for attr, join in _JOINS.items():
            keys = dict.fromkeys(k for r in results for k in getattr(r, attr))
            for k in keys:
                parts = [getattr(r, attr)[k] for r in results if k in getattr(r, attr)]
                t = np.concatenate([p.times for p in parts])
                getattr(out, attr)[k] = join(t, parts, k)
        for name in dict.fromkeys(k for r in results for k in r.receive_times):
            out.receive_times[name] = np.concatenate(
                [r.receive_times[name] for r in results if name in r.receive_times]
            )
        for name in dict.fromkeys(k for r in results for k in r.extras):
            parts = [r.extras[name] for r in results if name in r.extras]
            out.extras[name] = {s: np.concatenate([p[s] for p in parts]) for s in parts[0]}
        return out


#: Sample attribute of `DecodeResult` → joins its containers of consecutive batches:
#: ``join(times, parts, source)``. One entry per output family (see `FAMILY_ATTRIBUTES`).
_JOINS: dict[str, Callable[[np.ndarray, list, str], object]] = {
    "orientations": lambda t, parts, k: OrientationSamples(
        t, Rotation.concatenate([p.rotations for p in parts]), k
    ),
    "rates": lambda t, parts, k: RateSamples(t, np.concatenate([p.rates for p in parts]), k),
    "accelerations": lambda t, parts, k: AccelerationSamples(
        t, np.concatenate([p.accelerations for p in parts]), k
    ),
    "speeds": lambda t, parts, k: SpeedSamples(t, np.concatenate([p.speed for p in parts]), k),
}

#: Mapping family → the `DecodeResult` attribute holding its samples (auxiliary: `extras`).
FAMILY_ATTRIBUTES: dict[str, str] = {
    "orientation": "orientations",
    "rate": "rates",
    "acceleration": "accelerations",
    "speed": "speeds",
}

#: Message name under which corrupt log records are counted.
CORRUPT_SOURCE = "(log)"


def hex_id(frame_id: int, extended: bool) -> str:
    """Name of an unknown id in reports: ``0x123`` or ``0x12345678x`` (extended)."""
    return f"0x{frame_id:08X}x" if extended else f"0x{frame_id:03X}"


def _empty_rotation() -> Rotation:
    return Rotation.from_quat(np.empty((0, 4)))


def build_outputs(
    mm: MessageMapping, times: np.ndarray, values: dict[str, np.ndarray], result: DecodeResult
) -> None:
    """Convert accepted physical signal values of one message into its sample container.

    Parameters
    ----------
    mm : MessageMapping
    times : ndarray, shape (K,)
    values : dict of str to ndarray, shape (K,)
        Physical values of every signal in ``mm.layouts``.
    result : DecodeResult
        Filled in place.
    """
    build = _BUILDERS.get(mm.family)
    if build is not None:
        attr = FAMILY_ATTRIBUTES[mm.family]
        getattr(result, attr)[mm.source] = build(mm, times, values)
    if mm.extra_signals:
        ex = {"times": times}
        ex.update({s: values[s] for s in mm.extra_signals})
        result.extras[mm.name] = ex


def _orientations(mm: MessageMapping, times: np.ndarray, values: dict) -> OrientationSamples:
    cols = (
        np.stack([values[s] for s in mm.signals], axis=1)
        if times.size
        else np.empty((0, len(mm.signals)))
    )
    if mm.quaternion_order is not None:
        q = quaternion_xyzw(cols, mm.quaternion_order)
        rot_s = Rotation.from_quat(q) if times.size else _empty_rotation()
    else:
        rot_s = (
            Rotation.from_euler(mm.euler_convention, cols * mm.unit_scale)
            if times.size
            else _empty_rotation()
        )
    # R_wv = R_ws M⁻¹: vehicle attitude from sensor attitude and sensor→vehicle mounting.
    rot_v = rot_s * mm.mounting.inv() if times.size else rot_s
    return OrientationSamples(times, rot_v, mm.source)


def _vectors(mm: MessageMapping, times: np.ndarray, values: dict) -> np.ndarray:
    """Vehicle-frame vectors (K, 3) in SI units: ``v_v = M v_s``."""
    cols = (
        np.stack([values[s] for s in mm.signals], axis=1) * mm.unit_scale
        if times.size
        else np.empty((0, 3))
    )
    return mm.mounting.apply(cols) if times.size else cols


def _speeds(mm: MessageMapping, times: np.ndarray, values: dict) -> SpeedSamples:
    (signal,) = mm.signals  # the mapping checks: kind "speed" has one signal
    v = values[signal] * mm.unit_scale if times.size else np.empty(0)
    return SpeedSamples(times, v, mm.source)


#: Output family → ``build(entry, times, values)``, its sample container. Auxiliary entries
#: have none (their signals go to `DecodeResult.extras`).
_BUILDERS: dict[str, Callable[[MessageMapping, np.ndarray, dict], object]] = {
    "orientation": _orientations,
    "rate": lambda mm, t, v: RateSamples(t, _vectors(mm, t, v), mm.source),
    "acceleration": lambda mm, t, v: AccelerationSamples(t, _vectors(mm, t, v), mm.source),
    "speed": _speeds,
}


def quaternion_xyzw(cols: np.ndarray, order: str) -> np.ndarray:
    """Quaternions (K, 4) in scipy's x, y, z, w order from mapped columns."""
    if order == "wxyz":
        return cols[:, [1, 2, 3, 0]]
    if order == "xyzw":
        return cols
    # vector part only: the sender chose the sign with w ≥ 0 (q and -q are one rotation)
    w = np.sqrt(np.maximum(0.0, 1.0 - np.einsum("ij,ij->i", cols, cols)))
    return np.column_stack([cols, w])


def quaternion_norm_error(cols: np.ndarray, order: str) -> np.ndarray:
    """Per-row norm error compared with ``norm_tolerance``: |‖q‖-1|, or |v|²-1 for ``xyz``."""
    sq = np.einsum("ij,ij->i", cols, cols)
    if order == "xyz":
        return sq - 1.0  # only |v|² > 1 is impossible; w absorbs the rest
    return np.abs(np.sqrt(sq) - 1.0)


#: Order of the checks: a frame that several entries read (several quantities of one message,
#: one entry per multiplexer value) is rejected for the reason of the entry that got furthest.
CHECK_ORDER: tuple[Reason, ...] = (
    Reason.NOT_DATA_FRAME,
    Reason.WRONG_LENGTH,
    Reason.MUX_UNMAPPED,
    Reason.CHECKSUM,
    Reason.COUNTER_REPEAT,
    Reason.COUNTER_JUMP,
    Reason.NON_FINITE,
    Reason.OUT_OF_RANGE,
    Reason.QUATERNION_NORM,
    Reason.NO_COMPANION,
    Reason.FLAGGED_INVALID,
    Reason.SENSOR_TIME_IMPLAUSIBLE,
    Reason.TIMESTAMP_BACKWARDS,
)
_RANK = {r: k for k, r in enumerate(CHECK_ORDER)}

#: Offsets (sensor − bus time) of the latest frames kept to judge the next batch's: an odd
#: number large enough that a burst of a few garbage stamps stays a minority.
CLOCK_MEMORY = 15
_ACCEPTED = -1


@dataclass
class _Pass:
    """One entry's checks over the frames of its frame id (positions align with `idx`)."""

    mm: MessageMapping
    idx: np.ndarray
    code: np.ndarray  # -1 accepted, else rank in CHECK_ORDER
    calls: list[tuple[int, np.ndarray, Callable[[int], str]]]  # (rank, positions, detail)
    values: dict[str, np.ndarray]
    times: np.ndarray

    @property
    def alive(self) -> np.ndarray:
        return self.code == _ACCEPTED


@dataclass
class _Tail:
    """Last accepted companion frame of earlier batches."""

    time: float
    values: dict[str, float]
    serial: int
    position: int  # in the stream of all frames decoded by this Decoder


@dataclass
class _ClockState:
    """Sensor-time unwrap and plausibility state of one entry."""

    last_raw: float | None = None
    wraps: int = 0
    recent: np.ndarray = field(default_factory=lambda: np.empty(0))


class Decoder:
    """Stateful decoder: counters, timestamps, companion frames and sensor clocks carry over
    from one batch to the next.

    Parameters
    ----------
    mapping : Mapping

    Examples
    --------
    >>> dec = Decoder(default_mapping())            # doctest: +SKIP
    >>> result = dec.decode(batch)                  # doctest: +SKIP
    >>> print(result.report)                        # doctest: +SKIP
    """

    def __init__(self, mapping: Mapping) -> None:
        self.mapping = mapping
        self._last_counter: dict[str, int] = {}
        self._last_time: dict[str, float] = {}
        self._tails: dict[str, _Tail] = {}
        self._serials: dict[str, int] = {}
        self._used: dict[tuple[str, str], int] = {}
        self._clocks: dict[str, _ClockState] = {}
        self._last_position: dict[str, int] = {}
        self._seen = 0  # frames of earlier batches: stream position of this batch's first

    def reset(self) -> None:
        """Forget counters, timestamps, companions and clocks (e.g. between unrelated logs)."""
        for d in (
            self._last_counter,
            self._last_time,
            self._tails,
            self._serials,
            self._used,
            self._clocks,
            self._last_position,
        ):
            d.clear()
        self._seen = 0

    def decode(self, batch: FrameBatch) -> DecodeResult:
        """Decode one batch of frames.

        Returns
        -------
        DecodeResult
            Samples of every mapped message (empty containers when none) and the report of
            this batch; ``report.read == len(batch) + len(batch.problems)``.
        """
        result = DecodeResult()
        report = result.report
        report.read = len(batch) + len(batch.problems)
        report.add_read_problems(batch.problems, batch.warnings)
        keys = frame_key(batch.arbitration_id, batch.is_extended)
        order = np.argsort(keys, kind="stable")  # stable: each id's frames stay in order
        sk = keys[order]
        uniq, starts = np.unique(sk, return_index=True)
        ends = np.append(starts[1:], sk.size)[: starts.size]
        # (entries or None for an unknown id, frame indices), in frame-key order
        plan: list[tuple[tuple[MessageMapping, ...] | None, np.ndarray]] = [
            (self.mapping.entries_by_key.get(key), order[a:b])
            for key, a, b in zip(uniq.tolist(), starts.tolist(), ends.tolist(), strict=True)
        ]
        passes: dict[int, _Pass] = {}
        # Companion readers first: entries that join them need their accepted frames.
        for joined in (False, True):
            for entries, idx in plan:
                for mm in entries or ():
                    if bool(mm.companions) == joined:
                        passes[id(mm)] = self._check(mm, batch, idx, passes, report)
        for mm in self.mapping.companion_readers.values():
            if id(mm) in passes:
                self._remember_companions(mm, passes[id(mm)])
        for entries, idx in plan:
            if entries is not None:
                self._account([passes[id(mm)] for mm in entries], batch, result)
                continue
            i0 = idx[0]
            report.add_rejection(
                hex_id(int(batch.arbitration_id[i0]), bool(batch.is_extended[i0])),
                Reason.UNKNOWN_ID,
                idx.size,
                [(batch.location(i), f"{int(batch.length[i])} bytes") for i in idx[:MAX_EXAMPLES]],
            )
        for mm in self.mapping.messages.values():
            ps = passes.get(id(mm))
            if ps is None:
                empty = {s: np.empty(0) for s in (*mm.layouts, *mm.companions)}
                build_outputs(mm, np.empty(0), empty, result)
                result.receive_times[mm.name] = np.empty(0)
            else:
                keep = ps.alive
                result.receive_times[mm.name] = batch.timestamps[ps.idx[keep]]
                build_outputs(
                    mm, ps.times[keep], {s: v[keep] for s, v in ps.values.items()}, result
                )
        self._seen += len(batch)
        report.check()
        return result

    # -- accounting ------------------------------------------------------------------------

    @staticmethod
    def _account(group: list[_Pass], batch: FrameBatch, result: DecodeResult) -> None:
        """Count each frame once: decoded if any entry used it, else the furthest reason."""
        report = result.report
        name = group[0].mm.message_name
        idx = group[0].idx
        if len(group) == 1:
            final = group[0].code
        else:
            codes = np.stack([p.code for p in group])
            used = (codes == _ACCEPTED).any(axis=0)
            final = np.where(used, _ACCEPTED, codes.max(axis=0))
            for p in group:
                # another multiplexer value is not a loss: the frame is not this entry's
                lost = used & (p.code != _ACCEPTED) & (p.code != _RANK[Reason.MUX_UNMAPPED])
                partial = p.code[lost]
                for rank, n in zip(*np.unique(partial, return_counts=True), strict=True):
                    result.entry_rejected[(p.mm.name, CHECK_ORDER[int(rank)])] += int(n)
        report.decoded[name] += int(np.count_nonzero(final == _ACCEPTED))
        for rank in np.unique(final[final != _ACCEPTED]).tolist():
            examples: list[tuple[str, str]] = []
            taken: set[int] = set()
            for p in group:
                for r, bad, detail in p.calls:
                    if r != rank or len(examples) >= MAX_EXAMPLES:
                        continue
                    for j in bad[final[bad] == rank][:MAX_EXAMPLES].tolist():
                        if j not in taken and len(examples) < MAX_EXAMPLES:
                            taken.add(j)
                            examples.append((batch.location(idx[j]), detail(j)))
            report.add_rejection(
                name, CHECK_ORDER[rank], int(np.count_nonzero(final == rank)), examples
            )

    # -- one entry's checks ------------------------------------------------------------------

    def _check(
        self,
        mm: MessageMapping,
        batch: FrameBatch,
        idx: np.ndarray,
        passes: dict[int, _Pass],
        report: DecodeReport,
    ) -> _Pass:
        code = np.full(idx.size, _ACCEPTED, dtype=np.int64)
        calls: list[tuple[int, np.ndarray, Callable[[int], str]]] = []

        def reject(mask: np.ndarray, reason: Reason, detail) -> None:
            bad = np.flatnonzero(mask & (code == _ACCEPTED))
            if bad.size:
                rank = _RANK[reason]
                code[bad] = rank
                calls.append((rank, bad, detail))

        flags = batch.is_remote[idx] | batch.is_error[idx]
        reject(
            flags,
            Reason.NOT_DATA_FRAME,
            lambda j: "remote frame" if batch.is_remote[idx[j]] else "error frame",
        )
        lengths = batch.length[idx]
        reject(
            lengths != mm.length,
            Reason.WRONG_LENGTH,
            lambda j: f"{int(lengths[j])} bytes, DBC says {mm.length}",
        )
        if mm.length > batch.data.shape[1]:
            # Classic-width batch, FD message: every frame was rejected above.
            data = np.zeros((idx.size, mm.length), dtype=np.uint8)
        else:
            data = batch.data[idx]

        if mm.mux_values is not None:
            mux = extract_physical(data, mm.layouts[mm.multiplexer])
            mapped = sorted(
                {v for e in self.mapping.entries_by_key[mm.key] for v in e.mux_values or ()}
            )
            reject(
                ~np.isin(mux, list(mm.mux_values)),
                Reason.MUX_UNMAPPED,
                lambda j: f"{mm.multiplexer}={int(mux[j])}, mapped: {mapped}",
            )

        if mm.checksum is not None:
            lay = mm.layouts[mm.checksum]
            got = data[:, lay.first_byte]
            want = e2e_crc_rows(data, mm.length, lay.first_byte, mm.crc_data_id)
            reject(
                got != want,
                Reason.CHECKSUM,
                lambda j: f"CRC 0x{int(got[j]):02X}, expected 0x{int(want[j]):02X}",
            )

        if mm.counter is not None:
            self._check_counter(mm, data, code, reject, report)

        values = {
            s: extract_physical(data, lay) for s, lay in mm.layouts.items() if s != mm.checksum
        }
        for s in mm.checked_signals:
            v = values[s]
            reject(~np.isfinite(v), Reason.NON_FINITE, lambda j, s=s, v=v: f"{s}={float(v[j])}")
        for s in mm.checked_signals:
            lay, v = mm.layouts[s], values[s]
            if lay.minimum is None and lay.maximum is None:
                continue
            lo = -np.inf if lay.minimum is None else lay.minimum
            hi = np.inf if lay.maximum is None else lay.maximum
            reject(
                (v < lo) | (v > hi),
                Reason.OUT_OF_RANGE,
                lambda j, s=s, v=v, lo=lo, hi=hi: f"{s}={float(v[j])!r} outside [{lo}, {hi}]",
            )
        if mm.quaternion_order is not None:
            cols = np.stack([values[s] for s in mm.signals], axis=1)
            err = np.zeros(idx.size)
            ok = np.isfinite(cols).all(axis=1)
            err[ok] = quaternion_norm_error(cols[ok], mm.quaternion_order)
            what = "|v|² - 1" if mm.quaternion_order == "xyz" else "|‖q‖ - 1|"
            reject(
                err > mm.norm_tolerance,
                Reason.QUATERNION_NORM,
                lambda j: f"{what} = {err[j]:.3g} > {mm.norm_tolerance:g}",
            )

        bus_t = batch.timestamps[idx]
        if mm.companions:
            self._join(mm, idx, bus_t, code, values, reject, passes)

        for s, accepted_values in mm.valid:
            v = values[s]
            bad = v == 0 if accepted_values is None else ~np.isin(v, list(accepted_values))
            want = "non-zero" if accepted_values is None else sorted(accepted_values)
            reject(
                bad, Reason.FLAGGED_INVALID, lambda j, s=s, v=v, w=want: f"{s}={v[j]:g}, valid: {w}"
            )

        if mm.sensor_time is not None:
            times = self._sensor_times(
                mm, values[mm.sensor_time] * mm.sensor_time_scale, bus_t, code, reject
            )
        else:
            times = bus_t
        live = np.flatnonzero(code == _ACCEPTED)
        if live.size:
            tl = times[live]
            last_t = self._last_time.get(mm.name, -np.inf)
            prevmax = np.maximum.accumulate(np.concatenate([[last_t], tl[:-1]]))
            back = np.zeros(idx.size, dtype=bool)
            back[live] = tl < prevmax
            pos = np.full(idx.size, -1)
            pos[live] = np.arange(live.size)
            reject(
                back,
                Reason.TIMESTAMP_BACKWARDS,
                lambda j: f"t={float(tl[pos[j]])!r} s after {float(prevmax[pos[j]])!r} s",
            )
            self._last_time[mm.name] = float(max(last_t, tl.max()))
        return _Pass(mm, idx, code, calls, values, times)

    def _check_counter(self, mm, data, code, reject, report: DecodeReport) -> None:
        live = np.flatnonzero(code == _ACCEPTED)
        if not live.size:
            return
        n = code.size
        c = extract_physical(data[live], mm.layouts[mm.counter]).astype(np.int64)
        last = self._last_counter.get(mm.name)
        prev = np.concatenate([[last if last is not None else -1], c[:-1]])
        delta = (c - prev) % mm.counter_modulus
        if last is None:
            delta[0] = 1  # first frame ever: nothing to compare with
        self._last_counter[mm.name] = int(c[-1])
        lost = int(np.sum(delta[delta > 1] - 1))
        if lost:
            report.frames_lost[mm.name] += lost
        rep = np.zeros(n, dtype=bool)
        rep[live] = delta == 0
        jump = np.zeros(n, dtype=bool)
        jump[live] = delta > mm.max_counter_delta
        pos = np.full(n, -1)
        pos[live] = np.arange(live.size)
        reject(rep, Reason.COUNTER_REPEAT, lambda j: f"counter {int(c[pos[j]])} again")
        reject(
            jump,
            Reason.COUNTER_JUMP,
            lambda j: (
                f"counter {int(prev[pos[j]])} -> {int(c[pos[j]])} "
                f"({int(delta[pos[j]]) - 1} frames lost)"
            ),
        )

    # -- companions ----------------------------------------------------------------------------

    def _companion_frames(self, msg: str, passes: dict[int, _Pass], names: list[str]):
        """Accepted frames of companion message `msg`: tail of earlier batches, then this one.

        Returns stream positions (frames decoded before this batch + batch index), bus times,
        serial numbers and the values of `names`.
        """
        reader = self.mapping.companion_readers[msg]
        tail = self._tails.get(msg)
        ps = passes.get(id(reader))
        base = self._serials.get(msg, 0)
        pos, times, serial = [], [], []
        vals: dict[str, list] = {s: [] for s in names}
        if tail is not None:
            pos.append(np.array([tail.position]))
            times.append(np.array([tail.time]))
            serial.append(np.array([tail.serial]))
            for s in names:
                vals[s].append(np.array([tail.values[s]]))
        if ps is not None:
            keep = ps.alive
            pos.append(self._seen + ps.idx[keep])
            times.append(ps.times[keep])
            serial.append(base + np.arange(int(keep.sum())))
            for s in names:
                vals[s].append(ps.values[s][keep])
        cat = lambda parts, dt: np.concatenate(parts) if parts else np.empty(0, dt)  # noqa: E731
        return (
            cat(pos, np.int64),
            cat(times, float),
            cat(serial, np.int64),
            {s: cat(v, float) for s, v in vals.items()},
        )

    def _join(self, mm, idx, bus_t, code, values, reject, passes) -> None:
        """Companion signals from the latest fresh, unused companion frame of this cycle.

        The companion frame must come after the previous frame of this frame id (any status:
        a frame of an earlier cycle never pairs), be at most `join_max_age` older, not have
        served an earlier frame, and, with `join_counter`, carry the same counter value.
        """
        position = self._seen + idx  # stream positions of this frame id's frames
        previous = np.concatenate([[self._last_position.get(mm.name, -1)], position[:-1]])
        if idx.size:
            self._last_position[mm.name] = int(position[-1])
        for msg in mm.companion_messages:
            refs = [r for r, (m, _) in mm.companions.items() if m == msg]
            names = [mm.companions[r][1] for r in refs]
            reader = self.mapping.companion_readers[msg]
            if mm.join_counter:
                names.append(reader.counter)
            cpos, ct, cserial, cvals = self._companion_frames(msg, passes, names)
            live = np.flatnonzero(code == _ACCEPTED)
            n = code.size
            k = np.searchsorted(cpos, position[live], side="left") - 1
            have = k >= 0
            kk = np.where(have, k, 0)
            cp = cpos[kk] if cpos.size else np.full(live.size, -1)
            this_cycle = have & (cp > previous[live])
            age = np.where(have, bus_t[live] - ct[kk] if ct.size else np.inf, np.inf)
            fresh = this_cycle & (np.abs(age) <= mm.join_max_age)
            ser = np.where(fresh, cserial[kk] if cserial.size else -1, -1)
            last_used = self._used.get((mm.name, msg), -1)
            # a companion frame serves one frame: the first that picks it
            earlier = np.maximum.accumulate(np.concatenate([[last_used], ser[:-1]]))
            unused = fresh & (ser > earlier)
            ok = unused.copy()
            theirs = mine = None
            if mm.join_counter:
                theirs = cvals[reader.counter][kk] if cpos.size else np.zeros(live.size)
                mine = values[mm.counter][live]
                ok &= theirs == mine
            why_code = np.zeros(n, dtype=np.int64)  # detail of each rejected frame
            why_code[live] = np.select(
                [~have, ~this_cycle, ~(np.abs(age) <= mm.join_max_age), ~unused, ~ok],
                [1, 2, 3, 4, 5],
                0,
            )
            lived = np.full(n, -1)
            lived[live] = np.arange(live.size)

            def why(j, msg=msg, why_code=why_code, lived=lived, age=age, t=theirs, m=mine):
                c, i = why_code[j], lived[j]
                if c == 1:
                    return f"no {msg} frame before it"
                if c == 2:
                    return f"no {msg} frame since the previous {mm.message_name} frame"
                if c == 3:
                    return f"latest {msg} frame {age[i]:.3g} s old > {mm.join_max_age:g} s"
                if c == 4:
                    return f"latest {msg} frame already used by an earlier frame"
                return f"latest {msg} frame has counter {int(t[i])}, this frame {int(m[i])}"

            bad = np.zeros(n, dtype=bool)
            bad[live] = ~ok
            reject(bad, Reason.NO_COMPANION, why)
            if ok.any():
                self._used[(mm.name, msg)] = int(ser[ok].max())
            for ref, name in zip(refs, names, strict=False):
                v = np.full(n, np.nan)
                v[live[ok]] = cvals[name][kk[ok]]
                values[ref] = v

    def _remember_companions(self, reader: MessageMapping, ps: _Pass) -> None:
        keep = np.flatnonzero(ps.alive)
        msg = reader.message_name
        base = self._serials.get(msg, 0)
        self._serials[msg] = base + keep.size
        if keep.size:
            j = keep[-1]
            self._tails[msg] = _Tail(
                float(ps.times[j]),
                {s: float(v[j]) for s, v in ps.values.items()},
                base + keep.size - 1,
                self._seen + int(ps.idx[j]),
            )

    # -- sensor time -----------------------------------------------------------------------------

    def _sensor_times(self, mm, raw, bus_t, code, reject) -> np.ndarray:
        """Unwrapped sensor times (s); implausible ones (offset to bus time) rejected."""
        st = self._clocks.setdefault(mm.name, _ClockState())
        times = np.array(raw, dtype=float)
        live = np.flatnonzero(code == _ACCEPTED)
        if not live.size:
            return times
        r = times[live]
        if mm.sensor_time_wrap is not None:
            period = mm.sensor_time_wrap
            prev = np.concatenate([[r[0] if st.last_raw is None else st.last_raw], r[:-1]])
            step = r - prev
            turns = (step < -period / 2).astype(np.int64) - (step > period / 2).astype(np.int64)
            n = st.wraps + np.cumsum(turns)
            st.last_raw, st.wraps = float(r[-1]), int(n[-1])
            times[live] = r + n * period
        offset = times[live] - bus_t[live]
        # reference: median offset of this batch's frames and the last few before it, so a
        # lone garbage stamp cannot move it and a wrong start heals within a few frames
        pool = np.concatenate([st.recent, offset])
        ref = float(np.median(pool))
        st.recent = pool[-CLOCK_MEMORY:]
        off = np.full(code.size, np.nan)
        off[live] = offset
        bad = np.zeros(code.size, dtype=bool)
        bad[live] = np.abs(offset - ref) > mm.sensor_time_max_skew
        reject(
            bad,
            Reason.SENSOR_TIME_IMPLAUSIBLE,
            lambda j: (
                f"sensor time {times[j]!r} s is {off[j] - ref:+.6g} s off the bus clock"
                f" (max_skew {mm.sensor_time_max_skew:g} s)"
            ),
        )
        return times


def decode_frames(batch: FrameBatch, mapping: Mapping) -> DecodeResult:
    """Decode one batch with a fresh :class:`Decoder` (logs: the whole file at once)."""
    return Decoder(mapping).decode(batch)
