"""Throughput and latency of the live pipeline on the virtual bus (1 kHz IMU + 200 Hz gyro +
30 Hz camera, city drive), side by side with a decode-only baseline in the same run.

Run: python tests/bench/bench_live.py [--duration 20] [--speeds 10 20 40]

For every speed the player replays the drive in a thread and, in another thread, either the
full pipeline (decode → streaming smoother → publish SMO_* frames) or the baseline (BusReader
decode only) reads the bus. Printed per run: achieved replay speed, frames read, busy fraction
(``speed / busy`` ≈ highest sustainable speed), and latency (publication − sample wall time)
median / p95 / max against the limit window/speed + 50 ms.
"""

import argparse
import threading
import time
import uuid

import can

from ingest import BusReader, default_mapping
from replay import Player
from replay.live import LivePipeline
from replay.validate import drive_frames


def run(messages, speed, full):
    ch = f"bench-{uuid.uuid4().hex[:6]}"
    pb, lb = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    mapping = default_mapping()
    out = {}
    if full:
        pipe = LivePipeline(lb, mapping, speed=speed, time_origin=messages[0].timestamp)
        pipe.warm_up()
        th = threading.Thread(target=lambda: out.update(s=pipe.run(idle_timeout=1.0)))
    else:
        reader = BusReader(lb, mapping, timeout=0.01, batch_size=200)

        def base():
            t0 = 0.0
            last = 0.0
            for _ in reader.batches(idle_timeout=1.0):
                w = time.perf_counter()
                t0 = t0 or w
                last = w
            out.update(frames=reader.frames, span=last - t0)

        th = threading.Thread(target=base)
    th.start()
    time.sleep(0.3)
    ps = Player(pb, speed=speed, spin_margin=0.0).play(messages)
    th.join()
    pb.shutdown()
    lb.shutdown()
    return ps, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--speeds", type=float, nargs="+", default=[10.0, 20.0, 40.0])
    args = ap.parse_args()
    _, _, messages = drive_frames(args.duration, 0, "city")
    print(f"{len(messages)} frames, {args.duration:.0f} s drive "
          f"({len(messages) / args.duration:.0f} frames/s real time)")  # fmt: skip
    for speed in args.speeds:
        ps, base = run(messages, speed, full=False)
        print(f"  ×{speed:<4g} baseline decode-only: player ×{ps.achieved_speed:.1f}, "
              f"read {base['frames']}/{ps.sent} frames, lateness p95 "
              f"{ps.lateness_p95_ms:.2f} ms")  # fmt: skip
        ps, out = run(messages, speed, full=True)
        s = out["s"]
        lat = s.latency_percentiles()
        limit = 2.0 / speed + 0.05
        print(f"  ×{speed:<4g} live pipeline:        player ×{ps.achieved_speed:.1f}, "
              f"read {s.frames_in}/{ps.sent} frames, busy {100 * s.busy_fraction:.0f} % "
              f"(≈ ×{speed / s.busy_fraction:.0f} sustainable), latency median "
              f"{1e3 * lat['median']:.0f} p95 {1e3 * lat['p95']:.0f} max {1e3 * lat['max']:.0f} ms"
              f" (limit {1e3 * limit:.0f} ms: {'ok' if lat['p95'] < limit else 'EXCEEDED'}), "
              f"{s.estimates_out} estimates")  # fmt: skip


if __name__ == "__main__":
    main()
