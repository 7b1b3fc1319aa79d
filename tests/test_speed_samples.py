"""`fusion.SpeedSamples`: the forward-speed container's validation (exact messages)."""

import numpy as np
import pytest

from fusion import SpeedSamples


def test_speed_samples_keep_arrays_and_select():
    s = SpeedSamples([0.0, 0.5, 1.0], [3.0, -1.0, 4.5], "wheel_speed")
    assert len(s) == 3 and s.source == "wheel_speed"
    assert s.times.dtype == float and s.speed.dtype == float
    sub = s.select(np.array([True, False, True]))
    np.testing.assert_array_equal(sub.speed, [3.0, 4.5])
    assert sub.source == "wheel_speed"


@pytest.mark.parametrize(
    ("times", "speed", "message"),
    [
        ([0.0, 1.0], [1.0], r"Expected `speed` to have shape \(2,\) \(as `times`\), got \(1,\)"),
        ([0.0, 1.0], [1.0, np.inf], "Expected `speed` to be finite, got inf at index 1"),
        ([0.0, np.nan], [1.0, 2.0], "Expected `times` to be finite, got nan at index 1"),
        ([[0.0, 1.0]], [[1.0, 2.0]], r"Expected `times` to have shape \(N,\), got \(1, 2\)"),
    ],
)
def test_speed_samples_reject_bad_input_naming_it(times, speed, message):
    with pytest.raises(ValueError, match=f"^{message}$"):
        SpeedSamples(times, speed)
