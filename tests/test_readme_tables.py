"""The README's reference tables say what the code does.

"Output schema": every column of ``ingest.schema.COLUMNS`` has a row with its unit and frame,
and no row names a column the schema lacks. "Smoother settings in physical terms": each row
names a setting of :class:`fusion.AttitudeSmoother`, its command-line option and its default;
the defaults and the numbers derived from them in the text (20 Hz knot resolution, 1.33x work
from the overlap, 0.57 deg/s gyro sigma) are checked against the smoother's own configuration
and ``nearcubic smooth --help``, so a changed default cannot leave the guide behind.
"""

from __future__ import annotations

import inspect
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import fusion
from ingest import schema

REPO = Path(__file__).resolve().parents[1]
SECTION = "### Smoother settings in physical terms"
SCHEMA_SECTION = "### Output schema"


def _table(section: str, n_cells: int) -> list[list[str]]:
    """Cells of the rows of the first table under `section` whose first cell is code."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    start = text.index(section)
    body = text[start : text.index("\n#", start + len(section))]
    rows = []
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == n_cells and cells[0].startswith("`"):
            rows.append(cells)
    return rows


def _expand(cell: str) -> list[str]:
    """Column names of a first cell: ``a, b`` lists and ``{x,y,z}`` groups expanded."""
    names = []
    for code in re.findall(r"`([^`]+)`", cell):
        for name in (n.strip() for n in code.split(", ")):
            group = re.search(r"\{([^}]+)\}", name)
            parts = group.group(1).split(",") if group else [""]
            names += [name.replace(group.group(0), p) if group else name for p in parts]
    return names


def test_output_schema_table_lists_every_column_with_unit_and_frame():
    documented = {}
    for cells in _table(SCHEMA_SECTION, 4):
        for name in _expand(cells[0]):
            documented[name] = (cells[1], cells[2])
    by_name = {c.name: c for c in schema.COLUMNS}
    assert sorted(set(by_name) - set(documented)) == [], "schema columns without a README row"
    assert sorted(set(documented) - set(by_name)) == [], "README rows of no schema column"
    for name, (unit, frame) in documented.items():
        col = by_name[name]
        assert unit == (col.unit or "–"), (name, unit, col.unit)
        assert frame.replace(" ", "") == (col.frame or "–").replace(" ", ""), (name, frame)


def _rows() -> dict[str, tuple[list[str], str, str]]:
    """Setting name -> (CLI options, default cell, meaning cell) of the settings table."""
    rows = {}
    for cells in _table(SECTION, 3):
        names = re.findall(r"^`(\w+)`|, `(\w+)`", cells[0])
        options = re.findall(r"`(--[\w-]+)", cells[0])
        for name in (a or b for a, b in names):
            rows[name] = (options, cells[1], cells[2])
    return rows


ROWS = _rows()
CONFIG = fusion.AttitudeSmoother().config


def _number(cell: str, index: int = 0) -> float:
    return float(re.findall(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?", cell)[index])


def test_the_table_covers_every_setting_of_the_constructor():
    params = set(inspect.signature(fusion.AttitudeSmoother.__init__).parameters) - {"self"}
    assert params <= set(ROWS), f"settings without a row: {sorted(params - set(ROWS))}"


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("window", CONFIG.window),
        ("overlap", CONFIG.overlap),
        ("knot_spacing", CONFIG.knot_spacing),
        ("max_gap", CONFIG.max_gap),
        ("gyro_noise", CONFIG.gyro_noise),
        ("gyro_bias_random_walk", CONFIG.gyro_model.bias_random_walk),
    ],
)
def test_numeric_defaults_match_the_smoother(name, value):
    assert _number(ROWS[name][1]) == value, ROWS[name][1]


def test_other_defaults_match_the_smoother():
    assert _number(ROWS["gyro_bias_initial"][1], 1) == CONFIG.gyro_model.bias_initial
    assert ROWS["smoothing"][1] == f'`"{CONFIG.smoothing}"`'
    assert ROWS["penalty"][1] == f'`"{CONFIG.penalty}"`'
    robust, scale = ROWS["robust_scale"][1].split(",")
    assert robust.strip().lower() == CONFIG.robust and float(scale) == CONFIG.robust_scale
    assert ROWS["estimate_bias"][1] == "on" and CONFIG.estimate_bias
    assert ROWS["track_level"][1] == "on" and CONFIG.track_level
    stream_lag = inspect.signature(fusion.AttitudeSmoother.stream).parameters["lag"].default
    assert ROWS["lag"][1] == f"`{stream_lag}`"
    # "imu 0.2°, camera 1° (in rad)": the per-source σ, in degrees in the table.
    sigma_deg = {
        k: float(v) for k, v in re.findall(r"(\w+) ([\d.]+)°", ROWS["orientation_noise"][1])
    }
    assert sigma_deg == {k: round(math.degrees(v), 9) for k, v in CONFIG.orientation_noise.items()}


def test_numbers_derived_from_the_defaults_in_the_text():
    # gyro σ in °/s, as printed beside the rad/s default
    assert math.isclose(
        _number(ROWS["gyro_noise"][1], 1), math.degrees(CONFIG.gyro_noise), abs_tol=0.005
    )
    # knot spacing → the fastest motion represented, 1 / (2 · spacing)
    fastest = re.search(r"= (\d+) Hz", ROWS["knot_spacing"][2])
    assert float(fastest.group(1)) == 1 / (2 * CONFIG.knot_spacing)
    # overlap → how often each sample is solved, window / (window − overlap)
    work = re.search(r"([\d.]+)× at the defaults", ROWS["overlap"][2])
    assert math.isclose(
        float(work.group(1)), CONFIG.window / (CONFIG.window - CONFIG.overlap), abs_tol=0.005
    )


def test_every_option_in_the_table_is_an_option_of_smooth():
    env = dict(os.environ, PYTHONPATH=str(REPO), COLUMNS="200")
    proc = subprocess.run(
        [sys.executable, "-m", "nearcubic", "smooth", "--help"],
        capture_output=True, text=True, env=env, cwd=REPO, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    options = sorted({o for opts, _, _ in ROWS.values() for o in opts})
    assert options, "the table names no command-line option"
    missing = [
        o for o in options if not re.search(rf"(?<![\w-]){re.escape(o)}(?![\w-])", proc.stdout)
    ]
    assert not missing, f"options in the README's table that smooth does not have: {missing}"
