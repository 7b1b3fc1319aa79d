"""Plots (`nearcubic.plot`, ``smooth --plot``, ``nearcubic plot``): the figures' artists,
labels and legends are inspected (Agg canvas, no display), and the files checked."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from scipy.spatial.transform import Rotation

from ingest import schema
from nearcubic import pipeline, plot
from nearcubic.__main__ import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def bundled_run():
    """A real smoothing run of the bundled 30 s recording and its truth CSV."""
    log_path, truth = pipeline.bundled_recording()
    mapping = pipeline.message_set(None, None, fd=False)
    decoded = pipeline.decode_logs([log_path], mapping)
    options = pipeline.smoother_options(None, noise={})
    return pipeline.smooth(decoded, mapping, options), truth


def _axis(fig, ylabel_start: str):
    found = [ax for ax in fig.axes if ax.get_ylabel().startswith(ylabel_start)]
    assert len(found) == 1, [ax.get_ylabel() for ax in fig.axes]
    return found[0]


def _line(ax, label: str):
    lines = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert lines, [ln.get_label() for ln in ax.get_lines()]
    return lines[0]


def _write_csv(path, header: list[str], columns: list[np.ndarray]) -> None:
    rows = np.column_stack(columns)
    np.savetxt(path, rows, delimiter=",", header=",".join(header), comments="", fmt="%.12g")


def test_run_figure_has_every_panel_legend_unit_and_truth(bundled_run):
    run, truth_csv = bundled_run
    truth = plot.read_table(truth_csv)
    fig = plot.estimate_figure(plot.trace_from_run(run), truth)
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == [
        "roll, pitch (°)\nZYX",
        "yaw (°)\nunwrapped",
        "ω body (°/s)",
        "α body (°/s²)",
        "attitude error (°)",
        "ω error (°/s)",
    ]
    legends = plot.legend_texts(fig)
    assert {"roll", "pitch", "truth"} <= set(legends["roll, pitch (°)\nZYX"])
    assert {"ωx", "ωy", "ωz", "truth"} <= set(legends["ω body (°/s)"])
    assert {"αx", "αy", "αz", "truth"} <= set(legends["α body (°/s²)"])
    # The smoother's rows carry σ (attitude and ω): a ±1σ band per axis, named in the legend.
    bands = [c for c in _axis(fig, "ω body").collections if isinstance(c, PolyCollection)]
    assert len(bands) == 3
    assert {"ωx ±1σ", "ωy ±1σ", "ωz ±1σ"} <= set(legends["ω body (°/s)"])
    assert not any(t.startswith("±1σ: no σ") for t in legends["ω body (°/s)"])
    # The error trace is the real error: its RMS agrees with the truth comparison of
    # `smooth` (README: 0.029° on this drive), well below the IMU's 0.2° noise.
    rms_text = next(t for t in legends["attitude error (°)"] if t.startswith("RMS"))
    rms = float(rms_text.split()[1].rstrip("°"))
    assert 0.0 < rms < 0.1
    err = _line(_axis(fig, "attitude error"), "angle of est⁻¹·truth").get_ydata()
    assert math.isclose(rms, float(np.sqrt(np.mean(err**2))), rel_tol=1e-2)  # 3 digits printed


def test_run_figure_marks_outliers_and_camera_gaps(bundled_run):
    run, _ = bundled_run
    trace = plot.trace_from_run(run)
    # The bundled drive has 2 % camera pose flips, which the robust fit flags.
    assert "camera" in trace.outliers and trace.outliers["camera"][0].size > 0
    trace.camera_gaps = [(10.0, 12.0)]  # as `camera_gaps` finds it for a 2 s dropout
    fig = plot.estimate_figure(trace)
    legend = plot.legend_texts(fig)["yaw (°)\nunwrapped"]
    n = trace.outliers["camera"][0].size
    assert f"camera outliers ({n}; beyond the axis: at its edge)" in legend
    assert "camera gap" in legend
    t = np.concatenate([np.arange(0, 10, 1 / 30), np.arange(12, 20, 1 / 30)])
    gaps = plot.camera_gaps(t)
    assert len(gaps) == 1 and gaps[0][0] == pytest.approx(10 - 1 / 30) and gaps[0][1] == 12.0


def test_smooth_plot_cli_writes_a_png_atomically(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["smooth", "--plot", "p.png"]) == 0
    assert "plot written to p.png" in capsys.readouterr().out
    data = (tmp_path / "p.png").read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert [p.name for p in tmp_path.iterdir()] == ["p.png"]  # no temporary file left


def test_plot_cli_redraws_saved_csv_with_truth(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _, truth_csv = pipeline.bundled_recording()
    assert main(["smooth", "-o", "est.csv"]) == 0
    assert main(["plot", "est.csv", "--truth", str(truth_csv), "-o", "re.png"]) == 0
    assert "plot written to re.png" in capsys.readouterr().out
    assert (tmp_path / "re.png").read_bytes().startswith(PNG_MAGIC)
    fig = plot.estimate_figure(plot.read_table("est.csv"), plot.read_table(truth_csv))
    assert "attitude error (°)" in plot.legend_texts(fig)


def test_yaw_is_unwrapped_over_several_turns(tmp_path):
    t = np.linspace(0.0, 30.0, 3001)
    yaw_rate = 2 * math.pi * 3 / 30.0  # three full turns
    rot = Rotation.from_euler("ZYX", np.column_stack([yaw_rate * t, 0 * t, 0.05 + 0 * t]))
    q = rot.as_quat()
    w = np.tile([0.0, 0.0, yaw_rate], (t.size, 1))
    header = ["t", "track", "qx", "qy", "qz", "qw", "wx", "wy", "wz", "ax", "ay", "az"]
    _write_csv(tmp_path / "r.csv", header, [t, 0 * t, *q.T, *w.T, *np.zeros((3, t.size))])
    fig = plot.estimate_figure(plot.read_table(tmp_path / "r.csv"))
    yaw = _line(_axis(fig, "yaw"), "yaw").get_ydata()
    assert np.all(np.diff(yaw) > 0)  # no wrap-around jump
    assert yaw[-1] - yaw[0] == pytest.approx(3 * 360.0, abs=1e-6)
    roll = _line(_axis(fig, "roll"), "roll").get_ydata()
    np.testing.assert_allclose(roll, math.degrees(0.05), atol=1e-9)


def test_sigma_columns_draw_bands_of_the_right_width(tmp_path):
    t = np.arange(0.0, 5.0, 0.01)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))
    w = np.column_stack([np.sin(t), np.cos(t), 0 * t])
    sig = np.full((t.size, 3), 0.01)  # rad/s
    header = ["t", "qx", "qy", "qz", "qw", "wx", "wy", "wz", "sigma_wx", "sigma_wy", "sigma_wz"]
    _write_csv(tmp_path / "s.csv", header, [t, *q.T, *w.T, *sig.T])
    fig = plot.estimate_figure(plot.read_table(tmp_path / "s.csv"))
    ax = _axis(fig, "ω body")
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert [b.get_label() for b in bands] == ["ωx ±1σ", "ωy ±1σ", "ωz ±1σ"]
    ys = bands[0].get_paths()[0].vertices[:, 1]
    half = (ys.max() - ys.min() - (np.degrees(w[:, 0]).max() - np.degrees(w[:, 0]).min())) / 2
    assert half == pytest.approx(math.degrees(0.01), rel=1e-6)
    assert not any("no σ" in s for s in plot.legend_texts(fig)["ω body (°/s)"])


def test_columns_are_read_by_name_and_unit_whatever_the_order(tmp_path):
    t = np.arange(0.0, 1.0, 0.1)
    rot = Rotation.from_rotvec(np.outer(t, [0.1, -0.2, 0.3]))
    w = np.column_stack([t, 2 * t, 3 * t])
    today = ["t", "track", "qx", "qy", "qz", "qw", "wx", "wy", "wz"]
    _write_csv(tmp_path / "a.csv", today, [t, 0 * t, *rot.as_quat().T, *w.T])
    # A unit-labelled schema, shuffled, scalar-first quaternion, degrees, a units row.
    (tmp_path / "b.csv").write_text(
        "omega_body_z_dps,time_s,qw,qx,qy,qz,omega_body_x_dps,omega_body_y_dps\n"
        "deg/s,s,1,1,1,1,deg/s,deg/s\n"
        + "".join(
            ",".join(
                repr(float(v))
                for v in (np.degrees(w[i, 2]), t[i], rot.as_quat()[i, 3], *rot.as_quat()[i, :3])
            )
            + f",{float(np.degrees(w[i, 0]))!r},{float(np.degrees(w[i, 1]))!r}\n"
            for i in range(t.size)
        )
    )
    a, b = plot.read_table(tmp_path / "a.csv"), plot.read_table(tmp_path / "b.csv")
    np.testing.assert_allclose(b.times, a.times)
    # a.csv holds 12 significant digits (%.12g), b.csv full repr: agreement to ~1e-12.
    np.testing.assert_allclose(b.omega, a.omega, rtol=1e-10)
    assert (a.rotations.inv() * b.rotations).magnitude().max() < 1e-10
    # An Euler-angle truth from a user's reference system.
    ypr = np.degrees(rot.as_euler("ZYX"))
    _write_csv(tmp_path / "e.csv", ["t", "yaw_deg", "pitch_deg", "roll_deg"], [t, *ypr.T])
    e = plot.read_table(tmp_path / "e.csv")
    assert (a.rotations.inv() * e.rotations).magnitude().max() < 1e-9


def test_bad_tables_are_one_clear_error(tmp_path, capsys):
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match=r"Expected a time column in .*x\.csv.*got columns a, b"):
        plot.read_table(tmp_path / "x.csv")
    (tmp_path / "y.csv").write_text("t,wx\n1,2\n")
    with pytest.raises(ValueError, match=r"Expected an attitude in .*y\.csv"):
        plot.read_table(tmp_path / "y.csv")
    assert main(["plot", str(tmp_path / "missing.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: cannot open RESULT"), err
    assert main(["plot", str(tmp_path / "x.csv"), "-o", "p.jpeg"]) == 2
    assert "Expected -o to end in one of .png, .svg, .pdf" in capsys.readouterr().err


def test_save_figure_failure_keeps_the_old_file_and_leaves_nothing(tmp_path):
    from matplotlib.figure import Figure

    target = tmp_path / "p.png"
    target.write_bytes(b"previous good plot")
    fig = Figure()
    fig.text(0.5, 0.5, r"$\frac$")  # invalid mathtext: drawing raises
    with pytest.raises(ValueError):
        plot.save_figure(fig, target)
    assert target.read_bytes() == b"previous good plot"
    assert [p.name for p in tmp_path.iterdir()] == ["p.png"]


def test_validation_figures_have_units_truth_and_error(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 5.0, 0.01)
    w_true = np.column_stack([np.sin(t), np.cos(t), 0 * t]) * 10.0
    series = {
        "t": t,
        "attitude_error_deg": np.abs(rng.normal(0, 0.03, t.size)),
        "w": w_true + rng.normal(0, 0.2, w_true.shape),
        "w_true": w_true,
        "a": np.gradient(w_true, t, axis=0) + rng.normal(0, 1.0, w_true.shape),
        "a_true": np.gradient(w_true, t, axis=0),
        "res_imu_t": t,
        "res_imu_deg": np.abs(rng.normal(0, 0.2, t.size)),
        "res_imu_flag": np.arange(t.size) % 100 == 0,
        "latency_s": np.full(40, 1.0),
    }
    report = {"checks": [{"name": "latency_p95_s", "limit": 1.05}]}
    figs = plot.validation_figures(series, report)
    assert set(figs) == {
        "attitude_error",
        "angular_velocity",
        "angular_acceleration",
        "residuals",
        "latency",
    }
    legends = plot.legend_texts(figs["angular_velocity"])
    assert legends["ωx (°/s)"][:2] == ["truth", "published estimate"]
    assert legends["ωx (°/s)"][2].startswith("error, RMS 0.")
    assert "flagged (5)" in plot.legend_texts(figs["residuals"])["imu residual (°)"]

    class Result:  # what plot_validation reads of a replay.validate.ValidationResult
        pass

    result = Result()
    result.series, result.report = series, report
    paths = plot.plot_validation(result, tmp_path / "plots")
    assert sorted(p.name for p in paths) == sorted(f"{n}.png" for n in figs)
    assert all(p.read_bytes().startswith(PNG_MAGIC) for p in paths)


def test_reads_the_unit_labelled_schema_with_sigma(tmp_path):
    """The header of the documented output schema (nearcubic.schema on the h7 branch):
    t_s, quaternion scalar last, °/s and °/s², σ columns in degrees."""
    t = np.arange(0.0, 2.0, 0.01)
    rot = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 0.4]))
    w_dps = np.tile([0.0, 0.0, np.degrees(0.4)], (t.size, 1))
    header = ["t_s", "track", "qx", "qy", "qz", "qw", "roll_deg", "pitch_deg", "yaw_deg"]
    header += [f"omega_body_{c}_dps" for c in "xyz"] + [f"alpha_body_{c}_dps2" for c in "xyz"]
    header += [f"gyro_bias_{c}_dps" for c in "xyz"] + [f"sigma_att_{c}_deg" for c in "xyz"]
    header += [f"sigma_omega_{c}_dps" for c in "xyz"]
    cols = [t, 0 * t, *rot.as_quat().T, *np.degrees(rot.as_euler("ZYX")[:, ::-1]).T, *w_dps.T]
    cols += [*np.zeros((6, t.size)), *np.full((3, t.size), 0.05), *np.full((3, t.size), 0.2)]
    _write_csv(tmp_path / "schema.csv", header, cols)
    tr = plot.read_table(tmp_path / "schema.csv")
    np.testing.assert_allclose(tr.omega[:, 2], 0.4, rtol=1e-9)
    np.testing.assert_allclose(tr.sigma_attitude, math.radians(0.05), rtol=1e-9)
    np.testing.assert_allclose(tr.sigma_omega, math.radians(0.2), rtol=1e-9)
    assert tr.sigma_alpha is None
    fig = plot.estimate_figure(tr)
    legends = plot.legend_texts(fig)
    assert "yaw ±1σ" in legends["yaw (°)\nunwrapped"] and "ωz ±1σ" in legends["ω body (°/s)"]
    assert any(s.startswith("±1σ: no σ of α") for s in legends["α body (°/s²)"])
    assert plot.sigma_columns(["sigma_wx", "sigma_wy", "sigma_wz", "sigma_qx"]) == {
        "omega": (["sigma_wx", "sigma_wy", "sigma_wz"], [1.0, 1.0, 1.0])
    }


def test_files_in_the_schema_are_read_by_ingest_schemas_reader(tmp_path):
    """One reader for what nearcubic writes: a schema CSV (the bundled synth truth here) gives
    the same attitude and rates as `ingest.schema.read_truth`, and its errors."""
    truth_csv = Path(__file__).resolve().parents[1] / "recordings" / "city_30s_truth.csv"
    tr, ref = plot.read_table(truth_csv), schema.read_truth(truth_csv)
    np.testing.assert_array_equal(tr.times, ref.times)
    np.testing.assert_array_equal(tr.rotations.as_quat(), ref.rotations.as_quat())
    np.testing.assert_array_equal(tr.omega, ref.angular_velocity)
    np.testing.assert_array_equal(tr.alpha, ref.angular_acceleration)
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,qx,qy,qz,qw\n0,0,0,0,1\n0.1,0,0,0,2\n")
    with pytest.raises(ValueError, match=r"unit quaternions in truth file .* on line 3"):
        plot.read_table(bad)
