"""Shared test helpers."""

from pathlib import Path

import pytest

#: The repository root (tests/ is directly below it).
REPO_ROOT = Path(__file__).resolve().parent.parent


def shared_dir() -> Path:
    """``../shared`` relative to the repository root, or skip the calling test if absent.

    Only tests marked ``external_data`` may read it (real DBCs, python-can's test logs, real
    IMU recordings); a user's checkout has no ../shared, CI has.
    """
    path = REPO_ROOT.parent / "shared"
    if not path.is_dir():
        pytest.skip(f"external data not available: {path} does not exist")
    return path
