"""Samples → bytes, and checks of the whole chain.

* :mod:`replay.synth` — synthetic near-geodesic drives with exact truth, and sensor models.
* :class:`Player`, :func:`play`, :func:`iter_frames`, :func:`write_log` — frames onto a
  python-can bus with the original timing, or into any python-can log format.
* :mod:`replay.render_tags` — rendered AprilTag images and video through known poses
  (command line: ``nearcubic render-tags``).
"""

from . import synth
from ._player import PlaybackStats, Player, iter_frames, play, write_log

__all__ = ["PlaybackStats", "Player", "iter_frames", "play", "synth", "write_log"]
