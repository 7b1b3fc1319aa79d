"""Samples → bytes, and checks of the whole chain.

* :mod:`replay.synth` — synthetic near-geodesic drives with exact truth, and sensor models.
* :class:`Player`, :func:`play`, :func:`iter_frames`, :func:`write_log` — frames onto a
  python-can bus with the original timing, or into any python-can log format.
* :mod:`replay.render_tags` — rendered AprilTag images and video through known poses
  (command line: ``nearcubic render-tags``).
* :mod:`replay.live` — the live pipeline: bus → streaming smoother → estimates on the bus
  (``nearcubic listen``).
* :mod:`replay.validate` — end-to-end validation of the chain against a synthetic truth
  (``nearcubic validate``).

Those four are public namespaces you import by name (render_tags needs OpenCV); every other
module is private (``_name.py``), what it offers re-exported here.
"""

from . import synth
from ._player import PlaybackStats, Player, iter_frames, play, write_log

__all__ = ["PlaybackStats", "Player", "iter_frames", "play", "synth", "write_log"]
