"""Throughput and latency of the live pipeline with the player in its own process, with a
decode-only baseline in the same run (1 kHz IMU + 200 Hz gyro + 30 Hz camera, city drive,
≈ 1230 frames/s).

Run: PYTHONPATH=$PWD python tests/bench/bench_live.py [--duration 10] [--speeds 1 20 40]
     [--repeat 1]

The player runs in a child process (as a vehicle's bus is fed from outside) and sends over
:class:`ingest.LoopbackBus`, a python-can link over TCP on 127.0.0.1 (python-can's ``virtual``
bus connects buses of one process only; ``vcan`` is not available on every host; nothing
leaves the machine). The child also drains the estimates the pipeline publishes back on the
link and counts them. Each speed runs the baseline (:class:`ingest.BusReader`, receive and
decode only) and the pipeline (decode, smooth, publish) against a fresh player process.

Per run:

* frames lost: sent by the player − read by the reader (TCP loses none; a reader that falls
  behind shows as latency and backlog), and frames missing by the rolling counters;
* CPU seconds per second of stream of each process (:func:`time.process_time` of the reader's
  process over the run, and of the player's); ``1 / cost`` of the reader is the highest speed
  it could sustain on a free core (the CPU ceiling);
* latency in stream time (publication − sample time, × speed): median / p95 / max against
  one window + 50 ms, and the wall processing delay beyond the window (wall latency −
  window / speed): median / p95 / max against 50 ms. The final flush (estimates that waited
  for the end of the stream) is excluded.
"""

import argparse
import multiprocessing
import os
import threading
import time

import numpy as np

from ingest import BusReader, LoopbackBus, LoopbackListener, default_mapping
from replay import Player
from replay.live import LivePipeline

#: The brief's processing budget beyond the window.
BUDGET_S = 0.05
#: Seconds the parent waits for the player process at most (building the drive included).
PATIENCE_S = 120.0


def _player(port, duration, speed, go, results):
    """Child process: build the drive, connect, play at `speed`, drain what comes back."""
    from replay.validate import drive_frames

    _, _, messages = drive_frames(duration, 0, "city")
    results.put(messages[0].timestamp)  # the reader's time origin
    bus = LoopbackBus(port)
    back = {"frames": 0}

    def drain():
        while not bus.peer_closed:
            if bus.recv(timeout=0.1) is not None:
                back["frames"] += 1

    th = threading.Thread(target=drain, daemon=True)
    th.start()
    go.wait(PATIENCE_S)
    cpu0 = time.process_time()
    ps = Player(bus, speed=speed, spin_margin=0.0).play(messages)
    th.join(PATIENCE_S)  # until the reader closes the link
    cpu = time.process_time() - cpu0
    results.put(
        {"sent": ps.sent, "achieved_speed": ps.achieved_speed, "cpu": cpu,
         "frames_back": back["frames"], "n": len(messages)}
    )  # fmt: skip
    bus.shutdown()


def run(speed, full, duration):
    ctx = multiprocessing.get_context("spawn")
    go, results = ctx.Event(), ctx.Queue()
    with LoopbackListener() as listener:
        child = ctx.Process(target=_player, args=(listener.port, duration, speed, go, results))
        child.start()
        t0 = results.get(timeout=PATIENCE_S)
        bus = listener.accept(timeout=PATIENCE_S)
    mapping = default_mapping()
    out = {}
    if full:
        pipe = LivePipeline(bus, mapping, speed=speed, time_origin=t0)
        pipe.warm_up()
    else:
        reader = BusReader(bus, mapping, timeout=0.01, batch_size=200)
    cpu0 = time.process_time()
    go.set()
    if full:
        s = pipe.run(idle_timeout=1.0)
        out["frames"] = s.frames_in
        out["lost_by_counter"] = sum(s.decode.frames_lost.values())
        window = pipe.smoother.config.window + pipe.stream.arrival_slack
        lat = s.latency_s[: s.latency_s.size - s.flushed]
        out["lat_stream"] = np.percentile(lat * speed, [50, 95, 100])
        out["delay_wall"] = np.percentile(lat - window / speed, [50, 95, 100])
        out["window"] = window
        out["s"] = s
    else:
        for _ in reader.batches(idle_timeout=1.0):
            pass
        out["frames"] = reader.frames
        out["lost_by_counter"] = sum(reader.report.frames_lost.values())
    # The idle-timeout wait sleeps in select: it costs no CPU.
    out["cpu"] = time.process_time() - cpu0
    bus.shutdown()
    player = results.get(timeout=PATIENCE_S)
    child.join(PATIENCE_S)
    out["cost"] = out["cpu"] / duration
    return player, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--speeds", type=float, nargs="+", default=[1.0, 20.0, 40.0])
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(f"{args.duration:.0f} s city drive, player in its own process over LoopbackBus "
          f"(127.0.0.1 TCP); load average {load:.1f} on {os.cpu_count()} cores")  # fmt: skip
    for speed in args.speeds:
        for _ in range(args.repeat):
            pb, b = run(speed, False, args.duration)
            pf, f = run(speed, True, args.duration)
            s = f["s"]
            ls, dw = f["lat_stream"] * 1e3, f["delay_wall"] * 1e3
            lim = (f["window"] + BUDGET_S) * 1e3
            for name, p, r in (("baseline decode-only", pb, b), ("live pipeline", pf, f)):
                print(f"×{speed:<4g} {name:<21} player ×{p['achieved_speed']:.1f} "
                      f"(CPU {1e3 * p['cpu'] / args.duration:.0f} ms/stream-s), lost "
                      f"{p['sent'] - r['frames']} of {p['sent']} (+{r['lost_by_counter']} by "
                      f"counter), reader CPU {1e3 * r['cost']:.1f} ms/stream-s "
                      f"(≈ ×{1 / r['cost']:.0f} sustainable)")  # fmt: skip
            print(f"       pipeline/baseline CPU {f['cost'] / b['cost']:.2f}; pipeline: receive "
                  f"thread {1e3 * s.recv_cpu_s / args.duration:.1f} ms/stream-s, max backlog "
                  f"{s.max_backlog} frames, {s.estimates_out} estimates, {pf['frames_back']} "
                  f"frames back at the player of {s.frames_out} sent, "
                  f"{s.smoother_report.get('late', 0)} samples late for their block")  # fmt: skip
            print(f"       latency (stream s → ms) median {ls[0]:.0f} p95 {ls[1]:.0f} max "
                  f"{ls[2]:.0f} vs window + 50 ms = {lim:.0f}: "
                  f"{'ok' if ls[1] < lim else 'EXCEEDED'}; wall delay beyond window median "
                  f"{dw[0]:.1f} p95 {dw[1]:.1f} max {dw[2]:.1f} ms vs 50 ms: "
                  f"{'ok' if dw[1] < BUDGET_S * 1e3 else 'EXCEEDED'}")  # fmt: skip


if __name__ == "__main__":
    main()
