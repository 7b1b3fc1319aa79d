"""Fixtures for tests that need a real kernel ``vcan0`` (python-can's ``socketcan`` interface).

Every test collected under ``tests/socketcan/`` is marked ``socketcan``. Without ``vcan0`` the
tests skip, except inside the VM made by ``tests/vm/vmrun.py`` (``NEARCUBIC_IN_VM=1``), where a
missing or misconfigured ``vcan0`` is a failure. ``tests/test_socketcan_vm.py`` runs this whole
directory in that VM and fails if anything skipped there, so CI never skips these silently.

Run them by hand with::

    python tests/vm/vmrun.py -- python -m pytest -m socketcan tests/socketcan -q
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

VCAN_CHANNEL = "vcan0"
# struct canfd_frame is 72 bytes; an interface with a smaller MTU drops CAN FD frames.
CANFD_MTU = 72
IFF_UP = 0x1
IN_VM_ENV = "NEARCUBIC_IN_VM"

_HERE = Path(__file__).resolve().parent
_HOW_TO_RUN = (
    "python tests/vm/vmrun.py -- python -m pytest -m socketcan tests/socketcan "
    "(tests/test_socketcan_vm.py does this)"
)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # tryfirst: the marker must be on the items before `-m socketcan` selects by it.
    for item in items:
        if _HERE in Path(str(item.path)).resolve().parents:
            item.add_marker(pytest.mark.socketcan)


def _sysfs(name: str) -> Path:
    return Path("/sys/class/net") / VCAN_CHANNEL / name


@pytest.fixture
def vcan0() -> str:
    """Name of the up and running ``vcan0`` interface; skips if this host has none."""
    if not _sysfs("type").exists():
        if os.environ.get(IN_VM_ENV):
            pytest.fail(f"{VCAN_CHANNEL} is absent inside the VM made by tests/vm/vmrun.py")
        pytest.skip(f"this host has no {VCAN_CHANNEL}; run {_HOW_TO_RUN}")
    flags = int(_sysfs("flags").read_text(), 16)
    if not flags & IFF_UP:
        pytest.fail(f"{VCAN_CHANNEL} exists but is down: `ip link set up {VCAN_CHANNEL}`")
    return VCAN_CHANNEL


@pytest.fixture
def vcan0_fd(vcan0: str) -> str:
    """Like ``vcan0``, and the interface carries CAN FD frames (MTU 72)."""
    mtu = int(_sysfs("mtu").read_text())
    if mtu < CANFD_MTU:
        pytest.fail(
            f"{vcan0} has MTU {mtu}, CAN FD needs {CANFD_MTU}: "
            f"`ip link set {vcan0} down; ip link set {vcan0} mtu {CANFD_MTU} up`"
        )
    return vcan0


@pytest.fixture
def open_bus(vcan0: str) -> Iterator[Callable[..., can.BusABC]]:
    """Factory of ``socketcan`` buses on ``vcan0``; every bus it made is shut down afterwards."""
    buses: list[can.BusABC] = []

    def make(**kwargs) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=vcan0, **kwargs)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()
