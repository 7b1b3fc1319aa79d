"""The numba kernels' cache works from a read-only install and any working directory.

numba caches next to the module (``fusion/__pycache__``) when it can write there and falls
back to the user-wide cache (``~/.cache/numba``, or ``NUMBA_CACHE_DIR``) otherwise. Here a
copy of `fusion` is made unwritable (``chmod`` for a normal user; the immutable attribute
for root, whom permissions do not stop) and imported twice from another folder by fresh
interpreters with their own HOME: the first run compiles and fills the user cache, the
second loads every kernel from it (numba's own hit/miss counters, no timing).
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import fusion

PROBE = """
import numpy as np
from scipy.spatial.transform import Rotation
import fusion
from fusion import NearlyCubicSpline, _kernels
t = np.linspace(0.0, 10.0, 101)
spline = NearlyCubicSpline(t, Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 1.0])))
for order in (0, 1, 2):
    spline(t, order)
print(fusion.__file__)
for name in _kernels.__all__:
    stats = getattr(_kernels, name).stats
    print(name, sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))
"""


def make_read_only(folder: Path) -> None:
    if os.geteuid() != 0:
        for path in [folder, *folder.rglob("*")]:
            path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
        return
    if shutil.which("chattr") is None:
        pytest.skip("running as root without chattr: cannot make a folder read-only")
    done = subprocess.run(["chattr", "+i", str(folder)], capture_output=True, check=False)
    if done.returncode != 0 or _can_create(folder):
        pytest.skip(f"cannot make a folder read-only for root here: {done.stderr!r}")


def _can_create(folder: Path) -> bool:
    try:
        (folder / "probe").touch()
    except OSError:
        return False
    (folder / "probe").unlink()
    return True


def make_writable(folder: Path) -> None:
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(folder)], check=False)
    for path in [folder, *folder.rglob("*")]:
        path.chmod(path.stat().st_mode | stat.S_IWUSR)


@pytest.mark.slow
def test_kernels_cache_in_the_user_cache_when_the_package_is_read_only(tmp_path):
    site = tmp_path / "site"
    package = site / "fusion"
    shutil.copytree(
        Path(fusion.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__")
    )
    home, cwd = tmp_path / "home", tmp_path / "elsewhere"
    home.mkdir()
    cwd.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(HOME=str(home), PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1")
    make_read_only(package)
    try:
        runs = []
        for _ in range(2):
            out = subprocess.run(
                [sys.executable, "-c", PROBE], cwd=cwd, env=env, capture_output=True,
                text=True, check=True,
            ).stdout.splitlines()  # fmt: skip
            assert out[0] == str(package / "__init__.py")  # the read-only copy was imported
            runs.append({name: (int(hits), int(misses)) for name, hits, misses in
                         (line.split() for line in out[1:])})  # fmt: skip
        assert not (package / "__pycache__").exists()
    finally:
        make_writable(package)
    # the kernels a fit and evaluation use (others, e.g. the test oracles' helpers, stay idle)
    kernels = {name for name, counts in runs[0].items() if counts != (0, 0)}
    assert {
        "accumulated_rate",
        "nearly_cubic_fit",
        "evaluate_attitude",
        "evaluate_rates",
    } <= kernels
    assert all(runs[0][k] == (0, 1) for k in kernels), runs[0]  # compiled once each
    assert all(runs[1][k] == (1, 0) for k in kernels), runs[1]  # loaded, not compiled
    assert list((home / ".cache" / "numba").rglob("*.nbi"))
