"""Writing logs (`ingest.write_log`): the registry's writers, round trips through our readers,
refusals of frames a format cannot store, atomic replacement, exact errors."""

from __future__ import annotations

import importlib.util

import can
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import OrientationSamples
from ingest import (
    LOG_READERS,
    LOG_WRITERS,
    FrameBatch,
    LogFormat,
    LogFormatError,
    default_mapping,
    encode_orientations,
    encode_vectors,
    merge_batches,
    read_log,
    register_log_format,
    write_log,
)

HAVE_ASAMMDF = importlib.util.find_spec("asammdf") is not None


def _drive(n: int = 30) -> FrameBatch:
    mapping = default_mapping()
    rng = np.random.default_rng(11)
    t = 2.0 + np.arange(n) * 0.004  # whole milliseconds: TRC stores ms with 3 decimals
    ori = OrientationSamples(t, Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.3))
    return merge_batches(
        [
            encode_orientations(ori, mapping, "IMU_QUAT"),
            encode_vectors(t, rng.normal(size=(n, 3)) * 0.5, mapping, "IMU_RATE"),
        ]
    )


def _skip_without_writer_dependency(suffix: str) -> None:
    if suffix == ".mf4" and not HAVE_ASAMMDF:
        pytest.skip("python-can's MF4 writer needs asammdf, which is not installed")


def test_readable_formats_share_their_entry_with_the_writers():
    """One LogFormat per format holds its reader and writer: LOG_WRITERS ⊇ LOG_READERS."""
    for suffix, fmt in LOG_READERS.items():
        assert LOG_WRITERS[suffix] is fmt
        assert fmt.writer is not None
    assert {s for s, f in LOG_WRITERS.items() if f.reader is None} == {".db", ".txt"}


@pytest.mark.parametrize("suffix", sorted(LOG_WRITERS))
def test_registered_writer_is_the_one_python_can_uses(tmp_path, suffix):
    """`write_log` writes through can.Logger; the registry must name the class it picks."""
    _skip_without_writer_dependency(suffix)
    writer = can.Logger(tmp_path / f"x{suffix}")
    try:
        assert type(writer) is LOG_WRITERS[suffix].writer
    finally:
        writer.stop()


@pytest.mark.parametrize("suffix", sorted(LOG_READERS))
def test_round_trip_through_our_readers(tmp_path, suffix):
    _skip_without_writer_dependency(suffix)
    batch = _drive()
    path = tmp_path / "sub" / f"drive{suffix}"  # parent folder created
    assert write_log(batch, path) == len(batch)
    back = read_log(path)
    assert len(back) == len(batch)
    np.testing.assert_array_equal(back.arbitration_id, batch.arbitration_id)
    np.testing.assert_array_equal(back.length, batch.length)
    np.testing.assert_array_equal(back.data[:, :8], batch.data[:, :8])
    # .asc stores times relative to the first frame; 1 µs is the coarsest stored resolution
    # (.asc, .log, .trc), plus float rounding.
    np.testing.assert_allclose(
        back.timestamps - back.timestamps[0],
        batch.timestamps - batch.timestamps[0],
        rtol=0,
        atol=1.5e-6,
    )


def test_messages_iterable_and_gz(tmp_path):
    batch = _drive(10)
    path = tmp_path / "drive.log.gz"
    assert write_log(iter(batch.to_messages()), path) == len(batch)
    np.testing.assert_array_equal(read_log(path).arbitration_id, batch.arbitration_id)


def test_unknown_suffix_is_refused_before_anything_is_written(tmp_path):
    path = tmp_path / "drive.xyz"
    known = ", ".join(sorted(LOG_WRITERS))
    with pytest.raises(LogFormatError) as info:
        write_log(_drive(3), path)
    assert str(info.value) == (
        f"no writer for log file {str(path)!r}: suffix '.xyz' is not one of {known}"
    )
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", [".db", ".csv", ".trc"])
def test_fd_frame_refused_where_the_format_cannot_store_it(tmp_path, suffix):
    target = tmp_path / f"out{suffix}"
    target.write_bytes(b"previous")
    frames = [
        can.Message(timestamp=0.0, arbitration_id=1, data=b"\x01"),
        can.Message(timestamp=0.1, arbitration_id=0x12, data=bytes(12), is_fd=True),
    ]
    with pytest.raises(ValueError) as info:
        write_log(frames, target)
    assert str(info.value) == (
        f"Frame 1 (id 0x12) is CAN FD, which the {suffix!r} format cannot store; use .blf, "
        f".asc, .log or .mf4 (path {str(target)!r})"
    )
    assert target.read_bytes() == b"previous"  # untouched
    assert [p.name for p in tmp_path.iterdir()] == [target.name]  # no partial file


def test_remote_frame_refused_in_trc(tmp_path):
    target = tmp_path / "out.trc"
    frames = [can.Message(timestamp=0.0, arbitration_id=0x7, is_remote_frame=True, dlc=2)]
    with pytest.raises(ValueError) as info:
        write_log(frames, target)
    assert str(info.value) == (
        f"Frame 0 (id 0x7) is a remote frame, which the '.trc' format cannot store "
        f"(path {str(target)!r})"
    )
    assert list(tmp_path.iterdir()) == []


def test_register_log_format_puts_each_side_in_its_registry():
    suffix = ".nearcubic-test"
    fmt = LogFormat("test CSV", None, True, writer=can.CSVWriter, writes_fd=False)
    try:
        register_log_format(suffix, fmt)
        assert LOG_WRITERS[suffix] is fmt
        assert suffix not in LOG_READERS
    finally:
        LOG_WRITERS.pop(suffix, None)
        LOG_READERS.pop(suffix, None)
