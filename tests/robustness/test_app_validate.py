"""Attack: `nearcubic validate` on a busy host (issue 10 item 9).

The verdict separates the software from the host: frames carry the sensor's own clock, so
player lateness cannot mislabel samples; when only timing-dependent checks fail while the
player measured its own lateness above the limit, the verdict is "host overloaded" (exit 3),
never a false attitude failure. The verdict logic is tested on check lists (no timing), the
chain itself with a sensor-clock fault that must fail whatever the load.
"""

from __future__ import annotations

import math
import os

import pytest

from replay.validate import (
    HOST_LATENESS_LIMIT_S,
    TIMING_CHECKS,
    VERDICTS,
    Thresholds,
    judge,
    validate,
)


def _checks(failed: set[str]) -> list[dict]:
    names = ["input_frames_delivered", "input_decode_accounting", "coverage",
             "attitude_rms_deg", "rate_rms_dps", "accel_rms_dps2", "time_alignment",
             "latency_p95_s"]  # fmt: skip
    return [{"name": n, "passed": n not in failed, "value": 0, "limit": 0, "detail": ""}
            for n in names]  # fmt: skip


def test_late_host_with_bus_times_is_blamed_for_an_attitude_failure():
    checks = _checks({"attitude_rms_deg", "latency_p95_s"})
    limit_ms = HOST_LATENESS_LIMIT_S["bus"] * 1e3 / 20
    verdict, host = judge(checks, "bus", lateness_p95_ms=limit_ms * 10, speed=20.0)
    assert verdict == "host overloaded" and VERDICTS[verdict] == 3
    assert host["blamed"] == ["attitude_rms_deg", "latency_p95_s"]
    assert math.isclose(host["limit_ms"], limit_ms)
    assert [c["name"] for c in checks if c["host_overloaded"]] == host["blamed"]


def test_sensor_times_do_not_excuse_an_attitude_failure():
    """With the sensor's clock in the frames lateness cannot move samples: an attitude
    failure is the software's, however late the player ran."""
    verdict, host = judge(_checks({"attitude_rms_deg", "latency_p95_s"}), "sensor", 1e3, 20.0)
    assert verdict == "failed" and host["blamed"] == ["latency_p95_s"]
    assert "attitude_rms_deg" not in TIMING_CHECKS["sensor"]


def test_mixed_stamps_excuse_stream_checks_not_the_alignment():
    limit_ms = HOST_LATENESS_LIMIT_S["mixed"] * 1e3 / 2.0
    verdict, host = judge(_checks({"coverage", "attitude_rms_deg"}), "mixed", 2 * limit_ms, 2.0,
                          other_cpu_share=0.6)  # fmt: skip
    assert verdict == "host overloaded" and math.isclose(host["limit_ms"], limit_ms)
    verdict, _ = judge(_checks({"time_alignment"}), "mixed", 1e4, 2.0, other_cpu_share=0.9)
    assert verdict == "failed"


def test_lost_frames_are_never_the_hosts_fault():
    verdict, _ = judge(_checks({"input_frames_delivered", "latency_p95_s"}), "bus", 1e3, 20.0)
    assert verdict == "failed"


def test_on_time_host_fails_plainly_and_passes_plainly():
    assert judge(_checks({"latency_p95_s"}), "sensor", 0.01, 20.0)[0] == "failed"
    assert judge(_checks(set()), "sensor", 1e3, 20.0)[0] == "passed"
    assert judge(_checks(set()), "bus", math.nan, 20.0)[0] == "passed"


@pytest.fixture(scope="module")
def clock_fault():
    # 3 s at 2x; only the deterministic checks are asserted (no latency, no RMS limits)
    return validate(3.0, 2.0, seed=3, fault="time-offset",
                    thresholds=Thresholds(latency_margin_s=10.0))  # fmt: skip


def test_sensor_clock_offset_is_caught_as_a_time_error(clock_fault):
    """The IMU clock 10 output steps off: the estimates come out 10 steps late, found by
    the alignment search; the decoder also rejects the stamps as implausible against the
    bus (counted). Neither depends on how busy the host is."""
    checks = {c["name"]: c for c in clock_fault.report["checks"]}
    assert clock_fault.report["config"]["timestamps"] == "sensor"
    # the shipped classic set stamps IMU and gyro, not the camera
    assert clock_fault.report["host"]["sample_times"] == "mixed"
    assert "time_alignment" not in TIMING_CHECKS["mixed"]  # never excused as the host's
    assert abs(checks["time_alignment"]["value"]) >= 8, checks["time_alignment"]
    assert clock_fault.verdict == "failed" and VERDICTS[clock_fault.verdict] == 1


def test_late_player_on_an_idle_host_is_the_softwares_fault():
    """A pipeline that hogs the GIL makes the player late too; other processes then use no
    CPU, so the late latency stays a failure of the software."""
    checks = _checks({"latency_p95_s"})
    assert judge(checks, "sensor", 50.0, 2.0, other_cpu_share=0.01)[0] == "failed"
    verdict, host = judge(_checks({"latency_p95_s"}), "sensor", 50.0, 2.0, other_cpu_share=0.5)
    assert verdict == "host overloaded" and host["other_cpu_share"] == 0.5


def test_other_cpu_share_is_measured_from_the_host():
    from replay import validate as v

    a = v._cpu_sample()
    if a is None:
        pytest.skip("no /proc/stat on this system: the share is not measured here")
    assert v._other_cpu_share(a, v._cpu_sample()) is None  # too short to tell
    # 10 s of wall on this host's cores; the host busy 6 CPU·s more, this process 1 more
    wall, busy, own = a
    n = os.cpu_count() or 1
    share = v._other_cpu_share(a, (wall + 10.0, busy + 6.0, own + 1.0))
    assert math.isclose(share, min(1.0, 5.0 / (10.0 * n)))
