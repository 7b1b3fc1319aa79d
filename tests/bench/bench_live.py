"""Throughput and latency of the live pipeline on the virtual bus, with a decode-only baseline
in the same run (1 kHz IMU + 200 Hz gyro + 30 Hz camera, city drive, ≈ 1230 frames/s).

Run: python tests/bench/bench_live.py [--duration 20] [--speeds 1 20 40] [--repeat 1]

python-can's ``virtual`` bus only connects buses of one process, so the player and the reader
share the GIL and the machine's cores here; wall-clock figures then measure the pair. The
figures the brief asks for are therefore taken apart:

(a) Throughput. ``cost`` = CPU seconds (:func:`time.thread_time`) of the reader's threads per
    second of stream: for the pipeline its decode/smooth/publish thread plus its receive
    thread, for the baseline the one thread that receives and decodes. ``1 / cost`` is the
    highest speed factor it could sustain on a free core. Next to it, measured end to end:
    the speed the player achieved, frames read of frames sent (the virtual bus never drops,
    so a reader that falls behind shows as a growing backlog and latency, not as loss), and
    the largest backlog between receive thread and decoder.
(b) Latency, in stream time: (publication − sample time) mapped to stream seconds
    (= wall latency × speed), median / p95 / max, against one window + 50 ms; and the wall
    processing delay beyond the window (wall latency − window / speed) against 50 ms. The
    final flush (estimates that waited for the end of the stream) is excluded.
"""

import argparse
import threading
import time
import uuid

import can
import numpy as np

from ingest import BusReader, default_mapping
from replay import Player
from replay.live import LivePipeline
from replay.validate import drive_frames

#: The brief's processing budget beyond the window.
BUDGET_S = 0.05


def run(messages, speed, full, duration):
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
            cpu0 = time.thread_time()
            for _ in reader.batches(idle_timeout=1.0):
                pass
            out.update(frames=reader.frames, cpu=time.thread_time() - cpu0)

        th = threading.Thread(target=base)
    th.start()
    time.sleep(0.3)
    ps = Player(pb, speed=speed, spin_margin=0.0).play(messages)
    th.join()
    pb.shutdown()
    lb.shutdown()
    if full:
        s = out["s"]
        out["frames"] = s.frames_in
        # The idle-timeout wait of the receive thread is sleeping in select: no CPU.
        out["cpu"] = s.cpu_s + s.recv_cpu_s
        window = pipe.smoother.config.window + pipe.stream.arrival_slack
        lat = s.latency_s[: s.latency_s.size - s.flushed]
        out["lat_stream"] = np.percentile(lat * speed, [50, 95, 100])
        out["delay_wall"] = np.percentile(lat - window / speed, [50, 95, 100])
        out["window"] = window
    out["cost"] = out["cpu"] / duration
    return ps, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--speeds", type=float, nargs="+", default=[1.0, 20.0, 40.0])
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    _, _, messages = drive_frames(args.duration, 0, "city")
    print(f"{len(messages)} frames, {args.duration:.0f} s drive "
          f"({len(messages) / args.duration:.0f} frames/s real time)")  # fmt: skip
    for speed in args.speeds:
        for _ in range(args.repeat):
            ps, b = run(messages, speed, False, args.duration)
            ps2, f = run(messages, speed, True, args.duration)
            s = f["s"]
            ls, dw = f["lat_stream"] * 1e3, f["delay_wall"] * 1e3
            lim = (f["window"] + BUDGET_S) * 1e3
            print(f"×{speed:<4g} baseline decode-only: player ×{ps.achieved_speed:.1f}, read "
                  f"{b['frames']}/{ps.sent}, cost {1e3 * b['cost']:.1f} ms CPU per stream-s "
                  f"(≈ ×{1 / b['cost']:.0f} sustainable)")  # fmt: skip
            print(f"×{speed:<4g} live pipeline:        player ×{ps2.achieved_speed:.1f}, read "
                  f"{f['frames']}/{ps2.sent}, cost {1e3 * f['cost']:.1f} ms CPU per stream-s "
                  f"(≈ ×{1 / f['cost']:.0f} sustainable; receive thread "
                  f"{1e3 * s.recv_cpu_s / args.duration:.1f}), max backlog {s.max_backlog} "
                  f"frames, {s.estimates_out} estimates")  # fmt: skip
            print(f"       latency (stream s → ms) median {ls[0]:.0f} p95 {ls[1]:.0f} max "
                  f"{ls[2]:.0f} vs window + 50 ms = {lim:.0f}: "
                  f"{'ok' if ls[1] < lim else 'EXCEEDED'}; wall delay beyond window median "
                  f"{dw[0]:.1f} p95 {dw[1]:.1f} max {dw[2]:.1f} ms vs 50 ms: "
                  f"{'ok' if dw[1] < BUDGET_S * 1e3 else 'EXCEEDED'}")  # fmt: skip


if __name__ == "__main__":
    main()
