"""``[sources.NAME]`` tables of a mapping file: parsed values, exact errors naming file and key."""

from __future__ import annotations

from pathlib import Path

import pytest

from ingest import SOURCE_KEYS, MappingError, SourceSettings, load_mapping

DATA = Path(__file__).parents[1] / "ingest" / "data"
SECTION = Path(__file__).parent / "files" / "cli" / "sources_section.toml"


def mapping_with(tmp_path: Path, section: str, top: str = "") -> Path:
    """The shipped classic-CAN mapping (DBC by absolute path) with `section` appended (and
    `top` put first: top-level keys)."""
    text = top + (DATA / "nearcubic.toml").read_text(encoding="utf-8")
    text = text.replace('dbc = "nearcubic.dbc"', f'dbc = "{DATA / "nearcubic.dbc"}"', 1)
    path = tmp_path / "m.toml"
    path.write_text(text + "\n" + section, encoding="utf-8")
    return path


def test_sources_section_is_parsed_in_physical_units(tmp_path):
    m = load_mapping(mapping_with(tmp_path, SECTION.read_text(encoding="utf-8")))
    assert m.sources == {
        "imu": SourceSettings(
            "drifting",
            {
                "heading_random_walk_deg_per_sqrt_min": 1.5,
                "heading_initial_deg": 5.0,
                "tilt_time_constant_s": 5.0,
            },
        ),
        "camera": SourceSettings("absolute", {"sigma_deg": 0.8}),
    }
    assert load_mapping(DATA / "nearcubic.toml").sources == {}  # optional section
    # the keys are the DriftModel fields (one vocabulary with the API)
    assert SOURCE_KEYS == (
        "sigma_deg",
        "heading_random_walk_deg_per_sqrt_min",
        "heading_initial_deg",
        "tilt_sigma_deg",
        "tilt_time_constant_s",
    )


@pytest.mark.parametrize(
    ("section", "message"),
    [
        (
            '[sources.imu]\nkind = "drifting"\nheading_walk = 1.0\n',
            "[sources.imu]: unknown key 'heading_walk' (allowed: kind, sigma_deg, "
            "heading_random_walk_deg_per_sqrt_min, heading_initial_deg, tilt_sigma_deg, "
            "tilt_time_constant_s)",
        ),
        (
            '[sources.imu]\nkind = "wandering"\n',
            "[sources.imu]: `kind` must be one of drifting, absolute, got 'wandering'",
        ),
        (
            "[sources.imu]\ntilt_sigma_deg = 0\n",
            "[sources.imu]: `tilt_sigma_deg` must be a positive finite number, got 0",
        ),
        (
            '[sources.imu]\nheading_initial_deg = "10"\n',
            "[sources.imu]: `heading_initial_deg` must be a positive finite number, got '10'",
        ),
        (
            "[sources.imu]\nsigma_deg = inf\n",
            "[sources.imu]: `sigma_deg` must be a positive finite number, got inf",
        ),
        (
            '[sources.camera]\nkind = "absolute"\ntilt_time_constant_s = 3.0\n',
            "[sources.camera]: `tilt_time_constant_s` is a drift parameter: not allowed with "
            'kind = "absolute"',
        ),
        (
            '[sources.gps]\nkind = "absolute"\n',
            "[sources.gps]: no orientation message has source 'gps' (sources: camera, imu, "
            "imu_euler)",
        ),
        ("[sources]\nimu = 3\n", "[sources.imu]: must be a table of settings, got 3"),
    ],
)
def test_bad_sources_section_names_file_table_and_key(tmp_path, section, message):
    path = mapping_with(tmp_path, section)
    with pytest.raises(MappingError) as info:
        load_mapping(path)
    want = f"{path}{message}" if message.startswith(":") else f"{path} {message}"
    assert str(info.value) == want


def test_sources_must_be_tables(tmp_path):
    path = mapping_with(tmp_path, "", top='sources = "imu"\n')
    with pytest.raises(MappingError) as info:
        load_mapping(path)
    assert (
        str(info.value) == f"{path}: `sources` must be a table of [sources.NAME] tables, got 'imu'"
    )
