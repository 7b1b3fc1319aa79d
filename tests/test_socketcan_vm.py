"""Runs the ``socketcan`` tests where a real kernel ``vcan0`` exists.

``tests/socketcan/`` needs ``vcan0``, which CI's kernel cannot create ("Unknown device type").
``tests/vm/vmrun.py`` then boots a throwaway kernel under QEMU and runs them in it. This file
runs that and checks every collected socketcan test passed and none skipped. Under CI
(``CI=true``) a missing QEMU or kernel is a failure; elsewhere it skips with the reason.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VMRUN = REPO / "tests" / "vm" / "vmrun.py"
SOCKETCAN_TESTS = "tests/socketcan"
# vmrun's own hard limit (20 min by default) ends a hung VM; this only backs it up.
OUTER_TIMEOUT_S = 25 * 60


def _load_vmrun():
    spec = importlib.util.spec_from_file_location("vmrun", VMRUN)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


vmrun = _load_vmrun()


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}


def _require_runner() -> None:
    """Skip (fail under CI) when neither vcan0 nor the tools to boot the VM can be had."""
    if os.environ.get(vmrun.IN_VM_ENV):
        pytest.skip("already inside the VM; it does not boot another")
    if vmrun.host_has_vcan():
        return
    missing = vmrun._missing_tools()
    allowed, why_not = vmrun._apt_allowed()
    if missing and not allowed:
        reason = f"no vcan0 here and the VM needs {', '.join(missing)}, not installable: {why_not}"
        if _in_ci():
            pytest.fail(f"CI must run the socketcan tests: {reason}")
        pytest.skip(reason)


def _run(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(VMRUN), *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=OUTER_TIMEOUT_S,
        check=False,
        **kwargs,
    )


def _summary_counts(stdout: str) -> dict[str, int]:
    """Counts from pytest's closing line, e.g. ``8 passed, 1 skipped in 40.1s``."""
    lines = [ln for ln in stdout.splitlines() if re.search(r"\bin [\d.]+s\b", ln)]
    assert lines, f"no pytest summary line in the output:\n{stdout[-3000:]}"
    return {
        word.rstrip("s") if word in ("errors", "warnings") else word: int(n)
        for n, word in re.findall(r"(\d+) (\w+)", lines[-1])
    }


def _collected_here() -> list[str]:
    args = ["--collect-only", "-q", "-p", "no:cacheprovider", "-m", "socketcan", SOCKETCAN_TESTS]
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return [ln for ln in proc.stdout.splitlines() if "::" in ln]


def test_module_load_order_puts_dependencies_first():
    dep = (
        "kernel/fs/9p/9p.ko: kernel/net/9p/9pnet.ko kernel/fs/netfs/netfs.ko\n"
        "kernel/net/9p/9pnet.ko:\n"
        "kernel/fs/netfs/netfs.ko:\n"
        "kernel/net/can/can-raw.ko: kernel/net/can/can.ko\n"
        "kernel/net/can/can.ko:\n"
        "kernel/drivers/net/can/vcan.ko: kernel/drivers/net/can/dev/can-dev.ko\n"
        "kernel/drivers/net/can/dev/can-dev.ko:\n"
    )
    order = vmrun.module_load_order(dep, builtin=["netfs"], wanted=["9p", "can-raw", "vcan"])
    names = [name for name, _ in order]
    assert names == ["9pnet", "9p", "can", "can_raw", "can_dev", "vcan"]
    assert dict(order)["can_raw"] == "kernel/net/can/can-raw.ko"
    with pytest.raises(KeyError, match="'nosuch'"):
        vmrun.module_load_order(dep, builtin=[], wanted=["nosuch"])


def _module_file(name: str) -> Path:
    spec = importlib.util.find_spec(name)
    assert spec is not None and spec.origin, f"{name} is a dependency and must be installed"
    return Path(spec.origin).resolve()


def test_runner_exit_code_streams_and_rw_share(tmp_path):
    _require_runner()
    # The snapshot is a layer above the 9p share: its files (numpy) and the files it lacks
    # (OpenCV: the socketcan suite does not import it) are both there.
    in_image, not_in_image = _module_file("numpy"), _module_file("cv2")
    script = (
        "echo to-stdout; echo to-stderr >&2; "
        f"echo written-inside > {tmp_path}/from_guest.txt; "
        "test -e /sys/class/net/vcan0 || exit 99; "
        "grep -q ' / overlay .*lowerdir=/images/vda:/lower' /proc/mounts || exit 98; "
        f"test -s {in_image} && test -s {not_in_image} || exit 97; exit 7"
    )
    proc = _run(["--rw", str(tmp_path), "--", "sh", "-c", script])
    assert proc.returncode == 7, proc.stdout + proc.stderr
    assert proc.stdout.splitlines() == ["to-stdout"]
    assert "to-stderr" in proc.stderr.splitlines()
    assert (tmp_path / "from_guest.txt").read_text() == "written-inside\n"


def test_socketcan_suite_passes_over_real_vcan0(tmp_path):
    _require_runner()
    expected = _collected_here()
    assert expected, f"no socketcan tests collected in {SOCKETCAN_TESTS}"
    junit = tmp_path / "socketcan.xml"
    pytest_args = ["-m", "pytest", "-m", "socketcan", SOCKETCAN_TESTS, "-q"]
    pytest_args += ["-p", "no:cacheprovider", f"--junitxml={junit}"]
    proc = _run(["--rw", str(tmp_path), "--", sys.executable, *pytest_args])
    output = f"--- stdout ---\n{proc.stdout[-6000:]}\n--- stderr ---\n{proc.stderr[-4000:]}"
    assert proc.returncode == 0, output

    counts = _summary_counts(proc.stdout)
    assert counts.get("passed") == len(expected), (counts, expected, output)
    for bad in ("skipped", "failed", "error", "xfailed", "xpassed", "deselected"):
        assert counts.get(bad, 0) == 0, (counts, output)

    suite = ET.parse(junit).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    assert int(suite.get("tests")) == len(expected)
    assert int(suite.get("skipped")) == int(suite.get("failures")) == 0
    assert int(suite.get("errors")) == 0


def test_vm_cache_lives_in_the_user_cache_dir_not_the_checkout(monkeypatch, tmp_path):
    monkeypatch.delenv(vmrun.CACHE_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert vmrun.default_cache_dir() == (tmp_path / "xdg" / "nearcubic" / "vm").resolve()
    # The XDG spec: a relative XDG_CACHE_HOME is invalid and ignored (~/.cache instead).
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/dir")
    assert vmrun.default_cache_dir() == (Path.home() / ".cache" / "nearcubic" / "vm").resolve()
    assert REPO not in vmrun.default_cache_dir().parents
    monkeypatch.setenv(vmrun.CACHE_DIR_ENV, str(tmp_path / "explicit"))
    assert vmrun.default_cache_dir() == (tmp_path / "explicit").resolve()


def test_import_closure_is_what_the_suite_reads_not_the_whole_installation():
    roots = vmrun.default_image_dirs()
    files = vmrun.import_closure(roots)
    assert files == sorted(set(files))
    assert all(any(r in f.parents for r in roots) for f in files), "only files under the roots"
    assert all(f.is_file() or f.is_symlink() for f in files)
    # Imported when the suite is collected: python-can, cantools, numpy, pytest, the stdlib.
    for name in ("can", "cantools", "numpy", "_pytest", "json"):
        assert _module_file(name) in files, name
    assert _module_file("can.interfaces.socketcan.socketcan") in files
    # Compiled bytecode and extension modules with the libraries they load (/proc/self/maps).
    assert any(f.suffix == ".pyc" and "numpy" in f.parts for f in files)
    assert any(f.name.startswith("_multiarray_umath") for f in files)
    wheel_libs = _module_file("numpy").parents[1] / "numpy.libs"  # OpenBLAS of the wheel
    if wheel_libs.is_dir():
        assert any(wheel_libs in f.parents for f in files)
    # Installed dependencies of the project the socketcan suite never imports stay out.
    for name in ("cv2", "matplotlib"):
        package_dir = _module_file(name).parent
        assert not any(package_dir in f.parents for f in files), name
    assert sum(f.lstat().st_size for f in files) < sum(
        f.stat().st_size for r in roots for f in r.rglob("*") if f.is_file() and not f.is_symlink()
    )


def _need_mksquashfs() -> None:
    if vmrun._which("mksquashfs") is None:
        reason = "mksquashfs (squashfs-tools) is not installed"
        if _in_ci():
            pytest.fail(f"CI must test the VM snapshot: {reason}")
        pytest.skip(reason)


def _listing(image: Path) -> list[str]:
    unsquashfs = vmrun._which("unsquashfs")
    proc = subprocess.run(
        [unsquashfs, "-lc", "-d", "", str(image)], capture_output=True, text=True, check=True
    )
    return sorted(ln for ln in proc.stdout.splitlines() if ln.startswith("/"))


def test_closure_image_holds_the_files_at_their_paths_and_is_reused(tmp_path):
    _need_mksquashfs()
    tree = tmp_path / "prefix" / "lib"
    tree.mkdir(parents=True)
    (tree / "a.py").write_text("A = 1\n")
    (tree / "b.so").write_bytes(b"\x7fELF" + bytes(1000))
    (tree / "c.py").symlink_to("a.py")
    files = sorted(tree.iterdir())
    cache = tmp_path / "cache"
    image = vmrun.closure_image(cache, files)
    assert image.suffix == ".squashfs" and image.parent == cache / "images"
    assert _listing(image) == sorted(str(f) for f in files)
    assert sorted(p.name for p in (cache / "images").iterdir()) == [image.name]  # no leftovers
    built = image.stat().st_mtime_ns
    assert vmrun.closure_image(cache, files) == image
    assert image.stat().st_mtime_ns == built, "an unchanged file list reuses the image"

    (tree / "a.py").write_text("A = 2  # changed\n")
    newer = vmrun.closure_image(cache, files)
    assert newer != image and not image.exists(), "a changed file makes a new image"
    assert sorted(p.name for p in (cache / "images").iterdir()) == [newer.name]


def test_closure_image_creation_is_atomic(tmp_path, monkeypatch):
    _need_mksquashfs()
    (tmp_path / "x.py").write_text("X = 1\n")
    files = [tmp_path / "x.py"]
    cache = tmp_path / "cache"
    kept = vmrun.closure_image(cache, files)
    (tmp_path / "x.py").write_text("X = 2\n")
    # mksquashfs fails (an option it rejects): no half-made image, no staging tree, and the
    # previous image is still there for the next run.
    monkeypatch.setattr(vmrun, "SQUASHFS_OPTIONS", ("-comp", "no-such-compressor"))
    with pytest.raises(vmrun.VmUnavailableError, match="no-such-compressor"):
        vmrun.closure_image(cache, files)
    assert [p.name for p in (cache / "images").iterdir()] == [kept.name]


def test_numba_cache_is_warmed_for_the_guests_cpu(tmp_path):
    # The guest's emulated CPU is not the host's: both compile for numba's generic target into
    # one cache that the host fills before the boot (else the guest compiles every kernel under
    # TCG: the live pipeline missed its 120 s start-up limit in CI).
    env = vmrun.warm_numba_cache(tmp_path, REPO)
    assert env["NUMBA_CPU_NAME"] == "generic"
    cache = Path(env["NUMBA_CACHE_DIR"])
    assert cache.parent == tmp_path
    index = list(cache.rglob("*.nbi"))  # one index per compiled function's source
    assert any("_block_kernels" in p.name for p in index), index
    assert any(p.name.startswith("_kernels.") for p in index), index  # spline evaluation
    assert "NUMBA_CPU_NAME" in vmrun._guest_env(env)
