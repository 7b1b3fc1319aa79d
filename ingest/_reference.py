"""Per-frame reference decoder: one cantools ``decode`` call and plain Python checks per frame.

Slow on purpose; it is the baseline of ``tests/bench/bench_decode.py`` and the oracle the
vectorised :class:`ingest.Decoder` is tested against (same values, same report counts).
"""

from __future__ import annotations

import math

import numpy as np

from ._crc import e2e_crc
from ._decode import CORRUPT_SOURCE, DecodeResult, build_outputs, hex_id
from ._frames import FrameBatch
from ._mapping import Mapping, frame_key
from ._report import Reason

__all__ = ["decode_frames_reference"]


def decode_frames_reference(batch: FrameBatch, mapping: Mapping) -> DecodeResult:
    """Decode `batch` frame by frame with cantools; same semantics as :func:`decode_frames`.

    Covers one entry per frame id without multiplexing, companions or validity signals
    (the shipped message sets); other mappings raise ``ValueError``.
    """
    unsupported = [
        mm.name
        for group in mapping.entries_by_key.values()
        for mm in group
        if len(group) > 1 or mm.companions or mm.mux_values is not None or mm.valid
    ]
    if unsupported:
        raise ValueError(
            "Expected `mapping` without multiplexed, joined or validity-gated entries,"
            f" got {', '.join(unsupported)}"
        )
    result = DecodeResult()
    rep = result.report
    rep.read = len(batch) + len(batch.problems)
    for p in batch.problems:
        rep.add_rejection(CORRUPT_SOURCE, Reason.CORRUPT_RECORD, 1, [(p.location, p.detail)])
    last_counter: dict[str, int] = {}
    last_time: dict[str, float] = {}
    accepted: dict[str, tuple[list, list]] = {m: ([], []) for m in mapping.messages}
    for i in range(len(batch)):
        fid = int(batch.arbitration_id[i])
        ext = bool(batch.is_extended[i])
        mm = mapping.by_key.get(frame_key(fid, ext))
        n = int(batch.length[i])
        loc = batch.location(i)
        if mm is None:
            rep.add_rejection(hex_id(fid, ext), Reason.UNKNOWN_ID, 1, [(loc, f"{n} bytes")])
            continue

        def reject(reason: Reason, detail: str, mm=mm, loc=loc) -> None:
            rep.add_rejection(mm.name, reason, 1, [(loc, detail)])

        if batch.is_remote[i] or batch.is_error[i]:
            reject(Reason.NOT_DATA_FRAME, "remote frame" if batch.is_remote[i] else "error frame")
            continue
        if n != mm.length:
            reject(Reason.WRONG_LENGTH, f"{n} bytes, DBC says {mm.length}")
            continue
        payload = batch.data[i, :n].tobytes()
        sig = mm.message.decode(payload, decode_choices=False, scaling=True)
        if mm.checksum is not None:
            want = e2e_crc(payload, mm.layouts[mm.checksum].first_byte, mm.crc_data_id)
            got = int(sig[mm.checksum])
            if got != want:
                reject(Reason.CHECKSUM, f"CRC 0x{got:02X}, expected 0x{want:02X}")
                continue
        if mm.counter is not None:
            c = int(sig[mm.counter])
            prev = last_counter.get(mm.name)
            last_counter[mm.name] = c
            if prev is not None:
                delta = (c - prev) % mm.counter_modulus
                if delta > 1:
                    rep.frames_lost[mm.name] += delta - 1
                if delta == 0:
                    reject(Reason.COUNTER_REPEAT, f"counter {c} again")
                    continue
                if delta > mm.max_counter_delta:
                    reject(Reason.COUNTER_JUMP, f"counter {prev} -> {c} ({delta - 1} frames lost)")
                    continue
        bad = None
        for s in mm.checked_signals:
            if not math.isfinite(sig[s]):
                bad = (Reason.NON_FINITE, f"{s}={float(sig[s])}")
                break
        if bad is None:
            for s in mm.checked_signals:
                lay = mm.layouts[s]
                lo = -math.inf if lay.minimum is None else lay.minimum
                hi = math.inf if lay.maximum is None else lay.maximum
                if not lo <= sig[s] <= hi:
                    bad = (Reason.OUT_OF_RANGE, f"{s}={float(sig[s])!r} outside [{lo}, {hi}]")
                    break
        if bad is None and mm.quaternion_order is not None:
            sq = sum(float(sig[s]) ** 2 for s in mm.signals)
            err = sq - 1.0 if mm.quaternion_order == "xyz" else abs(math.sqrt(sq) - 1.0)
            if err > mm.norm_tolerance:
                what = "|v|² - 1" if mm.quaternion_order == "xyz" else "|‖q‖ - 1|"
                bad = (Reason.QUATERNION_NORM, f"{what} = {err:.3g} > {mm.norm_tolerance:g}")
        if bad is not None:
            reject(*bad)
            continue
        if mm.sensor_time is not None:
            t = float(sig[mm.sensor_time]) * mm.sensor_time_scale
        else:
            t = float(batch.timestamps[i])
        prev_t = last_time.get(mm.name, -math.inf)
        if t < prev_t:
            reject(Reason.TIMESTAMP_BACKWARDS, f"t={t!r} s after {prev_t!r} s")
            continue
        last_time[mm.name] = t
        rep.decoded[mm.name] += 1
        accepted[mm.name][0].append(t)
        accepted[mm.name][1].append(sig)
    for name, (times, sigs) in accepted.items():
        mm = mapping.messages[name]
        values = {s: np.array([float(d[s]) for d in sigs], dtype=float) for s in mm.layouts}
        build_outputs(mm, np.asarray(times, dtype=float), values, result)
    rep.check()
    return result
