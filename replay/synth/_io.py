"""Truth tables and their CSV files, in the output schema of :mod:`ingest.schema`.

`truth_table` / `truth_from_table` convert between `TruthSamples` and a plain (M, 11) array
in the file's columns and units (no I/O); `write_truth_csv` / `read_truth_csv` are the only
functions here that touch files.

Columns (`TRUTH_COLUMNS`, names and units from ``ingest.schema.COLUMNS``): ``t_s, qx, qy,
qz, qw, omega_body_{x,y,z}_dps, alpha_body_{x,y,z}_dps2`` — time (s), the vehicle-to-world
quaternion **scalar last** (as every file nearcubic writes), body angular velocity (°/s) and
body angular acceleration (°/s²): the same names as a ``nearcubic smooth -o`` output, so an
estimate and a truth compare column by column. Values are written with 17 significant
digits: times and quaternions read back as the same doubles, ω and α (converted from rad/s
to degrees and back) to within an ulp or two.

`read_truth_csv` reads through ``ingest.schema.read_truth``, the one truth reader: columns
are found by name, so files in the older ``t, qw, qx, qy, qz, wx…`` layout (scalar first,
rad/s) still read, labelled by their header.
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial.transform import Rotation

from ingest import schema

from ._truth import TruthSamples

__all__ = [
    "TRUTH_COLUMNS",
    "read_truth_csv",
    "truth_from_table",
    "truth_table",
    "write_truth_csv",
]

#: The smoother-output fields a truth has, in the order of the schema's columns.
_TRUTH_FIELDS = ("t", "qx", "qy", "qz", "qw", "wx", "wy", "wz", "ax", "ay", "az")
_TRUTH_SCHEMA = tuple(c for c in schema.COLUMNS if c.source and c.source[0] in _TRUTH_FIELDS)
#: Column names of a truth table / CSV, in order (``ingest.schema`` names, scalar last).
TRUTH_COLUMNS: tuple[str, ...] = tuple(c.name for c in _TRUTH_SCHEMA)
#: Factor from SI (s, rad/s, rad/s²) to each column's unit.
_SCALES = np.array([c.scale for c in _TRUTH_SCHEMA])
#: Rows formatted per `%` call: large enough to amortise Python overhead, small in memory.
_ROWS_PER_WRITE = 20_000
#: |‖q‖ − 1| accepted in a table (written quaternions are unit to 1e-16).
_UNIT_TOLERANCE = 1e-6

if tuple(c.source[0] for c in _TRUTH_SCHEMA) != _TRUTH_FIELDS:  # pragma: no cover
    raise ImportError(f"ingest.schema lost a truth column: {TRUTH_COLUMNS}")


def truth_table(truth: TruthSamples) -> np.ndarray:
    """`truth` as an array of shape (M, 11): `TRUTH_COLUMNS` order and units (°/s, °/s²)."""
    if not isinstance(truth, TruthSamples):
        raise TypeError(f"Expected `truth` to be TruthSamples, got {type(truth).__name__}")
    si = np.column_stack(
        (truth.times, truth.rotations.as_quat(), truth.angular_velocity, truth.angular_acceleration)
    )
    return si * _SCALES


def truth_from_table(table: object) -> TruthSamples:
    """Inverse of `truth_table`: array_like (M, 11) in `TRUTH_COLUMNS` order and units."""
    arr = np.asarray(table, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != len(TRUTH_COLUMNS):
        raise ValueError(
            f"Expected `table` to have shape (M, {len(TRUTH_COLUMNS)}), got {arr.shape}"
        )
    q = arr[:, 1:5]
    norms = np.linalg.norm(q, axis=1)
    # Written quaternions are unit to 1e-16; anything far off is a corrupt row, not rounding.
    bad = np.flatnonzero(~(np.abs(norms - 1.0) < _UNIT_TOLERANCE))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"Expected unit quaternions (qx, qy, qz, qw), got norm {norms[i]} at row {i}"
        )
    si = arr / _SCALES
    return TruthSamples(si[:, 0], Rotation.from_quat(q), si[:, 5:8], si[:, 8:11])


def write_truth_csv(path: str | os.PathLike[str], truth: TruthSamples) -> None:
    """Write `truth` to a CSV file with header `TRUTH_COLUMNS`."""
    table = truth_table(truth)
    row = ",".join(["%.17g"] * table.shape[1]) + "\n"
    with open(path, "w", encoding="ascii", newline="") as f:
        f.write(",".join(TRUTH_COLUMNS) + "\n")
        for i in range(0, table.shape[0], _ROWS_PER_WRITE):
            chunk = table[i : i + _ROWS_PER_WRITE]
            f.write((row * chunk.shape[0]) % tuple(chunk.ravel().tolist()))


def read_truth_csv(path: str | os.PathLike[str]) -> TruthSamples:
    """Read a truth CSV with attitude, ω and α, by its header (``ingest.schema.read_truth``).

    Accepted: `TRUTH_COLUMNS` (what `write_truth_csv` writes, a ``smooth -o`` output) or the
    older ``t, qw, qx, qy, qz, wx, wy, wz, ax, ay, az`` (rad/s); columns in any order.

    Raises
    ------
    FileNotFoundError
    ValueError
        A header ``ingest.schema.read_truth`` does not know, a file without ω or α columns,
        or the reader's own errors (non-unit quaternions, times not increasing, no rows).
    """
    truth = schema.read_truth(path)
    if truth.angular_velocity is None or truth.angular_acceleration is None:
        raise ValueError(
            f"Expected the truth file {os.fspath(path)!r} to have angular velocity and "
            f"acceleration columns ({', '.join(TRUTH_COLUMNS[5:])}), got a "
            f"{truth.layout!r} file without them"
        )
    return TruthSamples(
        truth.times, truth.rotations, truth.angular_velocity, truth.angular_acceleration
    )
