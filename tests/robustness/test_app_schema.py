"""The output schema (issue 12 item 1): one module names every column with unit and frame;
the CSV and Parquet writers and the fleet dataset follow it; truth files are read in it,
in the older layouts (either quaternion order, by header) and as Euler angles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nearcubic import pipeline, schema

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def run():
    mapping = pipeline.message_set()
    decoded = pipeline.decode_logs([pipeline.bundled_recording()[0]], mapping)
    return pipeline.smooth(decoded, mapping, pipeline.smoother_options(), rate=50.0)


def test_every_smoother_field_has_a_column(run):
    """A field the smoother adds (e.g. σ) must be named in the schema, with its unit."""
    rows = run.result.to_structured(run.times[:5])
    cols = schema.to_table(rows)  # raises on an unmapped field
    names = list(cols)
    assert names == schema.column_names(rows.dtype.names)
    for name in names:
        col = next(c for c in schema.COLUMNS if c.name == name)
        if col.unit in ("°", "°/s", "°/s²"):
            assert name.endswith({"°": "_deg", "°/s": "_dps", "°/s²": "_dps2"}[col.unit])


def test_unmapped_field_is_refused():
    rows = np.zeros(2, dtype=[("t", "f8"), ("track", "i4"), ("mystery", "f8")])
    with pytest.raises(ValueError, match=r"unmapped \['mystery'\]; no field for the columns"):
        schema.to_table(rows)


@pytest.mark.parametrize("euler", [False, True])
def test_csv_writer_follows_the_schema(run, tmp_path, euler):
    path = tmp_path / "out.csv"
    pipeline.write_table(run, path, euler=euler)
    header = path.read_text().split("\n", 1)[0].split(",")
    rows = run.result.to_structured(run.times)
    assert header == schema.column_names(rows.dtype.names, euler=euler)
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    col = {n: data[:, i] for i, n in enumerate(header)}
    # units: the smoother's rad/s and rad/s² become °/s and °/s² (12 significant digits)
    np.testing.assert_allclose(col["t_s"], rows["t"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(col["omega_body_z_dps"], np.degrees(rows["wz"]), rtol=1e-11)
    np.testing.assert_allclose(col["alpha_body_x_dps2"], np.degrees(rows["ax"]), rtol=1e-11)
    np.testing.assert_allclose(col["gyro_bias_y_dps"], np.degrees(rows["by"]), rtol=1e-11)
    q = np.column_stack([col[c] for c in ("qx", "qy", "qz", "qw")])  # scalar last
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-11)
    if euler:
        # ZYX intrinsic, vehicle → world: rebuild the rotation from yaw, pitch, roll
        ypr = np.column_stack([col["yaw_deg"], col["pitch_deg"], col["roll_deg"]])
        back = Rotation.from_euler("ZYX", ypr, degrees=True)
        angle = (back.inv() * Rotation.from_quat(q)).magnitude()
        assert angle.max() < 1e-9
        # the bundled drive heads south-east at the start: yaw ≈ 159°, nearly level
        assert 150 < col["yaw_deg"][0] < 170 and abs(col["pitch_deg"][0]) < 5


def test_parquet_writer_follows_the_schema(run, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    pipeline.write_table(run, tmp_path / "o.parquet", euler=True)
    pipeline.write_table(run, tmp_path / "o.csv", euler=True)
    table = pq.read_table(tmp_path / "o.parquet")
    assert table.column_names == (tmp_path / "o.csv").read_text().split("\n", 1)[0].split(",")


def test_documentation_lists_every_column():
    doc = schema.documentation()
    for c in schema.COLUMNS:
        assert f"| `{c.name}` |" in doc
    assert "scalar (last)" in doc and "ZYX" in doc


# --- truth files ------------------------------------------------------------------------------


def test_old_truth_files_read_in_either_quaternion_order(tmp_path):
    synth = schema.read_truth(ROOT / "recordings" / "city_30s_truth.csv")  # t_s,qx,..,qw
    raw = np.loadtxt(ROOT / "recordings" / "city_30s_truth.csv", delimiter=",", skiprows=1)
    # scipy renormalises: equal to the last bit or two (1e-15)
    np.testing.assert_allclose(synth.rotations.as_quat(), raw[:, 1:5], atol=1e-15)
    assert synth.angular_velocity is not None and synth.layout == "nearcubic schema"
    # The same truth in the older synthetic layout (t, qw, qx, qy, qz, rad/s): scalar first.
    old = tmp_path / "old.csv"
    with old.open("w") as f:
        f.write("t,qw,qx,qy,qz,wx,wy,wz,ax,ay,az\n")
        np.savetxt(f, np.column_stack([raw[:, [0, 4, 1, 2, 3]], np.radians(raw[:, 5:])]),
                   "%.17g", ",")  # fmt: skip
    back = schema.read_truth(old)
    assert "synthetic" in back.layout
    np.testing.assert_allclose(back.rotations.as_quat(), synth.rotations.as_quat(), atol=1e-15)
    np.testing.assert_allclose(back.angular_velocity, synth.angular_velocity, rtol=1e-14)
    tag = schema.read_truth(ROOT / "recordings" / "apriltag" / "truth.csv")  # time,qx,..,qw
    raw = np.loadtxt(ROOT / "recordings" / "apriltag" / "truth.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(tag.rotations.as_quat(), raw[:, 1:5], atol=1e-15)
    assert tag.angular_velocity is None and "AprilTag" in tag.layout
    hand = schema.read_truth(ROOT / "tests" / "files" / "synth" / "truth_hand.csv")
    # second row: 90° about z (qw = qz = √½ in a scalar-first file)
    assert math.isclose(hand.rotations[1].magnitude(), math.pi / 2, rel_tol=1e-12)


def test_smooth_output_is_accepted_as_truth(run, tmp_path):
    """A file in the schema (our own -o output) reads back as a truth: same rotations and
    rates (unit conversions undone)."""
    path = tmp_path / "out.csv"
    pipeline.write_table(run, path)
    truth = schema.read_truth(path)
    assert truth.layout == "nearcubic schema"
    est = run.result.to_structured(run.times)
    np.testing.assert_allclose(truth.angular_velocity[:, 0], est["wx"], rtol=1e-11, atol=1e-14)
    text = pipeline.compare_truth(run, path)
    # the estimate against itself: zero up to the 12 written digits
    attitude = float(text.split("attitude RMS ")[1].split("°")[0])
    assert attitude < 1e-6, text


def test_euler_truth_from_your_own_reference_system(run, tmp_path):
    """An Euler-angle CSV (t_s, roll_deg, pitch_deg, yaw_deg, ZYX) made from the bundled
    truth compares like the quaternion truth itself."""
    quat = schema.read_truth(ROOT / "recordings" / "city_30s_truth.csv")
    ypr = quat.rotations.as_euler("ZYX", degrees=True)
    path = tmp_path / "reference.csv"
    with path.open("w") as f:
        f.write("t_s,yaw_deg,roll_deg,pitch_deg,speed_kmh\n")  # any order, extra columns
        for t, (y, p, r) in zip(quat.times, ypr, strict=True):
            f.write(f"{t:.6f},{y:.10f},{r:.10f},{p:.10f},50\n")
    euler = schema.read_truth(path)
    assert euler.layout == "nearcubic schema, Euler angles" and euler.angular_velocity is None
    angle = (euler.rotations.inv() * quat.rotations).magnitude()
    assert angle.max() < 1e-9  # 10 decimals of a degree
    a = pipeline.compare_truth(run, path)
    b = pipeline.compare_truth(run, ROOT / "recordings" / "city_30s_truth.csv")
    assert a.split(", ω")[0] == b.split(", ω")[0]  # attitude part identical
    assert "ω" not in a


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("a,b\n1,2\n", r"Expected the header of truth file .* to hold one of these column sets"),
        ("t_s,qx,qy,qz,qw\n0,0,0,0,1\n0,0,0,0,1\n", r"increasing, got 0.0 after 0.0 on line 3"),
        ("t_s,qx,qy,qz,qw\n0,0,0,0,2\n", r"unit quaternions .* norm 2 on line 2"),
        ("t_s,qx,qy,qz,qw\n", r"has no rows"),
    ],
)  # fmt: skip
def test_bad_truth_files_name_the_problem(tmp_path, text, match):
    p = tmp_path / "t.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        schema.read_truth(p)


def test_sigma_fields_of_the_smoother_map_to_sigma_columns():
    """The smoother's 1σ fields (``sig_r*``: attitude, body axes, rad; ``sig_w*``: ω, rad/s;
    fusion issue) become ``sigma_att_*_deg`` and ``sigma_omega_*_dps``."""
    base = [("t", "f8"), ("track", "i4")] + [(f"q{c}", "f8") for c in "xyzw"]
    base += [(f"{k}{c}", "f8") for k in ("w", "a", "b", "sig_r", "sig_w") for c in "xyz"]
    rows = np.zeros(3, dtype=base)
    rows["qw"] = 1.0
    rows["sig_rx"] = math.radians(0.5)
    rows["sig_wz"] = math.radians(2.0)
    cols = schema.to_table(rows)
    assert list(cols)[-6:] == [f"sigma_att_{c}_deg" for c in "xyz"] + [
        f"sigma_omega_{c}_dps" for c in "xyz"
    ]
    np.testing.assert_allclose(cols["sigma_att_x_deg"], 0.5)
    np.testing.assert_allclose(cols["sigma_omega_z_dps"], 2.0)
