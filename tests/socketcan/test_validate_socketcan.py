"""End-to-end validation over a real kernel ``vcan0`` through python-can ``socketcan``.

Player and live pipeline run in separate processes (``replay.validate`` with a non-virtual
interface); this process reads the published estimates back. Short drive, real-time speed and
the 200 Hz standard suite (≈ 430 frames/s): under QEMU/TCG the guest is ~15× slower than the
host, and a 1 kHz IMU at 2× overflowed the pipeline's socket (it read 792 of 4920 frames).
"""

from __future__ import annotations

import pytest

from replay.validate import Thresholds, validate

pytestmark = pytest.mark.socketcan

#: Latency budget under emulation: the block solve that takes ~25 ms natively takes several
#: hundred ms under TCG; 1 s still fails a pipeline that falls behind the 2× replay.
VM_THRESHOLDS = Thresholds(latency_margin_s=1.0)


def test_validation_passes_over_vcan0_in_separate_processes(vcan0):
    result = validate(3.0, 1.0, seed=3, interface="socketcan", channel=vcan0,
                      thresholds=VM_THRESHOLDS, suite="standard")  # fmt: skip
    assert result.report["config"]["mode"] == "processes"
    assert result.passed, [c for c in result.report["checks"] if not c["passed"]]


def test_validation_over_vcan0_catches_dropped_frames(vcan0):
    result = validate(2.0, 1.0, seed=4, interface="socketcan", channel=vcan0,
                      thresholds=VM_THRESHOLDS, fault="drop", suite="standard")  # fmt: skip
    failed = {c["name"] for c in result.report["checks"] if not c["passed"]}
    assert "input_decode_accounting" in failed
