"""Shared test helpers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (seeded randomness): a landing never
# fails on an example no earlier run saw. NEARCUBIC_HYPOTHESIS=explore draws new ones.
settings.register_profile("derandomized", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("NEARCUBIC_HYPOTHESIS", "derandomized"))

#: The repository root (tests/ is directly below it).
REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """``../shared`` relative to the repository root, or skip the calling test if absent.

    Only tests marked ``external_data`` may read it (real DBCs, python-can's test logs, real
    IMU recordings); a user's checkout has no ../shared, CI has. ``NEARCUBIC_SHARED_DIR``
    points elsewhere (a git worktree one level deeper than the checkout).
    """
    path = Path(os.environ.get("NEARCUBIC_SHARED_DIR") or REPO_ROOT.parent / "shared")
    if not path.is_dir():
        pytest.skip(f"external data not available: {path} does not exist")
    return path


@pytest.fixture(name="shared")
def shared_fixture() -> Path:
    """:func:`shared_dir` as a fixture (``from conftest import`` is ambiguous: there is a
    second conftest module under tests/socketcan/)."""
    return shared_dir()
