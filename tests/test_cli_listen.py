"""``nearcubic listen`` on a real virtual bus, and its error paths."""

from __future__ import annotations

import re
import threading
import time

import can
import pytest

from nearcubic.__main__ import main
from replay import Player
from replay.validate import drive_frames


def test_listen_smooths_and_publishes(capsys):
    channel = "cli-listen-test"
    _, _, messages = drive_frames(4.0, seed=5, profile="city")
    watcher = can.Bus(interface="virtual", channel=channel)
    player_bus = can.Bus(interface="virtual", channel=channel)
    try:

        def play():
            time.sleep(1.0)  # the CLI opens its bus first
            Player(player_bus, speed=4.0, spin_margin=0.0).play(messages)

        th = threading.Thread(target=play)
        th.start()
        rc = main(["listen", "-i", "virtual", "-c", channel, "--idle-timeout", "1.5",
                   "--speed", "4"])  # fmt: skip
        th.join()
        out = capsys.readouterr().out
        assert rc == 0
        assert "t=" in out and "yaw=" in out
        assert f"{len(messages)} frames in ({len(messages)} decoded, 0 rejected)" in out
        published = []
        while (m := watcher.recv(0)) is not None:
            published.append(m.arbitration_id)
        # Every estimate the summary counts reached the bus as one SMO_QUAT, SMO_RATE and
        # SMO_ACC frame (0x120-0x122). (How many there are depends on the machine's load: a
        # stall of the player thread splits the track, bus timestamps being the sample times.)
        n_out = int(re.search(r"(\d+) estimates out", out).group(1))
        counts = {i: published.count(i) for i in (0x120, 0x121, 0x122)}
        assert n_out > 0 and set(counts.values()) == {n_out}, (counts, n_out)
    finally:
        watcher.shutdown()
        player_bus.shutdown()


def test_listen_no_publish_sends_nothing(capsys):
    channel = "cli-listen-quiet"
    watcher = can.Bus(interface="virtual", channel=channel)
    try:
        rc = main(["listen", "-i", "virtual", "-c", channel, "--duration", "0.2", "--no-publish"])
        assert rc == 1  # nothing arrived: nothing was smoothed
        assert "0 frames in" in capsys.readouterr().out
        assert watcher.recv(0) is None
    finally:
        watcher.shutdown()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["listen", "-i", "nosuchinterface", "--duration", "1"], "error: cannot open CAN bus"),
        (["listen", "-i", "socketcan", "-c", "nosuchcan9", "--duration", "1"],
         "error: cannot open CAN bus"),
        (["listen", "-i", "virtual", "--duration", "-1"], "error: Expected --duration > 0"),
    ],
)  # fmt: skip
def test_listen_errors_are_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(message), err


# -- the live view (--view) ---------------------------------------------------------------

VIEW_MODEL = dict(
    channel="vcan0",
    elapsed_s=12.5,
    t=1234.56,
    attitude_deg=(1.5, -2.25, 179.9),
    omega_dps=(0.1, -0.2, 12.345),
    alpha_dps2=(1.0, 2.0, -30.5),
    sigma_omega_dps=(0.01, 0.02, 0.03),
    frames_in=15000,
    decoded=14990,
    rejected=10,
    rejects={"checksum": 7, "counter jump": 3},
    source_counts={"imu": 10000, "gyro": 2000, "camera": 300},
    source_rates_hz={"imu": 1000.0, "gyro": 200.0, "camera": 30.0},
    frame_rate_hz=1230.0,
    estimates_out=1100,
    latency_p95_s=2.05,
)


def test_view_renders_golden_lines():
    from pathlib import Path

    from nearcubic._cli._live_view import ViewModel, render_view

    golden = Path(__file__).parent / "files" / "cli" / "listen_view.txt"
    assert render_view(ViewModel(**VIEW_MODEL)) == golden.read_text().splitlines()
    narrow = render_view(ViewModel(**VIEW_MODEL), width=30)
    assert max(map(len, narrow)) == 30  # cut to the terminal, never wrapped


def test_view_state_measures_rates_and_converts_units():
    from collections import Counter

    import numpy as np

    from nearcubic._cli._live_view import ViewState
    from replay import live

    clock = iter([0.0, 1.0, 3.0, 4.0]).__next__  # construction, then one per snapshot
    state = ViewState("ch", clock=clock)
    stats = live.LiveStats()
    first = state.snapshot(stats)
    assert first.t is None and first.source_rates_hz == {} and first.frame_rate_hz is None
    names = ["t", *(f"{p}{c}" for p in "qwa" for c in "xyz"), "qw"]
    row = np.zeros(1, dtype=[(n, "f8") for n in names])  # the streaming smoother's row fields
    row["t"], row["qz"], row["qw"] = 5.0, np.sin(np.pi / 8), np.cos(np.pi / 8)  # yaw 45°
    row["wz"], row["ax"] = 0.5, -1.0
    state.update(row)
    stats.used = Counter(imu=400, gyro=80)
    stats.frames_in = 480
    m = state.snapshot(stats)
    assert m.source_rates_hz == {"imu": 200.0, "gyro": 40.0}  # counts over the 2 s between
    assert m.frame_rate_hz == 240.0
    np.testing.assert_allclose(m.attitude_deg, (0.0, 0.0, 45.0), atol=1e-12)
    np.testing.assert_allclose(m.omega_dps, (0.0, 0.0, np.degrees(0.5)))
    np.testing.assert_allclose(m.alpha_dps2, (-np.degrees(1.0), 0.0, 0.0))
    assert m.sigma_omega_dps is None  # the rows carry no σ columns (yet)
    # Rows with σ fields (as the smoother is gaining them): shown in degrees.
    with_sigma = np.zeros(
        1, dtype=[(n, "f8") for n in [*names, "sigma_wx", "sigma_wy", "sigma_wz"]]
    )
    with_sigma["qw"], with_sigma["sigma_wy"] = 1.0, 0.01
    state.update(with_sigma)
    np.testing.assert_allclose(state.snapshot(stats).sigma_omega_dps, (0, np.degrees(0.01), 0))


def test_listen_view_falls_back_to_text_when_not_a_tty(capsys):
    channel = "cli-listen-view"
    _, _, messages = drive_frames(4.0, seed=6, profile="city")
    player_bus = can.Bus(interface="virtual", channel=channel)
    try:

        def play():
            time.sleep(1.0)  # the CLI opens its bus first
            Player(player_bus, speed=4.0, spin_margin=0.0).play(messages)

        th = threading.Thread(target=play)
        th.start()
        rc = main(["listen", "-i", "virtual", "-c", channel, "--idle-timeout", "1.5",
                   "--speed", "4", "--view", "--no-publish"])  # fmt: skip
        th.join()
    finally:
        player_bus.shutdown()
    out = capsys.readouterr().out
    assert rc == 0
    assert "\x1b[" not in out  # no curses escape sequences into a pipe
    final = out[out.rindex("nearcubic listen — ") :]
    assert f"frames {len(messages)} in" in final
    for source in ("imu", "gyro", "camera"):
        assert re.search(rf"^{source}\s+\d+\s+", final, re.M), final
    assert "estimate at t = " in final and "attitude (°)" in final
    assert "virtual bus: only this process's senders reach it" in final


def test_listen_view_draws_with_curses_on_a_terminal():
    """A real pseudo-terminal: the curses view draws the panel and exits cleanly."""
    import fcntl
    import os
    import pty
    import struct
    import subprocess
    import sys
    import termios
    from pathlib import Path

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(repo), TERM="xterm")
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        env.pop(var, None)
    argv = ["listen", "-i", "virtual", "-c", "view-tty", "--duration", "1.5", "--view"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "nearcubic", *argv],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        env=env,
        cwd=repo,
    )
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.wait(timeout=120) == 1  # nothing arrived on the silent bus
    screen = b"".join(chunks).decode("utf-8", "replace")
    assert "\x1b[" in screen  # curses drew with terminal escapes
    assert "attitude (°)" in screen and "nearcubic listen — " in screen
    assert "no CAN frame arrived" in screen
