"""Attacks on ``nearcubic listen``: real signals to a real subprocess, a silent virtual bus.

python-can's virtual bus exists only inside one process, so the subprocess runs a player
thread on it next to the CLI (`_CHILD`); a watcher bus in the same process counts what the
CLI published and prints it at exit. Waits are bounded by timeouts; nothing asserts a time.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from nearcubic.__main__ import main

REPO = Path(__file__).resolve().parents[2]
#: Bound on every wait for the child (a loaded 2-core machine: generous, never asserted).
TIMEOUT_S = 120

_CHILD = r"""
import atexit, sys, threading
import can
from nearcubic.__main__ import main
from replay import Player
from replay.validate import drive_frames

channel = "robust-listen"
_, _, frames = drive_frames(30.0, seed=4, profile="city")
watcher = can.Bus(interface="virtual", channel=channel)
player_bus = can.Bus(interface="virtual", channel=channel)
def report():
    n = 0
    while (m := watcher.recv(0)) is not None:
        n += m.arbitration_id == 0x120  # SMO_QUAT: one per published estimate
    print(f"watcher saw {n} SMO_QUAT", flush=True)
atexit.register(report)
player = Player(player_bus, speed=1.0)
threading.Thread(target=player.play, args=(frames,), daemon=True).start()
sys.exit(main(["listen", "-i", "virtual", "-c", channel, "--duration", "100"]))
"""


def _start_child() -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        env.pop(var, None)
    return subprocess.Popen(
        [sys.executable, "-c", _CHILD],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_estimate(proc: subprocess.Popen) -> list[str]:
    """Read stdout until the first printed estimate (a line starting with ``t=``)."""
    lines: list[str] = []
    found = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("t="):
                found.set()
                return

    th = threading.Thread(target=read, daemon=True)
    th.start()
    if not found.wait(TIMEOUT_S):
        proc.kill()
        raise AssertionError(f"no estimate within {TIMEOUT_S} s: {lines} {proc.stderr.read()}")
    th.join(TIMEOUT_S)
    return lines


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_publishes_the_last_window_reports_and_exits_128_plus_signal(sig, code):
    proc = _start_child()
    try:
        head = _wait_for_estimate(proc)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out = "".join(head) + out
    # Before: SIGTERM killed it with no report (rc -15); SIGINT exited 0 without the flush.
    assert proc.returncode == code, (out, err)
    name = signal.Signals(sig).name
    flushed = re.search(rf"stopped by {name}: the last window was published \((\d+) estimates", err)
    assert flushed and int(flushed.group(1)) > 0, err
    assert f"stopped: {name}" in out
    assert re.search(r"read \d+ frames: decoded \d+, rejected 0", out), out
    n_out = int(re.search(r"(\d+) estimates out", out).group(1))
    seen = int(re.search(r"watcher saw (\d+) SMO_QUAT", out).group(1))
    # Every estimate counted, the end-of-stream flush included, reached the bus.
    assert n_out > 0 and seen == n_out, out


def test_silent_virtual_bus_says_it_is_per_process_and_prints_no_nan(capsys, monkeypatch):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    code = main(["listen", "-i", "virtual", "-c", "robust-nobody", "--duration", "0.3"])
    out, err = capsys.readouterr()
    assert code == 1
    assert "nan" not in out.lower()
    assert out.startswith("0 frames in (0 decoded, 0 rejected), 0 estimates out, stopped: duration")
    assert err.startswith("warning: no CAN frame arrived on ")
    assert "python-can's virtual bus exists only inside one process" in err
