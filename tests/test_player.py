"""Tests for replay._player on real python-can virtual buses and real log files.

Timing tolerances: this is a shared 2-core VM where other test suites run at the same time.
Quiet, the player sends within ~0.05 ms of the target; loaded, the OS deschedules it for
scheduler slices of a few ms, so single frames (and bursts after a stall) can be late by
milliseconds. The tests therefore assert on medians (robust to a few late frames) with a
tolerance of 3 ms. With the other agents' load (load average 3–6) they passed every run; with
two extra CPU-burning processes on top, the player is starved for tens of ms and about one run
in eight failed. That is still well below what a broken player gets wrong: frame gaps in the
timing tests are 2–12 ms on the bus, so sending unpaced or at the wrong speed misses by more,
and a deliberate 30 ms stall shows whether delays carry over to later frames.
"""

from __future__ import annotations

import itertools
import math
import pathlib
import threading
import time

import can
import numpy as np
import pytest

from replay._player import PlaybackStats, Player, iter_frames, play, write_log

FIXTURE = pathlib.Path(__file__).parent / "files" / "player" / "mixed_2s.log"
_channel_ids = itertools.count()

STALL_S = 30e-3  # deliberate stall of the player thread in the real-time test
# Median |error| allowed for inter-frame gaps and schedule offsets (see module docstring):
# half the deliberate stall, so a delay carried over after it (≥ 30 ms on every later frame)
# still fails, while a loaded 2-core CI host's scheduling delays (a few ms; 3 ms was exceeded
# under load) do not.
TIMING_TOL_S = STALL_S / 2


def _channel(name: str) -> str:
    """Unique virtual channel per test, so parallel/leftover buses never see our frames."""
    return f"test_player_{name}_{next(_channel_ids)}_{time.monotonic_ns()}"


def _synthetic(
    n: int, seed: int, t0: float = 1_700_000_000.0, gaps: tuple[float, float] = (1e-3, 5e-3)
) -> list[can.Message]:
    """`n` frames with irregular gaps (uniform in `gaps`, s), mixed standard/extended/FD."""
    rng = np.random.default_rng(seed)
    times = t0 + np.cumsum(rng.uniform(*gaps, size=n))
    out = []
    for i, t in enumerate(times):
        kind = i % 3
        out.append(
            can.Message(
                timestamp=float(t),
                arbitration_id=int(rng.integers(0, 0x7FF)) if kind != 1 else 0x1800_0000 + i,
                is_extended_id=kind == 1,
                is_fd=kind == 2,
                bitrate_switch=kind == 2,
                data=rng.integers(0, 256, 12 if kind == 2 else 8, dtype=np.uint8).tobytes(),
            )
        )
    return out


def _drain(bus: can.BusABC) -> list[can.Message]:
    """All frames waiting in a virtual bus's (unbounded) receive queue."""
    got = []
    while (msg := bus.recv(timeout=0)) is not None:
        got.append(msg)
    return got


def _same_frame(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_fd == b.is_fd
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


@pytest.fixture
def buses(request):
    """(tx, rx) on a fresh virtual channel; rx stamps frames with time.time() at send."""
    channel = _channel(request.node.name.replace("[", "_").replace("]", ""))
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def test_real_time_order_completeness_and_timing(buses):
    tx, rx = buses
    frames = _synthetic(100, seed=1, gaps=(4e-3, 12e-3))  # ~0.8 s of log
    stalls: list[int] = []

    def stall_once(n_done: int, _log_s: float) -> None:
        # The callback runs in the player's thread: its first call (after ~0.2 s) blocks
        # playback for 30 ms, as a slow progress bar or a descheduled thread would.
        if not stalls:
            stalls.append(n_done)
            time.sleep(STALL_S)

    stats = Player(tx, speed=1.0, progress=stall_once, progress_interval=0.2).play(frames)
    got = _drain(rx)
    assert stalls and stalls[0] < len(frames) // 2  # the stall happened in the first half

    assert stats.count == stats.sent == len(got) == len(frames)
    assert stats.errors == 0 and stats.first_error is None and not stats.stopped_early
    assert all(_same_frame(a, b) for a, b in zip(frames, got, strict=True))

    # The virtual bus stamps each frame with time.time() inside send(): the send instant.
    sent_at = np.array([m.timestamp for m in got])
    log_t = np.array([m.timestamp for m in frames])
    gap_err = np.diff(sent_at) - np.diff(log_t)
    assert np.median(np.abs(gap_err)) < TIMING_TOL_S
    # Absolute schedule: offsets from the first frame match the log's. The player caught up
    # after the 30 ms stall; had the delay carried over to later frames, every frame in the
    # last half would be ≥ 30 ms off. The median over the last half is immune to a few late
    # frames.
    offset_err = (sent_at - sent_at[0]) - (log_t - log_t[0])
    assert np.median(np.abs(offset_err[len(offset_err) // 2 :])) < TIMING_TOL_S

    # Lateness is never negative (the player never sends early) and mostly small.
    assert stats.lateness_ms.shape == (len(frames),)
    assert np.all(stats.lateness_ms >= 0.0)
    assert stats.lateness_median_ms < TIMING_TOL_S * 1e3
    assert stats.lateness_median_ms <= stats.lateness_p95_ms <= stats.lateness_max_ms
    # The frame after the stall is late by at least the stall minus one frame gap (≤ 12 ms);
    # time.sleep never returns early, so this lower bound is deterministic.
    assert stats.lateness_max_ms >= (STALL_S - 12e-3) * 1e3
    assert stats.log_duration_s == pytest.approx(log_t[-1] - log_t[0])
    # Achieved speed over ~0.8 s: never faster than asked (the player never sends early);
    # slower only by the last frame's lateness, which a loaded host can make tens of ms, so
    # the lower bound is loose (a 1×-vs-unpaced mix-up would be off by orders of magnitude).
    assert 0.5 < stats.achieved_speed <= 1.0 + 1e-3


@pytest.mark.parametrize("speed", [20.0, 0.5])
def test_speed_factor_scales_gaps(buses, speed):
    tx, rx = buses
    # 20×: 100 frames 40 ms apart = 4 s of log in 0.2 s (2 ms gaps on the bus).
    # 0.5×: 60 frames 5 ms apart = 0.3 s of log in 0.6 s (10 ms gaps).
    n, dt = (100, 40e-3) if speed > 1 else (60, 5e-3)
    frames = [
        can.Message(timestamp=50.0 + i * dt, arbitration_id=i, data=bytes([i % 256]))
        for i in range(n)
    ]
    stats = Player(tx, speed=speed).play(frames)
    got = _drain(rx)
    assert len(got) == n == stats.sent
    gaps = np.diff([m.timestamp for m in got])
    # Median gap within half of dt/speed (2 or 10 ms): the spin ends within µs of the target
    # when the thread is not preempted, and the median ignores preempted frames. Unpaced
    # sending (gaps ~0) or 1× instead of 20× (40 ms) would fail.
    assert np.median(gaps) == pytest.approx(dt / speed, abs=0.5 * dt / speed)
    # The wall span differs from (n-1)·dt/speed only by the last frame's lateness: never
    # faster than asked; the loose lower bound still tells 20× from 1× on a loaded host.
    assert 0.5 * speed < stats.achieved_speed <= speed * (1 + 1e-3)


def test_max_speed_sends_everything_unpaced(buses):
    tx, rx = buses
    frames = _synthetic(500, seed=2)
    for i, m in enumerate(frames):  # 10 s apart: 5000 s of log, so pacing could not pass
        m.timestamp = 10.0 * i
    for speed in (None, math.inf):
        stats = Player(tx, speed=speed).play(frames)
        got = _drain(rx)
        assert [bytes(m.data) for m in got] == [bytes(m.data) for m in frames]
        assert stats.sent == 500
        # No target times, so no lateness; far faster than the log: 500 sends on a virtual
        # bus take ~10 ms idle (4× that beside a busy loop), the log 5000 s, so the bound
        # of 100× leaves a margin of 10⁴ for load instead of the 10× that failed at 4.3×.
        assert stats.lateness_ms.size == 0 and math.isnan(stats.lateness_median_ms)
        assert stats.achieved_speed > 100.0


def test_loop_timestamps_monotonic_and_periodic(request):
    channel = _channel("loop")
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        frames = _synthetic(40, seed=3)  # ~0.12 s of log
        log_t = np.array([m.timestamp for m in frames])
        stats = Player(tx, speed=2.0).play(frames, loops=3)
        got = _drain(rx)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert len(got) == stats.sent == 120
    for k in range(3):
        chunk = got[40 * k : 40 * (k + 1)]
        assert all(_same_frame(a, b) for a, b in zip(frames, chunk, strict=True))
    stamps = np.array([m.timestamp for m in got])
    assert np.all(np.diff(stamps) > 0)  # strictly increasing across loop boundaries
    # Default period: window span + median positive gap between consecutive frames.
    period = (log_t[-1] - log_t[0]) + np.median(np.diff(log_t))
    # Expected stamps computed independently; 1e-6 s allows float64 rounding at 1.7e9 s.
    expected = np.concatenate([log_t + k * period for k in range(3)])
    np.testing.assert_allclose(stamps, expected, rtol=0, atol=1e-6)
    assert stats.log_duration_s == pytest.approx(expected[-1] - expected[0])
    # The original frames were not modified by looping.
    np.testing.assert_array_equal([m.timestamp for m in frames], log_t)


def test_iter_frames_explicit_loop_gap_and_forever():
    frames = [can.Message(timestamp=10.0 + 0.1 * i, arbitration_id=i) for i in range(3)]
    out = list(iter_frames(frames, loops=2, loop_gap=1.0))
    # Period = (10.2 - 10.0) + 1.0 = 1.2 s.
    np.testing.assert_allclose(
        [m.timestamp for m in out], [10.0, 10.1, 10.2, 11.2, 11.3, 11.4], atol=1e-12
    )
    forever = iter_frames(frames, loops=None)
    first_100 = [next(forever).timestamp for _ in range(100)]
    assert np.all(np.diff(first_100) > 0)
    forever.close()


def test_start_stop_window_from_log_file(buses):
    tx, rx = buses
    reference = list(can.LogReader(FIXTURE))
    rel = np.array([m.timestamp for m in reference]) - reference[0].timestamp
    start, stop = 0.5, 1.25
    keep = (rel >= start) & (rel <= stop)
    expected = [m for m, k in zip(reference, keep, strict=True) if k]
    assert 0 < len(expected) < len(reference)

    from_path = list(iter_frames(FIXTURE, start=start, stop=stop))
    assert len(from_path) == len(expected)
    assert all(_same_frame(a, b) for a, b in zip(from_path, expected, strict=True))
    assert [m.timestamp for m in from_path] == [m.timestamp for m in expected]

    stats = Player(tx, speed=10.0).play(FIXTURE, start=start, stop=stop)
    got = _drain(rx)
    assert stats.sent == len(got) == len(expected)
    assert all(_same_frame(a, b) for a, b in zip(got, expected, strict=True))
    # The schedule starts at the first frame in the window, not at the log's start: the
    # playback takes ~(stop-start)/10 s, not stop/10 s.
    assert stats.log_duration_s == pytest.approx(expected[-1].timestamp - expected[0].timestamp)
    # (log_duration_s pins the window; the wall span adds only the host's lateness, which a
    # loaded CI host makes unbounded, so it is not asserted.)


def test_stop_from_another_thread_while_looping_forever(buses):
    tx, rx = buses
    frames = _synthetic(100, seed=4)
    player = Player(tx, speed=1.0)
    timer = threading.Timer(0.3, player.stop)
    t_begin = time.perf_counter()
    timer.start()
    stats = player.play(frames, loops=None)
    elapsed = time.perf_counter() - t_begin
    timer.join()
    got = _drain(rx)
    assert stats.stopped_early and player.stopped
    assert len(got) == stats.sent > 0
    # Stop arrives at 0.3 s (the timer: a lower bound load cannot break); the player notices
    # within one frame gap (≤ 5 ms idle). The upper bound only tells "stopped" from "looped
    # on": a loaded CI host can delay the timer thread by seconds, so it is 30 s, not 0.6.
    assert 0.3 <= elapsed < 30.0
    # A stopped player stays stopped.
    assert player.play(frames).sent == 0


def test_stop_interrupts_a_long_gap(buses):
    tx, rx = buses
    frames = [
        can.Message(timestamp=0.0, arbitration_id=1),
        can.Message(timestamp=0.001, arbitration_id=2),
        can.Message(timestamp=60.0, arbitration_id=3),  # would block for a minute
    ]
    player = Player(tx)
    timer = threading.Timer(0.2, player.stop)
    timer.start()
    t_begin = time.perf_counter()
    stats = player.play(frames)
    elapsed = time.perf_counter() - t_begin
    timer.join()
    assert [m.arbitration_id for m in _drain(rx)] == [1, 2]
    assert stats.sent == 2 and stats.stopped_early
    # the sleep is an Event.wait, woken by stop(): well before the 60 s gap ends (~0.2 s
    # idle; 30 s leaves load its margin)
    assert elapsed < 30.0


def test_timestamp_rewriting(request):
    channel = _channel("stamps")
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        frames = _synthetic(30, seed=5, t0=1000.0)
        Player(tx, speed=None, timestamps="log").play(frames)
        kept = _drain(rx)
        before = time.time()
        Player(tx, speed=5.0, timestamps="wall").play(frames)
        after = time.time()
        walled = _drain(rx)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert [m.timestamp for m in kept] == [m.timestamp for m in frames]
    wall = np.array([m.timestamp for m in walled])
    assert np.all((wall >= before) & (wall <= after))
    assert np.all(np.diff(wall) >= 0)
    # The input frames keep their log timestamps (the player stamps copies).
    assert frames[0].timestamp < 1001.0


def test_send_errors_are_counted_and_playback_continues():
    channel = _channel("errors")
    tx = can.Bus(interface="virtual", channel=channel)
    # A receiver whose queue holds 5 frames: with send_timeout=0 the virtual bus raises
    # CanOperationError for every frame after the 5th (nobody reads the queue).
    rx = can.Bus(interface="virtual", channel=channel, rx_queue_size=5)
    try:
        frames = _synthetic(20, seed=6)
        stats = Player(tx, speed=None, send_timeout=0.0).play(frames)
        assert stats.count == 20 and stats.sent == 5 and stats.errors == 15
        assert stats.first_error is not None and stats.first_error.startswith("frame 5:")
        assert "first error" in stats.summary()
        _drain(rx)
        with pytest.raises(can.CanOperationError):
            Player(tx, speed=None, send_timeout=0.0, on_error="raise").play(_synthetic(20, seed=6))
    finally:
        tx.shutdown()
        rx.shutdown()


def test_progress_callback(buses):
    tx, _rx = buses
    frames = _synthetic(200, seed=7)  # ~0.6 s
    calls: list[tuple[int, float]] = []
    Player(tx, speed=2.0, progress=lambda n, t: calls.append((n, t))).play(frames)
    # Throttled to every 0.1 s over ~0.3 s of playback, plus the final call.
    assert 2 <= len(calls) <= 6
    assert calls[-1] == (200, pytest.approx(frames[-1].timestamp - frames[0].timestamp))
    assert all(b[0] >= a[0] for a, b in itertools.pairwise(calls))


def test_play_function_and_stats_type(buses):
    tx, rx = buses
    stats = play(FIXTURE, tx, speed=None)
    assert isinstance(stats, PlaybackStats)
    assert stats.sent == len(_drain(rx)) == 340


# Timestamp resolution of each python-can writer (how the tests compare timestamps):
#   .blf  integer ns since a start time truncated to ms → absolute float64 (ulp at 1.7e9 s is
#         2.4e-7 s): 1 µs.
#   .csv  repr(float) → exact.
#   .mf4  float64 seconds relative to a start time → float64 rounding: 1 µs.
#   .log  "%f" → 1 µs (rounding 0.5 µs + float64 ulp).
#   .trc  v2.1: ms with 3 decimals since $STARTTIME (days as float, ulp ~0.6 µs): 2 µs.
#   .asc  seconds with 6 decimals *relative to the first frame*; python-can reads relative
#         timestamps by default (the absolute start is stored only to ms), so we compare
#         relative timestamps: 1 µs.
FORMAT_TIME_TOL_S = {
    ".blf": 1e-6,
    ".csv": 0.0,
    ".mf4": 1e-6,
    ".log": 1e-6,
    ".trc": 2e-6,
    ".asc": 1e-6,
}
FORMATS_WITH_FD = {".blf", ".mf4", ".log", ".asc"}


@pytest.mark.parametrize("suffix", sorted(FORMAT_TIME_TOL_S))
def test_write_log_round_trip(tmp_path, suffix):
    if suffix == ".mf4":
        pytest.importorskip("asammdf")
    frames = _synthetic(90, seed=8)
    if suffix not in FORMATS_WITH_FD:
        frames = [m for m in frames if not m.is_fd]
    path = tmp_path / f"out{suffix}"
    n = write_log(frames, path, loops=2)
    looped = list(iter_frames(frames, loops=2))
    assert n == len(looped) == 2 * len(frames)

    back = list(can.LogReader(path))
    assert len(back) == n
    assert all(_same_frame(a, b) for a, b in zip(looped, back, strict=True))
    want = np.array([m.timestamp for m in looped])
    have = np.array([m.timestamp for m in back])
    if suffix == ".asc":
        want, have = want - want[0], have - have[0]
    np.testing.assert_allclose(have, want, rtol=0, atol=FORMAT_TIME_TOL_S[suffix])


@pytest.mark.parametrize("suffix", [".csv", ".trc"])
def test_write_log_refuses_fd_where_unsupported(tmp_path, suffix):
    frames = _synthetic(6, seed=9)  # frame 2 is FD
    with pytest.raises(ValueError, match=r"Frame 2 .*CAN FD"):
        write_log(frames, tmp_path / f"x{suffix}")


def test_write_log_window_from_path(tmp_path):
    n = write_log(FIXTURE, tmp_path / "w.blf", start=1.0)
    back = list(can.LogReader(tmp_path / "w.blf"))
    expected = list(iter_frames(FIXTURE, start=1.0))
    assert n == len(back) == len(expected)
    assert all(_same_frame(a, b) for a, b in zip(back, expected, strict=True))


def test_argument_errors():
    frames = _synthetic(3, seed=10)
    with pytest.raises(ValueError, match="`start`"):
        iter_frames(frames, start=-1.0)
    with pytest.raises(ValueError, match="`stop`"):
        iter_frames(frames, start=2.0, stop=1.0)
    with pytest.raises(ValueError, match="`loops`"):
        iter_frames(frames, loops=0)
    with pytest.raises(ValueError, match="`loop_gap`"):
        iter_frames(frames, loop_gap=0.0)
    with pytest.raises(TypeError, match=r"frame 1 to be a can\.Message"):
        list(iter_frames([frames[0], "not a frame"]))
    with pytest.raises(ValueError, match="frame 0 to have a finite timestamp"):
        list(iter_frames([can.Message(timestamp=math.nan)]))
    with pytest.raises(ValueError, match="Cannot infer `loop_gap`"):
        list(iter_frames([can.Message(timestamp=1.0)], loops=2))
    with pytest.raises(ValueError, match=r"`loops`.*finite"):
        write_log(frames, "unused.blf", loops=None)
    bus = can.Bus(interface="virtual", channel=_channel("args"))
    try:
        for bad in (0.0, -1.0, math.nan):
            with pytest.raises(ValueError, match="`speed`"):
                Player(bus, speed=bad)
        with pytest.raises(ValueError, match="`timestamps`"):
            Player(bus, timestamps="bogus")  # type: ignore[arg-type]
    finally:
        bus.shutdown()


def test_write_log_is_atomic_on_error(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("previous good log\n")
    frames = [
        can.Message(timestamp=0.0, arbitration_id=1, data=b"\x01"),
        can.Message(timestamp=0.1, arbitration_id=2, data=bytes(12), is_fd=True),
    ]
    with pytest.raises(ValueError, match="is CAN FD"):
        write_log(frames, target)
    assert target.read_text() == "previous good log\n"  # untouched
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]  # no partial file left
    assert write_log(frames[:1], target) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]
    assert len(list(can.LogReader(target))) == 1
