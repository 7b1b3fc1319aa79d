"""Benchmark: vectorised decoding vs per-frame cantools decoding, and log reading speed.

Run: ``python tests/bench/bench_decode.py [--frames 1000000] [--baseline-frames 100000]``

Prints, side by side in one process:
* reading a candump .log, a .blf and a .asc written by python-can into a FrameBatch (compiled
  text readers; python-can's reader for .blf) — see tests/bench/bench_read.py for the reading
  benchmark against python-can's bare readers,
* decoding the same frames with :func:`ingest.decode_frames` (numpy fast path) and with the
  per-frame cantools reference (baseline; timed on a subset and scaled per frame).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from fusion import OrientationSamples
from ingest import decode_frames, default_mapping, read_log
from ingest._reference import decode_frames_reference
from replay.encode import encode_orientations, encode_vectors, merge_batches


def make_batch(n_frames: int, fd: bool):
    mapping = default_mapping(fd)
    p = "FD_" if fd else ""
    n = n_frames // 4
    rng = np.random.default_rng(0)
    t = np.arange(n) * 1e-3
    rot = Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.3)
    w = rng.normal(size=(n, 3)) * 0.5
    ori = OrientationSamples(t, rot)
    batch = merge_batches(
        [
            encode_orientations(ori, mapping, p + "IMU_QUAT"),
            encode_orientations(ori, mapping, p + "CAM_POSE"),
            encode_vectors(t, w, mapping, p + "IMU_RATE"),
            encode_vectors(t, w, mapping, p + "SMO_RATE"),
        ]
    )
    return mapping, batch


def timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--baseline-frames", type=int, default=100_000)
    ap.add_argument("--read-frames", type=int, default=200_000)
    ap.add_argument("--fd", action="store_true")
    a = ap.parse_args()
    mapping, batch = make_batch(a.frames, a.fd)
    n = len(batch)
    mb = batch.nbytes_payload / 1e6
    _, t_fast = timed(decode_frames, batch, mapping)
    sub = make_batch(a.baseline_frames, a.fd)[1]
    ref, t_ref = timed(decode_frames_reference, sub, mapping)
    # same frames → same values (checked on the subset)
    check = decode_frames(sub, mapping)
    assert np.array_equal(check.rates["gyro"].rates, ref.rates["gyro"].rates)
    per_fast, per_ref = t_fast / n, t_ref / len(sub)
    print(f"decode  {'frames':>9} {'s':>8} {'frames/s':>12} {'MB/s':>8}")
    print(f"fast    {n:>9} {t_fast:8.3f} {n / t_fast:12.0f} {mb / t_fast:8.2f}")
    sub_mb = sub.nbytes_payload / 1e6
    print(f"cantools{len(sub):>9} {t_ref:8.3f} {len(sub) / t_ref:12.0f} {sub_mb / t_ref:8.2f}")
    print(f"speed-up fast / per-frame cantools: {per_ref / per_fast:.1f}x")
    # Reading into a FrameBatch (first read of a text format loads the compiled kernels).
    rb = make_batch(a.read_frames, a.fd)[1]
    msgs = rb.to_messages()
    with tempfile.TemporaryDirectory() as d:
        for suffix in (".log", ".blf", ".asc"):
            path = Path(d) / f"bench{suffix}"
            with can.Logger(str(path)) as w:
                for m in msgs:
                    w.on_message_received(m)
            size = path.stat().st_size / 1e6
            got, t_read = timed(read_log, path)
            assert len(got) == len(msgs)
            print(
                f"read {suffix:<5} {len(got):>9} frames {t_read:8.3f} s "
                f"{len(got) / t_read:12.0f} frames/s {size / t_read:8.2f} MB/s (file {size:.1f} MB)"
            )


if __name__ == "__main__":
    main()
