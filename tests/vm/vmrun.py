#!/usr/bin/env python3
"""Run a command on a machine that has a real kernel ``vcan0``.

Usage::

    python tests/vm/vmrun.py [options] [--] CMD [ARG...]

If this host already has ``vcan0`` (or, as root, can create it with ``modprobe vcan`` and
``ip link add dev vcan0 type vcan``), CMD runs directly here. Otherwise a throwaway Linux kernel
is booted under QEMU (TCG, no KVM, no network) and CMD runs inside it:

* the guest's root is this host's ``/``, shared read-only over virtio-9p and covered by a
  tmpfs overlay, so the guest sees the same files, the same Python and the same installed
  packages, may write anywhere, and every write is thrown away when the VM stops;
* ``vcan0`` exists in the guest (MTU 72, so CAN FD frames pass) and is up;
* CMD runs as root in the current directory with this process's environment (plus
  ``NEARCUBIC_IN_VM=1``), stdin from ``/dev/null``; its stdout and stderr are streamed here as
  they are written, and this script exits with CMD's exit code;
* ``--rw DIR`` shares host directory DIR read-write at the same path, to get files out.

The kernel (Debian's current ``linux-image-amd64``), its modules and a busybox initramfs are
prepared once in a cache directory outside the checkout: ``$XDG_CACHE_HOME/nearcubic/vm``
(default ``~/.cache/nearcubic/vm``; override with ``NEARCUBIC_VM_DIR`` or ``--cache-dir``).
Only what a boot needs is kept there: the kernel image and the initramfs (the few modules the
guest loads; 14 MB together), and one compressed read-only snapshot (squashfs, zstd) of just
the files of the running Python installation that the socketcan suite reads -- found by
tracing ``pytest --collect-only tests/socketcan`` on the host in a subprocess (audit hook on
every open, every imported module, every mapped shared library), ~200 MB rather than the
whole installation's 2.7 GB. It is rebuilt, not added to, when any of those files changes;
the downloaded ``.deb`` is deleted once unpacked. In the guest the snapshot is a lower layer
of the root overlay above the 9p share of ``/``, so a file it lacks (a module imported only
at run time, say) is still read, over 9p, only more slowly. ``--no-image`` (env
``NEARCUBIC_VM_NO_IMAGE=1``) skips the snapshot at the price of slower imports over 9p;
``--clean`` deletes the cache.
Missing Debian packages (``qemu-system-x86``, ``busybox-static``, ``kmod``,
``squashfs-tools``) are installed with ``apt-get`` when running as root.

Exit codes besides CMD's own: 124 when the hard time limit (``--timeout``, default 20 min,
env ``NEARCUBIC_VM_TIMEOUT``) killed the VM, 125 when the VM could not be prepared or started
or ended without reporting CMD's exit code.

Only the standard library is used, so any Python >= 3.9 can run this script.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import json
import lzma
import os
import re
import shlex
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]

CACHE_DIR_ENV = "NEARCUBIC_VM_DIR"
TIMEOUT_ENV = "NEARCUBIC_VM_TIMEOUT"
MEMORY_ENV = "NEARCUBIC_VM_MEMORY_MIB"
FORCE_VM_ENV = "NEARCUBIC_VM_FORCE"
NO_APT_ENV = "NEARCUBIC_VM_NO_APT"
NO_IMAGE_ENV = "NEARCUBIC_VM_NO_IMAGE"
IN_VM_ENV = "NEARCUBIC_IN_VM"

# A hung guest must not eat CI's 90 minutes; a full socketcan suite takes a few minutes.
DEFAULT_TIMEOUT_S = 20 * 60
# numpy/scipy/pytest plus a tmpfs overlay that holds every file the guest writes.
DEFAULT_MEMORY_MIB = 3072
VM_CPUS = 2
# How often the host copies the guest's output files to its own stdout/stderr.
POLL_INTERVAL_S = 0.1

EXIT_TIMEOUT = 124  # as timeout(1)
EXIT_VM_FAILURE = 125  # as `docker run`: the runner failed, not the command

APT_PACKAGES = ("qemu-system-x86", "busybox-static", "kmod", "squashfs-tools")
KERNEL_META_PACKAGE = "linux-image-amd64"
# Guest kernel modules; their dependencies are added in load order from modules.dep.
REQUIRED_MODULES = ("virtio_pci", "9pnet_virtio", "9p", "can", "can_raw", "can_bcm", "vcan")
# Loaded when present: overlay makes the whole root writable (else only tmpfs dirs are),
# virtio-rng seeds the guest's entropy pool from the host.
# virtio_blk and squashfs read the snapshot of the Python files the tests use.
OPTIONAL_MODULES = ("overlay", "virtio_rng", "virtio_blk", "squashfs")

QEMU = "qemu-system-x86_64"
# Only used in the guest's serial log; anything that names the VM when debugging.
GUEST_HOSTNAME = "nearcubic-vm"
# virtio-9p carries at most 128 pages per request on these kernels; bigger messages = fewer
# round trips through the (slow, emulated) virtqueue.
NINEP_MSIZE = 262144

# Host variables that point at host-only resources and mean nothing in the guest.
ENV_DROP = frozenset(
    {
        "_",
        "OLDPWD",
        "PWD",
        "SHLVL",
        "DISPLAY",
        "WAYLAND_DISPLAY",
        "XAUTHORITY",
        "DBUS_SESSION_BUS_ADDRESS",
        "XDG_RUNTIME_DIR",
        "SSH_AUTH_SOCK",
        "SSH_AGENT_PID",
        "GPG_AGENT_INFO",
        "TMUX",
        "TMUX_PANE",
    }
)

INIT_SCRIPT = r"""#!/bin/busybox sh
# PID 1 of the throwaway VM made by tests/vm/vmrun.py. Everything it prints goes to the serial
# console, which the host keeps in console.log of the run directory.
/bin/busybox mkdir -p /sbin /usr/bin /usr/sbin
/bin/busybox --install -s
export PATH=/bin:/sbin:/usr/bin:/usr/sbin

stop() { sync; poweroff -f; sleep 5; }
die() {
    echo "vmrun-init: $*"
    if grep -q " /io " /proc/mounts 2>/dev/null; then echo "$*" >> /io/init_error; fi
    stop
}

mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev

while read -r name need; do
    if ! insmod "/modules/$name.ko"; then
        [ "$need" = required ] && die "insmod $name failed"
        echo "vmrun-init: optional module $name not loaded"
    fi
done < /modules/order

NINEP="trans=virtio,version=9p2000.L,msize=@MSIZE@"
mount -t 9p -o "$NINEP" vmio /io || die "cannot mount the run directory (tag vmio)"
. /io/guest.conf || die "cannot read guest.conf"
echo "$(cut -d' ' -f1 /proc/uptime)" > /io/uptime_at_io

# cache=loose: the host's files do not change under a test run, and caching them in the guest
# saves a slow 9p round trip per stat/read (Python imports do thousands).
mount -t 9p -o "$NINEP,ro,cache=loose" hostroot /lower || die "cannot mount the host root"
# Each image holds some of the host's files at their own paths (the Python files the tests
# read); stacked above the 9p share, it answers for those and every other file falls through
# to the share (overlayfs: the leftmost lower layer is the top one).
LOWER=/lower
for entry in $IMAGES; do
    dev="${entry%%=*}"
    fstype="${entry#*=}"
    mkdir -p "/images/$dev" && mount -t "$fstype" -o ro "/dev/$dev" "/images/$dev" \
        && LOWER="/images/$dev:$LOWER" \
        || echo "vmrun-init: image /dev/$dev not mounted; its files come over 9p"
done
if grep -qw overlay /proc/filesystems \
    && mount -t tmpfs -o mode=0755 rw /rw \
    && mkdir /rw/upper /rw/work \
    && mount -t overlay -o "lowerdir=$LOWER,upperdir=/rw/upper,workdir=/rw/work" overlay /newroot
then
    echo "vmrun-init: root is the host's / under a tmpfs overlay (lower layers $LOWER)"
else
    # Without overlayfs the snapshot cannot sit above the share: everything comes over 9p.
    echo "vmrun-init: no overlay; root is the host's / read-only with tmpfs /tmp /var/tmp /run"
    mount -o bind /lower /newroot || die "cannot bind the host root"
    mount -t tmpfs -o mode=1777 vartmp /newroot/var/tmp || die "cannot mount /var/tmp"
    mount -t tmpfs -o mode=0755 run /newroot/run || die "cannot mount /run"
fi

mount -t proc proc /newroot/proc || die "cannot mount /proc"
mount -t sysfs sys /newroot/sys || die "cannot mount /sys"
mount -t devtmpfs dev /newroot/dev || die "cannot mount /dev"
mkdir -p /newroot/dev/pts /newroot/dev/shm
mount -t devpts devpts /newroot/dev/pts || die "cannot mount /dev/pts"
# A working directory under /tmp or /dev/shm (say, a CI clone there) would be hidden by the
# fresh tmpfs mounted below: bind it aside first and move it back on top afterwards.
case "$WORK_DIR" in
    /tmp/*|/dev/shm/*)
        mkdir -p /stage && mount -o bind "/newroot$WORK_DIR" /stage \
            || die "cannot keep the working directory $WORK_DIR" ;;
esac
# multiprocessing's semaphores live in /dev/shm.
mount -t tmpfs -o mode=1777 shm /newroot/dev/shm || die "cannot mount /dev/shm"
mount -t tmpfs -o mode=1777 tmp /newroot/tmp || die "cannot mount /tmp"
if grep -q " /stage " /proc/mounts; then
    mkdir -p "/newroot$WORK_DIR" && mount -o move /stage "/newroot$WORK_DIR" \
        || die "cannot restore the working directory $WORK_DIR"
fi

mkdir -p "/newroot$IO_PATH" && mount -o bind /io "/newroot$IO_PATH" \
    || die "cannot bind the run directory at $IO_PATH"
for entry in $RW_MOUNTS; do
    tag="${entry%%=*}"
    dir="${entry#*=}"
    mkdir -p "/newroot$dir" && mount -t 9p -o "$NINEP" "$tag" "/newroot$dir" \
        || die "cannot mount --rw directory $dir (tag $tag)"
done

hostname "@HOSTNAME@"
ip link set lo up || die "cannot bring up lo"
ip link add dev vcan0 type vcan || die "cannot create vcan0"
# MTU 72 = CANFD_MTU, so the interface carries CAN FD frames as well as classic ones.
ip link set vcan0 mtu 72 || die "cannot set the vcan0 MTU"
ip link set up vcan0 || die "cannot bring up vcan0"

echo "$(cut -d' ' -f1 /proc/uptime)" > /io/uptime_at_start
chroot /newroot /bin/sh "$IO_PATH/cmd.sh" < /dev/null > /io/stdout 2> /io/stderr
rc=$?
echo "$(cut -d' ' -f1 /proc/uptime)" > /io/uptime_at_end
echo "$rc" > /io/rc.tmp && mv /io/rc.tmp /io/rc
stop
"""


class VmUnavailableError(RuntimeError):
    """The VM cannot be prepared or started on this host (missing tools, no apt, ...)."""


def log(message: str) -> None:
    print(f"vmrun: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# Host tools


def _sbin_path() -> str:
    """PATH plus the sbin directories, where depmod, modprobe and ip live."""
    extra = ["/usr/local/sbin", "/usr/sbin", "/sbin"]
    return os.pathsep.join([os.environ.get("PATH", ""), *extra])


def _which(name: str) -> str | None:
    return shutil.which(name, path=_sbin_path())


def _is_static_elf(path: Path) -> bool:
    """True if ``path`` is an ELF executable without a program interpreter (PT_INTERP)."""
    pt_interp = 3
    with open(path, "rb") as f:
        ident = f.read(16)
        if ident[:4] != b"\x7fELF" or ident[4] != 2:  # 64-bit ELF only (x86_64 host)
            return False
        endian = "<" if ident[5] == 1 else ">"
        f.seek(0x20)
        (phoff,) = struct.unpack(endian + "Q", f.read(8))
        f.seek(0x36)
        phentsize, phnum = struct.unpack(endian + "HH", f.read(4))
        for i in range(phnum):
            f.seek(phoff + i * phentsize)
            (p_type,) = struct.unpack(endian + "I", f.read(4))
            if p_type == pt_interp:
                return False
    return True


def _static_busybox() -> Path | None:
    for candidate in ("/bin/busybox", "/usr/bin/busybox", _which("busybox")):
        if candidate and Path(candidate).is_file() and _is_static_elf(Path(candidate)):
            return Path(candidate)
    return None


def _missing_tools() -> list[str]:
    missing = []
    if _which(QEMU) is None:
        missing.append("qemu-system-x86")
    if _static_busybox() is None:
        missing.append("busybox-static")
    if _which("depmod") is None:
        missing.append("kmod")
    if _which("mksquashfs") is None:
        missing.append("squashfs-tools")
    if _which("dpkg-deb") is None or _which("apt-get") is None:
        missing.append("dpkg/apt (a Debian-based host)")
    return missing


def _apt_allowed() -> tuple[bool, str]:
    if os.environ.get(NO_APT_ENV):
        return False, f"{NO_APT_ENV} is set"
    if _which("apt-get") is None:
        return False, "apt-get is not available"
    if os.geteuid() != 0:
        return False, "not running as root"
    return True, ""


def _apt_get(*args: str) -> None:
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    cmd = ["apt-get", "-q", *args]
    log("running " + shlex.join(cmd))
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise VmUnavailableError(
            f"`{shlex.join(cmd)}` failed with exit code {proc.returncode}:\n"
            f"{proc.stdout[-2000:]}{proc.stderr[-2000:]}"
        )


def ensure_host_tools() -> None:
    """Install the Debian packages the VM needs, if any is missing.

    Raises
    ------
    VmUnavailableError
        If a package is missing and cannot be installed here.
    """
    if os.uname().machine != "x86_64":
        raise VmUnavailableError(f"Only x86_64 hosts are supported, got {os.uname().machine}")
    missing = _missing_tools()
    if not missing:
        return
    allowed, why_not = _apt_allowed()
    if not allowed:
        raise VmUnavailableError(
            f"Missing {', '.join(missing)} and cannot install them ({why_not}); "
            f"install with: apt-get install -y {' '.join(APT_PACKAGES)}"
        )
    _apt_get("update")
    _apt_get("install", "-y", "--no-install-recommends", *APT_PACKAGES)
    still_missing = _missing_tools()
    if still_missing:
        raise VmUnavailableError(f"Still missing after apt-get install: {', '.join(still_missing)}")


# --------------------------------------------------------------------------------------------
# Kernel, modules, initramfs


def _resolve_kernel_package() -> str:
    """The versioned kernel package that ``linux-image-amd64`` currently depends on."""

    def depends() -> list[str]:
        proc = subprocess.run(
            ["apt-cache", "depends", KERNEL_META_PACKAGE],
            capture_output=True,
            text=True,
            check=False,
        )
        return re.findall(r"Depends:\s*(linux-image-\S+)", proc.stdout)

    names = depends()
    if not names:
        allowed, why_not = _apt_allowed()
        if not allowed:
            raise VmUnavailableError(
                f"`apt-cache depends {KERNEL_META_PACKAGE}` names no kernel package and "
                f"apt-get update is not possible ({why_not})"
            )
        _apt_get("update")
        names = depends()
    if not names:
        raise VmUnavailableError(
            f"`apt-cache depends {KERNEL_META_PACKAGE}` names no linux-image-* package"
        )
    return names[0]


def _module_name(path: str) -> str:
    """Kernel module name of a modules.dep path: ``kernel/net/can/can-raw.ko`` -> ``can_raw``."""
    base = path.rsplit("/", 1)[-1]
    base = re.sub(r"\.ko(\.(xz|gz|zst))?$", "", base)
    return base.replace("-", "_")


def module_load_order(
    modules_dep: str, builtin: Iterable[str], wanted: Sequence[str]
) -> list[tuple[str, str]]:
    """Order in which to insmod ``wanted`` modules and their dependencies.

    Parameters
    ----------
    modules_dep : str
        Text of ``modules.dep`` as written by depmod.
    builtin : iterable of str
        Module names (normalised, ``_`` not ``-``) built into the kernel; skipped.
    wanted : sequence of str
        Module names to load.

    Returns
    -------
    list of (name, relative path)
        Each module after all of its dependencies, each once.
    """
    deps: dict[str, tuple[str, list[str]]] = {}
    for line in modules_dep.splitlines():
        if ":" not in line:
            continue
        path, rest = line.split(":", 1)
        deps[_module_name(path)] = (path, [_module_name(d) for d in rest.split()])
    builtin = set(builtin)
    order: list[tuple[str, str]] = []
    done: set[str] = set()

    def visit(name: str, chain: tuple[str, ...]) -> None:
        if name in done or name in builtin:
            return
        if name in chain:
            raise ValueError(f"Expected acyclic module dependencies, got cycle {(*chain, name)}")
        if name not in deps:
            raise KeyError(f"Module {name!r} is neither in modules.dep nor built in")
        path, requires = deps[name]
        for dep in requires:
            visit(dep, (*chain, name))
        done.add(name)
        order.append((name, path))

    for name in wanted:
        visit(name.replace("-", "_"), ())
    return order


def _read_module(path: Path) -> bytes:
    data = path.read_bytes()
    if path.suffix == ".xz":
        return lzma.decompress(data)
    if path.suffix == ".gz":
        import gzip

        return gzip.decompress(data)
    if path.suffix == ".zst":
        zstd = _which("zstd")
        if zstd is None:
            raise VmUnavailableError(f"{path} is zstd-compressed and zstd is not installed")
        return subprocess.run([zstd, "-dc", str(path)], capture_output=True, check=True).stdout
    return data


class CpioWriter:
    """Minimal writer of the ``newc`` cpio format that the kernel unpacks as initramfs.

    Written by hand (not with cpio(1)) so that device nodes such as ``/dev/console`` can be
    put in the archive without creating them on the host, and so no extra package is needed.
    """

    def __init__(self) -> None:
        self._chunks: list[bytes] = []
        self._ino = 1

    def _entry(self, name: str, mode: int, data: bytes = b"", rdev: tuple[int, int] = (0, 0)):
        encoded = name.encode() + b"\0"
        fields = [self._ino, mode, 0, 0, 1, 0, len(data), 0, 0, rdev[0], rdev[1], len(encoded), 0]
        self._ino += 1
        header = b"070701" + b"".join(b"%08X" % v for v in fields)
        chunk = header + encoded
        chunk += b"\0" * (-len(chunk) % 4)
        chunk += data + b"\0" * (-len(data) % 4)
        self._chunks.append(chunk)

    def directory(self, name: str) -> None:
        self._entry(name, 0o040755)

    def file(self, name: str, data: bytes, executable: bool = False) -> None:
        self._entry(name, 0o100755 if executable else 0o100644, data)

    def char_device(self, name: str, major: int, minor: int) -> None:
        self._entry(name, 0o020600, rdev=(major, minor))

    def getvalue(self) -> bytes:
        self._entry("TRAILER!!!", 0)
        return b"".join(self._chunks)


def _builder_digest() -> str:
    """Changes whenever anything that goes into the initramfs changes."""
    h = hashlib.sha256()
    for part in (INIT_SCRIPT, repr(REQUIRED_MODULES), repr(OPTIONAL_MODULES), str(NINEP_MSIZE)):
        h.update(part.encode())
    h.update(b"layout-1")
    return h.hexdigest()[:16]


def _build_initramfs(unpacked: Path, busybox: Path) -> tuple[bytes, Path, str]:
    """Initramfs bytes, path of vmlinuz and kernel release from an unpacked kernel package."""
    vmlinuzes = sorted((unpacked / "boot").glob("vmlinuz-*"))
    if len(vmlinuzes) != 1:
        raise VmUnavailableError(
            f"Expected one boot/vmlinuz-* in the kernel package, got {vmlinuzes}"
        )
    release = vmlinuzes[0].name[len("vmlinuz-") :]
    lib = unpacked / "lib"
    if (
        not (lib / "modules" / release).is_dir()
        and (unpacked / "usr/lib/modules" / release).is_dir()
    ):
        lib.symlink_to("usr/lib")  # merged-/usr package; depmod -b looks under lib/modules
    moddir = lib / "modules" / release
    subprocess.run(
        [_which("depmod") or "depmod", "-b", str(unpacked), release],
        check=True,
        capture_output=True,
    )
    builtin_file = moddir / "modules.builtin"
    builtin = (
        [_module_name(p) for p in builtin_file.read_text().split()] if builtin_file.exists() else []
    )
    dep_text = (moddir / "modules.dep").read_text()
    required = module_load_order(dep_text, builtin, REQUIRED_MODULES)
    optional = []
    for name in OPTIONAL_MODULES:
        try:
            optional += module_load_order(dep_text, builtin, [name])
        except KeyError:
            log(f"optional module {name} is not in this kernel; skipped")

    cpio = CpioWriter()
    for d in (
        "bin",
        "dev",
        "proc",
        "sys",
        "io",
        "lower",
        "rw",
        "newroot",
        "tmp",
        "modules",
        "images",
    ):
        cpio.directory(d)
    cpio.char_device("dev/console", 5, 1)
    cpio.char_device("dev/null", 1, 3)
    cpio.file("bin/busybox", busybox.read_bytes(), executable=True)
    init = INIT_SCRIPT.replace("@MSIZE@", str(NINEP_MSIZE)).replace("@HOSTNAME@", GUEST_HOSTNAME)
    cpio.file("init", init.encode(), executable=True)
    order_lines = []
    seen = set()
    for need, entries in (("required", required), ("optional", optional)):
        for name, rel in entries:
            if name in seen:
                continue
            seen.add(name)
            cpio.file(f"modules/{name}.ko", _read_module(moddir / rel))
            order_lines.append(f"{name} {need}\n")
    cpio.file("modules/order", "".join(order_lines).encode())
    return cpio.getvalue(), vmlinuzes[0], release


def default_cache_dir() -> Path:
    """``$NEARCUBIC_VM_DIR``, else ``$XDG_CACHE_HOME/nearcubic/vm`` (XDG base directory spec:
    ``~/.cache`` when unset or not absolute); never inside the checkout."""
    explicit = os.environ.get(CACHE_DIR_ENV)
    if explicit:
        return Path(explicit).resolve()
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return (base / "nearcubic" / "vm").resolve()


def _note_legacy_cache(cache_dir: Path) -> None:
    """Earlier versions cached in ``.vm/`` of the checkout (GBs); say it can go."""
    legacy = REPO_ROOT / ".vm"
    if legacy.is_dir() and legacy.resolve() != cache_dir:
        log(f"note: {legacy} is an old VM cache, no longer used; delete it with rm -rf {legacy}")


@contextlib.contextmanager
def _locked(cache_dir: Path):
    cache_dir.mkdir(parents=True, exist_ok=True)
    with open(cache_dir / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def prepare(cache_dir: Path, rebuild: bool = False) -> dict:
    """Make sure the kernel and initramfs are in ``cache_dir``; return the build record.

    Idempotent: a build made by the same version of this script is reused without touching
    apt. The record (``build.json``) holds ``vmlinuz``, ``initramfs``, ``kernel_package``,
    ``kernel_release``.
    """
    ensure_host_tools()
    stamp = cache_dir / "build.json"
    with _locked(cache_dir):
        if stamp.exists() and not rebuild:
            record = json.loads(stamp.read_text())
            if (
                record.get("builder") == _builder_digest()
                and Path(record["vmlinuz"]).is_file()
                and Path(record["initramfs"]).is_file()
            ):
                return record
        started = time.monotonic()
        package = _resolve_kernel_package()
        debdir = cache_dir / "deb"
        debdir.mkdir(exist_ok=True)
        debs = sorted(debdir.glob(f"{package}_*.deb"))
        if not debs:
            for old in debdir.glob("*.deb"):
                old.unlink()
            log(f"downloading {package}")
            proc = subprocess.run(
                ["apt-get", "download", package],
                cwd=debdir,
                capture_output=True,
                text=True,
                check=False,
            )
            debs = sorted(debdir.glob(f"{package}_*.deb"))
            if proc.returncode != 0 or not debs:
                raise VmUnavailableError(
                    f"`apt-get download {package}` failed ({proc.returncode}): "
                    f"{proc.stderr[-2000:]}"
                )
        with tempfile.TemporaryDirectory(dir=cache_dir, prefix="unpack-") as tmp:
            unpacked = Path(tmp)
            subprocess.run(["dpkg-deb", "-x", str(debs[-1]), tmp], check=True)
            busybox = _static_busybox()
            assert busybox is not None  # ensured by ensure_host_tools
            initramfs, vmlinuz_src, release = _build_initramfs(unpacked, busybox)
            vmlinuz = cache_dir / "vmlinuz"
            shutil.copyfile(vmlinuz_src, vmlinuz)
        initramfs_path = cache_dir / "initramfs.cpio"
        initramfs_path.write_bytes(initramfs)
        # The boot needs only vmlinuz and the initramfs: the .deb (~100 MB) goes.
        shutil.rmtree(debdir, ignore_errors=True)
        record = {
            "builder": _builder_digest(),
            "kernel_package": package,
            "kernel_release": release,
            "vmlinuz": str(vmlinuz),
            "initramfs": str(initramfs_path),
        }
        stamp.write_text(json.dumps(record, indent=2) + "\n")
        log(f"prepared {package} in {cache_dir} in {time.monotonic() - started:.1f} s")
        return record


# --------------------------------------------------------------------------------------------
# The Python snapshot: only the files the socketcan suite reads

# Only for the size in the log line: files rounded up to whole blocks.
IMAGE_BLOCK = 4096
# Bumped when what goes into an image changes, so that older images are not reused.
IMAGE_LAYOUT = "closure-1"
SYMLINK_HOPS_MAX = 40
# zstd level 3: 195 MiB in 9 s here; the default level 15 saves 14 % more (168 MiB) but
# takes 175 s, lz4 is 2 s but 275 MiB, uncompressed ext4 587 MiB (measured on this suite).
SQUASHFS_OPTIONS = ("-comp", "zstd", "-Xcompression-level", "3", "-no-xattrs")
# What the image is cut to: the files this pytest run reads on the host (collection imports
# every test module and, through them, nearcubic, python-can, numpy, scipy, numba...).
CLOSURE_PYTEST_ARGS = (
    "--collect-only", "-q", "-p", "no:cacheprovider", "-m", "socketcan", "tests/socketcan",
)  # fmt: skip
# Imported by the tests only while they run (collection does not reach them); a module left
# out is not an error, only read over 9p in the guest.
CLOSURE_RUNTIME_MODULES = (
    "can.interfaces.socketcan",
    "can.interfaces.virtual",
    "multiprocessing.popen_fork",
    "multiprocessing.popen_spawn_posix",
    "multiprocessing.resource_tracker",
    "multiprocessing.synchronize",
    "multiprocessing.queues",
    "multiprocessing.connection",
    "concurrent.futures.process",
    "concurrent.futures.thread",
    "xml.etree.ElementTree",
    "_pytest.junitxml",
)

# Runs in a subprocess of the Python to be imaged. Prints, as JSON, every file it opened
# (audit hook: source, bytecode, metadata, data files), every module's file and bytecode,
# and every file mapped into the process (extension modules and the libraries they load).
CLOSURE_SCRIPT = r"""
import importlib, importlib.util, json, os, sys
opened = set()
def _hook(event, args):
    if event == "open" and isinstance(args[0], (str, bytes)):
        opened.add(os.path.abspath(os.fsdecode(args[0])))
sys.addaudithook(_hook)
out, modules, pytest_args = sys.argv[1], sys.argv[2].split(","), sys.argv[3:]
import pytest
code = pytest.main(pytest_args)
for name in modules:
    try:
        importlib.import_module(name)
    except Exception:
        pass
files = set(opened)
for module in list(sys.modules.values()):
    path = getattr(module, "__file__", None)
    if isinstance(path, str):
        files.add(os.path.abspath(path))
        if path.endswith(".py"):
            files.add(importlib.util.cache_from_source(path))
with open("/proc/self/maps") as maps:
    for line in maps:
        fields = line.split(None, 5)
        if len(fields) == 6 and fields[5].startswith("/"):
            files.add(fields[5].strip())
files.update([sys.executable, os.path.realpath(sys.executable)])
with open(out, "w") as f:
    json.dump({"exit_code": int(code), "files": sorted(files)}, f)
"""


def import_closure(
    roots: Sequence[Path],
    *,
    cwd: Path = REPO_ROOT,
    pytest_args: Sequence[str] = CLOSURE_PYTEST_ARGS,
    runtime_modules: Sequence[str] = CLOSURE_RUNTIME_MODULES,
    python: str = sys.executable,
) -> list[Path]:
    """Files under ``roots`` that ``python -m pytest *pytest_args`` reads, found by running it.

    Parameters
    ----------
    roots : sequence of Path
        Directories whose files are kept (the Python installation); files elsewhere, such as
        the checkout's own, are dropped.
    cwd : Path
        Where pytest runs (the repository root).
    pytest_args : sequence of str
        The pytest run to trace; ``--collect-only`` imports every test module.
    runtime_modules : sequence of str
        Modules imported after the run as well: those the tests import only while running.
    python : str
        The interpreter to trace, the one the guest runs.

    Returns
    -------
    list of Path
        Sorted existing files and symlinks under ``roots`` (symlinks along the way to a file,
        such as ``bin/python`` -> ``python3.11``, and their targets included).

    Raises
    ------
    VmUnavailableError
        If the traced run fails (pytest exit code other than 0, or no output).
    """
    roots = [Path(r).resolve() for r in roots]
    with tempfile.TemporaryDirectory(prefix="vmrun-closure-") as tmp:
        out = Path(tmp) / "closure.json"
        cmd = [python, "-c", CLOSURE_SCRIPT, str(out), ",".join(runtime_modules), *pytest_args]
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
        if proc.returncode != 0 or not out.exists():
            raise VmUnavailableError(
                f"Expected the traced run `pytest {shlex.join(pytest_args)}` in {cwd} to exit "
                f"with 0, got {proc.returncode}:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}"
            )
        listed = json.loads(out.read_text())["files"]
    kept: set[Path] = set()
    for name in listed:
        path = Path(name)
        # Every symlink on the way (a venv's bin/python, lib64 -> lib) is kept with its target;
        # the hop limit is the kernel's (ELOOP), for a cycle of links.
        for _hop in range(SYMLINK_HOPS_MAX):
            if not path.is_symlink():
                break
            if any(r == path or r in path.parents for r in roots):
                kept.add(path)
            path = (path.parent / os.readlink(path)).absolute()
        else:
            continue
        if path.is_file() and any(r in path.parents for r in roots):
            kept.add(Path(os.path.normpath(path)))
    return sorted(kept)


# What, when changed, may change the traced file list: the installation's import
# directories (installing or removing a package changes their listing) and the checkout's
# Python files.
CLOSURE_SOURCE_DIRS = ("fusion", "ingest", "replay", "nearcubic", "tests")


def _closure_fingerprint(roots: Sequence[Path]) -> str:
    h = hashlib.sha256(f"{IMAGE_LAYOUT}\0{sys.executable}\0{roots}".encode())
    watched = [Path(p) for p in sys.path if p and any(r in Path(p).parents for r in roots)]
    for d in sorted({p.resolve() for p in watched if p.is_dir()}):
        h.update(f"{d}\0{d.stat().st_mtime_ns}\n".encode())
    for name in CLOSURE_SOURCE_DIRS:
        for path in sorted((REPO_ROOT / name).rglob("*.py")):
            st = path.stat()
            h.update(f"{path}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def cached_import_closure(cache_dir: Path, roots: Sequence[Path]) -> list[Path]:
    """:func:`import_closure`, traced again only when a package or the checkout changed.

    The list is kept in ``closure.json`` of the cache with a fingerprint of what it depends
    on; the image's own digest still covers every listed file's size and mtime.
    """
    roots = [Path(r).resolve() for r in roots]
    record_path = cache_dir / "closure.json"
    fingerprint = _closure_fingerprint(roots)
    with contextlib.suppress(OSError, ValueError, KeyError):
        record = json.loads(record_path.read_text())
        if record["fingerprint"] == fingerprint:
            return [Path(f) for f in record["files"]]
    started = time.monotonic()
    files = import_closure(roots)
    log(f"traced the files the suite reads: {len(files)} in {time.monotonic() - started:.1f} s")
    partial = record_path.with_suffix(".partial")
    partial.write_text(json.dumps({"fingerprint": fingerprint, "files": [str(f) for f in files]}))
    partial.rename(record_path)
    return files


def _files_digest(files: Sequence[Path]) -> tuple[str, int]:
    """Digest of every file's path, type, size, mtime and link target; their size in blocks."""
    h = hashlib.sha256(IMAGE_LAYOUT.encode())
    total = 0
    for path in files:
        st = os.lstat(path)
        total += -(-st.st_size // IMAGE_BLOCK) * IMAGE_BLOCK + IMAGE_BLOCK
        link = os.readlink(path) if path.is_symlink() else ""
        h.update(f"{path}\0{st.st_mode}\0{st.st_size}\0{st.st_mtime_ns}\0{link}\n".encode())
    return h.hexdigest()[:16], total


def _stage(files: Sequence[Path], stage: Path) -> None:
    """Recreate ``files`` at their absolute paths under ``stage`` (hard links where possible).

    Directories on the way get the host directory's mode and times; files keep their own
    (a hard link is the same inode), which Python's bytecode check compares with the source.
    """
    made: set[Path] = set()
    for path in files:
        for parent in reversed(path.parents):
            if parent == Path("/") or parent in made:
                continue
            target = stage / parent.relative_to("/")
            target.mkdir(exist_ok=True)
            made.add(parent)
        target = stage / path.relative_to("/")
        if path.is_symlink():
            os.symlink(os.readlink(path), target)
            continue
        try:
            os.link(path, target)
        except OSError:  # another file system, or links not allowed: a copy with its times
            shutil.copy2(path, target)
    for parent in sorted(made, key=lambda p: len(p.parts), reverse=True):
        shutil.copystat(parent, stage / parent.relative_to("/"))


def closure_image(cache_dir: Path, files: Sequence[Path]) -> Path:
    """Read-only squashfs image of ``files`` at their absolute paths; reused while unchanged.

    The guest stacks it above the 9p share of the host's ``/`` (overlayfs: the image's files
    hide nothing, every other file still comes from the share), so a file missing here is
    read over 9p, only more slowly. A 9p stat or open is a round trip through emulated virtio
    (milliseconds under TCG); the image is read in whole compressed blocks into the guest's
    own cache. Python's imports are thousands of stats and opens.

    Made as ``.partial`` and renamed, under the cache lock of the caller; an image of an
    earlier file list is deleted once the new one exists.
    """
    images = cache_dir / "images"
    images.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    digest, total = _files_digest(files)
    image = images / f"python-{digest}.squashfs"
    if image.exists():
        return image
    partial = image.with_suffix(".partial")
    stage = images / f"python-{digest}.stage"
    partial.unlink(missing_ok=True)
    shutil.rmtree(stage, ignore_errors=True)
    try:
        stage.mkdir()
        _stage(files, stage)
        cmd = [_which("mksquashfs") or "mksquashfs", str(stage), str(partial), "-noappend"]
        cmd += ["-quiet", "-no-progress", *SQUASHFS_OPTIONS]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise VmUnavailableError(f"{shlex.join(cmd)} failed: {proc.stderr[-2000:]}")
        partial.rename(image)
    finally:
        partial.unlink(missing_ok=True)
        shutil.rmtree(stage, ignore_errors=True)
    for old in images.iterdir():
        if old != image:
            shutil.rmtree(old) if old.is_dir() else old.unlink()
    log(
        f"imaged {len(files)} files ({total / 2**20:.0f} MiB) of the Python installation "
        f"in {time.monotonic() - started:.1f} s"
    )
    return image


def default_image_dirs() -> list[Path]:
    """The Python installation running this script, unless it is the whole system's /usr."""
    dirs = []
    for prefix in (sys.prefix, sys.base_prefix):
        path = Path(prefix).resolve()
        if str(path) in ("/", "/usr", "/usr/local") or path in dirs:
            continue
        dirs.append(path)
    # A venv inside the base prefix is already in the base prefix's image.
    return [d for d in dirs if not any(o != d and o in d.parents for o in dirs)]


# --------------------------------------------------------------------------------------------
# Running


def host_has_vcan() -> bool:
    """True if ``vcan0`` exists here, creating it first when root and the kernel allows."""
    if Path("/sys/class/net/vcan0").exists():
        return True
    if os.geteuid() != 0:
        return False
    ip = _which("ip")
    modprobe = _which("modprobe")
    if ip is None:
        return False
    if modprobe is not None:
        subprocess.run([modprobe, "vcan"], capture_output=True, check=False)
    add = subprocess.run(
        [ip, "link", "add", "dev", "vcan0", "type", "vcan"], capture_output=True, check=False
    )
    if add.returncode != 0:
        return False
    for args in (["mtu", "72"], ["up"]):
        subprocess.run([ip, "link", "set", "vcan0", *args], capture_output=True, check=False)
    return True


def _qemu_path_arg(path: Path) -> str:
    return str(path).replace(",", ",,")  # QEMU option syntax escapes commas by doubling


#: numba compiles for the CPU it runs on and keys its cache by that CPU: the guest's emulated
#: CPU is not the host's, so the guest recompiled every kernel under TCG (minutes: the live
#: pipeline missed its 120 s start-up limit in CI). Host and guest both compile for numba's
#: generic x86-64 target into one cache outside the checkout, filled on the host first.
NUMBA_GUEST_ENV = {"NUMBA_CPU_NAME": "generic"}
#: The host-side warm-up (a short validation on the virtual bus).
WARM_KERNELS = Path(__file__).with_name("warm_kernels.py")
#: Bound on the warm-up (a cold numba compile took ~2 min at load 8.5).
WARM_TIMEOUT_S = 900


def warm_numba_cache(cache_dir: Path, cwd: Path) -> dict[str, str]:
    """Fill the guest's numba cache on the host; the environment the guest needs for it.

    A failed warm-up is logged, not raised: the guest then compiles what it needs (slower).
    """
    env = {**NUMBA_GUEST_ENV, "NUMBA_CACHE_DIR": str(cache_dir / "numba")}
    if not (cwd / "fusion").is_dir():  # not a nearcubic checkout: nothing of ours to compile
        return env
    started = time.monotonic()
    host_env = {**os.environ, **env, "PYTHONPATH": str(cwd), "MPLBACKEND": "Agg"}
    try:
        proc = subprocess.run(
            [sys.executable, str(WARM_KERNELS)], cwd=cwd, env=host_env, capture_output=True,
            text=True, timeout=WARM_TIMEOUT_S, check=False,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        log(f"numba warm-up exceeded {WARM_TIMEOUT_S} s; the guest compiles what it needs")
        return env
    if proc.returncode != 0:
        log(f"numba warm-up failed, the guest compiles what it needs: {proc.stderr[-1000:]}")
    else:
        log(f"numba kernels compiled for the guest in {time.monotonic() - started:.1f} s")
    return env


def _guest_env(extra: dict[str, str]) -> dict[str, str]:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ENV_DROP and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k)
    }
    env.update(extra)
    env[IN_VM_ENV] = "1"
    return env


class _Forwarder:
    """Copies what the guest appended to a file in the run directory to a host stream."""

    def __init__(self, path: Path, out) -> None:
        self.path = path
        self.out = out
        self.offset = 0

    def pump(self) -> None:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except FileNotFoundError:
            return
        if data:
            self.offset += len(data)
            self.out.write(data)
            self.out.flush()


# Run directories of failed runs are kept for their logs; older ones than this are removed.
RUN_DIR_MAX_AGE_S = 24 * 3600
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the QEMU child: get SIGKILL when this script dies, even by SIGKILL (no orphan VMs)."""
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def _raise_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


def _prune_old_runs(runs: Path) -> None:
    now = time.time()
    for old in runs.glob("run-*"):
        with contextlib.suppress(OSError):
            if now - old.stat().st_mtime > RUN_DIR_MAX_AGE_S:
                shutil.rmtree(old, ignore_errors=True)


def _read_float(path: Path) -> float | None:
    try:
        return float(path.read_text().strip())
    except (FileNotFoundError, ValueError):
        return None


def run_in_vm(
    cmd: Sequence[str],
    *,
    cache_dir: Path,
    cwd: Path,
    rw_dirs: Sequence[Path] = (),
    image_dirs: Sequence[Path] = (),
    timeout_s: float = DEFAULT_TIMEOUT_S,
    memory_mib: int = DEFAULT_MEMORY_MIB,
    show_console: bool = False,
    keep_run_dir: bool = False,
) -> int:
    """Boot the VM, run ``cmd`` in it, stream its output; return its exit code."""
    record = prepare(cache_dir)
    runs = cache_dir / "runs"
    runs.mkdir(exist_ok=True)
    _prune_old_runs(runs)
    run_dir = Path(tempfile.mkdtemp(dir=runs, prefix="run-"))
    rw_dirs = [Path(d).resolve() for d in rw_dirs]
    for path in (run_dir, cwd, *rw_dirs, *image_dirs):
        if re.search(r"\s", str(path)):
            raise VmUnavailableError(f"Expected a path without whitespace, got {str(path)!r}")
    for d in rw_dirs:
        if not d.is_dir():
            raise VmUnavailableError(f"Expected --rw to name an existing directory, got {d}")

    rw_tags = {f"rw{i}": d for i, d in enumerate(rw_dirs)}
    image_dirs = [Path(d).resolve() for d in image_dirs]
    images = []
    if image_dirs:
        # Without the snapshot the guest reads the same files over 9p: slower, not wrong, so
        # a failed trace (the checkout's tests do not collect, say) does not stop the run.
        try:
            with _locked(cache_dir):
                files = cached_import_closure(cache_dir, image_dirs)
                images.append(closure_image(cache_dir, files))
        except VmUnavailableError as error:
            log(f"no Python snapshot, the guest reads it over 9p: {error}")
    image_devs = [f"vd{chr(ord('a') + i)}=squashfs" for i in range(len(images))]
    (run_dir / "guest.conf").write_text(
        f"IO_PATH={shlex.quote(str(run_dir))}\n"
        f"WORK_DIR={shlex.quote(str(cwd))}\n"
        f"RW_MOUNTS={shlex.quote(' '.join(f'{t}={d}' for t, d in rw_tags.items()))}\n"
        f"IMAGES={shlex.quote(' '.join(image_devs))}\n"
    )
    env = _guest_env(warm_numba_cache(cache_dir, cwd))
    script = [f"cd -- {shlex.quote(str(cwd))} || exit {EXIT_VM_FAILURE}"]
    script += [f"export {k}={shlex.quote(v)}" for k, v in sorted(env.items())]
    script.append("exec " + shlex.join(cmd))
    (run_dir / "cmd.sh").write_text("\n".join(script) + "\n")

    qemu = [
        _which(QEMU) or QEMU,
        # A KVM guest hung at boot on the CI machines; TCG is slower but dependable.
        "-accel", "tcg,thread=multi",
        # numpy >= 2 needs x86-64-v2 (SSE4.2, POPCNT...), which the default qemu64 CPU lacks.
        "-cpu", "max",
        "-smp", str(VM_CPUS),
        "-m", str(memory_mib),
        "-nodefaults",
        "-no-user-config",
        "-display", "none",
        "-monitor", "none",
        "-serial", f"file:{_qemu_path_arg(run_dir / 'console.log')}",
        "-net", "none",
        "-no-reboot",
        "-kernel", record["vmlinuz"],
        "-initrd", record["initramfs"],
        "-append", "console=ttyS0 quiet loglevel=4 panic=-1 mitigations=off rdinit=/init",
        "-device", "virtio-rng-pci",
        "-virtfs",
        "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap",
        "-virtfs",
        f"local,path={_qemu_path_arg(run_dir)},mount_tag=vmio,security_model=none,multidevs=remap",
    ]  # fmt: skip
    for img in images:
        qemu += [
            "-drive",
            f"file={_qemu_path_arg(img)},if=virtio,format=raw,readonly=on,cache=unsafe",
        ]
    for tag, d in rw_tags.items():
        qemu += [
            "-virtfs",
            f"local,path={_qemu_path_arg(d)},mount_tag={tag},security_model=none,multidevs=remap",
        ]

    log(f"booting {record['kernel_package']} under QEMU/TCG (timeout {timeout_s:.0f} s)")
    started = time.monotonic()
    forwarders = [
        _Forwarder(run_dir / "stdout", sys.stdout.buffer),
        _Forwarder(run_dir / "stderr", sys.stderr.buffer),
    ]
    if show_console:
        forwarders.append(_Forwarder(run_dir / "console.log", sys.stderr.buffer))
    timed_out = False
    with open(run_dir / "qemu.log", "wb") as qemu_log:
        proc = subprocess.Popen(
            qemu,
            stdin=subprocess.DEVNULL,
            stdout=qemu_log,
            stderr=qemu_log,
            preexec_fn=_die_with_parent,
        )
        previous_handler = signal.signal(signal.SIGTERM, _raise_on_sigterm)
        try:
            while proc.poll() is None:
                for fw in forwarders:
                    fw.pump()
                if time.monotonic() - started > timeout_s:
                    timed_out = True
                    proc.kill()
                    break
                time.sleep(POLL_INTERVAL_S)
        finally:
            signal.signal(signal.SIGTERM, previous_handler)
            if proc.poll() is None:
                proc.kill()
            proc.wait()
    for fw in forwarders:
        fw.pump()
    wall = time.monotonic() - started

    io_at = _read_float(run_dir / "uptime_at_io")
    start_at = _read_float(run_dir / "uptime_at_start")
    end_at = _read_float(run_dir / "uptime_at_end")
    rc_text = (run_dir / "rc").read_text().strip() if (run_dir / "rc").exists() else None
    if timed_out:
        log(f"TIMEOUT: killed the VM after {timeout_s:.0f} s")
        rc = EXIT_TIMEOUT
    elif rc_text is None or not rc_text.lstrip("-").isdigit():
        log(f"the VM stopped (QEMU exit code {proc.returncode}) without reporting an exit code")
        rc = EXIT_VM_FAILURE
    else:
        rc = int(rc_text)
    timing = f"wall {wall:.1f} s"
    if start_at is not None:
        timing += f", guest boot to command {start_at:.1f} s"
        if io_at is not None:
            timing += f" (kernel+modules {io_at:.1f} s)"
    if start_at is not None and end_at is not None:
        timing += f", command {end_at - start_at:.1f} s"
    log(f"command exited with {rc}; {timing}")
    if rc in (EXIT_TIMEOUT, EXIT_VM_FAILURE) and rc_text is None:
        for name in ("init_error", "console.log", "qemu.log"):
            path = run_dir / name
            if path.exists() and path.stat().st_size:
                tail = path.read_bytes()[-4000:].decode(errors="replace")
                log(f"--- tail of {path} ---\n{tail}")
        keep_run_dir = True
    if keep_run_dir:
        log(f"run directory kept: {run_dir}")
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Run CMD where a real kernel vcan0 exists (here, or in a QEMU VM).",
        usage="%(prog)s [options] [--] CMD [ARG...]",
    )
    parser.add_argument("--cache-dir", type=Path, default=None, help=f"(env {CACHE_DIR_ENV})")
    parser.add_argument(
        "--timeout",
        type=float,
        default=float(os.environ.get(TIMEOUT_ENV, DEFAULT_TIMEOUT_S)),
        help=f"hard limit in seconds for the whole VM run (env {TIMEOUT_ENV})",
    )
    parser.add_argument(
        "--memory",
        type=int,
        default=int(os.environ.get(MEMORY_ENV, DEFAULT_MEMORY_MIB)),
        help=f"guest memory in MiB (env {MEMORY_ENV})",
    )
    parser.add_argument(
        "--rw", action="append", default=[], type=Path, help="share DIR read-write (repeatable)"
    )
    parser.add_argument(
        "--image",
        action="append",
        default=None,
        type=Path,
        help="snapshot the files of DIR that the socketcan suite reads (a fast read-only "
        "squashfs layer above the 9p share) "
        "(repeatable; default: this Python's prefix)",
    )
    parser.add_argument(
        "--no-image",
        action="store_true",
        default=bool(os.environ.get(NO_IMAGE_ENV)),
        help="read everything over 9p: no snapshot of the Python files in the cache, "
        f"slower imports (env {NO_IMAGE_ENV}=1)",
    )
    parser.add_argument("--clean", action="store_true", help="delete the cache directory and exit")
    parser.add_argument(
        "--force-vm",
        action="store_true",
        default=bool(os.environ.get(FORCE_VM_ENV)),
        help=f"use the VM even if this host has vcan (env {FORCE_VM_ENV}=1)",
    )
    parser.add_argument("--prepare-only", action="store_true", help="build the cache and exit")
    parser.add_argument("--rebuild", action="store_true", help="rebuild kernel and initramfs")
    parser.add_argument("--console", action="store_true", help="stream the guest console")
    parser.add_argument("--keep-run-dir", action="store_true", help="keep logs of this run")
    parser.add_argument("cmd", nargs=argparse.REMAINDER)
    args = parser.parse_args(argv)
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    cache_dir = (args.cache_dir or default_cache_dir()).resolve()
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if args.cache_dir is not None or os.environ.get(CACHE_DIR_ENV):
            log(f"VM unavailable: cannot create the cache directory {cache_dir}: {exc}")
            return EXIT_VM_FAILURE
        # A home without a writable cache (some CI users): the temporary directory instead.
        fallback = Path(tempfile.gettempdir()) / f"nearcubic-vm-{os.getuid()}"
        log(f"cannot create {cache_dir} ({exc.strerror}); using {fallback}")
        cache_dir = fallback.resolve()
    _note_legacy_cache(cache_dir)
    if args.clean:
        with _locked(cache_dir):
            for entry in cache_dir.iterdir():
                if entry.name != ".lock":
                    shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
        log(f"deleted the VM cache in {cache_dir}")
        return 0

    try:
        if args.prepare_only or args.rebuild:
            record = prepare(cache_dir, rebuild=args.rebuild)
            log(f"ready: {record['kernel_package']} in {cache_dir}")
            if not cmd:
                return 0
        if not cmd:
            parser.error("no CMD given")
        if not args.force_vm and host_has_vcan():
            log("this host has vcan0; running the command directly")
            return subprocess.run(cmd, check=False).returncode
        return run_in_vm(
            cmd,
            cache_dir=cache_dir,
            cwd=Path.cwd().resolve(),
            rw_dirs=args.rw,
            image_dirs=[] if args.no_image else (args.image or default_image_dirs()),
            timeout_s=args.timeout,
            memory_mib=args.memory,
            show_console=args.console,
            keep_run_dir=args.keep_run_dir,
        )
    except VmUnavailableError as error:
        log(f"VM unavailable: {error}")
        return EXIT_VM_FAILURE


if __name__ == "__main__":
    sys.exit(main())
