"""``nearcubic demo``: the Example 6.1 table beside the paper's figures, and its plot."""

from __future__ import annotations

import numpy as np
from test_cli_golden import run_cli

from nearcubic.demo import energy_table, format_table


def test_demo_table_and_plot(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, "demo", "--plot", "d.png")
    assert code == 0, err
    table = energy_table()
    assert out.startswith(format_table(table))
    assert (tmp_path / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The paper's γ reproduces its printed J to the 6 digits printed (relative 1e-4 leaves
    # rounding of the last digit); the chart spline's J is ~40× larger in total.
    np.testing.assert_allclose(
        table["nearly cubic (paper's γ)"], table["paper: nearly cubic"], rtol=1e-4
    )
    assert table["Cayley chart"].sum() > 30 * table["nearly cubic (paper's γ)"].sum()
