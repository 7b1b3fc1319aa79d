"""``nearcubic play``: a synthetic drive and a log onto a real python-can virtual bus."""

from __future__ import annotations

import re
import shutil
import uuid
from pathlib import Path

import can
import pytest
from test_cli_golden import check_error, check_golden, run_cli

from ingest import FrameBatch, decode_frames
from nearcubic import pipeline

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """Empty folder, no python-can configuration from the environment or home directory."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path


def _mask_timing(text: str) -> str:
    """Lateness and wall time vary run to run: keep the words, mask the numbers."""
    out = []
    for line in text.splitlines(keepends=True):
        if line.startswith("lateness") or " s wall " in line:
            line = re.sub(r"\d+\.\d+", "#", line)
        out.append(line)
    return "".join(out)


def _drain(bus: can.BusABC) -> list[can.Message]:
    msgs = []
    while (m := bus.recv(timeout=0.2)) is not None:
        msgs.append(m)
    return msgs


def test_play_synth_onto_virtual_bus(workdir, capsys):
    channel = f"nearcubic-test-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as rx:
        code, out, err = run_cli(
            capsys, "play", "--synth", "--duration", "0.5", "--speed", "2",
            "-i", "virtual", "-c", channel,
        )  # fmt: skip
        received = _drain(rx)
    assert code == 0, err
    check_golden("play_synth.txt", _mask_timing(out))
    rep = decode_frames(FrameBatch.from_messages(received), pipeline.message_set()).report
    assert rep.read == rep.n_decoded == 215 and rep.n_rejected == 0  # 0.5 s × 430 frames/s


def test_play_log_window_and_loops(workdir, capsys):
    shutil.copy(ROOT / "recordings" / "city_30s.blf", "d.blf")
    channel = f"nearcubic-test-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as rx:
        code, out, err = run_cli(
            capsys, "play", "d.blf", "--start", "1", "--stop", "1.2", "--loop", "2",
            "--speed", "max", "-i", "virtual", "-c", channel,
        )  # fmt: skip
        received = _drain(rx)
    assert code == 0, err
    m = re.search(
        r"read (\d+) frames: sent (\d+), 0 send errors, skipped (\d+) \(after --stop: "
        r"reading ended there\), skipped (\d+) \(before --start\)",
        out,
    )
    read, n, after, before = map(int, m.groups())
    assert n == len(received)
    assert after == 1 and before > 0 and read == n + after + before  # every frame accounted
    assert 2 * 80 <= n <= 2 * 90  # 0.2 s window at 430 frames/s (window edges ±1 frame each)
    assert "lateness" not in out  # as fast as possible: no schedule, no lateness


def test_error_no_bus(workdir, capsys):
    check_error(capsys, "error_play_no_bus.txt", "play", "--synth")


def test_error_bad_interface(workdir, capsys):
    check_error(capsys, "error_play_bad_interface.txt", "play", "--synth", "-i", "nosuch")


def test_error_missing_log(workdir, capsys):
    check_error(capsys, "error_play_missing.txt", "play", "missing.log", "-i", "virtual")


def test_error_unknown_suffix(workdir, capsys):
    check_error(capsys, "error_play_suffix.txt", "play", "d.xyz", "-i", "virtual")
