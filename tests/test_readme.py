"""The README's code blocks run as written.

Every ```python block runs on its own in a fresh interpreter from the repository root (the
README's examples use the checkout's ``recordings/``). Every command of every ```sh block is
either run, in an empty temporary folder with no python-can configuration, or listed in
`NOT_RUN_HERE` with the reason — so a new command in the README has to be classified here.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
#: Bound on one block (a loaded 2-core machine; the slowest block smooths 30 s of drive).
BLOCK_TIMEOUT_S = 300

#: Commands (by prefix) that the test does not run, and why.
NOT_RUN_HERE = {
    "pip install": "installs packages; this environment is the installed one",
    "python -m pytest": "the test suite itself",
    "python tests/vm/vmrun.py": "boots QEMU; tests/test_socketcan_vm.py runs it",
    "python tests/bench/": "benchmarks take minutes; run by hand, results in the README",
    "nearcubic listen": "waits for a bus",
}

_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def blocks(kind: str) -> list[tuple[int, str]]:
    """``(line number, code)`` of the README's fenced blocks of one info string."""
    text = README.read_text(encoding="utf-8")
    return [
        (text.count("\n", 0, m.start()) + 1, m.group(2))
        for m in _FENCE.finditer(text)
        if m.group(1) == kind
    ]


def _commands(code: str) -> list[str]:
    """Shell commands of a block: one per line, ``a && b`` split, comments dropped."""
    out = []
    for line in code.splitlines():
        line = line.split(" #")[0].strip()
        if line and not line.startswith("#"):
            out += [c.strip() for c in line.split("&&")]
    return out


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        env.pop(var, None)
    return env


PYTHON_BLOCKS = blocks("python")
SH_BLOCKS = blocks("sh")


def test_readme_has_blocks_of_both_kinds():
    assert len(PYTHON_BLOCKS) >= 3 and len(SH_BLOCKS) >= 3


@pytest.mark.parametrize(("line", "code"), PYTHON_BLOCKS, ids=[f"L{n}" for n, _ in PYTHON_BLOCKS])
def test_python_block_runs(line, code, tmp_path):
    script = tmp_path / f"readme_L{line}.py"
    script.write_text(code, encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=REPO,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=BLOCK_TIMEOUT_S,
        check=False,
    )
    assert proc.returncode == 0, f"README line {line}:\n{code}\n--- stderr ---\n{proc.stderr}"


def _skip_reason(command: str) -> str | None:
    return next((why for pre, why in NOT_RUN_HERE.items() if command.startswith(pre)), None)


@pytest.mark.parametrize(("line", "code"), SH_BLOCKS, ids=[f"L{n}" for n, _ in SH_BLOCKS])
def test_sh_block_runs(line, code, tmp_path):
    """The block's commands in order, in one empty folder (later ones use earlier outputs)."""
    commands = _commands(code)
    assert commands, f"README line {line}: empty sh block"
    for command in commands:
        if _skip_reason(command) is not None:
            continue
        argv = shlex.split(command)
        assert argv[0] == "nearcubic", (
            f"README line {line}: {command!r} is neither run here (only `nearcubic …`) nor "
            "listed in NOT_RUN_HERE with a reason"
        )
        proc = subprocess.run(
            [sys.executable, "-m", "nearcubic", *argv[1:]],
            cwd=tmp_path,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=BLOCK_TIMEOUT_S,
            check=False,
        )
        assert proc.returncode == 0, f"README line {line}: {command}\n{proc.stdout}\n{proc.stderr}"


def test_some_sh_commands_really_run():
    run = [c for _, code in SH_BLOCKS for c in _commands(code) if _skip_reason(c) is None]
    assert any(c.startswith("nearcubic smooth") for c in run)
    assert any(c.startswith("nearcubic plot") for c in run)
    assert "nearcubic --help" in run
