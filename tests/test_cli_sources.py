"""``--source`` and the mapping's ``[sources.NAME]``: the source error models a run uses.

Precedence per key: ``--source`` > ``--noise`` > the mapping > the message's noise_sigma >
`fusion.smoother.DEFAULT_SOURCE_MODELS`; the run prints every value with its origin and its
summary lists the models the smoother was built with.
"""

from __future__ import annotations

import math

import pytest
from test_cli_golden import check_error, run_cli
from test_mapping_sources import SECTION, mapping_with

from fusion.smoother import DEFAULT_SOURCE_MODELS, DriftModel, SourceModel
from ingest import load_mapping
from nearcubic._cli._sources import live_smoother, resolve_sources, source_argument

DEG = math.pi / 180
KNOWN = ["camera", "imu", "imu_euler"]


def test_precedence_cli_over_noise_over_mapping_over_defaults(tmp_path):
    mapping = load_mapping(mapping_with(tmp_path, SECTION.read_text(encoding="utf-8")))
    cli = [
        source_argument("imu:heading_initial_deg=20"),
        source_argument("imu:tilt_sigma_deg=1.5"),  # repeated names merge, later wins
        source_argument("imu_euler:drifting"),
    ]
    noise = {"imu": 0.2 * DEG, "camera": 1.0 * DEG, "imu_euler": 0.3 * DEG}
    models, lines = resolve_sources(mapping.sources, cli, noise, {"camera": 0.9 * DEG}, KNOWN)
    default = DEFAULT_SOURCE_MODELS["imu"].drift
    assert models["imu"] == SourceModel(
        0.2 * DEG,
        DriftModel(
            heading_random_walk_deg_per_sqrt_min=1.5,  # mapping
            heading_initial_deg=20.0,  # --source over the mapping's 5
            tilt_sigma_deg=1.5,  # --source
            tilt_time_constant_s=5.0,  # mapping
        ),
    )
    # --noise camera=0.9 beats the mapping's sigma_deg = 0.8
    assert models["camera"] == SourceModel(0.9 * DEG, None)
    # a name without defaults of its own gets the default drift parameters
    assert models["imu_euler"] == SourceModel(0.3 * DEG, default)
    assert lines == [
        "imu: drifting (mapping), sigma_deg=0.2 (noise_sigma or default), "
        "heading_random_walk_deg_per_sqrt_min=1.5 (mapping), heading_initial_deg=20 (--source), "
        "tilt_sigma_deg=1.5 (--source), tilt_time_constant_s=5 (mapping)",
        "camera: absolute (mapping), sigma_deg=0.9 (--noise)",
        "imu_euler: drifting (--source), sigma_deg=0.3 (noise_sigma or default), "
        f"heading_random_walk_deg_per_sqrt_min={default.heading_random_walk_deg_per_sqrt_min:g} "
        f"(default), heading_initial_deg={default.heading_initial_deg:g} (default), "
        f"tilt_sigma_deg={default.tilt_sigma_deg:g} (default), "
        f"tilt_time_constant_s={default.tilt_time_constant_s:g} (default)",
    ]
    # nothing configured: no models (the smoother's own defaults apply)
    assert resolve_sources({}, [], noise, {}, KNOWN) == ({}, [])


def test_smooth_prints_the_models_and_builds_the_smoother_with_them(tmp_path, capsys):
    path = mapping_with(tmp_path, SECTION.read_text(encoding="utf-8"))
    code, out, err = run_cli(
        capsys, "smooth", "-q", "--mapping", str(path), "--source", "camera:sigma_deg=0.7"
    )
    assert code == 0, err
    lines = out.splitlines()
    i = lines.index("source models (value and origin; --source > --noise > mapping > defaults):")
    assert lines[i + 1 : i + 3] == [
        "  imu: drifting (mapping), sigma_deg=0.2005 (noise_sigma or default), "
        "heading_random_walk_deg_per_sqrt_min=1.5 (mapping), heading_initial_deg=5 (mapping), "
        f"tilt_sigma_deg={DEFAULT_SOURCE_MODELS['imu'].drift.tilt_sigma_deg:g} (default), "
        "tilt_time_constant_s=5 (mapping)",
        "  camera: absolute (mapping), sigma_deg=0.7 (--source)",
    ]
    # the summary shows what the smoother was built with
    tilt = DEFAULT_SOURCE_MODELS["imu"].drift.tilt_sigma_deg  # not in the mapping: default
    assert (
        f"  source imu: σ 0.201°, drifting: heading 1.5°/√min, initial 5°; tilt {tilt:g}°, τ 5 s"
        in lines
    )
    assert "  source camera: σ 0.7°, absolute" in lines


@pytest.mark.parametrize(
    ("name", "argv"),
    [
        ("error_source_key.txt", ["--source", "imu:drifting,heading_rw=0.5"]),
        ("error_source_value.txt", ["--source", "imu:drifting,tilt_sigma_deg=-1"]),
        ("error_source_kind.txt", ["--source", "imu:wandering"]),
        ("error_source_syntax.txt", ["--source", "imu"]),
        ("error_source_name.txt", ["--source", "gps:absolute"]),
        ("error_source_absolute.txt", ["--source", "camera:heading_initial_deg=3"]),
    ],
)
def test_bad_source_argument_is_one_error_line(capsys, name, argv):
    check_error(capsys, name, "smooth", *argv)


def test_listen_uses_the_models_only_with_a_lag(tmp_path, capsys):
    import can

    from replay.live import LivePipeline

    mapping = load_mapping(mapping_with(tmp_path, SECTION.read_text(encoding="utf-8")))
    noise = {"imu": 0.2 * DEG, "camera": 1.0 * DEG, "imu_euler": 0.2 * DEG}
    cli = [source_argument("imu:heading_initial_deg=30")]
    with pytest.raises(ValueError, match=r"^--source needs --lag: the live smoother uses"):
        live_smoother(mapping, cli, None, noise)
    assert live_smoother(mapping, [], None, noise) == (
        None,
        ["note: the mapping's [sources] (imu, camera) are unused without --lag (blocks-alone "
         "live smoother)"],
    )  # fmt: skip
    smoother, lines = live_smoother(mapping, cli, 5.0, noise)
    assert lines[0] == "source models (value and origin; --source > mapping > defaults):"
    assert smoother.config.source_models["imu"].drift.heading_initial_deg == 30.0
    assert smoother.config.source_models["camera"] == SourceModel(0.8 * DEG, None)
    bus = can.Bus(interface="virtual", channel="test_cli_sources_lag")
    try:
        pipe = LivePipeline(bus, mapping, smoother, lag=5.0, publish=False)
        assert pipe.stream.latency > 5.0  # the fixed-lag track level is on
        pipe.warm_up()
    finally:
        bus.shutdown()
    code, _, err = run_cli(capsys, "listen", "-i", "virtual", "--source", "imu:drifting")
    assert code == 2 and err == (
        "error: --source needs --lag: the live smoother uses source drift models only in its "
        "fixed-lag track-level model (e.g. --lag 5)\n"
    )
