"""Degenerate settings are refused up front, naming the parameter (issue 10 item 11).

Before, ``smoothing=1e300`` overflowed inside the banded solve (RuntimeWarnings, then scipy's
"Found zero norm quaternions"), and σ = 1e-300 made the 1/σ² weights infinite.
"""

from __future__ import annotations

import re

import pytest

from fusion import AttitudeSmoother


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"smoothing": 1e300},
         "Expected `smoothing` between 1e-12 and 1e+12 (the penalty weight λ), got 1e+300"),
        ({"smoothing": 1e-300},
         "Expected `smoothing` between 1e-12 and 1e+12 (the penalty weight λ), got 1e-300"),
        ({"gyro_noise": 1e-300},
         "Expected `gyro_noise` between 1e-12 and 1e+06 (σ in rad/s), got 1e-300"),
        ({"orientation_noise": {"camera": 1e-300}},
         "Expected `orientation_noise['camera']` between 1e-12 and 1e+06 (σ in rad), got 1e-300"),
        ({"smoothing": float("nan")}, "Expected `smoothing` to be positive and finite, got nan"),
    ],
)  # fmt: skip
def test_degenerate_settings_name_the_parameter(kwargs, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        AttitudeSmoother(**kwargs)


def test_ordinary_settings_at_the_range_ends_are_accepted():
    AttitudeSmoother(smoothing=1e-12)
    AttitudeSmoother(smoothing=1e12, gyro_noise=1e-12, orientation_noise={"imu": 1e6})
