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
