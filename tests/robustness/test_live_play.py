"""Attacks on ``nearcubic play``: every frame of a log is sent or skipped with a reason."""

from __future__ import annotations

import re
import uuid

import can
import pytest

from ingest import decode_log
from nearcubic.__main__ import main
from replay import Player, write_log
from replay.validate import drive_frames


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path


def _drain(bus: can.BusABC) -> list[can.Message]:
    msgs = []
    while (m := bus.recv(timeout=0.2)) is not None:
        msgs.append(m)
    return msgs


def _play(capsys, path: str) -> tuple[int, str, list[can.Message]]:
    channel = f"robust-play-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as rx:
        code = main(["play", path, "--speed", "max", "-i", "virtual", "-c", channel])
        received = _drain(rx)
    out, err = capsys.readouterr()
    assert not err.startswith("error"), err
    return code, out, received


def test_play_counts_a_non_utf8_byte_and_goes_on(workdir, capsys):
    _, _, frames = drive_frames(0.5, seed=1, profile="city")
    write_log(frames, "d.log")
    lines = (workdir / "d.log").read_bytes().splitlines(keepends=True)
    bad = 10  # a record line: candump lines are "(ts) channel ID#DATA"
    assert b"#" in lines[bad]
    lines[bad] = lines[bad].replace(b"#", b"#\xff", 1)
    (workdir / "d.log").write_bytes(b"".join(lines))

    code, out, received = _play(capsys, "d.log")
    assert code == 0
    # `smooth` reads the same file the same way: one corrupt record, the rest decoded.
    report = decode_log("d.log").report
    assert report.read == len(frames) - 1 + 1  # the bad line is read and rejected as corrupt
    assert len(received) == len(frames) - 1
    assert f"read {len(frames) - 1} frames: sent {len(frames) - 1}, 0 send errors" in out
    assert re.search(rf"1 unreadable log records skipped \(first: d\.log:{bad + 1}: ", out), out


def test_play_accounts_for_every_frame_of_a_reversed_log(workdir, capsys):
    _, _, frames = drive_frames(1.0, seed=2, profile="city")
    # python-can's .log writer clamps backward timestamps, so reverse the written lines.
    write_log(frames, "forward.log")
    lines = (workdir / "forward.log").read_bytes().splitlines(keepends=True)
    (workdir / "reversed.log").write_bytes(b"".join(reversed(lines)))
    code, out, received = _play(capsys, "reversed.log")
    assert code == 0
    n = len(frames)
    # Today's main said "sent 1 of 1" and dropped the other frames silently.
    assert len(received) == n
    assert f"read {n} frames: sent {n}, 0 send errors" in out
    assert f"{n - 1} of them stamped earlier than the frame before (out of order" in out


def test_player_accounting_adds_up_with_window_and_stop():
    _, _, frames = drive_frames(1.0, seed=3, profile="city")
    channel = f"robust-play-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as tx:
        stats = Player(tx, speed=None).play(frames, start=0.2, stop=0.5)
    assert stats.read == stats.count + sum(stats.skipped.values())
    assert stats.skipped["before --start"] > 0
    assert stats.skipped["after --stop: reading ended there"] == 1
    assert stats.sent == stats.count > 0


def test_sigterm_stops_play_with_every_frame_accounted():
    """A real `nearcubic play` subprocess, a real SIGTERM: rc 143 and the full accounting."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(repo), PYTHONUNBUFFERED="1")
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        env.pop(var, None)
    argv = ["play", "--synth", "--duration", "60", "-i", "virtual", "-c", "robust-play-sig"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "nearcubic", *argv],
        cwd=repo,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = proc.stdout.readline()  # "playing …": the drive is built, playback starts
        assert first.startswith("playing"), first
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, (out, err)
    assert "stopped by SIGTERM" in err
    m = re.search(
        r"read (\d+) frames: sent (\d+), 0 send errors, skipped (\d+) \(playback stopped\)", out
    )
    assert m, out
    read, sent, skipped = map(int, m.groups())
    assert read == sent + skipped and skipped == 1  # the frame in hand when the stop came
