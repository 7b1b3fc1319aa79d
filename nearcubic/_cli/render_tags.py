"""``nearcubic render-tags``: render the synthetic AprilTag demo clip with its truth."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "render-tags",
        help="render the synthetic AprilTag demo clip (video, camera config, truth)",
        description="Render tag36h11 tags seen through a known camera drive "
        "(replay.render_tags.render_demo_clip): writes tags.avi, camera.toml, truth.csv "
        "and COMMAND.txt (the command and its resolved arguments) into --out.",
    )
    parser.add_argument("--out", type=Path, default=Path("recordings/apriltag"))
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--noise", type=float, default=1.5, help="sensor noise, grey levels")
    parser.add_argument("--blur", type=float, default=0.6, help="optical blur σ, pixels")
    parser.add_argument("--quality", type=int, default=85, help="MJPG quality 0–100")
    parser.add_argument("--seed", type=int, default=0)
    parser.set_defaults(func=run)


#: Options of the clip, in the order COMMAND.txt lists them.
CLIP_OPTIONS = ("out", "seconds", "fps", "width", "height", "noise", "blur", "quality", "seed")


def run(args: argparse.Namespace) -> int:
    from replay.render_tags import render_demo_clip

    params = {name: getattr(args, name) for name in CLIP_OPTIONS}
    video, frames = render_demo_clip(**params)
    # The command that remakes the clip, every option spelt out (defaults can change).
    cmd = "python -m nearcubic render-tags " + " ".join(f"--{k} {v}" for k, v in params.items())
    (args.out / "COMMAND.txt").write_text(f"{cmd}\n# resolved arguments: {params}\n")
    print(f"wrote {video} ({video.stat().st_size} bytes, {frames} frames)")
    return 0
