"""``nearcubic render-tags``: the synthetic AprilTag clip, its truth and the command record."""

from __future__ import annotations

import cv2
import numpy as np
from test_cli_golden import run_cli

from replay.render_tags import demo_config, demo_drive, render_frames


def test_render_tags_writes_the_clip_its_truth_and_command(tmp_path, capsys):
    out = tmp_path / "clip"
    code, stdout, err = run_cli(
        capsys, "render-tags", "--out", str(out), "--seconds", "0.6", "--fps", "5",
        "--width", "320", "--height", "240", "--seed", "3",
    )  # fmt: skip
    assert code == 0, err
    n = 3  # round(0.6 s · 5 fps)
    assert stdout.startswith(f"wrote {out / 'tags.avi'} (") and stdout.endswith(f", {n} frames)\n")
    assert sorted(p.name for p in out.iterdir()) == [
        "COMMAND.txt", "camera.toml", "tags.avi", "tags.avi.times.csv", "truth.csv",
    ]  # fmt: skip
    params = {
        "out": out, "seconds": 0.6, "fps": 5.0, "width": 320, "height": 240, "noise": 1.5,
        "blur": 0.6, "quality": 85, "seed": 3,
    }  # fmt: skip
    assert (out / "COMMAND.txt").read_text() == (
        f"python -m nearcubic render-tags --out {out} --seconds 0.6 --fps 5.0 --width 320 "
        f"--height 240 --noise 1.5 --blur 0.6 --quality 85 --seed 3\n"
        f"# resolved arguments: {params}\n"
    )
    truth = np.loadtxt(out / "truth.csv", delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(truth[:, 0], np.arange(n) / 5.0)

    # The video holds the frames the library renders for the same options. MJPG is lossy: at
    # quality 85 the mean absolute error here is 1.45-1.48 grey levels (mostly the σ = 1.5
    # sensor noise it smooths away); 4 leaves room for other codec builds while a wrong
    # pose, size or drive (tag edges move by pixels, errors of tens of levels) fails.
    times = np.arange(n) / 5.0
    rot, pos = demo_drive(times)
    want = render_frames(demo_config(320, 240), rot, pos, seed=3, noise_sigma=1.5, blur_sigma=0.6)
    cap = cv2.VideoCapture(str(out / "tags.avi"))
    got = []
    while (frame := cap.read())[0]:
        got.append(cv2.cvtColor(frame[1], cv2.COLOR_BGR2GRAY))
    cap.release()
    assert len(got) == n
    mae = np.abs(np.asarray(got, dtype=float) - np.asarray(want, dtype=float)).mean(axis=(1, 2))
    assert np.all(mae < 4.0), mae
