"""The output schema: the one definition of every column nearcubic writes, with unit and frame.

Every table the application writes (``smooth -o`` CSV and Parquet, the fleet's
``estimates/`` dataset) takes its column names, units and order from :data:`COLUMNS`; the
``nearcubic tags -o samples.csv`` table starts with the same :data:`TIME_COLUMN` and
:data:`QUATERNION_COLUMNS`; the truth readers accept the same names. It lives in
:mod:`ingest`, the lowest package that does I/O, so :mod:`replay` (truth files of
synthetic drives) can write the same columns; :mod:`nearcubic.schema` re-exports it.
Conventions:

* Time ``t_s``: seconds on the log's clock (the bus timestamps, or the sensor's own time
  when the mapping carries one).
* Attitude: the unit quaternion ``qx, qy, qz, qw`` (**scalar last**, scipy's order) of the
  rotation *vehicle → world*: it maps vectors in vehicle (body) axes to world axes.
* Euler angles (optional columns): ``roll_deg, pitch_deg, yaw_deg`` of the same rotation
  as intrinsic Z-Y'-X'' (yaw, then pitch, then roll; ``Rotation.as_euler("ZYX")``), degrees;
  yaw in (−180, 180], pitch in [−90, 90], roll in (−180, 180].
* ``omega_body_*_dps``: angular velocity in vehicle axes, °/s; ``alpha_body_*_dps2``: its
  derivative in vehicle axes, °/s²; ``gyro_bias_*_dps``: the estimated gyro bias, °/s.
* ``sigma_*``: 1σ uncertainties per axis (attitude: small-angle rotation vector in vehicle
  axes, degrees), present when the smoother provides them.
* ``track``: index of the contiguous stretch of data (no output across longer gaps).

Tools: :func:`column_names` (the header), :func:`to_table` (smoother structured rows →
output columns), :func:`documentation` (this schema as a text table, in the README), and
:func:`read_truth` (truth CSVs in this schema, in the synthetic ``t,qw,qx,…`` order, the
AprilTag ``time,qx,…,qw`` order, or as Euler angles).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "COLUMNS",
    "QUATERNION_COLUMNS",
    "TIME_COLUMN",
    "EULER_COLUMNS",
    "EULER_SEQUENCE",
    "Column",
    "TruthTable",
    "column_names",
    "documentation",
    "read_truth",
    "to_table",
]

#: Radians → degrees (a factor *to* degrees; `_DEG` in other modules is 1° in radians).
_TO_DEG = 180.0 / math.pi

#: The time column of every table nearcubic writes (seconds on the log's clock).
TIME_COLUMN = "t_s"
#: The attitude columns of every table nearcubic writes: the vehicle → world unit quaternion,
#: **scalar last** (scipy's ``as_quat()`` order).
QUATERNION_COLUMNS = ("qx", "qy", "qz", "qw")

#: scipy's sequence for the Euler columns: intrinsic yaw (Z), pitch (Y'), roll (X'').
EULER_SEQUENCE = "ZYX"


@dataclass(frozen=True)
class Column:
    """One output column.

    Attributes
    ----------
    name : str
        Column name (carries the unit).
    unit : str
        Unit as printed (``""`` for dimensionless).
    frame : str
        Frame of the quantity (``"body"``: vehicle axes; ``"vehicle→world"``; ``""``).
    description : str
    source : tuple of str
        Field names of the smoother's structured output (``fusion.OUTPUT_DTYPE``) this column
        comes from; the first present is used. Empty: derived (Euler angles).
    scale : float
        Factor from the source field's SI unit (rad, rad/s, rad/s²) to `unit`.
    optional : bool
        Written only when asked for (Euler) or when the smoother provides the source (σ).
    """

    name: str
    unit: str
    frame: str
    description: str
    source: tuple[str, ...] = ()
    scale: float = 1.0
    optional: bool = False


def _axes(fmt, unit, frame, desc, sources, scale, optional=False):
    return [
        Column(
            fmt.format(c=c),
            unit,
            frame,
            desc.format(c=c),
            tuple(s.format(c=c) for s in sources),
            scale,
            optional,
        )
        for c in "xyz"
    ]


#: Every column, in file order.
COLUMNS: tuple[Column, ...] = (
    Column(TIME_COLUMN, "s", "", "sample time on the log's clock", ("t",)),
    Column("track", "", "", "index of the contiguous data stretch (track)", ("track",)),
    *[
        Column(f"q{c}", "", "vehicle→world", f"attitude quaternion, {c} component", (f"q{c}",))
        for c in "xyz"
    ],
    Column("qw", "", "vehicle→world", "attitude quaternion, scalar (last)", ("qw",)),
    Column("roll_deg", "°", "vehicle→world", "roll, ZYX intrinsic (yaw-pitch-roll)", (), _TO_DEG,
           optional=True),
    Column("pitch_deg", "°", "vehicle→world", "pitch, ZYX intrinsic", (), _TO_DEG, optional=True),
    Column("yaw_deg", "°", "vehicle→world", "yaw, ZYX intrinsic", (), _TO_DEG, optional=True),
    *_axes("omega_body_{c}_dps", "°/s", "body", "angular velocity about body {c}", ("w{c}",),
           _TO_DEG),
    *_axes("alpha_body_{c}_dps2", "°/s²", "body", "angular acceleration about body {c}",
           ("a{c}",), _TO_DEG),
    *_axes("gyro_bias_{c}_dps", "°/s", "body", "estimated gyro bias, body {c}", ("b{c}",), _TO_DEG),
    *_axes("sigma_att_{c}_deg", "°", "body", "1σ attitude error about body {c}",
           ("sig_r{c}", "sigma_att_{c}"), _TO_DEG, True),
    *_axes("sigma_omega_{c}_dps", "°/s", "body", "1σ of omega_body_{c}",
           ("sig_w{c}", "sigma_omega_{c}"), _TO_DEG, True),
    *_axes("sigma_alpha_{c}_dps2", "°/s²", "body", "1σ of alpha_body_{c}",
           ("sig_a{c}", "sigma_alpha_{c}"), _TO_DEG, True),
)  # fmt: skip

#: The optional Euler-angle columns.
EULER_COLUMNS = ("roll_deg", "pitch_deg", "yaw_deg")

_BY_NAME = {c.name: c for c in COLUMNS}


def _present(col: Column, fields: Sequence[str]) -> str | None:
    return next((s for s in col.source if s in fields), None)


def column_names(fields: Sequence[str] | None = None, euler: bool = False) -> list[str]:
    """The header: required columns, the Euler ones if `euler`, σ ones present in `fields`.

    Parameters
    ----------
    fields : sequence of str, optional
        Field names of the smoother's structured output (``SmootherResult.to_structured``
        rows' ``dtype.names``); default: none of the optional σ columns.
    euler : bool
        Include ``roll_deg, pitch_deg, yaw_deg``.
    """
    fields = () if fields is None else fields
    out = []
    for col in COLUMNS:
        if col.name in EULER_COLUMNS:
            if euler:
                out.append(col.name)
        elif not col.optional or _present(col, fields) is not None:
            out.append(col.name)
    return out


def to_table(rows: np.ndarray, euler: bool = False) -> dict[str, np.ndarray]:
    """Output columns (name → array, in file order) from the smoother's structured rows.

    Parameters
    ----------
    rows : structured ndarray, shape (M,)
        ``SmootherResult.to_structured(t)`` (fields of ``fusion.OUTPUT_DTYPE``).
    euler : bool
        Add the Euler-angle columns.

    Raises
    ------
    ValueError
        A field of `rows` that no column maps (the schema must name every output field).
    """
    fields = rows.dtype.names
    names = [n for n in column_names(fields, euler) if n not in EULER_COLUMNS]
    sources = {n: _present(_BY_NAME[n], fields) for n in names}
    unmapped = [f for f in fields if f not in sources.values()]
    missing = [n for n, src in sources.items() if src is None]
    if unmapped or missing:
        raise ValueError(
            "Expected the smoother's output fields to match nearcubic.schema, got "
            + "; ".join(
                ([f"unmapped {unmapped}"] if unmapped else [])
                + ([f"no field for the columns {missing}"] if missing else [])
            )
        )
    out: dict[str, np.ndarray] = {}
    for name, src in sources.items():
        col = _BY_NAME[name]
        out[name] = rows[src] * col.scale if col.scale != 1.0 else np.array(rows[src])
    if euler:
        q = np.column_stack([rows[f"q{c}"] for c in "xyzw"])
        ypr = (
            Rotation.from_quat(q).as_euler(EULER_SEQUENCE) * _TO_DEG if len(q) else np.empty((0, 3))
        )
        ordered = {}
        for name, v in out.items():
            ordered[name] = v
            if name == "qw":
                ordered["roll_deg"] = ypr[:, 2]
                ordered["pitch_deg"] = ypr[:, 1]
                ordered["yaw_deg"] = ypr[:, 0]
        out = ordered
    return out


def documentation() -> str:
    """The schema as a Markdown table (name, unit, frame, meaning), for the README."""
    lines = ["| column | unit | frame | meaning |", "|---|---|---|---|"]
    for c in COLUMNS:
        note = " (optional)" if c.optional else ""
        lines.append(f"| `{c.name}` | {c.unit or '–'} | {c.frame or '–'} | {c.description}{note} |")
    return "\n".join(lines)


# --- truth files ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TruthTable:
    """A reference attitude (and rates, when the file has them) read by :func:`read_truth`.

    Attributes
    ----------
    times : ndarray, shape (M,)
    rotations : Rotation, length M
        Vehicle → world.
    angular_velocity, angular_acceleration : ndarray, shape (M, 3), or None
        Body axes, rad/s and rad/s² (None when the file has no such columns).
    layout : str
        Which header layout was recognised.
    """

    times: np.ndarray
    rotations: Rotation
    angular_velocity: np.ndarray | None
    angular_acceleration: np.ndarray | None
    layout: str


#: Recognised truth layouts: name → (time column, quaternion columns x,y,z,w or Euler
#: roll,pitch,yaw columns, ω columns and scale to rad/s, α columns and scale to rad/s²).
#: Columns are found by name, so either quaternion order reads correctly.
_TRUTH_LAYOUTS = {
    "nearcubic schema": (
        "t_s", ("qx", "qy", "qz", "qw"), None,
        tuple(f"omega_body_{c}_dps" for c in "xyz"), 1 / _TO_DEG,
        tuple(f"alpha_body_{c}_dps2" for c in "xyz"), 1 / _TO_DEG,
    ),
    "nearcubic schema, Euler angles": (
        "t_s", None, ("roll_deg", "pitch_deg", "yaw_deg"),
        tuple(f"omega_body_{c}_dps" for c in "xyz"), 1 / _TO_DEG,
        tuple(f"alpha_body_{c}_dps2" for c in "xyz"), 1 / _TO_DEG,
    ),
    "synthetic truth (t, qw, qx, qy, qz, rad/s)": (
        "t", ("qx", "qy", "qz", "qw"), None, ("wx", "wy", "wz"), 1.0, ("ax", "ay", "az"), 1.0,
    ),
    "AprilTag truth (time, qx, qy, qz, qw)": (
        "time", ("qx", "qy", "qz", "qw"), None, (), 1.0, (), 1.0,
    ),
}  # fmt: skip


def read_truth(path: str | os.PathLike) -> TruthTable:
    """Read a reference attitude CSV: this schema's columns, or an older layout, by header.

    Accepted headers (columns found by name, any order, extra columns ignored):

    * this schema: ``t_s, qx, qy, qz, qw`` and optionally ``omega_body_*_dps``,
      ``alpha_body_*_dps2`` — e.g. a file written by ``nearcubic smooth -o``;
    * Euler angles from your own reference system: ``t_s, roll_deg, pitch_deg, yaw_deg``
      (ZYX intrinsic, vehicle → world, degrees), optionally with the ω/α columns;
    * ``nearcubic synth --truth`` files: ``t, qw, qx, qy, qz, wx…, ax…`` (rad/s, rad/s²);
    * AprilTag recordings' ``truth.csv``: ``time, qx, qy, qz, qw, …``.

    Raises
    ------
    FileNotFoundError
    ValueError
        Unknown header (names the accepted ones), non-numeric cells (names the line), times
        not strictly increasing, or non-unit quaternions (names the row).
    """
    p = os.fspath(path)
    try:
        with open(p, encoding="utf-8") as f:
            header = [h.strip() for h in f.readline().strip().split(",")]
    except FileNotFoundError:
        raise FileNotFoundError(f"cannot open truth file {p!r}: no such file") from None
    names = set(header)
    found = [
        (layout, spec)
        for layout, spec in _TRUTH_LAYOUTS.items()
        if {spec[0], *(spec[1] or ()), *(spec[2] or ())} <= names
    ]
    if not found:
        accepted = "; ".join(",".join([v[0], *(v[1] or v[2])]) for v in _TRUTH_LAYOUTS.values())
        raise ValueError(
            f"Expected the header of truth file {p!r} to hold one of these column sets: "
            f"{accepted}; got {','.join(header)}"
        )
    layout, (tcol, qcols, ecols, wcols, wscale, acols, ascale) = found[0]
    try:
        with warnings.catch_warnings():  # an empty file is reported below, not warned about
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2, dtype=float)
    except ValueError as exc:
        raise ValueError(f"cannot read truth file {p!r}: {exc}") from None
    if data.shape[0] == 0:
        raise ValueError(f"truth file {p!r} has no rows")
    idx = {n: i for i, n in enumerate(header)}
    col = lambda n: data[:, idx[n]]  # noqa: E731
    t = col(tcol)
    bad = np.flatnonzero(~(np.diff(t) > 0))
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(
            f"Expected the times of truth file {p!r} to be strictly increasing, got "
            f"{t[i]} after {t[i - 1]} on line {i + 2}"
        )
    if qcols is not None:
        q = np.column_stack([col(n) for n in qcols])
        norm = np.linalg.norm(q, axis=1)
        off = np.flatnonzero(~(np.abs(norm - 1) < 1e-3))  # 1e-3: files with 4-5 digits
        if off.size:
            i = int(off[0])
            raise ValueError(
                f"Expected unit quaternions in truth file {p!r}, got norm {norm[i]:.6g} on "
                f"line {i + 2}"
            )
        rot = Rotation.from_quat(q)
    else:
        rpy = np.column_stack([col(n) for n in ecols])
        rot = Rotation.from_euler(EULER_SEQUENCE, rpy[:, ::-1], degrees=True)
    w = np.column_stack([col(n) for n in wcols]) * wscale if set(wcols) <= names and wcols else None
    a = np.column_stack([col(n) for n in acols]) * ascale if set(acols) <= names and acols else None
    return TruthTable(t, rot, w, a, layout)
