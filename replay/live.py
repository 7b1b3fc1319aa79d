"""Live smoothing: bus → :class:`ingest.BusReader` → streaming smoother → estimates on the bus.

:class:`LivePipeline` reads frames from any python-can bus, decodes them in batches (sample
times are the bus's receive timestamps, or a message's sensor-time signal when the mapping has
one), pushes the attitude and gyro samples into a :class:`fusion.StreamingSmoother` and
publishes every finalised estimate as the smoother output messages of the mapping (in the
shipped message set ``SMO_QUAT``, ``SMO_RATE``, ``SMO_ACC``: attitude quaternion, body angular
velocity, body angular acceleration, with rolling counters and E2E CRCs). It keeps running
:class:`LiveStats`: frames in, decoded and rejected (a :class:`ingest.DecodeReport`), estimates
out, latency and throughput.

Time base
---------
:class:`TimeBase` is the one statement of this rule (the pipeline and
:mod:`replay.validate` use it). A frame replayed at ``speed`` × real time arrives compressed
in wall time. With bus timestamps, the sample time of a frame is
``t0 + (ts - ts0) * speed`` where ``ts0`` is the bus timestamp of the first frame read and
``t0`` (the pipeline's ``time_origin``) defaults to ``ts0`` (so ``speed=1`` keeps the bus
timestamps as they are). Messages with a sensor-time signal keep their sensor time (which
messages carry one is the mapping's ``sensor_time``, decoded by :mod:`ingest`).

Latency of an estimate at sample time ``t`` is ``wall time of its publication − wall time at
which t happened on the bus``; the latter is ``ts0 + (t − t0) / speed`` with ``(ts0, t0)`` the
bus timestamp and sample time of the first frame (a live bus: ``speed = 1``, ``t0 = ts0``);
:func:`latency_percentiles` summarises them.
The bus clock is assumed to be :func:`time.time` (true for python-can's ``virtual`` bus and the
kernel's ``socketcan`` receive timestamps).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np
from scipy.spatial.transform import Rotation

from fusion import AttitudeSmoother, OrientationSamples, RateSamples, SpeedSamples
from ingest import (
    DEFAULT_RECEIVE_BUFFER,
    BusError,
    Decoder,
    DecodeReport,
    FrameBatch,
    Mapping,
    default_mapping,
    encode_orientations,
    encode_vectors,
    receive_drops,
    set_receive_buffer,
)
from ingest import merge_batches as encode_batch

__all__ = [
    "DEFAULT_BATCH_SIZE",
    "DEFAULT_MAX_BATCH_AGE",
    "DEFAULT_OUTPUT_STEP",
    "DEFAULT_RECEIVE_BUFFER",
    "DEFAULT_RECV_TIMEOUT",
    "LivePipeline",
    "LiveStats",
    "OutputMessages",
    "TimeBase",
    "latency_percentiles",
    "output_messages",
    "receive_drops",
    "set_receive_buffer",
]

log = logging.getLogger(__name__)

#: Frames per decoded batch at most. Decoding a batch costs ~1–4 ms however small it is (one
#: numpy pass per message type and signal), so frames are not decoded as they come: they wait
#: until the smoother can use them, i.e. until the newest frame completes the window of the
#: next block (then every output it allows is published at once), or until this many are
#: waiting (bounded memory; at 20× replay of the 1 kHz suite, ≈ 25 000 frames/s, 2000 fill in
#: 80 ms), or until the oldest waited `DEFAULT_MAX_BATCH_AGE`.
DEFAULT_BATCH_SIZE = 2000

#: Wall seconds a received frame waits at most before it is decoded: keeps the decode
#: accounting current on a bus whose block schedule cannot be predicted (sensor-timed sources,
#: a track closed by a gap) and bounds the work left when the block is due.
DEFAULT_MAX_BATCH_AGE = 0.25

#: Seconds one ``recv`` of the receive thread waits, and how often the pipeline checks whether
#: the frames waiting complete a block; a frame that completes one is decoded within this.
DEFAULT_RECV_TIMEOUT = 0.01

#: Default output grid (s): 100 estimates/s, 300 frames/s of the three output messages.
DEFAULT_OUTPUT_STEP = 0.01

#: Wall seconds between checks of the stop event, duration and idle timeout while no frame
#: arrives.
_SLICE_S = 0.05


@dataclass(frozen=True)
class TimeBase:
    """Bus time ↔ sample time of a stream replayed at `speed` × real time (module docstring).

    Attributes
    ----------
    ts0 : float
        Bus timestamp (s, :func:`time.time` clock) of the anchor frame.
    t0 : float
        Its sample time (s).
    speed : float
        Replay speed (1: a live bus).
    """

    ts0: float
    t0: float
    speed: float = 1.0

    def sample_time(self, bus_time):
        """Sample time of bus timestamp(s) `bus_time`: ``t0 + (ts − ts0) · speed`` (unchanged
        when ``speed = 1`` and ``t0 = ts0``, so a live bus keeps its timestamps bit for bit)."""
        if self.speed == 1.0 and self.t0 == self.ts0:
            return bus_time
        return self.t0 + (bus_time - self.ts0) * self.speed

    def bus_time(self, sample_time):
        """Bus (wall) time at which sample time(s) `sample_time` happened on the bus:
        ``ts0 + (t − t0) / speed``."""
        return self.ts0 + (sample_time - self.t0) / self.speed


def latency_percentiles(latency_s: np.ndarray) -> dict[str, float]:
    """``{"median", "p95", "max"}`` of latencies (s); NaN each without any."""
    lat = np.asarray(latency_s, dtype=float)
    if not lat.size:
        return {"median": math.nan, "p95": math.nan, "max": math.nan}
    med, p95, mx = np.percentile(lat, [50.0, 95.0, 100.0])
    return {"median": float(med), "p95": float(p95), "max": float(mx)}


class _Receiver:
    """A thread that drains ``bus.recv`` into a list, so frames keep being read (the socket
    call releases the GIL) while the pipeline's thread decodes and solves a block."""

    def __init__(self, bus: can.BusABC, timeout: float, batch_size: int,
                 max_frames: int | None) -> None:  # fmt: skip
        self.bus = bus
        self.timeout = timeout
        self.batch_size = batch_size
        self.max_frames = max_frames
        self.count = 0
        self.error: BaseException | None = None
        self.last_rx = time.monotonic()
        self.max_backlog = 0
        self.oldest = math.inf  # time.monotonic() when the oldest waiting frame was read
        self.newest_ts = -math.inf  # bus timestamp of the newest waiting frame
        self.cpu_s = 0.0
        self.done = False
        self._msgs: list[can.Message] = []
        self._cond = threading.Condition()
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="live-recv", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def halt(self) -> None:
        """Stop reading (after the current ``recv``) and wait for the thread."""
        self._halt.set()
        self._thread.join()

    def _loop(self) -> None:
        recv, cond, msgs = self.bus.recv, self._cond, self._msgs
        cpu0 = time.thread_time()
        try:
            while not self._halt.is_set():
                if self.max_frames is not None and self.count >= self.max_frames:
                    break
                msg = recv(timeout=self.timeout)
                if msg is None:
                    continue
                now = time.monotonic()
                with cond:
                    if not msgs:
                        self.oldest = now
                    msgs.append(msg)
                    self.count += 1
                    self.last_rx = now
                    self.newest_ts = msg.timestamp
                    if len(msgs) >= self.batch_size:
                        cond.notify()
        except Exception as exc:  # re-raised by the pipeline's thread
            self.error = exc
        finally:
            self.cpu_s = time.thread_time() - cpu0
            with cond:
                self.done = True
                cond.notify()

    def wait(self, timeout: float) -> tuple[int, float, float]:
        """Wait up to `timeout` s for a full batch; returns (frames waiting, monotonic time
        the oldest was read, bus timestamp of the newest)."""
        with self._cond:
            if len(self._msgs) < self.batch_size and not self.done:
                self._cond.wait(timeout)
            n = len(self._msgs)
            self.max_backlog = max(self.max_backlog, n)
            return n, self.oldest, self.newest_ts

    def take(self) -> list[can.Message]:
        """All frames waiting."""
        with self._cond:
            taken = self._msgs[:]
            del self._msgs[:]
            self.oldest = math.inf
        return taken


@dataclass(frozen=True)
class OutputMessages:
    """Names of the smoother output messages of a mapping (None: the mapping has none)."""

    attitude: str | None
    rate: str | None
    acceleration: str | None

    def names(self) -> list[str]:
        return [n for n in (self.attitude, self.rate, self.acceleration) if n is not None]


def output_messages(mapping: Mapping) -> OutputMessages:
    """The first message of each smoother output kind in `mapping`."""
    found: dict[str, str] = {}
    for name, mm in mapping.messages.items():
        found.setdefault(mm.kind, name)
    return OutputMessages(
        found.get("smoother_attitude"),
        found.get("smoother_rate"),
        found.get("smoother_acceleration"),
    )


@dataclass
class LiveStats:
    """Running statistics of a :class:`LivePipeline` (updated in place while it runs).

    Attributes
    ----------
    frames_in : int
        Frames read from the bus.
    decode : DecodeReport
        Decoded / rejected accounting of those frames.
    used : Counter
        Decoded samples pushed into the smoother, by source.
    unused : Counter
        Decoded samples not pushed, by source (e.g. another smoother's outputs, or a source
        the smoother has no noise for). Unused speed samples are counted here too.
    speed_unused : Counter
        Decoded forward-speed samples not pushed, by source: the streaming smoother's
        levelling fit takes one speed source, and only with a track-level `lag`
        (`speed_note`).
    estimates_out : int
        Estimate rows published (each row is one frame of every output message).
    frames_out, publish_errors : int
        Output frames sent, and sends that raised :class:`can.CanError`.
    estimate_times : ndarray, shape (E,)
        Sample time of every published estimate, in order.
    latency_s : ndarray, shape (E,)
        Wall time of publication − wall time of the estimate's sample time.
    published_wall : ndarray, shape (E,)
        :func:`time.time` right after the row's last frame was sent.
    wall_start, wall_last_frame, wall_end : float
        :func:`time.time` at the first frame, the last batch of frames, the end of the run.
    busy_s : float
        Wall seconds spent decoding, smoothing and publishing (not waiting in ``recv``).
    cpu_s, recv_cpu_s : float
        CPU seconds (:func:`time.thread_time`) of the pipeline's thread (decode, smooth,
        publish, end-of-run flush) and of its receive thread. Their sum per second of stream
        is the pipeline's cost independent of what else runs; its inverse the highest speed
        the pipeline could sustain on one free core.
    anchor : (float, float) or None
        ``(ts0, t0)``: bus timestamp and sample time of the first frame.
    speed : float
        Replay speed the time base assumes.
    smoother_report : dict
        The streaming smoother's report (late samples, outliers, tracks).
    receive_buffer : int or None
        Kernel receive buffer of the input socket (bytes, as ``getsockopt`` reports it); None
        for buses without a socket.
    kernel_drops : int or None
        Frames the kernel dropped on the input socket during the run because its receive
        queue was full (``SO_MEMINFO``); None when the bus cannot tell. Nonzero means frames
        were lost before the pipeline could see them.
    max_backlog : int
        Most frames waiting between the receive thread and the decoder at once (a pipeline
        that keeps up holds it near the frames of one batch interval).
    stop_reason : str
    flushed : int
        Estimates published by the end-of-run flush (the last ones); they waited for the end
        of the stream, not for a window, so :meth:`latency_percentiles` leaves them out.
    """

    frames_in: int = 0
    decode: DecodeReport = field(default_factory=DecodeReport)
    used: Counter = field(default_factory=Counter)
    unused: Counter = field(default_factory=Counter)
    speed_unused: Counter = field(default_factory=Counter)
    estimates_out: int = 0
    frames_out: int = 0
    publish_errors: int = 0
    estimate_times: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)
    latency_s: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)
    published_wall: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)
    wall_start: float = math.nan
    wall_end: float = math.nan
    busy_s: float = 0.0
    cpu_s: float = 0.0
    recv_cpu_s: float = 0.0
    anchor: tuple[float, float] | None = None
    speed: float = 1.0
    smoother_report: dict = field(default_factory=dict)
    stop_reason: str = ""
    flushed: int = 0
    wall_last_frame: float = math.nan
    receive_buffer: int | None = None
    kernel_drops: int | None = None
    max_backlog: int = 0

    @property
    def wall_duration_s(self) -> float:
        return self.wall_end - self.wall_start

    @property
    def active_s(self) -> float:
        """Wall seconds from the first to the last batch of frames (idle tail excluded)."""
        return self.wall_last_frame - self.wall_start

    @property
    def throughput_fps(self) -> float:
        """Frames read per active wall second (NaN before two batches)."""
        d = self.active_s
        return self.frames_in / d if d > 0 else math.nan

    @property
    def busy_fraction(self) -> float:
        """Share of wall time spent working; ``speed / busy_fraction`` estimates the highest
        replay speed this pipeline could sustain."""
        d = self.active_s
        return self.busy_s / d if d > 0 else math.nan

    def latency_percentiles(self) -> dict[str, float]:
        """Median, p95 and max latency in seconds (NaN without estimates)."""
        return latency_percentiles(self.latency_s[: self.latency_s.size - self.flushed])

    @property
    def time_base(self) -> TimeBase | None:
        """The run's :class:`TimeBase` (from `anchor` and `speed`; None before a frame)."""
        return None if self.anchor is None else TimeBase(*self.anchor, self.speed)

    def grid_runs(self, step: float) -> list[tuple[float, int]]:
        """Published estimate times as runs ``(t_first, count)`` of consecutive grid points.

        The classic output messages carry no time; a reader that counted the frames (and
        checked their counters) assigns times from these runs.
        """
        t = self.estimate_times
        if not t.size:
            return []
        # A new run where the spacing is not one grid step (half a step of tolerance).
        breaks = np.flatnonzero(np.abs(np.diff(t) - step) > 0.5 * step) + 1
        starts = np.concatenate([[0], breaks])
        ends = np.concatenate([breaks, [t.size]])
        return [(float(t[a]), int(b - a)) for a, b in zip(starts, ends, strict=True)]

    def to_dict(self) -> dict:
        """JSON-ready summary (no per-estimate arrays)."""
        lat = self.latency_percentiles()
        return {
            "frames_in": self.frames_in,
            "decoded": self.decode.n_decoded,
            "rejected": self.decode.n_rejected,
            "rejected_by_reason": {str(k): v for k, v in self.decode.by_reason().items()},
            "frames_lost_by_counter": dict(self.decode.frames_lost),
            "used_samples": dict(self.used),
            "unused_samples": dict(self.unused),
            "speed_samples_unused": dict(self.speed_unused),
            "estimates_out": self.estimates_out,
            "frames_out": self.frames_out,
            "publish_errors": self.publish_errors,
            "wall_duration_s": self.wall_duration_s,
            "active_s": self.active_s,
            "throughput_fps": self.throughput_fps,
            "busy_fraction": self.busy_fraction,
            "cpu_s": self.cpu_s,
            "recv_cpu_s": self.recv_cpu_s,
            "latency_s": lat,
            "speed": self.speed,
            "anchor": list(self.anchor) if self.anchor else None,
            "smoother_late_samples": int(self.smoother_report.get("late", 0)),
            "smoother_outliers": dict(self.smoother_report.get("outliers", {})),
            "stop_reason": self.stop_reason,
            "flushed_estimates": self.flushed,
            "receive_buffer": self.receive_buffer,
            "kernel_drops": self.kernel_drops,
            "max_backlog": self.max_backlog,
        }

    def speed_note(self) -> str:
        """One line saying the decoded speed samples were not used ("" when none decoded)."""
        if not self.speed_unused:
            return ""
        counts = ", ".join(f"{src} {n}" for src, n in sorted(self.speed_unused.items()))
        return (
            f"speed samples decoded but not used by the streaming smoother: {counts} "
            "(it uses one speed source with a track-level lag; the offline `nearcubic smooth` "
            "uses them)"
        )

    def summary(self) -> str:
        """One line; figures that need data the run did not have (a rate needs two batches
        of frames, a latency an estimate) are left out rather than printed as NaN."""
        lat = self.latency_percentiles()
        parts = [
            f"{self.frames_in} frames in ({self.decode.n_decoded} decoded, "
            f"{self.decode.n_rejected} rejected), {self.estimates_out} estimates out"
        ]
        if math.isfinite(self.throughput_fps):
            parts.append(f"{self.throughput_fps:.0f} frames/s")
        if math.isfinite(self.busy_fraction):
            parts.append(f"busy {100 * self.busy_fraction:.0f} %")
        if math.isfinite(lat["median"]):
            parts.append(
                f"latency median {1e3 * lat['median']:.1f} ms p95 {1e3 * lat['p95']:.1f} ms "
                f"max {1e3 * lat['max']:.1f} ms"
            )
        if self.kernel_drops:
            parts.append(f"{self.kernel_drops} dropped by the kernel")
        if self.stop_reason:
            parts.append(f"stopped: {self.stop_reason}")
        return ", ".join(parts)


#: ``on_estimates(rows)``: called with every block of newly published rows (`OUTPUT_DTYPE`).
EstimateCallback = Callable[[np.ndarray], None]


class LivePipeline:
    """Decode a bus live, smooth, and publish the estimates back on a bus.

    Parameters
    ----------
    bus : can.BusABC
        Where frames are read (and, unless `publish_bus` is given, published). Not closed.
    mapping : Mapping, optional
        Message set (default :func:`ingest.default_mapping`). Its ``smoother_*`` messages are
        the outputs; decoded samples of those kinds are counted as unused, not smoothed.
    smoother : AttitudeSmoother, optional
        Configuration (default ``AttitudeSmoother()``). Orientation sources without a noise in
        its ``orientation_noise`` are counted as unused.
    output_step : float
        Output grid spacing in sample seconds.
    arrival_slack : float
        See :class:`fusion.StreamingSmoother`.
    lag : float, optional
        Fixed lag (s) of the track-level model (source drift models, gyro bias random walk;
        see :class:`fusion.StreamingSmoother`); None (default): blocks alone.
    publish : bool
        Send the estimates on the bus (else only compute and count them).
    publish_bus : can.BusABC, optional
        Send them on this bus instead.
    speed : float
        Replay speed of the source (1 for a live vehicle); see the module's time base.
    time_origin : float, optional
        Sample time given to the first frame's bus timestamp (default: that timestamp).
    batch_size : int
        Frames per decoded batch: a batch is decoded as soon as this many frames are waiting,
        or after `recv_timeout` with fewer.
    recv_timeout : float
        Seconds one ``recv`` of the receive thread waits, and how often waiting frames are
        checked (see `DEFAULT_BATCH_SIZE` for when they are decoded).
    max_batch_age : float
        Wall seconds a received frame waits at most before it is decoded.
    receive_buffer : int or None
        Kernel receive buffer (bytes) to ask for on socket-based buses (None: leave it).
    on_estimates : callable, optional
        Called with each block of published rows (structured array, fields ``t``, ``qx`` …
        ``qw``, ``wx`` … ``az``).
    """

    def __init__(
        self,
        bus: can.BusABC,
        mapping: Mapping | None = None,
        smoother: AttitudeSmoother | None = None,
        *,
        output_step: float = DEFAULT_OUTPUT_STEP,
        arrival_slack: float = 0.0,
        lag: float | None = None,
        publish: bool = True,
        publish_bus: can.BusABC | None = None,
        speed: float = 1.0,
        time_origin: float | None = None,
        batch_size: int = DEFAULT_BATCH_SIZE,
        recv_timeout: float = DEFAULT_RECV_TIMEOUT,
        max_batch_age: float = DEFAULT_MAX_BATCH_AGE,
        receive_buffer: int | None = DEFAULT_RECEIVE_BUFFER,
        on_estimates: EstimateCallback | None = None,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"Expected `speed` to be positive and finite, got {speed!r}")
        if time_origin is not None and not math.isfinite(time_origin):
            raise ValueError(f"Expected `time_origin` to be finite or None, got {time_origin!r}")
        self.bus = bus
        self.mapping = mapping if mapping is not None else default_mapping()
        self.smoother = smoother if smoother is not None else AttitudeSmoother()
        self.lag = lag
        self.stream = self.smoother.stream(
            output_step=output_step, arrival_slack=arrival_slack, lag=lag
        )
        self.output_step = self.stream.output_step
        self.outputs = output_messages(self.mapping)
        if publish and not self.outputs.names():
            raise ValueError(
                "Expected the mapping to have smoother output messages (kinds "
                "smoother_attitude/smoother_rate/smoother_acceleration) to publish, got none in "
                f"{self.mapping.path}"
            )
        self.publish = bool(publish)
        self.publish_bus = publish_bus if publish_bus is not None else bus
        self.speed = float(speed)
        self.time_origin = time_origin
        if not recv_timeout > 0:
            raise ValueError(f"Expected `recv_timeout` > 0 s, got {recv_timeout!r}")
        if batch_size < 1:
            raise ValueError(f"Expected `batch_size` >= 1, got {batch_size!r}")
        if not max_batch_age >= 0:
            raise ValueError(f"Expected `max_batch_age` >= 0 s, got {max_batch_age!r}")
        self.recv_timeout = float(recv_timeout)
        self.max_batch_age = float(max_batch_age)
        self.batch_size = int(batch_size)
        self.decoder = Decoder(self.mapping)
        self._channel = str(getattr(bus, "channel_info", "bus"))
        self.on_estimates = on_estimates
        self.stats = LiveStats(speed=self.speed)
        if receive_buffer is not None:
            self.stats.receive_buffer = set_receive_buffer(bus, receive_buffer)
        # Drops are counted from here: a frame lost while the pipeline warms up is lost too.
        self._drops0 = receive_drops(bus)
        self._stop = threading.Event()
        self._warned_unpublishable = False
        self._stop_reason = "stopped"
        self._counters = dict.fromkeys(self.outputs.names(), 0)
        self._bus_stamped = {
            mm.source: mm.sensor_time is None for mm in self.mapping.messages.values()
        }
        self._orientation_sources = set(self.smoother.config.orientation_noise)
        self._times: list[np.ndarray] = []
        self._lat: list[np.ndarray] = []
        self._pub: list[np.ndarray] = []

    # -- control -----------------------------------------------------------------------
    def stop(self, reason: str = "stopped") -> None:
        """Ask :meth:`run` to end after the current batch (thread-safe; signal-handler safe:
        it only sets an event). `reason` becomes :attr:`LiveStats.stop_reason`."""
        self._stop_reason = str(reason)
        self._stop.set()

    def run(
        self,
        duration: float | None = None,
        idle_timeout: float | None = None,
        max_frames: int | None = None,
        stop_event: threading.Event | None = None,
        flush: bool = True,
    ) -> LiveStats:
        """Read, smooth and publish until a limit is reached; return the statistics.

        Parameters
        ----------
        duration : float, optional
            Wall seconds to run.
        idle_timeout : float, optional
            End when no frame arrived for this many seconds (counted from the start until
            the first frame).
        max_frames : int, optional
            End after this many frames.
        stop_event : threading.Event, optional
            End when it is set (as does :meth:`stop`).
        flush : bool
            At the end, finish the smoother and publish the estimates of the remaining data
            (they did not have a full window after them).
        """
        for name, v in (("duration", duration), ("idle_timeout", idle_timeout)):
            if v is not None and not (v > 0):
                raise ValueError(f"Expected `{name}` > 0 s or None, got {v!r}")
        stats = self.stats
        start = time.monotonic()
        rx = _Receiver(self.bus, self.recv_timeout, self.batch_size, max_frames)
        rx.start()
        reason = ""
        try:
            while True:
                if self._stop.is_set() or (stop_event is not None and stop_event.is_set()):
                    reason = self._stop_reason
                    break
                now = time.monotonic()
                if duration is not None and now - start >= duration:
                    reason = "duration"
                    break
                if idle_timeout is not None and now - rx.last_rx >= idle_timeout:
                    reason = "idle timeout"
                    break
                if max_frames is not None and stats.frames_in >= max_frames:
                    reason = "max frames"
                    break
                if rx.error is not None:
                    raise BusError(f"receiving from {self._channel} failed: {rx.error}") from (
                        rx.error
                    )
                n, oldest, newest_ts = rx.wait(min(self.recv_timeout, _SLICE_S))
                if n and (
                    n >= self.batch_size
                    or stats.anchor is None
                    or time.monotonic() - oldest >= self.max_batch_age
                    or self._sample_time(newest_ts) >= self._next_due()
                ):
                    self._take(rx)
        finally:
            rx.halt()
        # Frames read before the receiver stopped are still smoothed: none is dropped.
        self._take(rx)
        drops1 = receive_drops(self.bus)
        if self._drops0 is not None and drops1 is not None:
            stats.kernel_drops = (drops1 - self._drops0) % (1 << 32)
            if stats.kernel_drops:
                log.error(
                    "The kernel dropped %d frames on %s: its receive queue overflowed "
                    "(receive buffer %s bytes)",
                    stats.kernel_drops,
                    self._channel,
                    stats.receive_buffer,
                )
        stats.max_backlog = rx.max_backlog
        stats.recv_cpu_s += rx.cpu_s
        if flush:
            t_work = time.perf_counter()
            cpu0 = time.thread_time()
            before = stats.estimates_out
            self._publish(self.stream.finish())
            stats.flushed = stats.estimates_out - before
            stats.busy_s += time.perf_counter() - t_work
            stats.cpu_s += time.thread_time() - cpu0
        stats.wall_end = time.time()
        if math.isnan(stats.wall_start):
            stats.wall_start = stats.wall_end
        stats.stop_reason = reason
        stats.smoother_report = self.stream.report
        log.info("Live pipeline ended (%s): %s", reason, stats.summary())
        if stats.speed_note():
            log.info("%s", stats.speed_note())
        return stats

    def warm_up(self) -> float:
        """Pay one-off costs (first solves, caches) on a throwaway smoother; returns seconds.

        The first block solved in a process takes several times longer than later ones; a
        live run that starts cold publishes its first estimates late.
        """
        t_start = time.perf_counter()
        cfg = self.smoother.config
        n = int(3 * cfg.window / 0.01)
        t = np.arange(n) * 0.01
        rot = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 0.1]))
        w = np.tile([0.0, 0.0, 0.1], (n, 1))
        stream = self.smoother.stream(output_step=self.output_step, lag=self.lag)
        rates = [RateSamples(t, w, "gyro")] if cfg.smoothing is not None else []
        stream.push([OrientationSamples(t, rot, s) for s in cfg.orientation_noise], rates)
        stream.finish()
        return time.perf_counter() - t_start

    # -- work --------------------------------------------------------------------------
    def _next_due(self) -> float:
        """Sample time whose arrival lets the smoother solve its next block (−inf: unknown).

        Block k of the current track covers ``[k·step, k·step + window]`` and is solved once
        samples up to its end (+ arrival slack) arrived (`fusion.StreamingSmoother.next_due`).
        """
        return self.stream.next_due

    def _sample_time(self, ts: float) -> float:
        """Sample time a bus-stamped frame received at bus time `ts` gets."""
        return self.stats.time_base.sample_time(ts)

    def _take(self, rx: _Receiver) -> None:
        """Decode and smooth the frames the receive thread has read."""
        msgs = rx.take()
        if not msgs:
            return
        stats = self.stats
        stats.wall_last_frame = time.time()
        t_work = time.perf_counter()
        cpu0 = time.thread_time()
        if stats.frames_in == 0:
            stats.wall_start = stats.wall_last_frame
        batch = FrameBatch.from_messages(msgs, origin=self._channel, first_index=stats.frames_in)
        stats.frames_in += len(msgs)
        self._handle(self.decoder.decode(batch))
        stats.busy_s += time.perf_counter() - t_work
        stats.cpu_s += time.thread_time() - cpu0

    def _handle(self, result) -> None:
        stats = self.stats
        stats.decode.merge(result.report)
        if stats.anchor is None:
            self._set_anchor(result)
        orientations, rates = [], []
        for src, o in result.orientations.items():
            if not len(o):
                continue
            if src not in self._orientation_sources:
                stats.unused[src] += len(o)
                continue
            orientations.append(OrientationSamples(self._time(src, o.times), o.rotations, src))
            stats.used[src] += len(o)
        for src, r in result.rates.items():
            if not len(r):
                continue
            if src == "smoother":  # another pipeline's output on the same bus
                stats.unused[src] += len(r)
                continue
            rates.append(RateSamples(self._time(src, r.times), r.rates, src))
            stats.used[src] += len(r)
        for src, a in result.accelerations.items():
            stats.unused[src] += len(a)
        speed = None
        for src, v in result.speeds.items():
            if not len(v):
                continue
            # With a lag the fixed-lag levelling fit takes one speed source; without one no
            # levelling fit runs: decoded, counted, not used (`speed_note`).
            if self.lag is not None and speed is None and len(result.speeds) == 1:
                speed = SpeedSamples(self._time(src, v.times), v.speed, src)
                stats.used[src] += len(v)
            else:
                stats.unused[src] += len(v)
                stats.speed_unused[src] += len(v)
        if orientations or rates or speed is not None:
            self._publish(self.stream.push(orientations, rates, speed))

    def _set_anchor(self, result) -> None:
        """Pair the earliest bus timestamp of the first decoded batch with its sample time."""
        bus_t = [
            float(c.times.min())
            for family in (result.orientations, result.rates, result.accelerations)
            for src, c in family.items()
            if len(c) and self._bus_stamped.get(src, True)
        ]
        if bus_t:
            ts0 = min(bus_t)
            self.stats.anchor = (ts0, ts0 if self.time_origin is None else self.time_origin)
            return
        sensor_t = [
            float(c.times.min())
            for family in (result.orientations, result.rates, result.accelerations)
            for c in family.values()
            if len(c)
        ]
        if sensor_t:
            # Sensor times only: the samples carry no bus timestamp, the wall clock stands in.
            self.stats.anchor = (time.time(), min(sensor_t))

    def _time(self, source: str, times: np.ndarray) -> np.ndarray:
        """Sample times of decoded `times` (bus timestamps, or sensor times)."""
        if not self._bus_stamped.get(source, True):
            return times
        return self.stats.time_base.sample_time(times)

    def _publish(self, rows: np.ndarray) -> None:
        if not rows.size:
            return
        stats = self.stats
        t = np.ascontiguousarray(rows["t"])
        if self.publish:
            done = self._send(rows, t)
        else:
            done = np.full(t.size, time.time())
        base = stats.time_base or TimeBase(math.nan, math.nan, self.speed)
        self._times.append(t)
        self._pub.append(done)
        self._lat.append(done - base.bus_time(t))
        stats.estimate_times = np.concatenate(self._times)
        stats.published_wall = np.concatenate(self._pub)
        stats.latency_s = np.concatenate(self._lat)
        stats.estimates_out += t.size
        if self.on_estimates is not None:
            self.on_estimates(rows)

    def _send(self, rows: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Encode and send the rows' output frames; returns the wall time each row was out."""
        out = self.outputs
        batches: list[FrameBatch] = []
        if out.attitude:
            q = np.column_stack([rows[f"q{c}"] for c in "xyzw"])
            rot = Rotation.from_quat(q)
            batches.append(self._encode(out.attitude, OrientationSamples(t, rot, "smoother")))
        for name, prefix in ((out.rate, "w"), (out.acceleration, "a")):
            if name:
                v = np.column_stack([rows[f"{prefix}{c}"] for c in "xyz"])
                # α is NaN where the smoother could only give the track-level estimate, and
                # a value beyond the DBC signal's range cannot be encoded: those rows of this
                # message are not sent (counted as publish errors), the others are.
                ok = np.isfinite(v).all(axis=1)
                batch = None
                if ok.any():
                    try:
                        batch = self._encode(name, (t[ok], v[ok]))
                    except ValueError as exc:
                        self._unpublishable(name, exc)
                        ok[:] = False
                if not ok.all():
                    self.stats.publish_errors += int(np.count_nonzero(~ok))
                    self._unpublishable(name, "non-finite values")
                if batch is not None:
                    batches.append(batch)
        if not batches:
            return np.full(t.size, time.time())
        messages = encode_batch(batches).to_messages()
        done = np.full(t.size, np.nan)
        row_of = np.searchsorted(t, [m.timestamp for m in messages])
        send = self.publish_bus.send
        stats = self.stats
        for i, msg in enumerate(messages):
            try:
                send(msg)
            except can.CanError as exc:
                stats.publish_errors += 1
                if stats.publish_errors == 1:
                    log.warning("Publishing an estimate frame failed: %r", exc)
            else:
                stats.frames_out += 1
            done[min(row_of[i], t.size - 1)] = time.time()  # the row's last frame is out
        # A row none of whose frames could be sent counts as out when its neighbours are.
        return _fill_forward(done)

    def _unpublishable(self, name: str, why: object) -> None:
        if not self._warned_unpublishable:
            self._warned_unpublishable = True
            log.warning("Estimates of %s could not be encoded and were not sent: %s", name, why)

    def _encode(self, name: str, data) -> FrameBatch:
        n = len(data) if isinstance(data, OrientationSamples) else data[0].size
        mm = self.mapping.messages[name]
        start = self._counters[name]
        self._counters[name] = (start + n) % mm.counter_modulus if mm.counter else 0
        if isinstance(data, OrientationSamples):
            return encode_orientations(data, self.mapping, name, start_counter=start)
        return encode_vectors(data[0], data[1], self.mapping, name, start_counter=start)


def _fill_forward(done: np.ndarray) -> np.ndarray:
    """NaN entries take the next finite value (or the last one at the end)."""
    if not np.isnan(done).any():
        return done
    idx = np.where(np.isnan(done), done.size, np.arange(done.size))
    nxt = np.minimum.accumulate(idx[::-1])[::-1]
    last = done[np.isfinite(done)][-1] if np.isfinite(done).any() else time.time()
    return np.where(nxt < done.size, done[np.minimum(nxt, done.size - 1)], last)
