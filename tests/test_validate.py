"""End-to-end validation on python-can's virtual bus: the chain passes, broken chains fail.

Real components throughout: synthetic drive → encoder → Player → virtual bus → LivePipeline
(BusReader, streaming smoother, encoder) → virtual bus → decoder → truth.

Speed 2×: player and pipeline share one process (and the GIL) here, and the bus timestamps
carry the player's send lateness × speed into the sample times. At 5× a 100 ms stall of the
player thread (seen under load on this shared machine) became a 0.5 s gap in stream time,
which is `max_gap`: the track split and ~50 estimates went missing in one run of ~10. At 2× the
same stall is a 0.2 s gap, bridged; the chain's speed limits are measured in the bench.
"""

from __future__ import annotations

import json
import math

import can
import pytest

from replay.live import LivePipeline, receive_drops, set_receive_buffer
from replay.validate import FAULTS, Thresholds, drive_frames, validate

DURATION_S = 6.0
SPEED = 2.0
#: The thresholds of the tests, looser than Thresholds() for a loaded shared machine. Latency:
#: 50 ms of processing budget is the spec's, but the block solve alone takes 20–50 ms here;
#: 150 ms still fails a pipeline that falls behind (its latency grows by the whole backlog),
#: but a starved CI host (2 shared cores, load 8) starves the pipeline itself, and the player's
#: lateness does not always show it (1.165 s against 1.15 s seen). Latency is wall-clock: these
#: end-to-end tests report it with a 5 s margin load cannot break; the verdict rules for it
#: are tested on measured numbers in tests/robustness/test_app_validate.py.
#: Attitude/ω: a GIL stall of the player thread of 20 ms wall mislabels samples by 100 ms
#: at 5× (40 ms at 2×; bus timestamps), which lifted the attitude RMS from 0.03–0.07° to
#: above 0.25° in one of ~10 runs under load 4 at 5×; 0.5° and 5°/s still fail a chain 10
#: output steps off in time.
TEST_THRESHOLDS = Thresholds(attitude_rms_deg=0.5, rate_rms_dps=5.0, latency_margin_s=5.0)


@pytest.fixture(scope="module")
def good():
    return validate(DURATION_S, SPEED, seed=1, thresholds=TEST_THRESHOLDS)


def _by_name(result):
    return {c["name"]: c for c in result.report["checks"]}


def test_clean_chain_passes(good):
    # Latency is wall-clock: on a host the player measured as overloaded its failure is the
    # host's (verdict "host overloaded"); every other check must pass whatever the load.
    failed = [c for c in good.report["checks"] if not c["passed"] and not c["host_overloaded"]]
    assert not failed and good.verdict in ("passed", "host overloaded"), failed
    checks = _by_name(good)
    # Every frame the player sent was read, decoded and smoothed; every estimate came back.
    assert checks["input_frames_delivered"]["value"] == good.report["config"]["frames_generated"]
    n = good.report["pipeline"]["estimates_out"]
    # 100 estimates/s over the drive (the first needs the first sample; ±2 for the ends)
    # when the player kept its schedule (measured lateness p95 within its limit). When it
    # did not, a stall can make the smoother drop late samples and the bus-stamped camera's
    # times stretch with the lateness (seen: 574 and 606 for 600); the coverage check judges
    # that against its own limit, blamed on the host only by its measurements.
    host = good.report["host"]
    if host["lateness_p95_ms"] <= host["limit_ms"]:
        assert abs(n - 100 * DURATION_S) <= 2
    assert checks["time_alignment"]["value"] in (-1, 0, 1)
    report = json.loads(json.dumps(good.report, default=float))
    assert report["thresholds"]["attitude_rms_deg"] == TEST_THRESHOLDS.attitude_rms_deg


def test_report_and_plots_are_written(good, tmp_path):
    from nearcubic.plot import plot_validation

    paths = plot_validation(good, tmp_path / "plots")
    good.write(tmp_path / "report.json")
    names = sorted(p.name for p in paths)
    assert names == sorted(
        ["attitude_error.png", "angular_velocity.png", "angular_acceleration.png",
         "residuals.png", "latency.png"]
    )  # fmt: skip
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["passed"] is (report["verdict"] == "passed")
    assert report["verdict"] in ("passed", "host overloaded")
    assert report["plots"] == [str(p) for p in paths]
    # Camera pose flips (2 % of 30 Hz) are flagged as input outliers against the estimate.
    cam = report["input_outliers"]["camera"]
    assert cam["flagged"] > 0
    # The camera is bus-stamped: player stalls move its samples in time and flag good ones
    # (19 of 179 seen under load 8), so the bound holds when the player kept its schedule.
    host = report["host"]
    if host["lateness_p95_ms"] <= host["limit_ms"]:
        assert cam["flagged"] < 0.1 * cam["samples"]


def test_too_strict_threshold_fails(good):
    # An attitude limit 100× below the clean chain's RMS must fail that check.
    rms = good.report["errors"]["attitude_deg"]["rms"]
    strict = validate(3.0, SPEED, seed=1, thresholds=Thresholds(
        attitude_rms_deg=rms / 100, latency_margin_s=TEST_THRESHOLDS.latency_margin_s))  # fmt: skip
    assert not strict.passed
    assert not _by_name(strict)["attitude_rms_deg"]["passed"]


@pytest.mark.parametrize(
    ("fault", "must_fail"),
    [
        ("drop", {"input_frames_delivered", "input_decode_accounting"}),
        ("corrupt", {"input_decode_accounting"}),
        ("time-offset", {"time_alignment"}),
    ],
)
def test_broken_chain_fails(fault, must_fail):
    assert fault in FAULTS
    result = validate(3.0, SPEED, seed=2, thresholds=TEST_THRESHOLDS, fault=fault)
    assert not result.passed
    failed = {c["name"] for c in result.report["checks"] if not c["passed"]}
    assert must_fail <= failed, result.report["checks"]


def test_bad_arguments():
    with pytest.raises(ValueError, match="`duration`"):
        validate(0.0)
    with pytest.raises(ValueError, match="`fault`"):
        validate(1.0, fault="nope")
    with pytest.raises(ValueError, match="`speed`"):
        LivePipeline(None, speed=math.inf)


def test_virtual_bus_has_no_socket_counters(good):
    # The virtual bus queues in memory without limit: no kernel buffer, no drop counter; the
    # check passes on the delivery count alone and says why.
    check = _by_name(good)["kernel_receive_drops"]
    assert check["passed"] and check["value"] is None
    assert good.report["pipeline"]["kernel_drops"] is None
    bus = can.Bus(interface="virtual", channel="nearcubic-test-nosocket")
    try:
        assert set_receive_buffer(bus, 1 << 20) is None
        assert receive_drops(bus) is None
    finally:
        bus.shutdown()


def test_frames_waiting_at_the_end_are_smoothed_not_dropped():
    # All frames are on the bus before run() starts; max_frames stops the receive thread, and
    # every frame it read is decoded even though no block boundary made them due.
    _, _, messages = drive_frames(1.0, 7, "city", suite="standard")
    ch = "nearcubic-test-pending"
    tx, rx = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    try:
        pipe = LivePipeline(rx, publish=False, max_batch_age=60.0)
        for m in messages:
            tx.send(m)
        stats = pipe.run(max_frames=len(messages) // 2)
        assert stats.stop_reason == "max frames"
        assert stats.frames_in == stats.decode.n_decoded == len(messages) // 2
        # (No estimates to count: the virtual bus stamps frames when sent, so these span only
        # the few ms the sending took.)
        assert sum(stats.used.values()) == stats.decode.n_decoded
    finally:
        tx.shutdown()
        rx.shutdown()
