"""`nearcubic smooth --workers N`: the fleet path through the CLI (Dask LocalCluster)."""

from __future__ import annotations

from pathlib import Path

import pytest

from nearcubic.__main__ import main

pytest.importorskip("distributed", reason="the dask extra is part of .[test]")

ROOT = Path(__file__).resolve().parents[1]


def test_smooth_workers_good_and_corrupt_logs(tmp_path, capsys):
    good = ROOT / "recordings" / "city_30s.log"
    corrupt = ROOT / "tests" / "files" / "fleet" / "corrupt.blf"
    out = tmp_path / "dataset"
    code = main(["smooth", str(good), str(corrupt), "--workers", "2", "--output-dataset", str(out)])
    text = capsys.readouterr().out
    # the corrupt log fails its own task, the good one completes, the command exits 1
    assert code == 1
    assert "2 logs, 1 failed" in text
    assert "city_30s.log: 30.0 s, 1 chunks, 12900 frames (0 rejected), 2999 rows" in text
    assert "corrupt.blf" in text.split("failed", 1)[1]
    assert (out / "estimates" / "log=city_30s.log").is_dir()
    assert not (out / "estimates" / "log=corrupt.blf").exists()


def test_smooth_glob_without_match_is_one_line_error(capsys):
    assert main(["smooth", str(ROOT / "recordings" / "nothing_*.blf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: no log file matches {str(ROOT / 'recordings' / 'nothing_*.blf')!r}"]
