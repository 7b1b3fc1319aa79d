"""``nearcubic validate``: exit codes 0/1/2, report and plots."""

from __future__ import annotations

import json

from nearcubic.__main__ import main
from replay.validate import VERDICTS

# Short drive, moderate speed, a latency margin load cannot break (see tests/test_validate.py).
FAST = ["--duration", "4", "--speed", "2", "--latency-margin", "5"]


def test_validate_passes_and_writes_report(tmp_path, capsys):
    report, plots = tmp_path / "r.json", tmp_path / "plots"
    rc = main(["validate", *FAST, "--seed", "6", "--report", str(report), "--plots", str(plots)])
    out = capsys.readouterr().out
    data = json.loads(report.read_text())
    assert rc == VERDICTS[data["verdict"]]
    # exit 3 only when the host, measured by the player, is to blame for a latency failure
    assert rc in (0, 3), out
    last = out.strip().splitlines()[-1]
    assert last == "validation passed" or last.startswith(
        "validation INCONCLUSIVE: host overloaded: lateness p95 "
    )
    assert {c["name"] for c in data["checks"]} >= {"attitude_rms_deg", "latency_p95_s"}
    assert len(list(plots.glob("*.png"))) == 5


def test_validate_fault_exits_1(capsys):
    assert main(["validate", *FAST, "--duration", "3", "--fault", "corrupt"]) == 1
    out = capsys.readouterr().out
    assert "FAIL  input_decode_accounting" in out
    assert out.strip().splitlines()[-1] == "validation FAILED"


def test_validate_bad_interface_is_one_line_error(capsys):
    assert main(["validate", "-i", "nosuchinterface", "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err


def test_validate_fault_drop_prints_the_reason_on_the_fail_line(capsys):
    assert main(["validate", *FAST, "--duration", "3", "--fault", "drop"]) == 1
    out = capsys.readouterr().out
    line = next(s for s in out.splitlines() if "input_frames_delivered" in s)
    # the player left out every 50th frame: generated > sent = read, said on the line itself
    assert line.startswith("FAIL  input_frames_delivered")
    assert "(generated " in line and ", player sent " in line and ", pipeline read " in line
    gen = int(line.split("(generated ")[1].split(",")[0])
    sent = int(line.split("player sent ")[1].split(",")[0])
    assert sent == gen - gen // 50
