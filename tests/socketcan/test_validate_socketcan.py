"""End-to-end validation over a real kernel ``vcan0`` through python-can ``socketcan``.

Player and live pipeline run in separate processes (``replay.validate`` with a non-virtual
interface); this process reads the published estimates back. These tests run inside the QEMU
VM of ``tests/vm/vmrun.py`` under TCG emulation (no KVM in CI), where the guest runs Python
~15× slower than the host. Hence the 200 Hz standard suite (≈ 430 frames/s) at half real-time
speed and short drives: under TCG the pipeline needs ≈ 1.2 CPU-s per stream-s (0.08 natively),
so at 1× it falls behind in the guest (measured p95 latency 2.4–3.5 s and rising); the 1 kHz
suite at 2× (2500 frames/s) is far beyond it. A first version without a receive thread and
with Linux's default 212 KiB socket buffer read only 1040 of 1290 frames here: the kernel
dropped the rest while a block was solved.

The drop tests check that such losses cannot be silent: the kernel's per-socket drop counter
(``SO_MEMINFO``) is read and accounts for every frame that was sent but not received.
"""

from __future__ import annotations

import can
import numpy as np

from replay.live import DEFAULT_RECEIVE_BUFFER, LivePipeline, receive_drops, set_receive_buffer
from replay.validate import Thresholds, drive_frames, validate

#: Replay speed in the VM (see above): 0.5× leaves the emulated pipeline ~50 % headroom.
VM_SPEED = 0.5

#: Latency margin under emulation (wall seconds beyond window / speed = 4 s). One block solve
#: plus the decode of the frames that complete it take ~50 ms natively and 0.5–0.9 s under
#: TCG, where the guest's two vCPUs are shared by player, pipeline and read-back; with the
#: host busy as well, p95 reached 5.6 s in one of our runs (limit 5.5 s then). 3 s keeps the
#: check meaningful (a 6 s drive that fell behind by half would exceed it) without flaking;
#: the latency's growth along the drive (`LATENCY_GROWTH_S`) is reported beside it.
VM_THRESHOLDS = Thresholds(latency_margin_s=3.0)

#: Growth of the peak latency, first to second half of the drive, of a pipeline that keeps up
#: (reported, not asserted: wall-clock).
#: Latency is a sawtooth (window down to window − block step, plus the solve) whose peak each
#: half contains; a pipeline that keeps up has equal peaks (± the solve-time jitter of up to
#: ~0.9 s under TCG), one that falls behind at the 0.75 busy fraction we measured under load
#: would not; one that cannot keep up adds its backlog, seconds over a 3 s half.
LATENCY_GROWTH_S = 1.0

#: Drive seconds of the clean run: 3 blocks of the 2 s window are solved and published while
#: frames keep arriving, which is what overflowed the socket before; short enough for the
#: emulated guest (≈ 50 s for the test there).
CLEAN_DRIVE_S = 6.0

#: Frames sent into an unread socket with the smallest receive buffer: far more than it holds
#: (the kernel's minimum, ~4.6 KiB, is a handful of CAN frames).
BURST_FRAMES = 400


def _failed(result) -> list[dict]:
    return [c for c in result.report["checks"] if not c["passed"]]


def test_validation_passes_over_vcan0_in_separate_processes(vcan0):
    result = validate(CLEAN_DRIVE_S, VM_SPEED, seed=3, interface="socketcan", channel=vcan0,
                      thresholds=VM_THRESHOLDS, suite="standard")  # fmt: skip
    report = result.report
    assert report["config"]["mode"] == "processes"
    # Latency is wall-clock inside an emulated guest: a host whose cores are busy with other
    # work starves QEMU and the latency check fails with the software unchanged (seen: two
    # CPU-bound jobs beside CI). The guest cannot measure the host's load, so that check is
    # reported but not asserted here; the host-side test (tests/test_validate.py) judges it
    # with the measured-overload rule. Every other check must pass whatever the load.
    failed = [c for c in _failed(result) if c["name"] != "latency_p95_s"]
    assert not failed, (failed, report["pipeline"])
    latency = next(c for c in report["checks"] if c["name"] == "latency_p95_s")
    assert latency["value"] > 0  # measured, finite
    # Every frame the player sent was read, and the kernel reported its drop counters (0).
    # (The frames generated include the sensor-time companions of the IMU frames when the
    # mapping carries sensor time, as validate's does by default.)
    assert (
        report["pipeline"]["frames_in"]
        == report["player"]["sent"]
        == report["config"]["frames_generated"]
    )
    assert report["pipeline"]["kernel_drops"] == 0
    assert report["config"]["readback_kernel_drops"] == 0
    # Linux reports twice the size asked for; root in the VM may exceed rmem_max.
    assert report["pipeline"]["receive_buffer"] >= DEFAULT_RECEIVE_BUFFER
    # Whether it keeps up with real time (the latency peak does not grow along the drive) is
    # wall-clock in a guest the host's load can starve (seen: 18.3 → 20.2 s with a second VM
    # and tests beside it): reported, not asserted, like the latency check above.
    lat = result.series["latency_s"]
    first, second = lat[: lat.size // 2].max(), lat[lat.size // 2 :].max()
    growth = second - first
    print(f"latency peak {first:.3g} s → {second:.3g} s (growth {growth:.3g} s; a pipeline "
          f"keeping up on an idle host stays below {LATENCY_GROWTH_S} s)")  # fmt: skip
    assert np.isfinite(growth)


def test_validation_over_vcan0_catches_dropped_frames(vcan0):
    result = validate(2.0, 1.0, seed=4, interface="socketcan", channel=vcan0,
                      thresholds=VM_THRESHOLDS, fault="drop", suite="standard")  # fmt: skip
    failed = {c["name"] for c in _failed(result)}
    assert "input_decode_accounting" in failed


def test_kernel_drop_counter_accounts_for_every_frame(open_bus):
    rx, tx = open_bus(), open_bus()
    granted = set_receive_buffer(rx, 1)  # the kernel raises it to its minimum
    assert granted is not None and granted < 16 * 1024
    before = receive_drops(rx)
    assert before == 0
    for i in range(BURST_FRAMES):
        tx.send(can.Message(arbitration_id=0x123, data=i.to_bytes(2, "big"), is_extended_id=False))
    received = 0
    while rx.recv(timeout=0.2) is not None:
        received += 1
    dropped = receive_drops(rx) - before
    assert dropped > 0
    assert received + dropped == BURST_FRAMES


def test_pipeline_reports_kernel_drops(open_bus):
    """A pipeline whose socket overflowed says so, in its stats and its log."""
    messages = drive_frames(1.0, 5, "city", suite="standard")[2]
    rx, tx = open_bus(), open_bus()
    pipe = LivePipeline(rx, publish=False, receive_buffer=1)
    for m in messages:  # sent before run() reads: the tiny buffer overflows
        tx.send(m)
    stats = pipe.run(idle_timeout=1.0)
    assert stats.kernel_drops > 0
    assert stats.frames_in + stats.kernel_drops == len(messages)
    assert "dropped by the kernel" in stats.summary()
