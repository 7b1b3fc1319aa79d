"""Samples → bytes → bus, and checks of the whole chain against a known truth.

* :mod:`replay.synth` — synthetic drives with exact truth, and seeded sensor models;
  :func:`replay.synth.simulate` is the one rule from (duration, seed, profile, suite) to a
  drive and its samples.
* :class:`Player`, :func:`play`, :func:`iter_frames`, :func:`write_log` — frames onto a
  python-can bus with the original timing, or into any python-can log format.
* :mod:`replay.live` — the live workflow: :class:`~replay.live.LivePipeline` (bus → decoder
  → streaming smoother → estimates back on the bus), its statistics, the live time base
  (:class:`~replay.live.TimeBase`) and :func:`~replay.live.latency_percentiles`.
* :mod:`replay.validate` — the end-to-end check: synthetic drive → Player → bus → live
  pipeline → bus → truth (``nearcubic validate``).
* :mod:`replay.accuracy` — errors of an estimate against a truth (attitude angle, ω and α
  error norms, RMS): the one rule of the validation, ``smooth --truth`` and the plots.
* :mod:`replay.render_tags` — rendered AprilTag images and video through known poses
  (command line: ``nearcubic render-tags``).

Those five (``synth``, ``live``, ``validate``, ``accuracy``, ``render_tags``) are public
namespaces you import by name (``render_tags`` needs OpenCV); every other module is private
(``_name.py``), what it offers re-exported here.
"""

from . import synth
from ._player import PlaybackStats, Player, iter_frames, play, write_log

__all__ = ["PlaybackStats", "Player", "iter_frames", "play", "synth", "write_log"]
