"""Benchmark: reading text CAN logs, ``ingest.read_log`` vs python-can's bare readers.

Run: ``python tests/bench/bench_read.py [--frames 300000] [--formats .log .asc .csv .trc]``

For each format a log of the shipped message set (IMU quaternion, camera pose, gyro and
smoother rates, classic CAN) is written by python-can's own writer; then, side by side in
one process, best of `--repeat` runs each:

* python-can's bare reader: ``list(can.LogReader(path))`` (messages, no accounting);
* ``ingest.read_log``: arrays with full accounting (every line a frame, header/blank line or
  a counted problem; timestamp checks);
* ``ingest.decode_log``: read + decode end to end.

The first call compiles the numba kernels (``cache=True``: once per installation); a warm-up
read keeps that out of the figures and its time is printed separately.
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
from ingest import decode_log, default_mapping, read_log
from replay.encode import encode_orientations, encode_vectors, merge_batches


def make_batch(n_frames: int):
    mapping = default_mapping(False)
    n = n_frames // 4
    rng = np.random.default_rng(0)
    t = 1.0 + np.arange(n) * 1e-3
    rot = Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.3)
    w = rng.normal(size=(n, 3)) * 0.5
    ori = OrientationSamples(t, rot)
    return merge_batches(
        [
            encode_orientations(ori, mapping, "IMU_QUAT"),
            encode_orientations(ori, mapping, "CAM_POSE"),
            encode_vectors(t, w, mapping, "IMU_RATE"),
            encode_vectors(t, w, mapping, "SMO_RATE"),
        ]
    )


def best(fn, repeat: int) -> tuple[object, float]:
    out, dt = None, float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        dt = min(dt, time.perf_counter() - t0)
    return out, dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300_000)
    ap.add_argument("--formats", nargs="+", default=[".log", ".asc", ".csv", ".trc"])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    batch = make_batch(a.frames)
    msgs = batch.to_messages()
    n = len(msgs)
    print(f"{n} frames per log, best of {a.repeat}")
    print(
        f"{'format':<6} {'MB':>6} {'python-can f/s':>15} {'read_log f/s':>13} {'ratio':>6}"
        f" {'read+decode f/s':>16}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in a.formats:
            path = Path(tmp) / f"drive{suffix}"
            with can.Logger(str(path)) as w:
                for m in msgs:
                    w.on_message_received(m)
            t0 = time.perf_counter()
            read_log(path)  # warm-up: numba kernels load (or compile) here
            warm = time.perf_counter() - t0
            ref, t_ref = best(lambda p=path: list(can.LogReader(str(p))), a.repeat)
            got, t_fast = best(lambda p=path: read_log(p), a.repeat)
            res, t_dec = best(lambda p=path: decode_log(p), a.repeat)
            assert len(ref) == len(got) == n and not got.problems, (len(ref), len(got))
            res.report.check()
            assert res.report.n_decoded == n
            mb = path.stat().st_size / 1e6
            print(
                f"{suffix:<6} {mb:6.1f} {n / t_ref:15.0f} {n / t_fast:13.0f}"
                f" {t_ref / t_fast:5.1f}x {n / t_dec:16.0f}   (first read {warm:.2f} s)"
            )


if __name__ == "__main__":
    main()
