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
        assert rc == 0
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
