"""End-to-end validation: synthetic drive → Player → bus → live pipeline → bus → truth.

:func:`validate` makes a seeded synthetic drive with exact truth, encodes its 1 kHz IMU
attitude, 200 Hz gyro and 30 Hz camera samples as frames of the mapping, plays them onto a bus
with :class:`replay.Player` at `speed` × real time, runs a :class:`replay.live.LivePipeline` on
the same bus, reads the published estimates back from the bus (decoded with :mod:`ingest`, so
counters and CRCs are checked), compares them with the truth (:mod:`replay.accuracy`) and
returns a :class:`ValidationResult` whose ``report`` is JSON-ready (every check with its
measured value, threshold and verdict). Its plots are drawn by :mod:`nearcubic.plot`
(``nearcubic validate --plots``; :func:`nearcubic.plot.plot_validation`).

On python-can's ``virtual`` bus, player and pipeline run in threads of this process; on any
other interface (e.g. ``socketcan`` on ``vcan0``) the player and the pipeline run in separate
processes and this process only listens.

Time of the estimates: the classic output messages carry no time. Estimate ``k`` of the
read-back sequence gets the ``k``-th published sample time from the pipeline's grid runs; the
counters (4 bit, checked by the decoder) prove that no frame was lost in between, and the
``time_alignment`` check proves the times independently: the truth shift that minimises the
angular-velocity error must be 0 grid steps.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import multiprocessing
import os
import queue
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path

import can
import numpy as np
from scipy.spatial.transform import Rotation

from ingest import (
    FrameBatch,
    Mapping,
    atomic_write,
    decode_frames,
    default_mapping,
    encode_orientations,
    encode_rates,
    encode_speed,
)
from ingest import merge_batches as encode_batch

from ._player import Player
from .accuracy import error_angle, error_summary
from .live import (
    DEFAULT_OUTPUT_STEP,
    DEFAULT_RECEIVE_BUFFER,
    LivePipeline,
    TimeBase,
    latency_percentiles,
    output_messages,
    receive_drops,
    set_receive_buffer,
)
from .synth import sensor_suite, simulate

__all__ = [
    "DEFAULT_SPEED",
    "FAULTS",
    "HOST_LATENESS_LIMIT_S",
    "OTHER_CPU_LIMIT",
    "TIMING_CHECKS",
    "VERDICTS",
    "TIMESTAMPS",
    "Thresholds",
    "ValidationResult",
    "drive_frames",
    "judge",
    "replay_mapping",
    "validate",
]

log = logging.getLogger(__name__)

#: Faults `validate` can inject to prove that its checks fail on a broken chain:
#: ``"drop"`` the player leaves out every 50th frame; ``"corrupt"`` one payload byte of every
#: 100th frame is flipped (the CRC rejects it); ``"time-offset"`` the pipeline's time origin is
#: shifted by `FAULT_OFFSET_STEPS` output steps (estimates published for the wrong times).
FAULTS = ("drop", "corrupt", "time-offset")

#: Grid steps of truth shift searched by the time-alignment check.
ALIGNMENT_SEARCH_STEPS = 15

#: Wall seconds of time-base bias the alignment check tolerates. The bus stamps a frame when
#: it is sent, so the player's mean send lateness (measured 0.1–1 ms with the pipeline sharing
#: the GIL, up to 3 ms on the loaded 2-core machine) shifts sample times by lateness × speed.
ALIGNMENT_TOLERANCE_WALL_S = 3e-3

#: Player send lateness (p95) above which the host, not the software, is blamed for failures
#: of the checks that depend on wall-clock timing (see `TIMING_CHECKS`), by how the samples
#: are stamped (`_sample_times`):
#:
#: * ``"bus"``: a lateness δ (wall) mislabels a sample by δ × speed of drive time, an attitude
#:   error of ≈ |ω| δ speed: 10 ms of *drive* time (0.3° at 30°/s, the attitude limit).
#: * ``"mixed"`` (the shipped set: IMU and gyro carry their clock, the 30 Hz camera does not):
#:   only the camera's samples move; 30 ms of drive time moves them by ≈ 1° at 30°/s, their
#:   σ, beyond which they contradict the IMU more than their noise.
#: * ``"sensor"`` (every input stamped): only the latency check depends on the host; 5 ms of
#:   wall time, a tenth of the latency margin's scale.
HOST_LATENESS_LIMIT_S = {"bus": 0.01, "mixed": 0.03, "sensor": 5e-3}
#: Whether the limit above is in drive seconds (divided by the speed) or wall seconds.
_LIMIT_IN_DRIVE_TIME = {"bus": True, "mixed": True, "sensor": False}

#: Share of the host's CPU capacity other processes must have used during the run for a late
#: player to be blamed on the host: one other CPU-bound job on a 2-core machine uses 0.5.
OTHER_CPU_LIMIT = 0.2

#: Checks whose outcome depends on wall-clock timing, by sample stamping. Bus stamps: a late
#: player moves every sample, so accuracy, alignment and coverage depend on it. Mixed: the
#: camera's samples move ahead of the IMU's, the streaming smoother solves early and drops
#: IMU samples as late (gaps: coverage and accuracy), but the gyro-dominated time alignment
#: cannot shift (a clock fault is always caught). Every input stamped: only the latency.
_STREAM_TIMING = ("coverage", "attitude_rms_deg", "rate_rms_dps", "accel_rms_dps2",
                  "latency_p95_s")  # fmt: skip
TIMING_CHECKS = {
    "bus": (*_STREAM_TIMING, "time_alignment"),
    "mixed": _STREAM_TIMING,
    "sensor": ("latency_p95_s",),
}

#: Default replay speed: 2× real time passes the accuracy checks on a 2-core machine with
#: other CPU-bound work (measured at load average 7: attitude 0.019°); at 5× the player (in
#: Python, ≈ 4900 frames/s with the sensor-time frames) falls 60+ ms behind there and the
#: bus-stamped 30 Hz camera samples move by lateness × speed.
DEFAULT_SPEED = 2.0

#: Sample time stamping of the validation frames (`validate`'s ``timestamps``).
TIMESTAMPS = ("sensor", "receive")

#: Verdicts of a validation run (``report["verdict"]``) and the CLI's exit codes for them.
VERDICTS = {"passed": 0, "failed": 1, "host overloaded": 3}

#: Output steps the ``"time-offset"`` fault shifts the pipeline's time origin by.
FAULT_OFFSET_STEPS = 10

#: Wall seconds without output frames after the pipeline stopped that end the read-back.
_QUIET_S = 0.5

#: Input message of each synthetic sensor in the shipped classic message set.
_SENSOR_MESSAGES = {"imu": "IMU_QUAT", "gyro": "IMU_RATE", "camera": "CAM_POSE"}
#: The wheel speed's message, sent when the suite has one (the drifting suites), as
#: ``nearcubic synth`` does; the live pipeline decodes and counts it, without using it.
_SPEED_MESSAGE = "VEH_SPEED"


@dataclass(frozen=True)
class Thresholds:
    """Pass limits of :func:`validate` (RMS over every estimate inside the drive).

    The accuracy limits were measured on the virtual bus with bus-stamped samples (city
    drive, 10–15 s, 20× speed, seeds 0–2): attitude RMS 0.03–0.05°, ω RMS 0.5–0.7°/s, α RMS
    15–21°/s² (the exact-timestamp batch fit gives 0.02°, 0.26°/s, 9.8°/s²). With the
    sensor's clock in the frames (the default) and 2× speed on the loaded 2-core machine
    (load average 7): 0.019°, 0.18–0.19°/s, 3.5–3.7°/s². They are still far below what a
    broken chain gives (3 output steps of time offset: ≈ 0.3° and 3°/s).

    `latency_margin_s` 0.15 s: the block solve takes 20–50 ms here unloaded and the p95
    latency at 2× under that load was 1.08 s against (2 s window) / 2 + 0.05 s; a pipeline
    that falls behind grows its latency by the whole backlog (seconds) and still fails.

    Attributes
    ----------
    attitude_rms_deg, rate_rms_dps, accel_rms_dps2 : float
    latency_margin_s : float
        Allowed p95 latency beyond the smoother's inherent delay, wall seconds: the check is
        ``p95 < (window + arrival_slack) / speed + latency_margin_s``.
    min_coverage : float
        Fraction of the drive the estimates must cover.
    """

    attitude_rms_deg: float = 0.25
    rate_rms_dps: float = 2.5
    accel_rms_dps2: float = 60.0
    latency_margin_s: float = 0.15
    min_coverage: float = 0.9


@dataclass
class ValidationResult:
    """Outcome of :func:`validate`.

    Attributes
    ----------
    passed : bool
    report : dict
        JSON-ready: ``passed``, ``config``, ``thresholds``, ``checks`` (list of ``name``,
        ``value``, ``limit``, ``passed``, ``detail``), ``player``, ``pipeline``, ``readback``,
        ``errors`` (RMS and max per quantity, :func:`replay.accuracy.error_summary`),
        ``plots`` (the PNGs :func:`nearcubic.plot.plot_validation` wrote).
    series : dict of str to ndarray
        Per-estimate arrays for plotting (:func:`nearcubic.plot.validation_figures`):
        ``t``, ``attitude_error_deg``, ``w``, ``w_true``, ``a``, ``a_true`` (deg/s, deg/s²),
        ``latency_s``; and input residuals ``res_<source>_t``, ``res_<source>_deg``,
        ``res_<source>_flag``.
    """

    passed: bool
    report: dict
    series: dict = field(default_factory=dict, repr=False)

    @property
    def verdict(self) -> str:
        """``"passed"``, ``"failed"`` or ``"host overloaded"`` (a key of `VERDICTS`)."""
        return self.report["verdict"]

    @property
    def verdict_text(self) -> str:
        """One line: the verdict and, when the host is blamed, its measured lateness."""
        if self.verdict != "host overloaded":
            return f"validation {'passed' if self.passed else 'FAILED'}"
        host = self.report["host"]
        return (
            f"validation INCONCLUSIVE: host overloaded: lateness p95 "
            f"{host['lateness_p95_ms']:.3g} ms (limit {host['limit_ms']:.3g} ms), other "
            f"processes used {_share(host['other_cpu_share'])} of the CPU; "
            f"timing-dependent checks {', '.join(host['blamed'])} not counted"
        )

    def write(self, path: str | Path) -> None:
        """Write the report as JSON (atomically: a previous report stays until it is whole)."""
        text = json.dumps(self.report, indent=2, default=_json_default) + "\n"
        with atomic_write(path, "w", encoding="utf-8") as f:
            f.write(text)


def _share(x: float | None) -> str:
    return "an unknown share" if x is None else f"{100 * x:.0f} %"


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def drive_frames(
    duration: float,
    seed: int,
    profile: str,
    mapping: Mapping | None = None,
    suite: str = "fast_imu",
    sensor_clock_offset: float = 0.0,
) -> tuple[object, object, list[can.Message]]:
    """The synthetic drive, its recording (by default 1 kHz IMU, 200 Hz gyro, 30 Hz camera;
    the drifting suites add a 50 Hz wheel speed, sent as ``VEH_SPEED``) and frames.

    The drive and samples are :func:`replay.synth.simulate` of (`duration`, `seed`,
    `profile`, `suite`) — the same as ``nearcubic synth`` with those arguments — so a player
    process rebuilds the same frames. `suite` is a `replay.synth.SUITES` name.
    With a sensor-time mapping (``default_mapping(timestamps="sensor")``) the IMU and gyro
    frames carry the sensor's clock, which `sensor_clock_offset` (s) shifts against the
    truth (the ``"time-offset"`` fault); bus timestamps stay the drive's.

    Returns
    -------
    trajectory : replay.synth.Trajectory
    recording : replay.synth.SyntheticRecording
    messages : list of can.Message
        Bus order, timestamps in drive seconds.
    """
    mapping = mapping if mapping is not None else default_mapping()
    rec = simulate(duration, seed, profile, suite)
    wanted = [*_SENSOR_MESSAGES.values(), *([_SPEED_MESSAGE] if rec.speed is not None else [])]
    missing = [m for m in wanted if m not in mapping.messages]
    if missing:
        raise ValueError(
            f"Expected the mapping to have the input messages {missing} of the shipped set, "
            f"got {sorted(mapping.messages)}"
        )
    drive = rec.trajectory
    batches = []
    for source, message in _SENSOR_MESSAGES.items():
        s = rec.samples[source]
        if sensor_clock_offset:
            s = _shifted(s, sensor_clock_offset)
        enc = encode_rates if source == "gyro" else encode_orientations
        batches.append(enc(s, mapping, message))
    if rec.speed is not None:
        s = _shifted(rec.speed, sensor_clock_offset) if sensor_clock_offset else rec.speed
        batches.append(encode_speed(s, mapping, _SPEED_MESSAGE))
    messages = encode_batch(batches).to_messages()
    if sensor_clock_offset:  # the frames go out at the true times; only their clocks are off
        for m in messages:
            m.timestamp -= sensor_clock_offset
    return drive, rec, messages


#: Seconds of sensor-clock skew against the bus clock a replay allows beyond the drive's
#: length: at `speed` × real time the sensor clock runs `speed` times the bus clock, so the
#: offset drifts by up to the drive's duration; the decoder's default (1 s, for a live
#: bus) would reject sensor times whenever a busy host delays a batch.
REPLAY_SKEW_SLACK_S = 10.0


def replay_mapping(fd: bool, timestamps: str, duration: float) -> Mapping:
    """The shipped message set for a replay of `duration` s: sensor-time skew and companion
    join age widened to the drive's length (+ `REPLAY_SKEW_SLACK_S`).

    A busy host can stall the player between a companion frame and its frame for longer
    than the live default (0.1 s); the join stays exact (each companion frame serves one
    frame, the latest unused one before it), and a lost companion is still rejected.
    """
    m = default_mapping(fd=fd, timestamps=timestamps)
    skew = duration + REPLAY_SKEW_SLACK_S
    entries = [*m.messages.values(), *m.companion_readers.values()]
    entries += [e for es in m.entries_by_key.values() for e in es]
    new = {
        id(e): dataclasses.replace(
            e,
            sensor_time_max_skew=max(skew, e.sensor_time_max_skew),
            join_max_age=max(skew, e.join_max_age),
        )
        for e in entries
        if e.sensor_time is not None or e.companions
    }
    sub = lambda e: new.get(id(e), e)  # noqa: E731
    return dataclasses.replace(
        m,
        messages={k: sub(v) for k, v in m.messages.items()},
        by_key={k: sub(v) for k, v in m.by_key.items()},
        entries_by_key={k: tuple(sub(e) for e in v) for k, v in m.entries_by_key.items()},
        companion_readers={k: sub(v) for k, v in m.companion_readers.items()},
    )


def _shifted(samples, offset: float):
    """Any `fusion` sample container with its times shifted by `offset` (s)."""
    return dataclasses.replace(samples, times=samples.times + offset)


def _fault_offset(fault: str | None) -> float:
    return FAULT_OFFSET_STEPS * DEFAULT_OUTPUT_STEP if fault == "time-offset" else 0.0


def _apply_fault(messages: list[can.Message], fault: str | None) -> list[can.Message]:
    if fault == "drop":
        return [m for i, m in enumerate(messages) if i % 50 != 49]
    if fault == "corrupt":
        out = list(messages)
        for i in range(99, len(out), 100):
            m = out[i]
            data = bytearray(m.data)
            data[3] ^= 0x10
            out[i] = can.Message(
                timestamp=m.timestamp,
                arbitration_id=m.arbitration_id,
                is_extended_id=m.is_extended_id,
                data=data,
                is_fd=m.is_fd,
            )
        return out
    return messages


# -- the two halves, runnable in threads or processes -----------------------------------------
#: Wall seconds without input frames after which the pipeline of a validation run ends.
PIPELINE_IDLE_S = 3.0


def _pipeline_job(bus_kwargs, mapping_fd, timestamps, duration, speed, origin, ready, stop,
                  results) -> None:  # fmt: skip
    """Run a LivePipeline until the bus is idle or `stop`; put its statistics into `results`."""
    try:
        bus = can.Bus(**bus_kwargs)
        try:
            pipe = LivePipeline(
                bus,
                replay_mapping(mapping_fd, timestamps, duration),
                speed=speed,
                time_origin=origin,
            )
            pipe.warm_up()
            ready.set()
            stats = pipe.run(idle_timeout=PIPELINE_IDLE_S, stop_event=stop)
        finally:
            bus.shutdown()
        results.put(
            (
                "pipeline",
                {
                    "summary": stats.to_dict(),
                    "estimate_times": stats.estimate_times,
                    "latency_s": stats.latency_s,
                    "grid_runs": stats.grid_runs(pipe.output_step),
                    "anchor": stats.anchor,
                    "flushed": stats.flushed,
                    "window": pipe.smoother.config.window + pipe.stream.arrival_slack,
                    "output_step": pipe.output_step,
                },
            )
        )
    except Exception as exc:  # reported to the validating process, which raises it
        ready.set()
        results.put(("error", f"pipeline: {type(exc).__name__}: {exc}"))


def _player_job(bus_kwargs, duration, seed, profile, suite, mapping_fd, timestamps, speed,
                fault, ready, go, results):  # fmt: skip
    """Rebuild the drive's frames, wait for `go`, play them."""
    try:
        mapping = replay_mapping(mapping_fd, timestamps, duration)
        _, _, messages = drive_frames(
            duration, seed, profile, mapping, suite, sensor_clock_offset=_fault_offset(fault)
        )
        messages = _apply_fault(messages, fault)
        bus = can.Bus(**bus_kwargs)
        try:
            ready.set()
            go.wait()
            # spin_margin=0: the player's final busy-wait holds the GIL, which a pipeline
            # thread in the same process needs; sleeping to the target costs ~0.1 ms lateness.
            stats = Player(bus, speed=speed, spin_margin=0.0).play(messages)
        finally:
            bus.shutdown()
        summary = {k: v for k, v in asdict(stats).items() if k != "lateness_ms"}
        results.put(("player", {"summary": summary, "generated": len(messages)}))
    except Exception as exc:
        ready.set()
        results.put(("error", f"player: {type(exc).__name__}: {exc}"))


def _listen(bus: can.BusABC, ids: set[int], until: threading.Event, out: list) -> None:
    """Collect frames with ids in `ids` until `until` is set and the bus is quiet."""
    quiet_since = None
    while True:
        msg = bus.recv(timeout=0.05)
        if msg is not None:
            if msg.arbitration_id in ids and not msg.is_error_frame:
                out.append(msg)
            quiet_since = None
            continue
        if until.is_set():
            now = time.monotonic()
            quiet_since = now if quiet_since is None else quiet_since
            if now - quiet_since >= _QUIET_S:
                return


def validate(
    duration: float = 15.0,
    speed: float = DEFAULT_SPEED,
    seed: int = 0,
    profile: str = "city",
    *,
    interface: str = "virtual",
    channel: str | None = None,
    bus_options: dict | None = None,
    fd: bool = False,
    thresholds: Thresholds | None = None,
    fault: str | None = None,
    timeout: float | None = None,
    suite: str = "fast_imu",
    timestamps: str = "sensor",
) -> ValidationResult:
    """Run the whole chain once and check it against the truth.

    Parameters
    ----------
    duration : float
        Drive seconds.
    speed : float
        Replay speed factor.
    seed : int
    profile : str
        Drive profile (`replay.synth.PROFILES`).
    interface, channel : str
        python-can bus. ``"virtual"`` (default; a fresh channel name unless given) runs player
        and pipeline in threads; anything else runs them in separate processes.
    bus_options : dict, optional
        Extra keyword arguments of :func:`can.Bus` (e.g. ``bitrate``).
    fd : bool
        Use the shipped CAN FD message set (its outputs carry their sample time).
    thresholds : Thresholds, optional
    fault : str, optional
        One of `FAULTS`, to check that the validation catches it.
    timeout : float, optional
        Wall seconds to wait for the run (default: generous, from duration and speed).
    suite : str
        A `replay.synth.SUITES` name. Default ``"fast_imu"``: 1 kHz IMU + 200 Hz gyro + 30 Hz
        camera (≈ 1230 frames/s); ``"standard"`` has the 200 Hz IMU (≈ 430 frames/s; for slow,
        e.g. emulated, machines); the drifting suites check the chain on a drifting AHRS.
    timestamps : {"sensor", "receive"}
        ``"sensor"`` (default): IMU and gyro frames carry the sensor's own clock (the shipped
        ``IMU_*_TIME`` companion messages, twice the IMU frames), so player lateness on a
        busy host cannot mislabel the samples — the check measures the software, not the
        host. ``"receive"``: samples take the bus timestamps (× `speed`), as logs recorded
        without sensor time; lateness then shifts them.

    Returns
    -------
    ValidationResult
    """
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"Expected `duration` > 0 s, got {duration!r}")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"Expected `speed` > 0 and finite, got {speed!r}")
    if fault is not None and fault not in FAULTS:
        raise ValueError(f"Expected `fault` to be one of {FAULTS} or None, got {fault!r}")
    thresholds = thresholds if thresholds is not None else Thresholds()
    if timestamps not in TIMESTAMPS:
        raise ValueError(f"Expected `timestamps` to be one of {TIMESTAMPS}, got {timestamps!r}")
    mapping = replay_mapping(fd, timestamps, duration)
    outs = output_messages(mapping)
    drive, rec, messages = drive_frames(duration, seed, profile, mapping, suite)
    t_first = float(messages[0].timestamp)
    origin = t_first + _fault_offset(fault)  # bus-stamped sources: the pipeline's time base
    virtual = interface == "virtual"
    if virtual and channel is None:
        channel = f"nearcubic-validate-{uuid.uuid4().hex[:8]}"
    bus_kwargs = {"interface": interface, "channel": channel, **(bus_options or {})}
    if fd:
        bus_kwargs.setdefault("fd", True)
    if timeout is None:
        timeout = 60.0 + 5.0 * duration / speed

    out_ids = {mapping.messages[n].frame_id for n in outs.names()}
    listener = can.Bus(
        **bus_kwargs, can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in sorted(out_ids)]
    )
    set_receive_buffer(listener, DEFAULT_RECEIVE_BUFFER)
    listener_drops0 = receive_drops(listener)
    listener_drops = None
    collected: list[can.Message] = []
    results: dict[str, dict] = {}
    if virtual:
        ctx_event, ctx_queue = threading.Event, queue.Queue
        spawn = lambda f, a: threading.Thread(target=f, args=a, daemon=True)  # noqa: E731
    else:
        ctx = multiprocessing.get_context(
            "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        )
        ctx_event, ctx_queue = ctx.Event, ctx.Queue
        spawn = lambda f, a: ctx.Process(target=f, args=a, daemon=True)  # noqa: E731
    ready, player_ready, stop, go = ctx_event(), ctx_event(), ctx_event(), ctx_event()
    cpu0 = _cpu_sample()
    done = threading.Event()
    q = ctx_queue()
    workers = []
    try:
        pipe_w = spawn(
            _pipeline_job, (bus_kwargs, fd, timestamps, duration, speed, origin, ready, stop, q)
        )
        play_w = spawn(
            _player_job,
            (bus_kwargs, duration, seed, profile, suite, fd, timestamps, speed, fault,
             player_ready, go, q),
        )  # fmt: skip
        workers = [pipe_w, play_w]
        # The virtual bus queues every frame for the listener without limit: it is drained at
        # the end, and no third thread competes for the GIL. A kernel socket's receive buffer
        # is small, so there a thread reads along.
        listen_t = threading.Thread(target=_listen, args=(listener, out_ids, done, collected))
        pipe_w.start()
        play_w.start()
        if not virtual:
            listen_t.start()
        for name, ev in (("live pipeline", ready), ("player", player_ready)):
            if not ev.wait(timeout):
                raise TimeoutError(f"the {name} was not ready within {timeout} s")
        go.set()
        deadline = time.monotonic() + timeout + PIPELINE_IDLE_S
        while "player" not in results or "pipeline" not in results:
            _collect(q, results, deadline)
        done.set()
        if virtual:
            _listen(listener, out_ids, done, collected)
        else:
            listen_t.join(timeout)
        drops1 = receive_drops(listener)
        if listener_drops0 is not None and drops1 is not None:
            listener_drops = (drops1 - listener_drops0) % (1 << 32)
    finally:
        stop.set()
        go.set()
        done.set()
        for w in workers:
            if w.is_alive():
                w.join(5.0)
        listener.shutdown()
    other_cpu = _other_cpu_share(cpu0, _cpu_sample())
    return _evaluate(
        drive, rec, mapping, outs, collected, results, thresholds,
        {"duration_s": duration, "speed": speed, "seed": seed, "profile": profile,
         "interface": interface, "channel": channel, "fd": fd, "fault": fault,
         "mode": "threads" if virtual else "processes", "frames_generated": len(messages),
         "timestamps": timestamps, "other_cpu_share": other_cpu,
         "suite": suite, "readback_kernel_drops": listener_drops,
         "sample_times": _sample_times(mapping)},
    )  # fmt: skip


def _cpu_sample() -> tuple[float, float, float] | None:
    """(wall s, busy CPU s of the whole host, CPU s of this process and its waited children);
    None where the host's CPU time is not readable (/proc/stat is Linux's)."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    # user nice system idle iowait irq softirq steal: busy = all but idle and iowait
    ticks = [int(v) for v in fields[1:9]]
    busy = (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")
    t = os.times()
    return time.monotonic(), busy, t.user + t.system + t.children_user + t.children_system


def _other_cpu_share(a, b) -> float | None:
    """Share of the host's CPU capacity other processes used between two `_cpu_sample`s."""
    if a is None or b is None or b[0] - a[0] < _MIN_CPU_INTERVAL_S:
        return None
    others = max(0.0, (b[1] - a[1]) - (b[2] - a[2]))
    return min(1.0, others / ((b[0] - a[0]) * (os.cpu_count() or 1)))


#: Shortest interval (s) the CPU share is computed over: /proc/stat counts in clock ticks
#: (10 ms), so shorter intervals are mostly rounding.
_MIN_CPU_INTERVAL_S = 1.0


def _sample_times(mapping: Mapping) -> str:
    """``"sensor"``: every input message carries the sensor's own time; ``"mixed"``: the IMU
    and the gyro do (the shipped classic set: the camera has no time signal); else ``"bus"``."""
    stamped = {s: mapping.messages[m].sensor_time is not None for s, m in _SENSOR_MESSAGES.items()}
    if all(stamped.values()):
        return "sensor"
    return "mixed" if stamped["imu"] and stamped["gyro"] else "bus"


def _collect(q, results: dict, deadline: float) -> None:
    left = deadline - time.monotonic()
    if left <= 0:
        raise TimeoutError(f"validation run incomplete; have {sorted(results)}")
    try:
        kind, payload = q.get(timeout=min(left, 1.0))
    except queue.Empty:
        return
    if kind == "error":
        raise RuntimeError(payload)
    results[kind] = payload


def _check(checks: list, name: str, value, limit, passed: bool, detail: str) -> None:
    checks.append(
        {"name": name, "value": value, "limit": limit, "passed": bool(passed), "detail": detail}
    )


def _evaluate(drive, rec, mapping, outs, collected, results, th: Thresholds, config):
    player, pipe = results["player"], results["pipeline"]
    ps = pipe["summary"]
    checks: list[dict] = []
    sent = player["summary"]["sent"]
    all_sent = sent == config["frames_generated"] and player["summary"]["errors"] == 0
    _check(checks, "input_frames_delivered", ps["frames_in"], sent,
           ps["frames_in"] == sent and all_sent,
           f"generated {config['frames_generated']}, player sent {sent}, pipeline read "
           f"{ps['frames_in']}")  # fmt: skip
    # Frames the kernel dropped because a socket's receive queue was full (socketcan only;
    # None where the bus cannot tell). Input frames lost this way also fail the delivery
    # check; this check names the cause.
    drops = {"pipeline": ps.get("kernel_drops"), "read-back": config["readback_kernel_drops"]}
    known = {k: v for k, v in drops.items() if v is not None}
    _check(checks, "kernel_receive_drops", sum(known.values()) if known else None, 0,
           all(v == 0 for v in known.values()),
           f"frames dropped by full socket receive queues: {drops} (None: not reported by "
           f"this bus); pipeline receive buffer {ps.get('receive_buffer')} bytes")  # fmt: skip
    lost_in = sum(ps["frames_lost_by_counter"].values())
    _check(checks, "input_decode_accounting", ps["decoded"] + ps["rejected"], ps["frames_in"],
           ps["decoded"] + ps["rejected"] == ps["frames_in"] and ps["rejected"] == 0
           and lost_in == 0,
           f"decoded {ps['decoded']} + rejected {ps['rejected']} "
           f"{ps['rejected_by_reason']} of {ps['frames_in']}; "
           f"{lost_in} lost by counter gaps")  # fmt: skip

    back = decode_frames(FrameBatch.from_messages(collected, origin="read-back"), mapping)
    rep = back.report
    counts = {n: rep.decoded.get(n, 0) for n in outs.names()}
    lost_out = sum(rep.frames_lost.values())
    n_est = ps["estimates_out"]
    _check(checks, "output_decode_accounting", rep.n_decoded, rep.read,
           rep.read == rep.n_decoded and lost_out == 0 and rep.read == len(collected),
           f"read back {rep.read} output frames: decoded {rep.n_decoded}, rejected "
           f"{rep.n_rejected}, {lost_out} lost by counter gaps")  # fmt: skip
    _check(checks, "estimates_read_back", counts, n_est,
           all(c == n_est for c in counts.values()) and ps["publish_errors"] == 0,
           f"pipeline published {n_est} estimates ({ps['publish_errors']} send errors); "
           f"read back {counts}")  # fmt: skip

    # Sample times of the read-back estimates.
    n = min(counts.values()) if counts else 0
    sensor_timed = mapping.messages[outs.attitude].sensor_time is not None
    if sensor_timed:
        t = back.orientations["smoother"].times[:n]
    else:
        t = _grid_times(pipe["grid_runs"], pipe["output_step"])[:n]
    q = back.orientations["smoother"].rotations[:n] if n else Rotation.identity(0)
    w = back.rates["smoother"].rates[:n] if n else np.empty((0, 3))
    a = back.accelerations["smoother"].accelerations[:n] if n else np.empty((0, 3))
    inside = (t >= 0) & (t <= drive.duration)
    t, q, w, a = t[inside], q[inside] if n else q, w[inside], a[inside]
    # estimates × grid step: holes inside the drive count (a span would hide them)
    coverage = min(1.0, t.size * pipe["output_step"] / drive.duration)
    _check(
        checks,
        "coverage",
        coverage,
        th.min_coverage,
        coverage >= th.min_coverage,
        f"{t.size} estimates cover {coverage:.3f} of the drive ({len(pipe['grid_runs'])} "
        "run(s) of the output grid)",
    )

    series: dict[str, np.ndarray] = {"t": t}
    errors = {}
    if t.size:
        truth = drive.evaluate(t)
        wt, at = truth.angular_velocity, truth.angular_acceleration
        errors, per_sample = error_summary(q, truth.rotations, w, wt, a, at)
        series.update(attitude_error_deg=per_sample["attitude_deg"], w=np.degrees(w),
                      w_true=np.degrees(wt), a=np.degrees(a), a_true=np.degrees(at))  # fmt: skip
        shift = _best_shift(drive, t, w, pipe["output_step"])
        # The simulated sensors' white σ: a property of the suite, not the smoother's model.
        sensor_sigma = {s.source: s.noise_std for s in sensor_suite(config["suite"]).sensors}
        for src in ("imu", "camera"):
            series.update(_residuals(rec, src, t, q, math.degrees(sensor_sigma[src])))
    else:
        shift = None
    for key, name, limit in (("attitude_deg", "attitude_rms_deg", th.attitude_rms_deg),
                             ("rate_dps", "rate_rms_dps", th.rate_rms_dps),
                             ("accel_dps2", "accel_rms_dps2", th.accel_rms_dps2)):  # fmt: skip
        v = errors.get(key, {}).get("rms", math.nan)
        _check(checks, name, v, limit, v < limit, f"RMS over {t.size} estimates vs truth")
    tol = max(1, round(config["speed"] * ALIGNMENT_TOLERANCE_WALL_S / pipe["output_step"]))
    _check(
        checks,
        "time_alignment",
        shift,
        tol,
        shift is not None and abs(shift) <= tol,
        f"truth shift (output steps, searched ±{ALIGNMENT_SEARCH_STEPS}) minimising the ω "
        f"error; limit |shift| <= {ALIGNMENT_TOLERANCE_WALL_S * 1e3} ms × speed",
    )

    # Latency observed on the bus: receive time of each row's last output frame minus the wall
    # time of its sample time. The rows of the final flush waited for the end of the stream.
    latency = np.empty(0)
    if collected and pipe["anchor"] is not None and n:
        base = TimeBase(*pipe["anchor"], config["speed"])  # the pipeline's time base
        last = outs.names()[-1]
        fid = mapping.messages[last].frame_id
        rx = np.array([m.timestamp for m in collected if m.arbitration_id == fid])[:n]
        t_all = (back.accelerations["smoother"].times[:n] if sensor_timed
                 else _grid_times(pipe["grid_runs"], pipe["output_step"])[:n])  # fmt: skip
        latency = rx - base.bus_time(t_all)
        latency = latency[: max(latency.size - pipe["flushed"], 0)]
    series["latency_s"] = latency
    lat_limit = pipe["window"] / config["speed"] + th.latency_margin_s
    lat_stats = latency_percentiles(latency)
    p95 = lat_stats["p95"]
    _check(checks, "latency_p95_s", p95, lat_limit, p95 < lat_limit,
           f"bus-observed, wall seconds, {latency.size} estimates (final flush excluded); limit "
           f"= (window {pipe['window']} s) / speed {config['speed']} + "
           f"{th.latency_margin_s} s")  # fmt: skip

    lateness = player["summary"].get("lateness_p95_ms", math.nan)
    verdict, host = judge(checks, config.get("sample_times", "bus"), lateness, config["speed"],
                          config.get("other_cpu_share"))  # fmt: skip
    passed = verdict == "passed"
    report = {
        "passed": passed,
        "verdict": verdict,
        "host": host,
        "config": config,
        "thresholds": asdict(th),
        "checks": checks,
        "errors": errors,
        "latency_s": lat_stats if latency.size else {},
        "player": player["summary"],
        "pipeline": ps,
        "readback": {"frames": rep.read, "decoded": dict(rep.decoded),
                     "rejected": {f"{m}: {r}": k for (m, r), k in rep.rejected.items()}},
        "input_outliers": {
            src: {"flagged": int(series[f"res_{src}_flag"].sum()) if f"res_{src}_flag" in series
                  else 0,
                  "samples": int(series[f"res_{src}_flag"].size) if f"res_{src}_flag" in series
                  else 0}
            for src in ("imu", "camera")
        },
        "plots": [],
    }  # fmt: skip
    return ValidationResult(passed, report, series)


def _grid_times(runs: list[tuple[float, int]], step: float) -> np.ndarray:
    """Times of the published estimates from the pipeline's grid runs (`LiveStats.grid_runs`):
    the classic output messages carry no time, the counters prove none was lost."""
    if not runs:
        return np.empty(0)
    return np.concatenate([t0 + step * np.arange(c) for t0, c in runs])


def judge(
    checks: list[dict],
    sample_times: str,
    lateness_p95_ms: float,
    speed: float,
    other_cpu_share: float | None = None,
) -> tuple[str, dict]:
    """The verdict of a run from its checks and the player's measured send lateness.

    ``"passed"`` when every check passed; ``"host overloaded"`` when the only failed checks
    are ones that depend on wall-clock timing (`TIMING_CHECKS` of `sample_times`) and the
    player ran later than `HOST_LATENESS_LIMIT_S` (p95) while other processes used more than
    `OTHER_CPU_LIMIT` of the host's CPU (`other_cpu_share`; None where unmeasurable: the
    lateness decides alone): the host, not the software, is then what was measured. A
    pipeline that hogs the CPU on an idle host makes the player late too, but other processes
    do not use the CPU then: that stays "failed". Marks each check's ``host_overloaded``.

    Returns
    -------
    verdict : str
        A key of `VERDICTS`.
    host : dict
        ``lateness_p95_ms``, ``limit_ms``, ``sample_times``, ``overloaded``, ``blamed``.
    """
    timing = sample_times if sample_times in TIMING_CHECKS else "bus"
    limit_ms = HOST_LATENESS_LIMIT_S[timing] * 1e3
    if _LIMIT_IN_DRIVE_TIME[timing]:
        limit_ms /= speed
    busy = other_cpu_share is None or other_cpu_share > OTHER_CPU_LIMIT
    overloaded = bool(lateness_p95_ms > limit_ms) and busy
    failed = [c["name"] for c in checks if not c["passed"]]
    blamed = [n for n in failed if n in TIMING_CHECKS[timing]] if overloaded else []
    for c in checks:
        c["host_overloaded"] = c["name"] in blamed
    verdict = "passed" if not failed else "failed"
    if failed and len(blamed) == len(failed):
        verdict = "host overloaded"
    host = {"lateness_p95_ms": lateness_p95_ms, "limit_ms": limit_ms, "sample_times": timing,
            "other_cpu_share": other_cpu_share, "other_cpu_limit": OTHER_CPU_LIMIT,
            "overloaded": overloaded, "blamed": blamed}  # fmt: skip
    return verdict, host


def _best_shift(drive, t: np.ndarray, w: np.ndarray, step: float) -> int:
    """Grid shift s (|s| ≤ ALIGNMENT_SEARCH_STEPS) minimising |ω(t) − ω_true(t + s·step)|."""
    m = ALIGNMENT_SEARCH_STEPS
    keep = (t - m * step >= 0) & (t + m * step <= drive.duration)
    if not keep.any():
        return 0
    errs = []
    for s in range(-m, m + 1):
        wt = drive.angular_velocity(t[keep] + s * step)
        errs.append(np.mean(np.sum((w[keep] - wt) ** 2, axis=1)))
    return int(np.argmin(errs)) - m


#: An input sample is flagged as an outlier when its angle to the estimate exceeds this many σ
#: of its sensor (5σ of a 3-axis Gaussian: a clean sample exceeds it with probability < 1e-5).
OUTLIER_SIGMAS = 5.0


def _residuals(
    rec, src: str, t: np.ndarray, q: Rotation, sigma_deg: float
) -> dict[str, np.ndarray]:
    """Angle between input samples and the estimate at the nearest grid time; flags beyond
    `OUTLIER_SIGMAS` × the simulated sensor's σ (`sigma_deg`)."""
    s = rec.samples[src]
    sel = (s.times >= t[0]) & (s.times <= t[-1])
    ts = s.times[sel]
    k = np.clip(np.searchsorted(t, ts), 0, t.size - 1)
    k0 = np.clip(k - 1, 0, t.size - 1)
    k = np.where(np.abs(t[k0] - ts) < np.abs(t[k] - ts), k0, k)
    res = np.degrees(error_angle(q[k], s.rotations[sel]))
    # Nearest-grid comparison adds up to half a step of motion (≤ 0.005 s × 30°/s = 0.15°).
    flag = res > OUTLIER_SIGMAS * sigma_deg + 0.15
    return {f"res_{src}_t": ts, f"res_{src}_deg": res, f"res_{src}_flag": flag}
