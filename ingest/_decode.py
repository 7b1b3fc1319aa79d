"""Decoding frames into sample containers, with full accounting.

Fast path: frames are grouped by arbitration id, and each id's payloads are decoded at once
from the ``(N, W)`` uint8 payload array (:mod:`ingest._bits`) — no cantools call per frame.
Every frame ends up either in the output or in the :class:`DecodeReport` under one
:class:`Reason` (checks in the order of :class:`Reason`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples, RateSamples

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
    extras : dict of str to dict of str to ndarray
        By message name: ``"times"`` and every extra signal's physical values, shape (N,).
    report : DecodeReport
    """

    orientations: dict[str, OrientationSamples] = field(default_factory=dict)
    rates: dict[str, RateSamples] = field(default_factory=dict)
    accelerations: dict[str, AccelerationSamples] = field(default_factory=dict)
    extras: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    report: DecodeReport = field(default_factory=DecodeReport)

    @staticmethod
    def concatenate(results: list[DecodeResult]) -> DecodeResult:
        """Join results of consecutive batches (same mapping) in order; reports merged."""
        out = DecodeResult()
        for r in results:
            out.report.merge(r.report)
        for attr in ("orientations", "rates", "accelerations"):
            keys = dict.fromkeys(k for r in results for k in getattr(r, attr))
            for k in keys:
                parts = [getattr(r, attr)[k] for r in results if k in getattr(r, attr)]
                t = np.concatenate([p.times for p in parts])
                if attr == "orientations":
                    rots = Rotation.concatenate([p.rotations for p in parts])
                    getattr(out, attr)[k] = OrientationSamples(t, rots, k)
                elif attr == "rates":
                    w = np.concatenate([p.rates for p in parts])
                    getattr(out, attr)[k] = RateSamples(t, w, k)
                else:
                    a = np.concatenate([p.accelerations for p in parts])
                    getattr(out, attr)[k] = AccelerationSamples(t, a, k)
        for name in dict.fromkeys(k for r in results for k in r.extras):
            parts = [r.extras[name] for r in results if name in r.extras]
            out.extras[name] = {s: np.concatenate([p[s] for p in parts]) for s in parts[0]}
        return out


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
    if mm.family == "orientation":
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
        result.orientations[mm.source] = OrientationSamples(times, rot_v, mm.source)
    elif mm.family in ("rate", "acceleration"):
        cols = (
            np.stack([values[s] for s in mm.signals], axis=1) * mm.unit_scale
            if times.size
            else np.empty((0, 3))
        )
        vec = mm.mounting.apply(cols) if times.size else cols
        if mm.family == "rate":
            result.rates[mm.source] = RateSamples(times, vec, mm.source)
        else:
            result.accelerations[mm.source] = AccelerationSamples(times, vec, mm.source)
    if mm.extra_signals:
        ex = {"times": times}
        ex.update({s: values[s] for s in mm.extra_signals})
        result.extras[mm.name] = ex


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


class Decoder:
    """Stateful decoder: counters and timestamps carry over from one batch to the next.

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

    def reset(self) -> None:
        """Forget counters and timestamps (e.g. between unrelated logs)."""
        self._last_counter.clear()
        self._last_time.clear()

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
        seen = set()
        for key, a, b in zip(uniq.tolist(), starts.tolist(), ends.tolist(), strict=True):
            idx = order[a:b]
            mm = self.mapping.by_key.get(key)
            if mm is None:
                ext = bool(key >> 31)
                name = hex_id(key & 0x1FFFFFFF, ext)
                report.add_rejection(
                    name,
                    Reason.UNKNOWN_ID,
                    idx.size,
                    [
                        (batch.location(i), f"{int(batch.length[i])} bytes")
                        for i in idx[:MAX_EXAMPLES]
                    ],
                )
                continue
            seen.add(mm.name)
            self._decode_message(mm, batch, idx, result)
        for mm in self.mapping.messages.values():
            if mm.name not in seen:
                build_outputs(mm, np.empty(0), {s: np.empty(0) for s in mm.layouts}, result)
        report.check()
        return result

    def _decode_message(
        self, mm: MessageMapping, batch: FrameBatch, idx: np.ndarray, result: DecodeResult
    ) -> None:
        report = result.report
        alive = np.ones(idx.size, dtype=bool)

        def reject(mask: np.ndarray, reason: Reason, detail) -> None:
            bad = np.flatnonzero(mask & alive)
            if bad.size:
                report.add_rejection(
                    mm.name,
                    reason,
                    bad.size,
                    [(batch.location(idx[j]), detail(j)) for j in bad[:MAX_EXAMPLES]],
                )
                alive[bad] = False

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
            live = np.flatnonzero(alive)
            if live.size:
                c = extract_physical(data[live], mm.layouts[mm.counter]).astype(np.int64)
                last = self._last_counter.get(mm.name)
                prev = np.concatenate([[last if last is not None else -1], c[:-1]])
                delta = (c - prev) % mm.counter_modulus
                if last is None:
                    delta[0] = 1  # first frame ever: nothing to compare with
                self._last_counter[mm.name] = int(c[-1])
                lost = int(np.sum(delta[delta > 1] - 1))
                if lost:
                    result.report.frames_lost[mm.name] += lost
                rep = np.zeros(idx.size, dtype=bool)
                rep[live] = delta == 0
                jump = np.zeros(idx.size, dtype=bool)
                jump[live] = delta > mm.max_counter_delta
                pos = np.full(idx.size, -1)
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

        if mm.sensor_time is not None:
            times = values[mm.sensor_time] * mm.sensor_time_scale
        else:
            times = batch.timestamps[idx]
        live = np.flatnonzero(alive)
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

        keep = np.flatnonzero(alive)
        report.decoded[mm.name] += keep.size
        build_outputs(mm, times[keep], {s: v[keep] for s, v in values.items()}, result)


def decode_frames(batch: FrameBatch, mapping: Mapping) -> DecodeResult:
    """Decode one batch with a fresh :class:`Decoder` (logs: the whole file at once)."""
    return Decoder(mapping).decode(batch)
