"""Fuzzing: arbitrary frames and files never raise anything but documented errors, and the
accounting always adds up."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ingest import (
    Decoder,
    FrameBatch,
    IngestError,
    decode_frames,
    default_mapping,
    read_log,
)
from ingest._reference import decode_frames_reference

MAPPINGS = {False: default_mapping(False), True: default_mapping(True)}
# Ids of the shipped sets (so random frames often hit a mapped message) plus random ones.
KNOWN_IDS = sorted({m.frame_id for mp in MAPPINGS.values() for m in mp.messages.values()})

frame = st.tuples(
    st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x1FFFFFFF)),
    st.booleans(),  # extended
    st.binary(min_size=0, max_size=64),
    st.floats(-1e3, 1e3, allow_nan=False),
    st.booleans(),  # remote
)


def _batch(frames) -> FrameBatch:
    n = len(frames)
    width = 64
    data = np.zeros((n, width), dtype=np.uint8)
    for i, (_, _, payload, _, _) in enumerate(frames):
        data[i, : len(payload)] = np.frombuffer(payload, dtype=np.uint8)
    return FrameBatch(
        timestamps=np.array([f[3] for f in frames], dtype=float),
        arbitration_id=np.array(
            [f[0] if f[1] or f[0] < 0x800 else f[0] & 0x7FF for f in frames], dtype=np.int64
        ),
        is_extended=np.array([f[1] and f[0] >= 0x800 for f in frames], dtype=bool),
        length=np.array([len(f[2]) for f in frames], dtype=np.int64),
        data=data,
        is_remote=np.array([f[4] for f in frames], dtype=bool),
        is_error=np.zeros(n, dtype=bool),
        locations=np.arange(n, dtype=np.int64),
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frame, max_size=40), st.booleans())
def test_random_frames_accounting_adds_up(frames, fd):
    mapping = MAPPINGS[fd]
    batch = _batch(frames)
    res = decode_frames(batch, mapping)
    rep = res.report
    assert rep.read == len(frames) == rep.n_decoded + rep.n_rejected
    # Output sizes agree with the counts.
    n_out = sum(len(o) for o in res.orientations.values()) + sum(len(r) for r in res.rates.values())
    n_out += sum(len(a) for a in res.accelerations.values())
    n_aux = sum(
        len(e["times"]) for k, e in res.extras.items() if mapping.messages[k].family == "auxiliary"
    )
    assert n_out + n_aux == rep.n_decoded
    # The per-frame cantools reference agrees on every count.
    ref = decode_frames_reference(batch, mapping).report
    assert rep.rejected == ref.rejected and rep.decoded == ref.decoded


@settings(max_examples=30, deadline=None)
@given(st.lists(frame, min_size=1, max_size=30), st.integers(1, 5))
def test_split_batches_same_as_one(frames, k):
    """Decoding in chunks (live bus) counts the same as decoding everything at once."""
    mapping = MAPPINGS[False]
    whole = decode_frames(_batch(frames), mapping).report
    dec = Decoder(mapping)
    parts = [dec.decode(_batch(frames[i : i + k])).report for i in range(0, len(frames), k)]
    assert sum(p.read for p in parts) == whole.read
    total = sum((p.rejected for p in parts), start=type(whole.rejected)())
    assert total == whole.rejected


line = st.one_of(
    st.text(alphabet="()0123456789.#ABCDEFabcdefXZ vcan\t-", max_size=40),
    st.builds(
        lambda t, i, d: f"({t:.6f}) vcan0 {i:03X}#{d.hex()}",
        st.floats(0, 1e4, allow_nan=False),
        st.sampled_from([*KNOWN_IDS, 0x7FF]),
        st.binary(max_size=9),
    ),
)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.lists(line, max_size=25), st.sampled_from([".log", ".asc", ".csv", ".trc"]))
def test_random_text_logs_never_raise(tmp_path, lines, suffix):
    path = tmp_path / f"fuzz{suffix}"
    path.write_text("\n".join(lines) + "\n")
    batch = read_log(path)
    res = decode_frames(batch, MAPPINGS[False])
    res.report.check()
    log_rejected = sum(n for (name, _), n in res.report.rejected.items() if name == "(log)")
    assert log_rejected == len(batch.problems)
    if suffix == ".log":  # every non-empty candump line is a frame or a corrupt record
        assert res.report.read == sum(1 for s in lines if s.strip())


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.binary(max_size=400), st.sampled_from([".blf", ".mf4"]))
def test_random_binary_logs_raise_only_documented(tmp_path, blob, suffix):
    path = tmp_path / f"fuzz{suffix}"
    path.write_bytes(blob)
    try:
        batch = read_log(path)
    except IngestError:
        return
    decode_frames(batch, MAPPINGS[False]).report.check()
