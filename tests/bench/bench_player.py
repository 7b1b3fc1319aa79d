"""Benchmark: timing accuracy of replay.Player on a python-can virtual bus.

Plays a synthetic log of 1 kHz + 200 Hz + 30 Hz frames (10 s of log time by default,
12 300 frames) at 1×, 20× and as fast as possible onto a ``virtual`` bus while a receiver
thread reads every frame, and prints lateness (actual send − target, ms) median / p95 / max,
the achieved speed factor, and the process CPU share. Side by side in the same process:

* baseline: python-can's own :class:`can.MessageSync` at 1× (sleeps only, no spin; lateness
  measured against the same absolute schedule);
* a sweep of the spin margin (``--sweep``) that motivates ``SPIN_MARGIN_S``.

Run from the repository root::

    python tests/bench/bench_player.py            # 2 rounds, ~45 s
    python tests/bench/bench_player.py --sweep    # + ~15 s
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import threading
import time

import can
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

from replay._player import SPIN_MARGIN_S, Player

RATES_HZ = (1000.0, 200.0, 30.0)
IDS = (0x100, 0x18FF_0200, 0x300)


def synthetic_log(duration_s: float, seed: int = 0) -> list[can.Message]:
    """Frames of three periodic ids with 0–50 µs jitter, sorted by time."""
    rng = np.random.default_rng(seed)
    t0 = 1_700_000_000.0
    times, ids = [], []
    for rate, arb in zip(RATES_HZ, IDS, strict=True):
        t = np.arange(0.0, duration_s, 1.0 / rate)
        times.append(t + rng.uniform(0.0, 50e-6, t.size))
        ids.append(np.full(t.size, arb))
    t_all = np.concatenate(times)
    id_all = np.concatenate(ids)
    order = np.argsort(t_all, kind="stable")
    return [
        can.Message(
            timestamp=t0 + float(t),
            arbitration_id=int(a),
            is_extended_id=a > 0x7FF,
            data=int(i).to_bytes(4, "little") + bytes(4),
        )
        for i, (t, a) in enumerate(zip(t_all[order], id_all[order], strict=True))
    ]


class Receiver(threading.Thread):
    """Reads frames until `expected` arrived or 2 s of silence; checks order by payload."""

    def __init__(self, bus: can.BusABC, expected: int) -> None:
        super().__init__(daemon=True)
        self.bus, self.expected = bus, expected
        self.received = 0
        self.out_of_order = 0

    def run(self) -> None:
        last = -1
        while self.received < self.expected:
            msg = self.bus.recv(timeout=2.0)
            if msg is None:
                break
            seq = int.from_bytes(msg.data[:4], "little")
            self.out_of_order += seq <= last
            last = seq
            self.received += 1


def run_player(frames, speed, margin=SPIN_MARGIN_S, label=None):
    channel = f"bench_player_{time.monotonic_ns()}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    receiver = Receiver(rx, len(frames))
    receiver.start()
    cpu0 = time.process_time()
    stats = Player(tx, speed=speed, spin_margin=margin).play(frames)
    cpu = time.process_time() - cpu0
    receiver.join()
    tx.shutdown()
    rx.shutdown()
    label = label or f"Player {'max' if speed is None else f'{speed:g}×'}"
    print(
        f"{label:<26} {stats.lateness_median_ms:8.3f} {stats.lateness_p95_ms:8.3f} "
        f"{stats.lateness_max_ms:8.3f} {stats.achieved_speed:10.2f} "
        f"{100 * cpu / max(stats.wall_duration_s, 1e-9):6.0f}% "
        f"{receiver.received:>6}/{len(frames)} {receiver.out_of_order:>4}"
    )
    return stats


def run_message_sync(frames):
    """python-can's MessageSync at 1×: lateness vs the same absolute schedule."""
    channel = f"bench_sync_{time.monotonic_ns()}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    receiver = Receiver(rx, len(frames))
    receiver.start()
    t0_log = frames[0].timestamp
    late = np.empty(len(frames))
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    for i, msg in enumerate(can.MessageSync(frames)):
        now = time.perf_counter()
        late[i] = now - (t0 + msg.timestamp - t0_log)
        tx.send(msg)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    receiver.join()
    tx.shutdown()
    rx.shutdown()
    ms = late * 1e3
    span = frames[-1].timestamp - t0_log
    print(
        f"{'baseline MessageSync 1×':<26} {np.median(ms):8.3f} {np.percentile(ms, 95):8.3f} "
        f"{ms.max():8.3f} {span / wall:10.2f} {100 * cpu / wall:6.0f}% "
        f"{receiver.received:>6}/{len(frames)} {receiver.out_of_order:>4}"
    )
    return float(np.median(ms)), float(np.percentile(ms, 95))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="log seconds")
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds")
    parser.add_argument("--sweep", action="store_true", help="also sweep the spin margin")
    args = parser.parse_args()

    frames = synthetic_log(args.duration)
    rates = " + ".join(f"{r:g}" for r in RATES_HZ)
    print(
        f"{len(frames)} frames, {args.duration:g} s of log ({rates} Hz), "
        f"spin margin {SPIN_MARGIN_S * 1e3:g} ms"
    )
    print(
        f"{'run':<26} {'med ms':>8} {'p95 ms':>8} {'max ms':>8} {'speed ×':>10} {'CPU':>7} "
        f"{'rx':>13} {'ooo':>4}"
    )
    # Baseline and Player alternate, round by round: the load of other processes on this
    # shared machine changes within seconds, and a fixed order would bias the comparison.
    ratios_med, ratios_p95 = [], []
    for _ in range(args.rounds):
        base_med, base_p95 = run_message_sync(frames)
        s1 = run_player(frames, 1.0)
        run_player(frames, 20.0)
        run_player(frames, None)
        ratios_med.append(s1.lateness_median_ms / base_med)
        ratios_p95.append(s1.lateness_p95_ms / base_p95)
    print(
        "Player/MessageSync at 1× per round: median lateness "
        + ", ".join(f"×{r:.3g}" for r in ratios_med)
        + "; p95 "
        + ", ".join(f"×{r:.3g}" for r in ratios_p95)
    )
    if args.sweep:
        short = synthetic_log(3.0, seed=1)
        print(f"spin-margin sweep at 1× on {len(short)} frames (3 s of log):")
        for margin in (0.0, 0.25e-3, 0.5e-3, 1e-3, 2e-3):
            run_player(short, 1.0, margin=margin, label=f"  margin {margin * 1e3:g} ms")


if __name__ == "__main__":
    main()
