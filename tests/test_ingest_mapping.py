"""Mapping files: the shipped ones load; malformed ones fail with precise messages."""

from __future__ import annotations

from pathlib import Path

import pytest

from ingest import MappingError, default_mapping, load_mapping

DATA = Path(__file__).parents[1] / "ingest" / "data"
RECORDINGS = Path(__file__).parents[1] / "recordings"


def test_shipped_mappings_load_and_recordings_copies_match():
    for fd in (False, True):
        m = default_mapping(fd)
        # classic: + 2 sensor-time messages; both: + the vehicle speed
        assert len(m.messages) == (11 if not fd else 8)
        # the shipped σ are those of replay.synth's standard sensors (0.2° IMU, 1° camera)
        assert m.noise()["imu"] == pytest.approx(0.0035)
        # 0.2 deg in the mapping → rad
        assert m.noise()["imu_euler"] == pytest.approx(0.2 * 3.141592653589793 / 180)
    for name in ("nearcubic.dbc", "nearcubic_fd.dbc", "nearcubic.toml", "nearcubic_fd.toml"):
        assert (RECORDINGS / name).read_text() == (DATA / name).read_text()
    load_mapping(RECORDINGS / "nearcubic.toml")


def _mapping_file(tmp_path, body: str) -> Path:
    p = tmp_path / "m.toml"
    p.write_text(
        f'format = "nearcubic-mapping"\nversion = 1\ndbc = "{DATA / "nearcubic.dbc"}"\n' + body
    )
    return p


BASE = '[messages.IMU_RATE]\nkind = "angular_rate"\nsignals = ["WX", "WY", "WZ"]\n'
CASES = [
    (
        BASE.replace('"WZ"', '"WQ"'),
        "[messages.IMU_RATE]: `signals` signal 'WQ' is not in DBC "
        "message IMU_RATE (CRC, CNT, WX, WY, WZ)",
    ),
    (
        BASE.replace("IMU_RATE", "NOPE"),
        "[messages.NOPE]: no message 'NOPE' in the DBC (messages: "
        "IMU_QUAT, IMU_RATE, IMU_EULER, IMU_QUAT_TIME, IMU_RATE_TIME, CAM_POSE, CAM_POSE_INFO, "
        "SMO_QUAT, SMO_RATE, SMO_ACC, VEH_SPEED)",
    ),
    (
        BASE.replace("angular_rate", "wheel_speed"),
        "[messages.IMU_RATE]: `kind` must be one of attitude, "
        "camera_pose, smoother_attitude, angular_rate, smoother_rate, smoother_acceleration, "
        "speed, auxiliary; got 'wheel_speed'",
    ),
    (
        BASE + 'units = "rpm"\n',
        "[messages.IMU_RATE]: `units` must be one of rad/s, deg/s (or a spelling in "
        "ingest.UNIT_SPELLINGS) for 'angular_rate', got 'rpm'",
    ),
    (
        BASE + 'checksum = "CRC"\n',
        "[messages.IMU_RATE]: `crc_data_id` must be an integer "
        "0..0xFFFF when `checksum` is set, got None",
    ),
    (
        BASE + 'checksum = "WX"\ncrc_data_id = 1\n',
        "[messages.IMU_RATE]: `checksum` 'WX' must be "
        "a whole byte-aligned unsigned 8-bit signal (CRC-8)",
    ),
    (
        BASE + 'counter = "WX"\n',
        "[messages.IMU_RATE]: `counter` 'WX' must be an unsigned integer "
        "signal of at most 16 bits with scale 1 and offset 0",
    ),
    (
        BASE + 'counter = "CNT"\nmax_counter_delta = 16\n',
        "[messages.IMU_RATE]: "
        "`max_counter_delta` must be an integer from 1 to counter modulus - 1, got 16",
    ),
    (
        BASE + "noise_sigma = -1\n",
        "[messages.IMU_RATE]: `noise_sigma` must be a positive number, got -1",
    ),
    (
        BASE + "colour = 1\n",
        "[messages.IMU_RATE]: unknown keys ['colour'] (allowed: checksum, "
        "counter, crc_data_id, euler_convention, extra_signals, join_counter, join_max_age, kind, "
        "max_counter_delta, message, mounting, multiplexer, noise_sigma, norm_tolerance, "
        "quaternion_order, sensor_time, signals, source, units, valid)",
    ),
    (
        BASE + "mounting = { quaternion = [1, 1, 0, 0] }\n",
        "[messages.IMU_RATE] `mounting`: "
        "`quaternion` must have unit norm, got norm 1.4142135623730951",
    ),
    (
        BASE + 'mounting = { euler = [0, 0, 90], convention = "xYz" }\n',
        "[messages.IMU_RATE] "
        "`mounting`: Euler convention must be 3 axes, all lower case (extrinsic) or all upper case "
        "(intrinsic), no axis twice in a row, e.g. 'ZYX'; got 'xYz'",
    ),
    (
        '[messages.IMU_QUAT]\nkind = "attitude"\nsignals = ["QX", "QY", "QZ"]\n'
        'quaternion_order = "wxyz"\n',
        "[messages.IMU_QUAT]: quaternion order 'wxyz' needs 4 signals, got 3",
    ),
    (
        '[messages.IMU_QUAT]\nkind = "attitude"\nsignals = ["QX", "QY", "QZ"]\n',
        "[messages.IMU_QUAT]: an attitude needs exactly one of `quaternion_order`, "
        "`euler_convention`",
    ),
    (
        BASE + '[messages.SMO_RATE]\nkind = "angular_rate"\nsignals = ["WX", "WY", "WZ"]\n',
        "[messages.SMO_RATE]: source 'gyro' already used by [messages.IMU_RATE] for rate samples",
    ),
    (
        BASE + 'sensor_time = { signal = "CNT", units = "min" }\n',
        "[messages.IMU_RATE]: `sensor_time` units must be one of s, ms, us, ns, got 'min'",
    ),
    # A signal with two roles failed deep in the decoder with "error: 'CRC'" (issue 10).
    (
        BASE.replace('"WZ"', '"CRC"') + 'units = "rad/s"\nchecksum = "CRC"\ncrc_data_id = 0x101\n',
        "[messages.IMU_RATE]: `checksum` names 'CRC', which is also `signals`: a signal has "
        "one role",
    ),
]


@pytest.mark.parametrize(("body", "message"), CASES)
def test_mapping_errors_are_precise(tmp_path, body, message):
    p = _mapping_file(tmp_path, body)
    with pytest.raises(MappingError) as e:
        load_mapping(p)
    assert str(e.value) == f"{p} {message}"


def test_top_level_errors(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('format = "x"\n')
    with pytest.raises(MappingError, match=r"`format` must be \"nearcubic-mapping\", got 'x'"):
        load_mapping(p)
    p.write_text("format = [\n")
    with pytest.raises(MappingError, match="not valid TOML"):
        load_mapping(p)
    p.write_text('format = "nearcubic-mapping"\nversion = 1\ndbc = "nope.dbc"\n')
    with pytest.raises(MappingError, match="cannot read DBC"):
        load_mapping(p)
    with pytest.raises(MappingError, match="cannot read mapping file"):
        load_mapping(tmp_path / "absent.toml")
    assert issubclass(MappingError, ValueError)


def test_shipped_mapping_on_a_foreign_dbc_points_to_nearcubic_map():
    dbc = Path(__file__).parent / "files" / "dbc" / "acme_ins.dbc"
    with pytest.raises(MappingError) as e:
        load_mapping(DATA / "nearcubic.toml", dbc=dbc)
    assert str(e.value) == (
        f"{DATA / 'nearcubic.toml'} [messages.IMU_QUAT]: no message 'IMU_QUAT' in the DBC "
        "(messages: ACME_PITCH_ROLL, ACME_HEADING, ACME_RATES, ACME_TIME, ACME_TEMPERATURE); "
        "for your own DBC, propose a mapping with `nearcubic map DBC -o mapping.toml`"
    )


def test_timestamps_option_validated(tmp_path):
    p = _mapping_file(tmp_path, 'timestamps = "gps"\n' + BASE)
    with pytest.raises(MappingError) as e:
        load_mapping(p)
    assert str(e.value) == f"{p}: `timestamps` must be 'sensor' or 'receive', got 'gps'"
    with pytest.raises(ValueError, match="Expected `timestamps` to be 'sensor' or 'receive'"):
        default_mapping(timestamps="bus")


def test_mounting_euler_units_accept_spellings(tmp_path):
    for units in ("deg", "degrees", "°"):
        p = _mapping_file(
            tmp_path,
            BASE + f'mounting = {{ euler = [0, 0, 90], convention = "xyz", units = "{units}" }}\n',
        )
        m = load_mapping(p).messages["IMU_RATE"].mounting
        assert abs(m.magnitude() - 3.141592653589793 / 2) < 1e-12
    p = _mapping_file(tmp_path, BASE + 'mounting = { euler = [0, 0, 90], units = "grad" }\n')
    with pytest.raises(MappingError) as e:
        load_mapping(p)
    assert str(e.value) == (
        f"{p} [messages.IMU_RATE] `mounting`: `units` must be 'rad' or 'deg' (or a spelling),"
        " got 'grad'"
    )
