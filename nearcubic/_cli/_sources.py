"""``--source NAME:KIND,KEY=VALUE,…``: error models of the orientation sources.

One vocabulary with the mapping file's ``[sources.NAME]`` tables (`ingest.SOURCE_KEYS`,
physical units in the names)::

    --source imu:drifting,heading_random_walk_deg_per_sqrt_min=1.5,tilt_time_constant_s=5
    --source camera:absolute,sigma_deg=0.5
    --source imu:heading_initial_deg=30          # kind from the mapping file or the default

Precedence per key: ``--source`` > ``--noise`` (the white σ) > the mapping's
``[sources.NAME]`` > the message's ``noise_sigma`` > `fusion.smoother.DEFAULT_SOURCE_MODELS`
(``imu`` drifting, ``camera`` absolute, other names absolute; the drift parameters of a
drifting source without defaults of its own are the ``imu`` defaults).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping as MappingABC

from fusion import AttitudeSmoother
from fusion.smoother import DEFAULT_SOURCE_MODELS, DriftModel, SourceModel
from ingest import SOURCE_KEYS, SOURCE_KINDS, MappingError, SourceSettings, parse_source_settings

#: The drift parameters a drifting source gets when neither its name nor the user gives them.
DEFAULT_DRIFT: DriftModel = DEFAULT_SOURCE_MODELS["imu"].drift  # type: ignore[assignment]


def source_argument(text: str) -> tuple[str, SourceSettings]:
    """Parse one ``--source NAME:[KIND][,KEY=VALUE…]`` (an argparse ``type``)."""
    name, sep, rest = text.partition(":")
    if not sep or not name or not rest:
        raise argparse.ArgumentTypeError(
            f"expected NAME:KIND[,KEY=VALUE…] or NAME:KEY=VALUE[,…] (kinds: "
            f"{', '.join(SOURCE_KINDS)}; keys: {', '.join(SOURCE_KEYS)}), got {text!r}"
        )
    table: dict[str, object] = {}
    for i, item in enumerate(rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            if i:
                raise argparse.ArgumentTypeError(
                    f"expected KEY=VALUE after the kind, got {item!r} in {text!r}"
                )
            table["kind"] = item
            continue
        if key in table:
            raise argparse.ArgumentTypeError(f"key {key!r} given twice in {text!r}")
        try:
            table[key] = float(value)
        except ValueError:
            table[key] = value  # parse_source_settings names it
    try:
        return name, parse_source_settings(table, f"--source {text}")
    except MappingError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_source_arguments(parser: argparse.ArgumentParser) -> None:
    """``--source`` (repeatable) on a subcommand's parser."""
    parser.add_argument(
        "--source",
        type=source_argument,
        action="append",
        default=[],
        metavar="NAME:KIND,KEY=VALUE",
        help="error model of an orientation source (repeatable): kind "
        f"{' or '.join(SOURCE_KINDS)}, keys {', '.join(SOURCE_KEYS)} (deg, deg/√min, s); "
        "overrides the mapping's [sources.NAME] and the defaults key by key",
    )


def resolve_sources(
    mapping_sources: MappingABC[str, SourceSettings],
    cli_sources: list[tuple[str, SourceSettings]],
    noise: MappingABC[str, float],
    cli_noise: MappingABC[str, float],
    known: list[str],
) -> tuple[dict[str, SourceModel], list[str]]:
    """Source models of the sources given in the mapping or on the command line.

    Parameters
    ----------
    mapping_sources : the mapping's ``[sources.NAME]`` settings.
    cli_sources : the ``--source`` arguments, in command-line order (later ones win).
    noise : σ (rad) per source from the mapping's messages and the defaults.
    cli_noise : σ (rad) per source from ``--noise``.
    known : the message set's orientation sources (a ``--source`` naming another is an error).

    Returns
    -------
    models : dict of str to SourceModel
        For ``AttitudeSmoother(sources=…)``; empty when no source was configured.
    lines : list of str
        One line per configured source with every value and where it came from.
    """
    cli: dict[str, dict[str, object]] = {}
    for name, settings in cli_sources:
        if name not in known:
            raise ValueError(
                f"--source {name}:…: unknown source {name!r}; the message set's orientation "
                f"sources are {', '.join(known)}"
            )
        entry = cli.setdefault(name, {})
        if settings.kind is not None:
            entry["kind"] = settings.kind
        entry.update(settings.values)
    models, lines = {}, []
    for name in dict.fromkeys([*mapping_sources, *cli]):
        given = mapping_sources.get(name, SourceSettings())
        layers = (
            ("--source", cli.get(name, {})),
            ("mapping", {"kind": given.kind, **given.values}),
        )
        default = DEFAULT_SOURCE_MODELS.get(name)

        def pick(key: str, fallback: object, fallback_origin: str, layers=layers) -> tuple:
            for origin, table in layers:
                if table.get(key) is not None:
                    return table[key], origin
            return fallback, fallback_origin

        kind, kind_from = pick(
            "kind", "drifting" if default and default.drift else "absolute", "default"
        )
        if cli.get(name, {}).get("sigma_deg") is not None:
            sigma, sigma_from = cli[name]["sigma_deg"], "--source"
        elif name in cli_noise:
            sigma, sigma_from = math.degrees(cli_noise[name]), "--noise"
        elif "sigma_deg" in given.values:
            sigma, sigma_from = given.values["sigma_deg"], "mapping"
        elif name in noise:
            sigma, sigma_from = math.degrees(noise[name]), "noise_sigma or default"
        else:
            sigma, sigma_from = math.degrees(default.sigma) if default else 1.0, "default"
        parts = [f"{name}: {kind} ({kind_from})", f"sigma_deg={float(sigma):.4g} ({sigma_from})"]
        drift = None
        if kind == "drifting":
            base = default.drift if default and default.drift else DEFAULT_DRIFT
            values = {}
            for key in SOURCE_KEYS[1:]:
                values[key], origin = pick(key, getattr(base, key), "default")
                parts.append(f"{key}={values[key]:g} ({origin})")
            drift = DriftModel(**values)
        elif any(k in cli.get(name, {}) for k in SOURCE_KEYS[1:]):
            key = next(k for k in SOURCE_KEYS[1:] if k in cli[name])
            raise ValueError(
                f"--source {name}:…{key}=…: a drift parameter, but source {name!r} is absolute "
                f"(from the {kind_from}); give {name}:drifting"
            )
        models[name] = SourceModel(math.radians(float(sigma)), drift)
        lines.append(", ".join(parts))
    return models, lines


def add_lag_argument(parser: argparse.ArgumentParser) -> None:
    """``--lag S``: the streaming track-level model (where the drift models act live)."""
    parser.add_argument(
        "--lag",
        type=float,
        metavar="S",
        help="fixed lag (s) of the track-level model in the live smoother: source drift "
        "models (--source, the mapping's [sources]) and the gyro bias random walk act only "
        "with it; latency grows by about 1.25 × lag (default: none, blocks alone)",
    )


def live_smoother(
    mapping, cli_sources: list[tuple[str, SourceSettings]], lag: float | None, noise: dict
) -> tuple[AttitudeSmoother | None, list[str]]:
    """The live smoother for ``listen`` (None: the pipeline's default) and the lines to print.

    ``--source`` without ``--lag`` is an error (the blocks-alone stream has no drift models:
    it would be silently ignored); the mapping's ``[sources]`` without ``--lag`` are reported
    as unused.
    """
    if lag is not None and not (math.isfinite(lag) and lag > 0):
        raise ValueError(f"Expected --lag > 0 s, got {lag}")
    if lag is None:
        if cli_sources:
            raise ValueError(
                "--source needs --lag: the live smoother uses source drift models only in its "
                "fixed-lag track-level model (e.g. --lag 5)"
            )
        if mapping.sources:
            return None, [
                f"note: the mapping's [sources] ({', '.join(mapping.sources)}) are unused "
                "without --lag (blocks-alone live smoother)"
            ]
        return None, []
    known = sorted(
        {m.source for m in mapping.messages.values() if m.kind in ("attitude", "camera_pose")}
    )
    models, lines = resolve_sources(mapping.sources, cli_sources, noise, {}, known)
    smoother = AttitudeSmoother(orientation_noise=dict(noise), sources=models or None)
    shown = ["source models (value and origin; --source > mapping > defaults):"]
    return smoother, (shown + [f"  {line}" for line in lines]) if models else []
