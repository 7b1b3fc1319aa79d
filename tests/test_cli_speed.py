"""Speed end to end around the smoother: ``nearcubic synth`` writes the drifting suites' wheel
speed, logs and a python-can virtual bus carry it, decoding gets the synthetic samples back
to the DBC's resolution, the live pipeline counts it (and says it does not use it), and the
offline workflow hands it to the smoother."""

from __future__ import annotations

import dataclasses
import re
import uuid

import can
import numpy as np
import pytest
from test_cli_golden import run_cli

from fusion import AttitudeSmoother
from ingest import FrameBatch, decode_frames
from nearcubic import pipeline
from replay import write_log
from replay.live import LivePipeline
from replay.synth import simulate

#: Resolution of the shipped speed signals (m/s per LSB): classic int16, FD int32.
CLASSIC_LSB, FD_LSB = 0.01, 1e-5


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _quantised(v: np.ndarray, lsb: float) -> np.ndarray:
    """What the encoder sends: raw = round half to even (v / lsb), as cantools."""
    return np.round(v / lsb) * lsb


@pytest.mark.parametrize(("fd", "suffix"), [(False, "blf"), (True, "log")])
def test_synth_drifting_severe_writes_the_speed_and_it_decodes(workdir, capsys, fd, suffix):
    args = ["--suite", "drifting_severe", "--duration", "6", "--seed", "4"]
    code, out, err = run_cli(capsys, "synth", "-o", f"d.{suffix}", *args, *(["--fd"] * fd))
    assert code == 0, err
    rec = simulate(6.0, seed=4, profile="city", suite="drifting_severe")
    n = len(rec.speed)
    assert n in (300, 301)  # 50 Hz × 6 s
    assert f"speed {n} samples" in out
    decoded = pipeline.decode_logs([f"d.{suffix}"], pipeline.message_set(fd=fd))
    rep = decoded.report
    assert rep.n_rejected == 0 and rep.decoded["FD_VEH_SPEED" if fd else "VEH_SPEED"] == n
    got = decoded.speeds["speed"]
    lsb = FD_LSB if fd else CLASSIC_LSB
    np.testing.assert_allclose(got.speed, _quantised(rec.speed.speed, lsb), rtol=0, atol=1e-9)
    assert np.abs(got.speed - rec.speed.speed).max() <= lsb / 2 + 1e-9
    # times: bus timestamps (classic) or the FD sensor time, both at the formats' 1 µs
    np.testing.assert_allclose(got.times, rec.speed.times, rtol=0, atol=1.01e-6)
    # the speed is the only addition: the other sources decode as many samples as synthesised
    for src in ("imu", "camera"):
        assert len(decoded.orientations[src]) == len(rec.samples[src])
    assert len(decoded.rates["gyro"]) == len(rec.samples["gyro"])


def test_recording_to_log_round_trip_and_standard_suite_has_no_speed(tmp_path):
    rec = simulate(3.0, seed=9, profile="aggressive", suite="drifting_mild")
    mapping = pipeline.message_set()
    batch = pipeline.encode_recording(rec.samples.values(), mapping)
    path = tmp_path / "r.log"
    write_log(batch.to_messages(), path)
    back = pipeline.decode_logs([path], mapping)
    np.testing.assert_allclose(
        back.speeds["speed"].speed, _quantised(rec.speed.speed, CLASSIC_LSB), rtol=0, atol=1e-9
    )
    # the standard suite (the bundled recordings) has no speed: no VEH_SPEED frame at all
    std = simulate(1.0, seed=0, suite="standard")
    frames = pipeline.encode_recording(std.samples.values(), mapping)
    assert mapping.messages["VEH_SPEED"].frame_id not in set(frames.arbitration_id.tolist())
    with pytest.raises(TypeError, match="Expected OrientationSamples, RateSamples or Speed"):
        pipeline.encode_recording([rec.truths["speed"]], mapping)


def test_play_synth_puts_speed_frames_on_a_virtual_bus(workdir, capsys):
    channel = f"nearcubic-test-speed-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as rx:
        code, out, err = run_cli(
            capsys, "play", "--synth", "--suite", "drifting_mild", "--duration", "1",
            "--speed", "max", "-i", "virtual", "-c", channel,
        )  # fmt: skip
        received = []
        while (m := rx.recv(timeout=0.2)) is not None:
            received.append(m)
    assert code == 0, err
    rec = simulate(1.0, seed=0, profile="city", suite="drifting_mild")
    assert "drifting_mild suite (imu 200, gyro 200, camera " in out
    assert f"speed {len(rec.speed)} samples" in out
    res = decode_frames(FrameBatch.from_messages(received), pipeline.message_set())
    assert res.report.n_rejected == 0 and res.report.decoded["VEH_SPEED"] == len(rec.speed)
    np.testing.assert_allclose(
        res.speeds["speed"].speed, _quantised(rec.speed.speed, CLASSIC_LSB), rtol=0, atol=1e-9
    )


def _live_run(lag=None):
    """A 3 s drifting_severe drive (with its wheel speed) through `LivePipeline` on a
    python-can virtual bus: the recording, the frames sent and the run's stats."""
    rec = simulate(3.0, seed=2, profile="city", suite="drifting_severe")
    mapping = pipeline.message_set()
    messages = pipeline.encode_recording(rec.samples.values(), mapping).to_messages()
    channel = f"nearcubic-test-live-speed-{uuid.uuid4().hex}"
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        pipe = LivePipeline(rx, mapping, publish=False, receive_buffer=None, lag=lag)
        for m in messages:  # queued in the receiving bus before the pipeline reads
            tx.send(m)
        stats = pipe.run(max_frames=len(messages), idle_timeout=10.0)
    finally:
        tx.shutdown()
        rx.shutdown()
    return rec, messages, stats


def test_live_pipeline_counts_speed_and_says_it_is_not_used():
    rec, messages, stats = _live_run()
    n = len(rec.speed)
    # every frame accounted for: the speed frames decoded like the others
    assert stats.frames_in == len(messages) == stats.decode.n_decoded
    assert stats.decode.decoded["VEH_SPEED"] == n
    assert stats.speed_unused == {"speed": n} and stats.unused["speed"] == n
    assert "speed" not in stats.used
    assert stats.speed_note() == (
        f"speed samples decoded but not used by the streaming smoother: speed {n} "
        "(it uses one speed source with a track-level lag; the offline `nearcubic smooth` "
        "uses them)"
    )
    assert stats.to_dict()["speed_samples_unused"] == {"speed": n}


def test_live_pipeline_with_a_lag_feeds_the_speed_to_the_levelling_fit():
    """With a track-level lag the streaming smoother's fixed-lag levelling fit takes the speed:
    every speed sample is used, none reported unused."""
    rec, messages, stats = _live_run(lag=2.0)
    n = len(rec.speed)
    assert stats.frames_in == len(messages) == stats.decode.n_decoded
    assert stats.used["speed"] == n and "speed" not in stats.unused
    assert not stats.speed_unused and stats.speed_note() == ""


def test_summary_lists_the_speed_source(tmp_path):
    """The summary's speed line (formatting only: this run was fitted without the speed)."""
    rec = simulate(4.0, seed=1, suite="drifting_mild")
    mapping = pipeline.message_set()
    inputs = [rec.samples[k] for k in ("imu", "camera", "gyro")]
    batch = pipeline.encode_recording(inputs, mapping)
    run = pipeline.smooth(decode_frames(batch, mapping), mapping, pipeline.smoother_options())
    assert run.speed is None and not any(ln.startswith("  speed") for ln in
                                         pipeline.format_summary(run).splitlines())  # fmt: skip
    text = pipeline.format_summary(dataclasses.replace(run, speed=rec.speed))
    n = len(rec.speed)
    assert f"  speed       speed        {n:>8}  ~50.0 Hz" in text.splitlines()


def test_smooth_hands_the_decoded_speed_to_the_smoother(workdir, capsys):
    code, _, err = run_cli(
        capsys, "synth", "-o", "d.log", "--suite", "drifting_severe", "--duration", "20"
    )
    assert code == 0, err
    mapping = pipeline.message_set()
    decoded = pipeline.decode_logs(["d.log"], mapping)
    run = pipeline.smooth(decoded, mapping, pipeline.smoother_options())
    assert run.speed is decoded.speeds["speed"]
    summary = pipeline.format_summary(run)
    assert f"  speed       speed        {len(run.speed):>8}" in summary
    # the levelling fit used them: one line per drifting source and span
    (line,) = [ln for ln in summary.splitlines() if ln.startswith("  levelling of imu")]
    assert re.fullmatch(
        r"  levelling of imu \(span 0\): gain [\d.]+, τ [\d.]+ s, misalignment roll [-+][\d.]+° "
        r"pitch [-+][\d.]+° heading [-+][\d.]+°, tilt σ [\d.]+°/[\d.]+°, (\d+) speed samples",
        line,
    ), line
    # the CLI runs the same call and prints the same line
    code, out, err = run_cli(capsys, "smooth", "d.log")
    assert code == 0, err
    assert f"  speed       speed        {len(run.speed):>8}" in out
    # and the fleet's chunks (one task per chunk) pass it too
    from nearcubic import fleet

    summary = fleet.run_serial(
        ["d.log"], mapping=mapping, smoother=AttitudeSmoother(), output="ds", chunk_duration=8.0
    )
    assert not summary.failures


def test_listen_prints_that_speed_was_not_used(capsys):
    """``nearcubic listen`` on a virtual bus fed by a player thread in this process."""
    import threading
    import time

    import can.interfaces.virtual as virtual

    from replay import Player
    from replay.validate import drive_frames

    _, rec, frames = drive_frames(2.0, 3, "city", suite="drifting_mild")
    channel = f"nearcubic-test-listen-speed-{uuid.uuid4().hex}"
    player_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    def play() -> None:
        # a virtual bus delivers only to buses open at send time: wait (bounded) for the
        # listener's bus beside ours, then send everything unpaced
        deadline = time.monotonic() + 60.0
        while len(virtual.channels.get(channel, [])) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        Player(player_bus, speed=None).play(frames)

    player = threading.Thread(target=play, daemon=True)
    player.start()
    try:
        code, out, err = run_cli(
            capsys, "listen", "-i", "virtual", "-c", channel, "--idle-timeout", "3", "-q"
        )
    finally:
        player.join(60.0)
        player_bus.shutdown()
    assert code == 0, err
    n = len(rec.speed)
    assert (
        f"speed samples decoded but not used by the streaming smoother: speed {n} "
        "(it uses one speed source with a track-level lag; the offline `nearcubic smooth` "
        "uses them)"
    ) in out.splitlines()
    assert re.search(rf"decoded\s+VEH_SPEED\s+{n}\b", out)
