"""Truth tables and their CSV files.

`truth_table` / `truth_from_table` convert between `TruthSamples` and a plain (M, 11) array
(no I/O); `write_truth_csv` / `read_truth_csv` are the only functions here that touch files.

Columns: ``t, qw, qx, qy, qz, wx, wy, wz, ax, ay, az`` — time (s), the vehicle-to-world
quaternion scalar first, body angular velocity (rad/s) and body angular acceleration (rad/s²).
Values are written with 17 significant digits, so a read gives back the same doubles.
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial.transform import Rotation

from ._truth import TruthSamples

__all__ = [
    "TRUTH_COLUMNS",
    "read_truth_csv",
    "truth_from_table",
    "truth_table",
    "write_truth_csv",
]

#: Column names of a truth table / CSV, in order.
TRUTH_COLUMNS: tuple[str, ...] = (
    "t",
    "qw",
    "qx",
    "qy",
    "qz",
    "wx",
    "wy",
    "wz",
    "ax",
    "ay",
    "az",
)
#: Rows formatted per `%` call: large enough to amortise Python overhead, small in memory.
_ROWS_PER_WRITE = 20_000
#: |‖q‖ − 1| accepted when reading a quaternion (hand-edited files keep ~6 digits).
_UNIT_TOLERANCE = 1e-6


def truth_table(truth: TruthSamples) -> np.ndarray:
    """`truth` as an array of shape (M, 11) in `TRUTH_COLUMNS` order (quaternion scalar first)."""
    if not isinstance(truth, TruthSamples):
        raise TypeError(f"Expected `truth` to be TruthSamples, got {type(truth).__name__}")
    xyzw = truth.rotations.as_quat()
    return np.column_stack(
        (
            truth.times,
            xyzw[:, 3],
            xyzw[:, :3],
            truth.angular_velocity,
            truth.angular_acceleration,
        )
    )


def truth_from_table(table: object) -> TruthSamples:
    """Inverse of `truth_table`: array_like (M, 11) in `TRUTH_COLUMNS` order."""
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
            f"Expected unit quaternions (qw, qx, qy, qz), got norm {norms[i]} at row {i}"
        )
    rot = Rotation.from_quat(q, scalar_first=True)
    return TruthSamples(arr[:, 0], rot, arr[:, 5:8], arr[:, 8:11])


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
    """Read a CSV written by `write_truth_csv` (header must be `TRUTH_COLUMNS`)."""
    with open(path, encoding="ascii") as f:
        header = tuple(name.strip() for name in f.readline().strip().split(","))
        if header != TRUTH_COLUMNS:
            raise ValueError(
                f"Expected the header of {os.fspath(path)!r} to be {','.join(TRUTH_COLUMNS)}, "
                f"got {','.join(header)}"
            )
        table = np.loadtxt(f, delimiter=",", ndmin=2)
    if table.size == 0:
        table = table.reshape(0, len(TRUTH_COLUMNS))
    return truth_from_table(table)
