"""DBC → mapping proposal: find attitude, rate, speed, counter, validity and timestamp signals.

Signals are classified by a registry of :class:`SignalPattern` (name tokens, unit dimension,
layout), tried in order, first match wins; no per-vendor code. A signal whose name matches no
pattern is tried again with the words of its DBC comment (``CM_ SG_``) added. Names are split
into lower-case tokens (``"SBG_EKF_EULER_ROLL"`` → sbg, ekf, euler, roll; ``"GyroRateX"`` →
gyro, rate, x) and units are read with :data:`ingest.UNIT_SPELLINGS`.

Matched signals are grouped per message (per multiplexer value for multiplexed messages) into
mapping entries: a quaternion (4 components, or the vector part), Euler angles (roll, pitch
and yaw/heading, the missing one taken from another message when a message carries two), or
a rate vector, or a forward speed (a signal named like ``VehicleSpeed`` / ``WheelSpeed_FL``
with a speed unit: m/s, km/h, mph); plus the message's counter, the validity bits of the axes
used, and a timestamp of the same or of a timestamp-only message. The best candidate of each
kind is proposed, the others are written as commented-out alternatives, and what matched
nothing is listed. A speed alone is not a proposal (the smoother needs an attitude or a rate).
"""

from __future__ import annotations

import itertools
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ._mapping import Mapping, load_dbc, mapping_from_dict, unit_scale

__all__ = ["SIGNAL_PATTERNS", "Proposal", "SignalPattern", "propose_mapping"]

_TOKEN = re.compile(r"[A-Z]?[a-z]+|[A-Z]+(?![a-z])|\d+")

#: Axis tokens → axis; a vehicle's roll, pitch and yaw/heading are its x, y and z rotations.
AXIS_TOKENS: dict[str, str] = {
    **dict.fromkeys(("x", "roll", "wx", "gx", "p"), "x"),
    **dict.fromkeys(("y", "pitch", "wy", "gy", "q"), "y"),
    **dict.fromkeys(("z", "yaw", "heading", "hdg", "wz", "gz", "r"), "z"),
}
_QUAT_TOKENS = {
    "qw": "w",
    "qx": "x",
    "qy": "y",
    "qz": "z",
    "q0": "w",
    "q1": "x",
    "q2": "y",
    "q3": "z",
}
_AXIS_NAMES = {"x": "roll", "y": "pitch", "z": "yaw"}
_RATE_WORDS = {"gyro", "rate", "omega", "angular", "gyr"}
_QUAT_WORDS = {"q", "quat", "quaternion"}
_SPEED_WORDS = frozenset({"speed", "spd"})
_VEHICLE_WORDS = {"vehicle", "veh", "vhcl"}
_QUAT_INDEX = {"0": "w", "1": "x", "2": "y", "3": "z", "w": "w", "x": "x", "y": "y", "z": "z"}


def tokens(name: str) -> list[str]:
    """Lower-case word tokens of a signal or message name (underscores, camelCase, digits)."""
    return [t.lower() for t in _TOKEN.findall(name)]


@dataclass(frozen=True)
class SignalPattern:
    """One classification rule.

    Attributes
    ----------
    role : str
        ``checksum``, ``counter``, ``validity``, ``accuracy``, ``timestamp``, ``quaternion``,
        ``euler``, ``rate``, ``speed``.
    words : frozenset of str
        The rule applies when the name has one of these tokens (empty: any name).
    dimension : str or None
        Required unit dimension (see :func:`ingest.unit_scale`), None for none required.
    accept : callable or None
        Extra test on the cantools signal (layout, e.g. "8-bit unsigned").
    note : str
        What the rule means, printed with the match.
    """

    role: str
    words: frozenset[str]
    dimension: str | None = None
    accept: Callable[[Any], bool] | None = None
    note: str = ""

    def matches(self, sig: Any, toks: list[str]) -> bool:
        if self.words and not self.words & set(toks):
            return False
        if self.dimension is not None and unit_scale(sig.unit, self.dimension) is None:
            return False
        return self.accept is None or bool(self.accept(sig))


def _plain_uint(max_bits: int) -> Callable[[Any], bool]:
    return lambda s: (
        (not s.is_signed and not s.is_float and s.scale == 1 and s.offset == 0)
        and s.length <= max_bits
    )


def _has_axis(s: Any) -> bool:
    return any(t in AXIS_TOKENS for t in tokens(s.name))


def _is_quaternion(s: Any) -> bool:
    return _quaternion_component(tokens(s.name)) is not None and not s.unit


def _quaternion_component(toks: list[str]) -> str | None:
    for t in toks:
        if t in _QUAT_TOKENS:
            return _QUAT_TOKENS[t]
    for a, b in itertools.pairwise(toks):
        if a in _QUAT_WORDS and b in _QUAT_INDEX:
            return _QUAT_INDEX[b]
    return None


#: Kinds a proposal has one entry of each (the best candidate; the others commented out).
PROPOSED_KINDS = ("attitude", "angular_rate", "speed")
#: Kinds the smoother needs one of at least: a proposal without them is "nothing found".
_SMOOTHABLE_KINDS = ("attitude", "angular_rate")

#: The classification rules, in order (first match wins).
SIGNAL_PATTERNS: tuple[SignalPattern, ...] = (
    SignalPattern(
        "checksum",
        frozenset({"crc", "checksum", "chksum", "chks", "cksum"}),
        accept=_plain_uint(8),
        note="CRC / checksum",
    ),
    SignalPattern(
        "counter",
        frozenset({"cnt", "counter", "alive", "rolling", "seq", "sequence", "msgcnt"}),
        accept=_plain_uint(16),
        note="rolling counter",
    ),
    SignalPattern(
        "validity",
        frozenset({"valid", "validity", "invalid", "status", "flag", "flags", "ok"}),
        accept=lambda s: s.length <= 8 and not s.is_float,
        note="validity / status",
    ),
    SignalPattern(
        "accuracy",
        frozenset({"acc", "accuracy", "std", "stddev", "sigma", "uncertainty", "err"}),
        note="accuracy (not used)",
    ),
    SignalPattern("timestamp", frozenset(), dimension="time", note="timestamp (time unit)"),
    SignalPattern(
        "timestamp",
        frozenset({"timestamp", "stamp", "ts"}),
        accept=lambda s: not s.unit,
        note="timestamp (no unit: give its units)",
    ),
    SignalPattern("quaternion", frozenset(), accept=_is_quaternion, note="quaternion component"),
    SignalPattern("euler", frozenset(), dimension="angle", accept=_has_axis, note="angle"),
    SignalPattern(
        "rate", frozenset(), dimension="angular_rate", accept=_has_axis, note="angular rate"
    ),
    SignalPattern("speed", _SPEED_WORDS, dimension="speed", note="forward speed"),
)


@dataclass
class _Signal:
    message: str
    mux: int | None
    sig: Any
    role: str | None
    axis: str | None
    note: str


@dataclass
class _Entry:
    kind: str
    table: str
    message: str
    mux: int | None
    signals: list[str]
    units: str | None = None
    quaternion_order: str | None = None
    euler_convention: str | None = None
    counter: str | None = None
    valid: list[str] = field(default_factory=list)
    sensor_time: dict | None = None
    score: int = 0
    notes: list[str] = field(default_factory=list)
    axes: dict[str, _Signal] = field(default_factory=dict, repr=False)

    def describe(self) -> str:
        what = (
            f"quaternion {self.quaternion_order}"
            if self.quaternion_order
            else f"Euler {self.euler_convention}"
            if self.euler_convention
            else "forward speed"
            if self.kind == "speed"
            else "rate x, y, z"
        )
        mux = f" (multiplexer {self.mux})" if self.mux is not None else ""
        parts = [f"{self.kind:<13} {self.message}{mux}: {what} [{', '.join(self.signals)}]"]
        if self.units:
            parts.append(f"units {self.units!r}")
        if self.counter:
            parts.append(f"counter {self.counter}")
        if self.valid:
            parts.append(f"valid {', '.join(self.valid)}")
        if self.sensor_time:
            parts.append(f"sensor time {self.sensor_time['signal']} ({self.sensor_time['units']})")
        return "; ".join(parts)


@dataclass
class Proposal:
    """A proposed mapping for a DBC.

    Attributes
    ----------
    dbc_path : Path
    entries : list
        Proposed entries (best attitude, best rate).
    alternatives : list
        Other candidates, written commented out.
    unmatched : list of str
        ``"MESSAGE.SIGNAL (unit)"`` of signals in messages with matches that matched nothing.
    attention : list of str
        Things the user must decide (checksum algorithms, missing units, ambiguous axes).
    n_messages, n_signals : int
    """

    dbc_path: Path
    entries: list[_Entry]
    alternatives: list[_Entry]
    unmatched: list[str]
    attention: list[str]
    n_messages: int
    n_signals: int
    quiet_messages: int

    @property
    def usable(self) -> bool:
        """The proposal has an attitude or angular-rate entry (a speed alone smooths nothing)."""
        return any(e.kind in _SMOOTHABLE_KINDS for e in self.entries)

    def toml(self, dbc_ref: str) -> str:
        """The proposal as a mapping TOML document; `dbc_ref` is written as its ``dbc``."""
        lines = [
            f"# Mapping proposed by `nearcubic map` for {self.dbc_path.name}: check every entry",
            "# (axes, units, mounting, noise_sigma) before use. Format: see ingest.load_mapping.",
            'format = "nearcubic-mapping"',
            "version = 1",
            f"dbc = {_toml_str(dbc_ref)}",
        ]
        if any(e.sensor_time for e in self.entries):
            lines.append('timestamps = "sensor"  # or "receive": bus timestamps')
        for e in self.entries:
            lines.append("")
            lines.extend(_entry_lines(e))
        for e in self.alternatives:
            lines.append("")
            lines.append("# Alternative (uncomment, and comment out the entry above it):")
            lines.extend("# " + x for x in _entry_lines(e))
        return "\n".join(lines) + "\n"

    def summary(self) -> str:
        """What matched and what did not, for the user to confirm."""
        out = [
            f"DBC {self.dbc_path.name}: {self.n_messages} messages, {self.n_signals} signals",
            "proposed:",
        ]
        out.extend(f"  {e.describe()}" for e in self.entries)
        if not self.usable:
            out.append("  nothing: no attitude or angular-rate signals recognised")
        if self.alternatives:
            out.append("alternatives (commented out in the TOML):")
            out.extend(f"  {e.describe()}" for e in self.alternatives)
        if self.attention:
            out.append("check:")
            out.extend(f"  {a}" for a in self.attention)
        if self.unmatched:
            out.append("not matched (in messages with matches):")
            out.extend(f"  {u}" for u in self.unmatched)
        if self.quiet_messages:
            out.append(f"messages without attitude, rate or speed signals: {self.quiet_messages}")
        return "\n".join(out)

    def mapping(self, dbc_ref: str, path: Path | None = None) -> Mapping:
        """Load the proposal as a :class:`Mapping` (checks that it is valid)."""
        return mapping_from_dict(tomllib.loads(self.toml(dbc_ref)), path, self.dbc_path)


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _entry_lines(e: _Entry) -> list[str]:
    out = [f"[messages.{e.table}]", f'kind = "{e.kind}"']
    if e.table != e.message:
        out.append(f"message = {_toml_str(e.message)}")
    if e.mux is not None:
        out.append(f"multiplexer = {e.mux}")
    out.append("signals = [" + ", ".join(_toml_str(s) for s in e.signals) + "]")
    if e.quaternion_order:
        out.append(f'quaternion_order = "{e.quaternion_order}"')
    if e.euler_convention:
        out.append(
            f'euler_convention = "{e.euler_convention}"  # intrinsic yaw, pitch, roll (scipy)'
        )
    if e.units:
        out.append(f"units = {_toml_str(e.units)}  # from the DBC")
    if e.counter:
        out.append(f"counter = {_toml_str(e.counter)}")
    if e.valid:
        out.append("valid = [" + ", ".join(_toml_str(s) for s in e.valid) + "]")
    if e.sensor_time:
        st = e.sensor_time
        wrap = ", wrap = true" if st.get("wrap") else ""
        out.append(
            f"sensor_time = {{ signal = {_toml_str(st['signal'])}, units = "
            f"{_toml_str(st['units'])}{wrap} }}"
        )
    out.append("# noise_sigma = ...  # 1σ from the datasheet, in `units`")
    return out


def _classify(message: Any, sig: Any) -> _Signal:
    toks = tokens(sig.name)
    mux = sig.multiplexer_ids[0] if sig.multiplexer_ids else None
    if sig.is_multiplexer:
        return _Signal(message.name, None, sig, "multiplexer", None, "multiplexer")
    # the name first; a cryptic name ("B7") may be explained by its DBC comment
    comment = tokens(sig.comment) if isinstance(sig.comment, str) else []
    for words, note in ((toks, ""), (toks + comment, " (from its comment)")):
        for pat in SIGNAL_PATTERNS:
            if pat.matches(sig, words):
                if pat.role == "quaternion":
                    axis = _quaternion_component(words)
                else:
                    axis = next((AXIS_TOKENS[t] for t in toks if t in AXIS_TOKENS), None)
                return _Signal(message.name, mux, sig, pat.role, axis, pat.note + note)
        if not comment:
            break
    return _Signal(message.name, mux, sig, None, None, "")


def _unit_of(sigs: list[_Signal], dimension: str) -> str | None:
    """The first signal's DBC unit if all signals have that unit's scale (any spelling)."""
    scales = {unit_scale(s.sig.unit, dimension) for s in sigs}
    return sigs[0].sig.unit if len(scales) == 1 and None not in scales else None


def _time_entry(sig: _Signal, ref: str) -> dict | None:
    unit = sig.sig.unit
    if unit_scale(unit, "time") is None:
        return None
    s = sig.sig
    scale_units = {1.0: "s", 1e-3: "ms", 1e-6: "us", 1e-9: "ns"}
    # the mapping's `units` are those of the physical value, so keep the DBC's spelling
    units = next((u for f, u in scale_units.items() if unit_scale(unit, "time") == f), "s")
    wrap = not s.is_signed and not s.is_float and s.offset == 0
    return {"signal": ref, "units": units, "wrap": wrap}


def _speed_entries(sigs: list[_Signal], table: str, msg: str, mux: int | None) -> list[_Entry]:
    """One ``speed`` entry per speed signal of a message (four wheels: four candidates); a
    vehicle speed ranks above a single wheel's."""
    speeds = [s for s in sigs if s.role == "speed"]
    out = []
    for s in speeds:
        name = table if len(speeds) == 1 else f"{table}_{s.sig.name}"
        e = _Entry("speed", name, msg, mux, [s.sig.name], units=s.sig.unit)
        e.score = 20 + 3 * bool(set(tokens(s.sig.name)) & _VEHICLE_WORDS)
        out.append(e)
    return out


def propose_mapping(dbc: str | Path) -> Proposal:
    """Propose a mapping for the DBC at `dbc` (see the module docstring for the rules).

    Returns
    -------
    Proposal
    """
    path = Path(dbc)
    db = load_dbc(path)
    classified: dict[tuple[str, int | None], list[_Signal]] = {}
    by_message: dict[str, list[_Signal]] = {}
    n_signals = 0
    for m in db.messages:
        for s in m.signals:
            n_signals += 1
            c = _classify(m, s)
            by_message.setdefault(m.name, []).append(c)
            classified.setdefault((m.name, c.mux), []).append(c)
    common = set.intersection(*(set(tokens(m.name)) for m in db.messages)) if db.messages else set()

    # timestamp-only messages (e.g. SBG's EKF_INFO): joinable as companions
    time_messages = {}
    for name, sigs in by_message.items():
        roles = {s.role for s in sigs} - {"counter", "checksum"}
        if roles == {"timestamp"}:
            time_messages[name] = next(s for s in sigs if s.role == "timestamp")

    # a single timestamp-only message that shares no name token with any other message
    # (e.g. "ACME_TIME" beside "ACME_RATES") stamps every entry
    lone_clock = None
    if len(time_messages) == 1:
        ((tname, tsig),) = time_messages.items()
        distinct = set(tokens(tname)) - common
        if not any(distinct & set(tokens(m.name)) for m in db.messages if m.name != tname):
            lone_clock = (tname, tsig)
    candidates: list[_Entry] = []
    attention: list[str] = []
    for (msg, mux), sigs in classified.items():
        plain = classified.get((msg, None), []) if mux is not None else []
        pool = sigs + plain
        counter = next((s.sig.name for s in pool if s.role == "counter"), None)
        table = msg if mux is None else f"{msg}_m{mux}"
        for kind, role in (
            ("attitude", "quaternion"),
            ("attitude", "euler"),
            ("angular_rate", "rate"),
            ("speed", "speed"),
        ):
            comps = [s for s in sigs if s.role == role and s.axis]
            by_axis: dict[str, _Signal] = {}
            for s in comps:
                by_axis.setdefault(s.axis, s)
            if role == "quaternion":
                if set(by_axis) >= {"w", "x", "y", "z"}:
                    order = "wxyz"
                elif set(by_axis) >= {"x", "y", "z"}:
                    order = "xyz"
                else:
                    continue
                e = _Entry(kind, table, msg, mux, [by_axis[a].sig.name for a in order])
                e.axes = by_axis
                e.quaternion_order = order
                e.score = 30
                if "w" in by_axis and {"0", "q0"} & set(tokens(by_axis["w"].sig.name)):
                    e.notes.append(f"{msg}: {by_axis['w'].sig.name} taken as the scalar part w")
            elif role == "euler":
                if not by_axis:
                    continue
                e = _Entry(kind, table, msg, mux, [])
                e.euler_convention = "ZYX"
                e.score = 20 + len(by_axis)
                e.axes = by_axis
            elif role == "rate":
                if set(by_axis) != {"x", "y", "z"}:
                    continue
                e = _Entry(kind, table, msg, mux, [by_axis[a].sig.name for a in "xyz"])
                e.axes = by_axis
                words = {t for a in "xyz" for t in tokens(by_axis[a].sig.name)}
                # a gyro's rates beat rate-unit look-alikes (SBG's "delta angle" per second)
                e.score = 20 + 3 * bool(words & _RATE_WORDS) - 5 * bool(words & {"delta"})
                e.units = _unit_of([by_axis[a] for a in "xyz"], "angular_rate")
            made = [e] if role != "speed" else _speed_entries(sigs, table, msg, mux)
            for e in made:
                e.counter = counter
                axes_used = set(e.axes)
                for s in pool:
                    if (
                        s.role == "validity"
                        and (s.axis is None or s.axis in axes_used)
                        and s.sig.length == 1
                    ):
                        e.valid.append(s.sig.name)
                if e.valid:
                    e.score += 5
                ts = next((s for s in pool if s.role == "timestamp"), None)
                if ts is not None:
                    e.sensor_time = _time_entry(ts, ts.sig.name)
                else:
                    own = set(tokens(msg)) - common
                    best = max(
                        time_messages.items(),
                        key=lambda kv: len(own & (set(tokens(kv[0])) - common)),
                        default=None,
                    )
                    if best is not None and own & (set(tokens(best[0])) - common):
                        e.sensor_time = _time_entry(best[1], f"{best[0]}.{best[1].sig.name}")
                    elif lone_clock is not None:
                        e.sensor_time = _time_entry(
                            lone_clock[1], f"{lone_clock[0]}.{lone_clock[1].sig.name}"
                        )
                candidates.append(e)
                for s in pool:
                    if s.role == "checksum":
                        attention.append(
                            f"{msg}.{s.sig.name}: checksum found; nearcubic checks E2E CRC-8 "
                            "(SAE J1850 + data id): set `checksum` and `crc_data_id` if it is that"
                        )

    # Euler entries: complete missing axes from another message (heading elsewhere)
    eulers = [e for e in candidates if e.euler_convention]
    for e in eulers:
        axes = dict(e.axes)
        missing = [a for a in "zyx" if a not in axes]
        if len(missing) > 1:  # one angle alone (a heading) only completes other messages
            e.score = -1
            continue
        for a in missing:
            donor = next(
                (d for d in eulers if d is not e and a in d.axes and d.mux is None),
                None,
            )
            if donor is None:
                break
            sig = donor.axes[a]
            axes[a] = sig
            e.valid.extend(
                f"{donor.message}.{v.sig.name}"
                for v in by_message[donor.message]
                if v.role == "validity" and v.axis == a and v.sig.length == 1
            )
            e.notes.append(
                f"{e.message}: {_AXIS_NAMES[a]} taken from {donor.message}.{sig.sig.name}"
            )
            e.score -= 2
        if set(axes) != {"x", "y", "z"}:
            e.score = -1
            continue
        e.signals = [
            axes[a].sig.name
            if axes[a].message == e.message
            else f"{axes[a].message}.{axes[a].sig.name}"
            for a in "zyx"
        ]
        e.units = _unit_of([axes[a] for a in "zyx"], "angle")
        if e.units is None:
            e.score = -1
            attention.append(f"{e.message}: Euler angles with different units, not proposed")
    candidates = [e for e in candidates if e.score >= 0]

    entries: list[_Entry] = []
    alternatives: list[_Entry] = []
    for kind in PROPOSED_KINDS:
        group = [e for e in candidates if e.kind == kind]
        group.sort(key=lambda e: -e.score)  # stable: DBC order among equals
        entries.extend(group[:1])
        alternatives.extend(group[1:])
    tables: set[str] = set()
    for e in entries + alternatives:
        if e.table in tables:
            e.table = f"{e.table}_{e.kind}"
        tables.add(e.table)
    for e in entries:
        attention.extend(e.notes)
        attention.extend(
            f"{e.message}.{c.sig.name}: {c.note}"
            for c in by_message[e.message]
            if c.note.endswith("(from its comment)") and c.sig.name in (*e.signals, *e.valid)
        )
        joined = sorted(
            {s.split(".", 1)[0] for s in [*e.signals, *e.valid] if "." in s}
            | (
                {e.sensor_time["signal"].split(".", 1)[0]}
                if e.sensor_time and "." in e.sensor_time["signal"]
                else set()
            )
        )
        if joined:
            attention.append(
                f"{e.message}: joins {', '.join(joined)}; their frames must arrive before each"
                f" {e.message} frame (the cycle's last message should carry the entry)"
            )

    used = {(e.message, s) for e in candidates for s in e.signals}
    used |= {(e.message, e.counter) for e in candidates if e.counter}
    used |= {(e.message, v) for e in candidates for v in e.valid}
    unmatched = []
    quiet = 0
    matched_messages = {e.message for e in candidates}
    matched_messages |= {
        s.split(".", 1)[0]
        for e in entries
        for s in [*e.signals, (e.sensor_time or {}).get("signal", "")]
        if "." in s
    }
    for name, sigs in by_message.items():
        if name not in matched_messages:
            quiet += 1
            continue
        for s in sigs:
            if s.role in (None, "accuracy") and (name, s.sig.name) not in used:
                unit = f" ({s.sig.unit})" if s.sig.unit else ""
                why = " accuracy, not used" if s.role == "accuracy" else ""
                unmatched.append(f"{name}.{s.sig.name}{unit}{why}")
    return Proposal(
        path,
        entries,
        alternatives,
        unmatched,
        list(dict.fromkeys(attention)),
        len(db.messages),
        n_signals,
        quiet,
    )
