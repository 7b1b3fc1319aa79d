"""The terminal view of ``nearcubic listen --view`` (private: not a subcommand).

Three layers, so that what is shown can be tested without a terminal:

* :class:`ViewState` collects what the pipeline reports (estimate rows, its
  :class:`replay.LiveStats`) and makes a :class:`ViewModel` snapshot: plain numbers in display
  units, per-source sample rates over the last refresh interval.
* :func:`render_view` — a pure function, model → lines of text (golden-tested).
* :func:`run_curses` draws those lines with :mod:`curses` (like python-can's ``can.viewer``);
  :func:`run_plain` prints them as text blocks when stdout is not a terminal.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from nearcubic.plot import sigma_columns

#: Wall seconds between two redraws (and the interval sample rates are measured over).
REFRESH_S = 0.5
#: Wall seconds between two text blocks when stdout is not a terminal (a log, a pipe).
PLAIN_REFRESH_S = 2.0
#: Rejection reasons listed at most (the rest are summed in one line).
MAX_REASONS = 6


@dataclass(frozen=True)
class ViewModel:
    """What the live view shows, in display units (degrees, °/s, °/s²).

    ``None`` where there is nothing yet (no estimate, no σ in the rows).
    """

    channel: str
    elapsed_s: float
    t: float | None = None
    attitude_deg: tuple[float, float, float] | None = None  # roll, pitch, yaw (ZYX)
    omega_dps: tuple[float, float, float] | None = None  # body x, y, z
    alpha_dps2: tuple[float, float, float] | None = None
    sigma_attitude_deg: tuple[float, float, float] | None = None
    sigma_omega_dps: tuple[float, float, float] | None = None
    sigma_alpha_dps2: tuple[float, float, float] | None = None
    frames_in: int = 0
    decoded: int = 0
    rejected: int = 0
    rejects: dict[str, int] = field(default_factory=dict)
    source_counts: dict[str, int] = field(default_factory=dict)
    source_rates_hz: dict[str, float] = field(default_factory=dict)
    frame_rate_hz: float | None = None
    estimates_out: int = 0
    latency_p95_s: float | None = None
    note: str = ""


def render_view(model: ViewModel, width: int = 80) -> list[str]:
    """The view as lines of text, none longer than `width` (cut, not wrapped).

    Parameters
    ----------
    model : ViewModel
    width : int
        Terminal columns.

    Returns
    -------
    list of str
    """
    rule = "─" * min(width, 72)
    lines = [
        f"nearcubic listen — {model.channel} — {model.elapsed_s:7.1f} s   (Ctrl-C / q: stop)",
        rule,
    ]
    when = "no estimate yet" if model.t is None else f"estimate at t = {model.t:.3f} s"
    lines.append(when)
    lines.append(f"{'':18}{'x / roll':>10}{'y / pitch':>10}{'z / yaw':>10}{'':4}1σ")
    rows = (
        ("attitude (°)", model.attitude_deg, model.sigma_attitude_deg, "10.3f", ".3f"),
        ("ω body (°/s)", model.omega_dps, model.sigma_omega_dps, "10.3f", ".3f"),
        ("α body (°/s²)", model.alpha_dps2, model.sigma_alpha_dps2, "10.2f", ".2f"),
    )
    for label, vals, sig, fmt, sfmt in rows:
        values = f"{'—':>10}" * 3 if vals is None else "".join(format(v, fmt) for v in vals)
        sigma = "n/a" if sig is None else " ".join(format(v, sfmt) for v in sig)
        lines.append(f"{label:<17} {values}    {sigma}")
    lines.append(rule)
    rate = "" if model.frame_rate_hz is None else f", {model.frame_rate_hz:.0f} frames/s"
    lines.append(
        f"frames {model.frames_in} in{rate}: {model.decoded} decoded, {model.rejected} rejected"
    )
    if model.source_counts:
        lines.append(f"{'source':<12}{'samples':>10}{'rate (Hz)':>12}")
        for src in sorted(model.source_counts):
            hz = model.source_rates_hz.get(src)
            shown = "—" if hz is None else f"{hz:.1f}"
            lines.append(f"{src:<12}{model.source_counts[src]:>10}{shown:>12}")
    else:
        lines.append("no decoded samples yet")
    if model.rejects:
        lines.append("rejected by reason:")
        ranked = sorted(model.rejects.items(), key=lambda kv: (-kv[1], kv[0]))
        for reason, n in ranked[:MAX_REASONS]:
            lines.append(f"  {reason:<40}{n:>8}")
        rest = sum(n for _, n in ranked[MAX_REASONS:])
        if rest:
            lines.append(f"  {f'{len(ranked) - MAX_REASONS} more reasons':<40}{rest:>8}")
    lat = "" if model.latency_p95_s is None else f", latency p95 {1e3 * model.latency_p95_s:.0f} ms"
    lines.append(f"estimates out {model.estimates_out}{lat}")
    if model.note:
        lines.append(model.note)
    return [ln[:width] for ln in lines]


def _triple(row: np.void, names: Sequence[str], scale: float) -> tuple[float, float, float]:
    return tuple(scale * float(row[n]) for n in names)  # type: ignore[return-value]


class ViewState:
    """Thread-safe collector of what the view shows; `update` is the pipeline's callback.

    Parameters
    ----------
    channel : str
        Shown in the title.
    clock : callable
        Monotonic seconds (a parameter so tests can step it).
    """

    def __init__(self, channel: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.channel = channel
        self._clock = clock
        self._start = clock()
        self._lock = threading.Lock()
        self._row: np.void | None = None
        self._prev: tuple[float, dict[str, int], int] | None = None
        self._rates: dict[str, float] = {}
        self._frame_rate: float | None = None
        self.note = ""

    def update(self, rows: np.ndarray) -> None:
        """Keep the newest estimate row (called with each block of published rows)."""
        if rows.size:
            with self._lock:
                self._row = rows[-1].copy()

    def snapshot(self, stats) -> ViewModel:
        """The current :class:`ViewModel` from the newest row and `stats` (a LiveStats).

        Sample rates are the samples decoded per source since the previous snapshot divided
        by the wall time between the two (None at the first snapshot).
        """
        from scipy.spatial.transform import Rotation

        now = self._clock()
        counts = {str(k): int(v) for k, v in (stats.used + stats.unused).items()}
        frames = int(stats.frames_in)
        if self._prev is not None and now > self._prev[0]:
            dt = now - self._prev[0]
            self._rates = {s: (n - self._prev[1].get(s, 0)) / dt for s, n in counts.items()}
            self._frame_rate = (frames - self._prev[2]) / dt
        self._prev = (now, counts, frames)
        with self._lock:
            row = self._row
        values: dict = {}
        if row is not None:
            names = row.dtype.names
            q = [float(row[f"q{c}"]) for c in "xyzw"]
            yaw, pitch, roll = Rotation.from_quat(q).as_euler("ZYX", degrees=True)
            values = {
                "t": float(row["t"]),
                "attitude_deg": (float(roll), float(pitch), float(yaw)),
                "omega_dps": _triple(row, ("wx", "wy", "wz"), math.degrees(1.0)),
                "alpha_dps2": _triple(row, ("ax", "ay", "az"), math.degrees(1.0)),
            }
            # Today's streaming rows carry no σ; whichever spelling the smoother's σ fields
            # get, `sigma_columns` (the plot module's column table) finds them.
            sigmas = sigma_columns(names)
            for key, target in (
                ("attitude", "sigma_attitude_deg"),
                ("omega", "sigma_omega_dps"),
                ("alpha", "sigma_alpha_dps2"),
            ):
                if key in sigmas:
                    cols, scales = sigmas[key]
                    values[target] = tuple(
                        math.degrees(k * float(row[c])) for c, k in zip(cols, scales, strict=True)
                    )
        lat = stats.latency_percentiles()["p95"]
        return ViewModel(
            channel=self.channel,
            elapsed_s=now - self._start,
            frames_in=frames,
            decoded=int(stats.decode.n_decoded),
            rejected=int(stats.decode.n_rejected),
            rejects={str(k): int(v) for k, v in stats.decode.by_reason().items()},
            source_counts=counts,
            source_rates_hz=dict(self._rates),
            frame_rate_hz=self._frame_rate,
            estimates_out=int(stats.estimates_out),
            latency_p95_s=float(lat) if math.isfinite(lat) else None,
            note=self.note,
            **values,
        )


def run_plain(state: ViewState, stats, done: threading.Event, out) -> None:
    """Print a text block of the view every `PLAIN_REFRESH_S` until `done` is set."""
    while not done.wait(PLAIN_REFRESH_S):
        print("\n".join(render_view(state.snapshot(stats))), file=out, flush=True)
        print(file=out, flush=True)


def run_curses(state: ViewState, stats, done: threading.Event, on_quit: Callable[[], None]) -> None:
    """Redraw the view in the terminal every `REFRESH_S` until `done`; ``q`` calls `on_quit`."""
    import curses

    def loop(screen) -> None:
        curses.curs_set(0)
        screen.timeout(int(REFRESH_S * 1000))
        while not done.is_set():
            height, width = screen.getmaxyx()
            screen.erase()
            for y, line in enumerate(render_view(state.snapshot(stats), width - 1)[:height]):
                screen.addstr(y, 0, line)
            screen.refresh()
            if screen.getch() in (ord("q"), ord("Q")):
                on_quit()

    curses.wrapper(loop)
