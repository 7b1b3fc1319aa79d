"""Plots of smoothed attitude, angular velocity and angular acceleration (the one home of
the package's plotting: ``nearcubic smooth --plot``, ``nearcubic plot``, ``validate --plots``).

* :func:`read_table` reads an estimate or truth table (CSV or Parquet) by its column *names*,
  through the alias table :data:`COLUMN_ALIASES` and the unit suffixes of :data:`UNIT_SUFFIXES`
  (today's ``t,track,qx,qy,qz,qw,wx,…`` as well as unit-labelled names such as
  ``omega_body_x_dps``), into a :class:`Trace` in SI units.
* :func:`trace_from_run` makes a :class:`Trace` from a :class:`nearcubic.pipeline.SmoothRun`,
  with its camera gaps and the samples the robust fit flagged as outliers.
* :func:`estimate_figure` draws attitude (roll, pitch, yaw; unwrapped), body ω and body α
  with legends and units, ±1σ bands where the trace has σ, and the truth and error traces
  when a truth is given; gaps between tracks and camera gaps are shaded, outliers marked.
* :func:`save_figure` writes a figure atomically (temporary file beside the target, fsync,
  rename): a crash never leaves a half-written PNG in place of the previous one.

Figures are made with :class:`matplotlib.figure.Figure` and the Agg canvas (no pyplot, no
global backend switch), so they can be inspected in tests and drawn in headless CI.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ingest import atomic_write, schema
from replay.accuracy import attitude_error, rms

__all__ = [
    "COLUMN_ALIASES",
    "UNIT_SUFFIXES",
    "Trace",
    "camera_gaps",
    "estimate_figure",
    "example_6_1_figure",
    "legend_texts",
    "plot_files",
    "plot_run",
    "plot_validation",
    "read_table",
    "save_figure",
    "sigma_columns",
    "trace_from_run",
    "validation_figures",
]

#: Canonical quantity → the column base names (lower case, unit suffix removed) read as it.
#: Canonical units: s, rad, rad/s, rad/s². A renamed output schema needs one entry here.
COLUMN_ALIASES: dict[str, tuple[str, ...]] = {
    "t": ("t", "time", "timestamp"),
    "track": ("track", "track_id"),
    **{f"q{c}": (f"q{c}", f"quat_{c}", f"q_{c}", f"quaternion_{c}") for c in "xyzw"},
    **{f"w{c}": (f"w{c}", f"omega_{c}", f"omega_body_{c}", f"w_{c}") for c in "xyz"},
    **{f"a{c}": (f"a{c}", f"alpha_{c}", f"alpha_body_{c}", f"a_{c}") for c in "xyz"},
    "roll": ("roll", "phi"),
    "pitch": ("pitch", "theta"),
    "yaw": ("yaw", "psi", "heading"),
    # attitude σ per body axis (small-angle rotation vector)
    **{f"r{c}": (f"r{c}", f"att_{c}", f"att{c}", f"attitude_{c}", f"rot_{c}") for c in "xyz"},
}

#: Column-name unit suffix → factor to the canonical unit.
UNIT_SUFFIXES: dict[str, float] = {
    "_s": 1.0,
    "_rad": 1.0,
    "_deg": math.pi / 180,
    "_rads": 1.0,
    "_radps": 1.0,
    "_rad_s": 1.0,
    "_dps": math.pi / 180,
    "_degps": math.pi / 180,
    "_deg_s": math.pi / 180,
    "_rads2": 1.0,
    "_radps2": 1.0,
    "_rad_s2": 1.0,
    "_dps2": math.pi / 180,
    "_degps2": math.pi / 180,
    "_deg_s2": math.pi / 180,
}
#: Prefixes and suffixes that make a column the 1σ of a quantity.
SIGMA_PREFIXES = ("sigma_", "sig_", "std_", "s_")
SIGMA_SUFFIXES = ("_sigma", "_std", "_1sigma")

#: A camera gap is drawn where consecutive camera samples are further apart than this many
#: times their median spacing (dropouts of a few frames are the sensor's normal jitter).
CAMERA_GAP_FACTOR = 5.0
#: Estimate rows further apart than this many output steps are separate stretches (a gap
#: between tracks: nothing is estimated there).
TRACK_GAP_FACTOR = 1.5

#: Radians → degrees (a factor *to* degrees; `_DEG` in other modules is 1° in radians).
_TO_DEG = 180.0 / math.pi
_AXES = "xyz"
_EULER = ("roll", "pitch", "yaw")


@dataclass
class Trace:
    """Attitude, body ω and body α on a time grid, in SI units, with optional extras.

    Attributes
    ----------
    times : ndarray, shape (M,)
    rotations : Rotation, length M
    omega, alpha : ndarray, shape (M, 3) or None
        Body angular velocity (rad/s), acceleration (rad/s²).
    sigma_attitude, sigma_omega, sigma_alpha : ndarray, shape (M, 3) or None
        1σ per body axis (rad, rad/s, rad/s²); None when the table has no σ columns.
    track : ndarray of int, shape (M,) or None
    camera_gaps : list of (float, float)
        Intervals with no camera sample (see `CAMERA_GAP_FACTOR`).
    outliers : dict of str to (ndarray (K,), Rotation)
        Per source: times and rotations of the samples the robust fit flagged.
    source : str
        Where the trace came from (file name), for titles.
    """

    times: np.ndarray
    rotations: Rotation
    omega: np.ndarray | None = None
    alpha: np.ndarray | None = None
    sigma_attitude: np.ndarray | None = None
    sigma_omega: np.ndarray | None = None
    sigma_alpha: np.ndarray | None = None
    track: np.ndarray | None = None
    camera_gaps: list[tuple[float, float]] = field(default_factory=list)
    outliers: dict[str, tuple[np.ndarray, Rotation]] = field(default_factory=dict)
    source: str = ""

    def euler_deg(self) -> np.ndarray:
        """(M, 3) roll, pitch, yaw in degrees (intrinsic ZYX: yaw, then pitch, then roll),
        each unwrapped along time so a full turn is a continuous line, not a jump."""
        if not self.times.size:
            return np.empty((0, 3))
        ypr = self.rotations.as_euler("ZYX")[:, ::-1]
        return np.degrees(np.unwrap(ypr, axis=0))

    def stretches(self) -> list[tuple[int, int]]:
        """Index ranges ``[a, b)`` of contiguous estimates (a new track or a time gap splits)."""
        t = self.times
        if t.size < 2:
            return [(0, t.size)] if t.size else []
        dt = np.diff(t)
        step = float(np.median(dt))
        cut = dt > TRACK_GAP_FACTOR * step
        if self.track is not None:
            cut |= np.diff(self.track) != 0
        edges = np.concatenate([[0], np.flatnonzero(cut) + 1, [t.size]])
        return [(int(a), int(b)) for a, b in itertools.pairwise(edges)]


# -- reading tables -------------------------------------------------------------------------


def _split_unit(name: str) -> tuple[str, float]:
    for suffix in sorted(UNIT_SUFFIXES, key=len, reverse=True):
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)], UNIT_SUFFIXES[suffix]
    return name, 1.0


def _split_sigma(name: str) -> tuple[str, bool]:
    for p in SIGMA_PREFIXES:
        if name.startswith(p):
            return name[len(p) :], True
    for s in SIGMA_SUFFIXES:
        if name.endswith(s):
            return name[: -len(s)], True
    return name, False


_BASE_TO_KEY = {base: key for key, bases in COLUMN_ALIASES.items() for base in bases}


def _column_key(name: str) -> tuple[str, bool, float] | None:
    """(canonical key, is σ, factor to SI) of a column name, or None if unknown."""
    raw = name.strip().lower()
    base, scale = _split_unit(raw)
    base, sigma = _split_sigma(base)
    if base not in _BASE_TO_KEY:
        base, sigma2 = _split_sigma(raw)  # a σ marker after the unit: "wx_dps_sigma"
        base, scale = _split_unit(base)
        sigma = sigma or sigma2
    key = _BASE_TO_KEY.get(base)
    return None if key is None else (key, sigma, scale)


_SIGMA_KEYS = {
    "attitude": ({f"r{c}" for c in _AXES}, {f"q{c}" for c in _AXES}),  # σ of qx… = attitude σ
    "omega": ({f"w{c}" for c in _AXES}, set()),
    "alpha": ({f"a{c}" for c in _AXES}, set()),
}


def sigma_columns(names: Sequence[str]) -> dict[str, tuple[list[str], list[float]]]:
    """The σ columns among `names`, per quantity (``"attitude"``, ``"omega"``, ``"alpha"``):
    ``(column names in x, y, z order, factors to SI)``; a quantity is left out unless all
    three axes are present. Any spelling :func:`read_table` accepts is recognised
    (``sigma_wx``, ``sigma_omega_x_dps``, ``sigma_att_x_deg``, ``s_att_x`` …)."""
    out: dict[str, tuple[list[str], list[float]]] = {}
    for what, (keys, alt) in _SIGMA_KEYS.items():
        found: dict[str, tuple[str, float]] = {}
        for n in names:
            key = _column_key(n)
            if key is None or not key[1]:
                continue
            k = key[0]
            if k in alt:
                k = "r" + k[1]
            if k in keys:
                found.setdefault(k[1], (n, key[2]))
        if len(found) == 3:
            out[what] = ([found[c][0] for c in _AXES], [found[c][1] for c in _AXES])
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="", encoding="utf-8") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise ValueError(f"Expected a header row in {str(path)!r}, got an empty file")
    header, body = rows[0], rows[1:]
    if body and not all(_is_number(x) for x in body[0]):  # a units row under the header
        body = body[1:]
    data = np.empty((len(body), len(header)))
    for i, row in enumerate(body):
        if len(row) != len(header):
            raise ValueError(
                f"Expected {len(header)} fields in each row of {str(path)!r}, got {len(row)} "
                f"in data row {i + 1}"
            )
        try:
            data[i] = [float(x) for x in row]
        except ValueError as exc:
            raise ValueError(f"Cannot read data row {i + 1} of {str(path)!r}: {exc}") from None
    return header, data


def _read_parquet(path: Path) -> tuple[list[str], np.ndarray]:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    cols = [np.asarray(table.column(n).to_numpy(), dtype=float) for n in table.column_names]
    data = np.column_stack(cols) if cols else np.empty((0, 0))
    return list(table.column_names), data


def read_table(path: str | os.PathLike) -> Trace:
    """Read an estimate or truth table by column names into a :class:`Trace` (SI units).

    A CSV in nearcubic's output schema (``t_s`` with ``qx…qw`` or ``roll_deg…``) is read
    through :func:`ingest.schema.read_truth` (its errors included); other tables through
    :data:`COLUMN_ALIASES`.

    Accepted: a quaternion (``qx qy qz qw`` in any order, or aliases) or roll/pitch/yaw
    (ZYX Euler angles, e.g. ``roll_deg``); optional body ω, α, their σ, a track id.
    Unknown columns are ignored. ``#`` comment lines and a units row under the header are
    skipped.

    Raises
    ------
    ValueError
        No time column, no attitude, or a malformed row (named by its number).
    """
    p = Path(path)
    header, data = _read_parquet(p) if p.suffix.lower() == ".parquet" else _read_csv(p)
    cols: dict[tuple[str, bool], np.ndarray] = {}
    for j, name in enumerate(header):
        found = _column_key(name)
        if found is not None and (found[0], found[1]) not in cols:
            key, sigma, scale = found
            cols[(key, sigma)] = data[:, j] * scale

    def vec(keys: Sequence[str], sigma: bool = False) -> np.ndarray | None:
        if all((k, sigma) in cols for k in keys):
            return np.column_stack([cols[(k, sigma)] for k in keys])
        return None

    if ("t", False) not in cols:
        raise ValueError(
            f"Expected a time column in {str(p)!r} (one of {', '.join(COLUMN_ALIASES['t'])}, "
            f"optionally with a unit suffix), got columns {', '.join(header)}"
        )
    t = cols[("t", False)]
    quat = vec([f"q{c}" for c in "xyzw"])
    euler = vec(["yaw", "pitch", "roll"])
    omega, alpha = vec([f"w{c}" for c in _AXES]), vec([f"a{c}" for c in _AXES])
    names = {n.strip() for n in header}
    if (
        p.suffix.lower() == ".csv"
        and "t_s" in names
        and ({"qx", "qy", "qz", "qw"} <= names or set(schema.EULER_COLUMNS) <= names)
    ):
        # A CSV in the output schema (what smooth -o and synth --truth write): time, attitude,
        # ω and α come from the schema's own reader, so every file nearcubic writes is read
        # one way; σ and track columns still come from the names above.
        truth = schema.read_truth(p)
        t, rotations = truth.times, truth.rotations
        omega, alpha = truth.angular_velocity, truth.angular_acceleration
    elif quat is not None:
        rotations = Rotation.from_quat(quat) if t.size else Rotation.identity(0)
    elif euler is not None:
        rotations = Rotation.from_euler("ZYX", euler) if t.size else Rotation.identity(0)
    else:
        raise ValueError(
            f"Expected an attitude in {str(p)!r}: columns qx, qy, qz, qw or roll, pitch, yaw; "
            f"got {', '.join(header)}"
        )
    sigma_att = vec([f"r{c}" for c in _AXES], sigma=True)
    if sigma_att is None:
        sigma_att = vec([f"q{c}" for c in _AXES], sigma=True)
    track = cols.get(("track", False))
    return Trace(
        times=t,
        rotations=rotations,
        omega=omega,
        alpha=alpha,
        sigma_attitude=sigma_att,
        sigma_omega=vec([f"w{c}" for c in _AXES], sigma=True),
        sigma_alpha=vec([f"a{c}" for c in _AXES], sigma=True),
        track=None if track is None else track.astype(int),
        source=p.name,
    )


# -- from a smoothing run -------------------------------------------------------------------


def camera_gaps(times: np.ndarray, factor: float = CAMERA_GAP_FACTOR) -> list[tuple[float, float]]:
    """Intervals between consecutive samples more than `factor` × the median spacing apart."""
    t = np.sort(np.asarray(times, dtype=float))
    if t.size < 3:
        return []
    dt = np.diff(t)
    step = float(np.median(dt))
    k = np.flatnonzero(dt > factor * step)
    return [(float(t[i]), float(t[i + 1])) for i in k]


def trace_from_run(run) -> Trace:
    """A :class:`Trace` of a :class:`nearcubic.pipeline.SmoothRun`: the estimate on its
    output grid, camera gaps of the ``camera`` source and each source's flagged samples."""
    res, t = run.result, run.times
    tab = res.to_structured(t)
    names = tab.dtype.names

    def maybe(keys: Sequence[str]) -> np.ndarray | None:
        if all(k in names for k in keys):
            return np.column_stack([tab[k] for k in keys])
        return None

    q = np.column_stack([tab[f"q{c}"] for c in "xyzw"])
    sigmas = sigma_columns(names)
    outliers = {}
    gaps: list[tuple[float, float]] = []
    for s in run.orientations:
        ts, _res, flag = res.residuals(s.source)
        if flag.any():
            outliers[s.source] = (ts[flag], Rotation.from_quat(_sorted_quats(s, ts[flag])))
        if s.source == "camera":
            gaps = camera_gaps(s.times)
    return Trace(
        times=t,
        rotations=Rotation.from_quat(q) if t.size else Rotation.identity(0),
        omega=maybe(["wx", "wy", "wz"]),
        alpha=maybe(["ax", "ay", "az"]),
        sigma_attitude=_sigma(tab, sigmas, "attitude"),
        sigma_omega=_sigma(tab, sigmas, "omega"),
        sigma_alpha=_sigma(tab, sigmas, "alpha"),
        track=np.asarray(tab["track"]) if "track" in names else None,
        camera_gaps=gaps,
        outliers=outliers,
    )


def _sigma(tab: np.ndarray, sigmas: Mapping, what: str) -> np.ndarray | None:
    if what not in sigmas:
        return None
    cols, scales = sigmas[what]
    return np.column_stack([tab[c] * k for c, k in zip(cols, scales, strict=True)])


def _sorted_quats(samples, times: np.ndarray) -> np.ndarray:
    """Quaternions of `samples` at `times` (the residuals' sorted sample times)."""
    order = np.argsort(samples.times, kind="stable")
    st = samples.times[order]
    k = np.clip(np.searchsorted(st, times), 0, st.size - 1)
    return samples.rotations[order[k]].as_quat()


# -- drawing --------------------------------------------------------------------------------


def _interp_rows(t_from: np.ndarray, values: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t_to, t_from, values[:, i]) for i in range(3)])


def _attitude_error_deg(est: Trace, truth: Trace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truth times inside the estimate's span: (times, angle error (°), per-axis body error
    (°, rotation vector of est⁻¹·truth, which is what the 1σ per axis describes))."""
    from scipy.spatial.transform import Slerp

    t = truth.times
    inside = (t >= est.times[0]) & (t <= est.times[-1])
    ti = t[inside]
    if not ti.size or est.times.size < 2:
        return ti, np.empty(0), np.empty((0, 3))
    est_at = Slerp(est.times, est.rotations)(ti)
    rel = attitude_error(est_at, truth.rotations[np.flatnonzero(inside)])
    return ti, np.linalg.norm(rel, axis=1) * _TO_DEG, rel * _TO_DEG


def estimate_figure(est: Trace, truth: Trace | None = None, title: str | None = None):
    """Attitude, ω and α of `est` (and truth and errors when `truth` is given).

    Panels: roll and pitch (°); yaw (°, unwrapped); body ω (°/s); body α (°/s²); with a truth also
    the attitude error (°, angle and per body axis) and the ω error (°/s). Each panel has a
    legend and units; ±1σ bands are drawn where `est` has σ, else the legend says there is
    none. Gaps between tracks are shaded grey, camera gaps orange; outlier samples are
    marked ``x`` on the attitude panel.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = ["tilt", "attitude", "omega", "alpha"]
    if truth is not None:
        panels += ["attitude_error", "omega_error"]
    fig = Figure(figsize=(11, 2.6 * len(panels) + 0.6))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    ax = dict(zip(panels, axes, strict=True))
    colours = ("tab:blue", "tab:orange", "tab:green")
    euler = est.euler_deg()
    pieces = est.stretches()

    def draw(axis, values, sigma, names, unit_scale, what, columns=(0, 1, 2)):
        for i in columns:
            name, colour = names[i], colours[i]
            for j, (a, b) in enumerate(pieces):
                label = name if j == 0 else None
                axis.plot(est.times[a:b], values[a:b, i], "-", lw=1.0, color=colour, label=label)
                if sigma is not None:
                    lo = values[a:b, i] - sigma[a:b, i] * unit_scale
                    hi = values[a:b, i] + sigma[a:b, i] * unit_scale
                    axis.fill_between(est.times[a:b], lo, hi, color=colour, alpha=0.25, lw=0,
                                      label=f"{name} ±1σ" if j == 0 else None)  # fmt: skip
        if sigma is None:
            axis.plot([], [], " ", label=f"±1σ: no σ {what} in {est.source or 'the data'}")

    # Roll and pitch of a vehicle are a few degrees, its yaw turns through hundreds: one
    # panel each, or the yaw's scale flattens the tilt into a line.
    draw(ax["tilt"], euler, est.sigma_attitude, _EULER, _TO_DEG, "of attitude", (0, 1))
    ax["tilt"].set_ylabel("roll, pitch (°)\nZYX")
    draw(ax["attitude"], euler, est.sigma_attitude, _EULER, _TO_DEG, "of attitude", (2,))
    ax["attitude"].set_ylabel("yaw (°)\nunwrapped")
    if est.omega is not None:
        draw(ax["omega"], est.omega * _TO_DEG, est.sigma_omega, [f"ω{c}" for c in _AXES], _TO_DEG,
             "of ω")  # fmt: skip
    else:
        ax["omega"].plot([], [], " ", label=f"no ω in {est.source or 'the data'}")
    ax["omega"].set_ylabel("ω body (°/s)")
    if est.alpha is not None:
        draw(ax["alpha"], est.alpha * _TO_DEG, est.sigma_alpha, [f"α{c}" for c in _AXES], _TO_DEG,
             "of α")  # fmt: skip
    else:
        ax["alpha"].plot([], [], " ", label=f"no α in {est.source or 'the data'}")
    ax["alpha"].set_ylabel("α body (°/s²)")

    if truth is not None:
        t_euler = truth.euler_deg()
        if est.times.size and truth.times.size:
            # Unwrap the truth onto the estimate's branch: same turn count at the first point.
            offset = np.round((_interp_rows(est.times, euler, truth.times[:1]) - t_euler[:1])
                              / 360.0) * 360.0  # fmt: skip
            t_euler = t_euler + offset
        for i in range(3):
            key = "attitude" if i == 2 else "tilt"
            ax[key].plot(truth.times, t_euler[:, i], "--", lw=0.8, color="k",
                         label="truth" if i in (0, 2) else None)  # fmt: skip
        if truth.omega is not None:
            for i in range(3):
                ax["omega"].plot(truth.times, truth.omega[:, i] * _TO_DEG, "--", lw=0.8, color="k",
                                 label="truth" if i == 0 else None)  # fmt: skip
        if truth.alpha is not None:
            for i in range(3):
                ax["alpha"].plot(truth.times, truth.alpha[:, i] * _TO_DEG, "--", lw=0.8, color="k",
                                 label="truth" if i == 0 else None)  # fmt: skip
        te, angle, per_axis = _attitude_error_deg(est, truth)
        axe = ax["attitude_error"]
        axe.plot(te, angle, "k-", lw=0.9, label="angle of est⁻¹·truth")
        for i, c in enumerate(_AXES):
            axe.plot(te, per_axis[:, i], "-", lw=0.6, color=colours[i], label=f"body {c}")
        if angle.size:
            axe.plot([], [], " ", label=f"RMS {rms(angle):.3g}°")
        axe.set_ylabel("attitude error (°)")
        axw = ax["omega_error"]
        if est.omega is not None and truth.omega is not None and te.size:
            err = _interp_rows(est.times, est.omega, te) - _interp_rows(
                truth.times, truth.omega, te
            )
            for i, c in enumerate(_AXES):
                axw.plot(
                    te, err[:, i] * _TO_DEG, "-", lw=0.7, color=colours[i], label=f"ω{c} error"
                )
            axw.plot([], [], " ", label=f"RMS |error| {rms(err) * _TO_DEG:.3g}°/s")
        else:
            axw.plot([], [], " ", label="no ω in the estimate or the truth")
        axw.set_ylabel("ω error (°/s)")

    limits = {key: ax[key].get_ylim() for key in ("tilt", "attitude")}
    for n_src, (src, (ts, rots)) in enumerate(sorted(est.outliers.items())):
        if not ts.size or est.times.size < 2:
            continue
        # Place each flagged sample at the estimate's unwrapped angle plus its wrapped
        # difference, so it shows where it lies relative to the curve.
        e = rots.as_euler("ZYX")[:, ::-1] * _TO_DEG
        base = _interp_rows(est.times, euler, ts)
        shown = base + (e - base + 180.0) % 360.0 - 180.0
        marker = ("x", "+", "1")[n_src % 3]
        for key, cols in (("tilt", (0, 1)), ("attitude", (2,))):
            for n_col, i in enumerate(cols):
                # A pose flip is tens of degrees off: keep the axis scaled to the estimate
                # and the truth, and pin such samples to its edge.
                lo, hi = limits[key]
                label = f"{src} outliers ({ts.size}; beyond the axis: at its edge)"
                ax[key].plot(ts, np.clip(shown[:, i], lo, hi), marker, color="red", ms=5,
                             clip_on=False, label=label if n_col == 0 else None)  # fmt: skip
                ax[key].set_ylim(lo, hi)

    # Shading: gaps between stretches of estimates, camera gaps.
    for axis in axes:
        for k, ((_, b), (a2, _)) in enumerate(itertools.pairwise(pieces)):
            axis.axvspan(est.times[b - 1], est.times[a2], color="0.85", zorder=-1,
                         label="no estimate (gap)" if k == 0 else None)  # fmt: skip
        for k, (g0, g1) in enumerate(est.camera_gaps):
            axis.axvspan(g0, g1, color="orange", alpha=0.15, zorder=-2,
                         label="camera gap" if k == 0 else None)  # fmt: skip
        axis.grid(True, lw=0.3)
        axis.legend(loc="upper right", fontsize=7, ncol=4, framealpha=0.8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title or f"nearcubic estimate{f' — {est.source}' if est.source else ''}")
    fig.tight_layout()
    return fig


def save_figure(fig, path: str | os.PathLike, dpi: int = 100) -> Path:
    """Write `fig` to `path` atomically: temporary file beside it, fsync, rename.

    The format follows the suffix (``.png``, ``.svg``, ``.pdf`` …). On any failure the
    previous file at `path` is untouched and no partial file stays behind.
    """
    p = Path(path)
    fmt = p.suffix.lstrip(".").lower() or "png"
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(p, "wb") as f:
        fig.savefig(f, format=fmt, dpi=dpi)
    return p


def plot_run(run, path: str | os.PathLike, truth: str | os.PathLike | Trace | None = None) -> Path:
    """:func:`estimate_figure` of a smoothing run (with a truth table or trace), saved
    atomically to `path`."""
    if truth is not None and not isinstance(truth, Trace):
        truth = read_table(truth)
    return save_figure(estimate_figure(trace_from_run(run), truth, "nearcubic smooth"), path)


def plot_files(
    result: str | os.PathLike, path: str | os.PathLike, truth: str | os.PathLike | None = None
) -> Path:
    """Redraw a saved estimate table (CSV/Parquet) with an optional truth table."""
    est = read_table(result)
    return save_figure(estimate_figure(est, read_table(truth) if truth else None), path)


def legend_texts(fig) -> Mapping[str, list[str]]:
    """Legend entries per panel, keyed by the panel's y label (for reports and tests)."""
    return {
        ax.get_ylabel(): [t.get_text() for t in ax.get_legend().get_texts()]
        for ax in fig.axes
        if ax.get_legend() is not None
    }


# -- validation runs ------------------------------------------------------------------------


def _figure(rows: int, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, height))
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]


def validation_figures(series: Mapping[str, np.ndarray], report: Mapping) -> dict[str, object]:
    """Figures of a validation run (:attr:`replay.validate.ValidationResult.series`), by
    file stem: ``attitude_error``, ``angular_velocity``, ``angular_acceleration``,
    ``residuals``, ``latency``. Units are degrees; every panel has a legend."""
    t = series["t"]
    figs: dict[str, object] = {}
    if not t.size:
        return figs
    fig, (ax,) = _figure(1, 3.5)
    err = series["attitude_error_deg"]
    ax.plot(t, err, "k-", lw=0.8, label=f"published vs truth, RMS {rms(err):.3g}°")
    ax.set(xlabel="t (s)", ylabel="attitude error (°)", title="estimate vs truth")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    figs["attitude_error"] = fig

    for key, unit, name, sym in (
        ("w", "°/s", "angular_velocity", "ω"),
        ("a", "°/s²", "angular_acceleration", "α"),
    ):
        fig, axes = _figure(3, 7)
        for i, c in enumerate(_AXES):
            axes[i].plot(t, series[f"{key}_true"][:, i], "r-", lw=1.2, label="truth")
            axes[i].plot(t, series[key][:, i], "k-", lw=0.7, label="published estimate")
            e = series[key][:, i] - series[f"{key}_true"][:, i]
            axes[i].plot(t, e, "-", lw=0.6, color="tab:blue",
                         label=f"error, RMS {rms(e):.3g} {unit}")  # fmt: skip
            axes[i].set_ylabel(f"{sym}{c} ({unit})")
            axes[i].legend(loc="upper right", fontsize=7, ncol=3)
        axes[-1].set_xlabel("t (s)")
        fig.suptitle(name.replace("_", " ") + " (body frame)")
        fig.tight_layout()
        figs[name] = fig

    sources = [s for s in ("imu", "camera") if f"res_{s}_t" in series]
    if sources:
        fig, axes = _figure(len(sources), 3 * len(sources))
        for ax, src in zip(axes, sources, strict=True):
            ts, r, f = series[f"res_{src}_t"], series[f"res_{src}_deg"], series[f"res_{src}_flag"]
            ax.semilogy(ts[~f], np.maximum(r[~f], 1e-4), ".", ms=1.5, color="0.4", label="inlier")
            ax.semilogy(ts[f], r[f], "rx", ms=5, label=f"flagged ({int(f.sum())})")
            ax.set_ylabel(f"{src} residual (°)")
            ax.legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("t (s)")
        fig.suptitle("input samples vs published estimate")
        fig.tight_layout()
        figs["residuals"] = fig

    lat = series.get("latency_s", np.empty(0))
    fig, (ax,) = _figure(1, 3.5)
    if lat.size:
        ax.plot(np.arange(lat.size), lat * 1e3, "k.", ms=2, label="estimate")
        limits = [c["limit"] for c in report.get("checks", []) if c["name"] == "latency_p95_s"]
        if limits:
            ax.axhline(limits[0] * 1e3, color="r", label="p95 limit")
        ax.legend(fontsize=8)
    ax.set(xlabel="estimate number", ylabel="latency (ms, wall)", title="publication latency")
    fig.tight_layout()
    figs["latency"] = fig
    return figs


def plot_validation(result, directory: str | os.PathLike) -> list[Path]:
    """Save :func:`validation_figures` of a :class:`replay.validate.ValidationResult` as
    PNGs in `directory` (each written atomically); returns the paths, also recorded in the
    result's ``report["plots"]``."""
    d = Path(directory)
    figs = validation_figures(result.series, result.report)
    paths = [save_figure(fig, d / f"{name}.png") for name, fig in figs.items()]
    result.report["plots"] = [str(p) for p in paths]
    return paths


# -- the paper's Example 6.1 (``nearcubic demo``) -------------------------------------------


def example_6_1_figure():
    """The curves of the paper's Example 6.1 on S² (the geodesic γ, the nearly cubic spline,
    the Cayley-chart spline) and their |ω̇|.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from fusion import Geodesic, NearlyCubicSpline
    from fusion.baselines import CayleyChartSpline
    from fusion.paper_examples import example_6_1

    ex = example_6_1()
    geodesic = Geodesic(ex.t_ref, ex.start, ex.rate)
    nearly = NearlyCubicSpline(ex.times, ex.rotations, geodesic)
    chart = CayleyChartSpline(ex.times, ex.rotations, base=ex.start)
    t = np.linspace(ex.times[0], ex.times[-1], 400)
    ref = np.array([0.0, 1.0, 0.0])  # the paper's reference point p_r
    fig = Figure(figsize=(10, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for curve, label, style in [
        (geodesic(t), "geodesic γ", "r-"),
        (nearly(t), "nearly cubic", "k-"),
        (chart(t), "Cayley chart", "g-"),
    ]:
        p = curve.apply(ref)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], style, label=label)
    knots = ex.rotations.apply(ref)
    ax.plot(knots[:, 0], knots[:, 1], knots[:, 2], "bo")
    ax.set_title("x(t)·(0, 1, 0) on S²")
    ax.legend(loc="lower left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.semilogy(t, np.linalg.norm(nearly(t, 2), axis=1), "k-", label="nearly cubic")
    ax2.semilogy(t, np.linalg.norm(chart(t, 2), axis=1), "g-", label="Cayley chart")
    ax2.set_xlabel("t")
    ax2.set_ylabel("|ω̇| (rad/s²)")
    ax2.set_title("angular acceleration")
    ax2.legend()
    fig.tight_layout()
    return fig
