"""Shared test helpers."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """``../shared`` beside the repository (real DBCs, logs, IMU data), or skip the test."""
    path = REPO_ROOT.parent / "shared"
    if not path.is_dir():
        pytest.skip(f"external data not available: {path} does not exist")
    return path


@pytest.fixture(name="shared")
def shared_fixture() -> Path:
    """:func:`shared_dir` as a fixture (``from conftest import`` is ambiguous: there is a
    second conftest module under tests/socketcan/)."""
    return shared_dir()
