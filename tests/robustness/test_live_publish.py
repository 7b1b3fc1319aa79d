"""Publishing estimates that a DBC signal cannot carry: counted, never fatal.

α is NaN where the smoother could only give the track-level estimate (fast motion), and an
estimate beyond a signal's range cannot be encoded. Before, one such row raised
``ValueError: Expected values of signal AZ to fit 16 bits`` out of the live pipeline and ended
the run.
"""

from __future__ import annotations

import can
import numpy as np

from fusion.smoother import OUTPUT_DTYPE
from replay.live import LivePipeline


def _rows(n: int) -> np.ndarray:
    rows = np.zeros(n, dtype=OUTPUT_DTYPE)
    rows["t"] = 10.0 + 0.01 * np.arange(n)
    rows["qw"] = 1.0
    rows["wz"] = 0.1
    rows["az"] = 0.5
    return rows


def test_unencodable_rows_are_counted_and_the_rest_is_published():
    ch = "nearcubic-test-publish"
    rx = can.Bus(interface="virtual", channel=ch)
    watch = can.Bus(interface="virtual", channel=ch)
    try:
        pipe = LivePipeline(rx, receive_buffer=None)
        rows = _rows(10)
        rows["az"][[2, 5]] = np.nan  # no α there
        pipe._publish(rows)
        got = []
        while (m := watch.recv(timeout=0.5)) is not None:
            got.append(m)
        names = {pipe.mapping.messages[n].frame_id: n for n in pipe.outputs.names()}
        per_message = {n: sum(m.arbitration_id == fid for m in got) for fid, n in names.items()}
        assert per_message[pipe.outputs.attitude] == 10
        assert per_message[pipe.outputs.rate] == 10
        assert per_message[pipe.outputs.acceleration] == 8  # the two NaN rows are not sent
        assert pipe.stats.publish_errors == 2
        assert pipe.stats.estimates_out == 10
        assert np.isfinite(pipe.stats.published_wall).all()

        # α far beyond the signal's range: that message's rows of the block are not sent,
        # counted; attitude and ω still go out.
        before = pipe.stats.publish_errors
        rows = _rows(4)
        rows["t"] += 1.0
        rows["az"][1] = 1e9
        pipe._publish(rows)
        got = []
        while (m := watch.recv(timeout=0.5)) is not None:
            got.append(m)
        per_message = {n: sum(m.arbitration_id == fid for m in got) for fid, n in names.items()}
        assert per_message[pipe.outputs.attitude] == 4
        assert per_message[pipe.outputs.acceleration] == 0
        assert pipe.stats.publish_errors - before == 4
    finally:
        rx.shutdown()
        watch.shutdown()
