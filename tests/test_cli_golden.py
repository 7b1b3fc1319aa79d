"""Golden-output helpers of the tests/test_cli_*.py files (cantools style).

Run with ``NEARCUBIC_UPDATE_GOLDEN=1`` to (re)write the files under tests/files/cli/ from the
current output; review the diff before committing.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

GOLDEN = Path(__file__).parent / "files" / "cli"
_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def _numbers_close(got: str, want: str, rtol: float) -> bool:
    """Floats within ``rtol·|want| + 0.002`` (0.002 absorbs last-digit noise of small values
    printed with 3-4 decimals), integers within ``max(2, rtol·|want|)`` (an outlier count can
    move by one when a borderline sample's residual changes in its last bits)."""
    g, w = float(got), float(want)
    if "." in want or "e" in want.lower():
        return abs(g - w) <= rtol * abs(w) + 0.002
    return abs(g - w) <= max(2.0, rtol * abs(w))


def check_golden(name: str, text: str, loose_from: str | None = None, rtol: float = 0.01) -> None:
    """Compare `text` with ``tests/files/cli/<name>``.

    Lines before the first line starting with `loose_from` (after stripping) must match
    exactly; from it on the words must match exactly and every number within `rtol` (see
    `_numbers_close`).
    """
    path = GOLDEN / name
    if os.environ.get("NEARCUBIC_UPDATE_GOLDEN"):
        path.write_text(text, encoding="utf-8")
    want = path.read_text(encoding="utf-8")
    got_lines, want_lines = text.splitlines(), want.splitlines()
    loose = False
    assert len(got_lines) == len(want_lines), f"{name}: line count differs:\n{text}"
    for i, (g, w) in enumerate(zip(got_lines, want_lines, strict=True)):
        if loose_from is not None and w.strip().startswith(loose_from):
            loose = True
        if not loose:
            assert g == w, f"{name} line {i + 1}:\n got  {g!r}\n want {w!r}"
            continue
        assert _NUMBER.sub("#", g) == _NUMBER.sub("#", w), (
            f"{name} line {i + 1}:\n got  {g!r}\n want {w!r}"
        )
        for a, b in zip(_NUMBER.findall(g), _NUMBER.findall(w), strict=True):
            assert _numbers_close(a, b, rtol), (
                f"{name} line {i + 1}: {a} vs golden {b} (rtol {rtol}):\n got  {g!r}\n want {w!r}"
            )


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """``nearcubic.__main__.main(argv)`` → (exit code, stdout, stderr)."""
    from nearcubic.__main__ import main

    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def check_error(capsys, name: str, *argv: str) -> None:
    """The command fails with exit 2 and exactly one stderr line, equal to golden `name`."""
    code, _, err = run_cli(capsys, *argv)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    check_golden(name, err)


# --- the helper's own tests ----------------------------------------------------------------


def test_loose_numbers_within_tolerance(tmp_path, monkeypatch):
    monkeypatch.setattr(__import__(__name__), "GOLDEN", tmp_path)
    monkeypatch.delenv("NEARCUBIC_UPDATE_GOLDEN", raising=False)
    (tmp_path / "g.txt").write_text("count 10\nsmoother:\n  rms 1.00 n 19\n", encoding="utf-8")
    check_golden("g.txt", "count 10\nsmoother:\n  rms 1.01 n 21\n", loose_from="smoother")


def test_exact_part_and_words_must_match(tmp_path, monkeypatch):
    import pytest

    monkeypatch.setattr(__import__(__name__), "GOLDEN", tmp_path)
    monkeypatch.delenv("NEARCUBIC_UPDATE_GOLDEN", raising=False)
    (tmp_path / "g.txt").write_text("count 10\nsmoother:\n  rms 1.00\n", encoding="utf-8")
    with pytest.raises(AssertionError):
        check_golden("g.txt", "count 11\nsmoother:\n  rms 1.00\n", loose_from="smoother")
    with pytest.raises(AssertionError):
        check_golden("g.txt", "count 10\nsmoother:\n  RMS 1.00\n", loose_from="smoother")
    with pytest.raises(AssertionError):
        check_golden("g.txt", "count 10\nsmoother:\n  rms 1.02\n", loose_from="smoother")
