"""Fuzzing: arbitrary frames and files never raise anything but documented errors, and the
accounting always adds up."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from log_oracle import message_key

from ingest import (
    Decoder,
    FrameBatch,
    IngestError,
    Reason,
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


# --- fast text readers vs python-can, one mutated line at a time ---------------------------
_HEADERS = {
    ".log": "",
    ".asc": "date Mon Jan 01 00:00:00.000 am 2024\nbase hex  timestamps absolute\n"
    "internal events logged\nBegin Triggerblock Mon Jan 01 00:00:00.000 am 2024\n",
    ".csv": "timestamp,arbitration_id,extended,remote,error,dlc,data\n",
    ".trc": ";$FILEVERSION=2.1\n;$STARTTIME=45000.5\n;$COLUMNS=N,O,T,B,I,d,R,L,D\n",
    ".trc11": ";$FILEVERSION=1.1\n;$STARTTIME=45000.5\n",
}
_SEEDS = {
    ".log": [
        "(1.500000) vcan0 123#DEADBEEF",
        "(1.5) can1 12345678##1AABBCCDDEEFF0011 R",
        "(2.25) vcan0 7FF#R8 T",
        "(3.0) vcan0 20000080#0000000000000008",
    ],
    ".asc": [
        "   0.010000 1  101             Rx   d 8 5C 00 E8 03 30 F8 B8 0B  Length = 1",
        "   2.000000 CANFD   1 Rx      300  Name  1 0 9 12 1 2 3 4 5 6 7 8 9 A B C 102203",
        "   2.510001 2  100x            Tx   r 8  Length = 1704000 BitCount = 145",
        "   2.501010 1 ErrorFrame ECC: 10100010",
    ],
    ".csv": ["1.5,0x123,0,0,0,4,3q2+7w==", "1700000000.25,0x1abcdef,1,0,0,8,AAECAwQFBgc="],
    ".trc": ["      1      2501.000 DT 2      00C8 Tx -  8    09 08 07 06 05 04 03 02"],
    ".trc11": ["     1)     17535.4  Tx     00000100  8  00 11 22 33 44 55 66 77"],
}
_ALPHABET = "0123456789ABCDEFabcdefxXrRT #.,=()-+/;\t"


def _mutate(line: str, edits) -> str:
    s = list(line)
    for pos, op, ch in edits:
        i = int(pos * len(s)) if s else 0
        if op == 0 and s:
            s[min(i, len(s) - 1)] = ch
        elif op == 1:
            s.insert(i, ch)
        elif s:
            del s[min(i, len(s) - 1)]
    return "".join(s)


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.sampled_from(sorted(_SEEDS)),
    st.integers(0, 3),
    st.lists(st.tuples(st.floats(0, 1), st.integers(0, 2), st.sampled_from(_ALPHABET)), max_size=3),
)
def test_fast_readers_read_each_line_as_python_can(tmp_path, kind, which, edits):
    """The compiled kernels accept a line only as python-can reads it; anything else is
    decided by python-can itself (or counted as a problem)."""
    from ingest._log_formats import CANDUMP_PATTERN
    from ingest._logs import LOG_READERS, read_log_table

    seeds = _SEEDS[kind]
    line = _mutate(seeds[which % len(seeds)], edits)
    suffix = ".trc" if kind.startswith(".trc") else kind
    path = tmp_path / f"one{suffix}"
    path.write_text(_HEADERS[kind] + line + "\n")
    table = read_log_table(path)  # never raises
    table.counts.check()
    try:
        with path.open() as f:
            want = [message_key(m) for m in LOG_READERS[suffix].reader(f)]
        raised = False
    except Exception:
        want, raised = [], True
    got = [message_key(m) for m in table.to_messages()]
    if suffix == ".trc" and line.strip().startswith(";"):
        # a comment; python-can parses the last header line as a record when the file has
        # no other line (its header scan returns it): a comment stays a comment here
        assert got == [] and table.problems == []
    elif raised:
        assert got == [] and table.problems
    elif want and not np.isfinite(want[0][0]):
        # checked first: a line whose timestamp python-can reads as inf (e.g. "(1E400)") is
        # reported for its timestamp, whatever else is wrong with it
        assert got == [] and table.problems[0].reason == Reason.NON_FINITE_TIMESTAMP
    elif suffix == ".log" and want and not CANDUMP_PATTERN.match(line.strip()):
        # deliberate: python-can misreads e.g. odd hex digit counts; counted as corrupt
        assert got == [] and table.problems[0].reason == Reason.CORRUPT_RECORD
    else:
        assert got == want
        # the one line is a frame, or exactly one of: problem, header/comment line, blank
        c = table.counts
        other = len(table.problems) + c.header - _HEADERS[kind].count("\n") + c.blank
        assert other == (0 if want else 1)
