"""Tests that need a real SocketCAN vcan: skipped unless the kernel has CAN and we are root.

On a host without CAN, tests/test_uml_vcan.py runs this directory inside User-Mode Linux,
where both hold. Every test here gets the ``vcan`` marker, so ``pytest tests/vcan -m vcan``
runs all of them, marked by hand or not.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from rig.bus.vcan import kernel_has_can, vcan_down

_HERE = Path(__file__).parent


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects anything
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if _HERE in item.path.parents:
            item.add_marker(pytest.mark.vcan)


@pytest.fixture(autouse=True)
def _needs_real_vcan() -> None:
    if not kernel_has_can():
        pytest.skip("this kernel has no CAN support: run tests/test_uml_vcan.py (User-Mode Linux)")
    if os.geteuid() != 0:
        pytest.skip("setting up a vcan needs root (CAP_NET_ADMIN)")


@pytest.fixture
def vcan_channel() -> Iterator[str]:
    """A vcan name no other process uses; the link is deleted after the test."""
    name = f"vdr{os.getpid() % 1_000_000}"
    yield name
    vcan_down(name)
