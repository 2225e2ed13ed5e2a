"""Shared set-up for the tests that need a real SocketCAN bus (vcan0).

Why this exists: these tests run host and emulator as separate processes, which only a kernel
bus can connect. Every test in this folder gets the ``vcan`` marker, so ``-m "not vcan"``
deselects them. Where vcan0 is missing (kernels without CAN: containers, WSL2's default, this
project's CI host) they are skipped with the reason and the way out (tools/vcan-up, or
tools/vcan-vm to run them in a VM) — except under CI, where a missing bus is an error: a CI
job that silently skips its bus tests proves nothing.
"""

from __future__ import annotations

import functools
import os
import socket
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
CHANNEL = "vcan0"


def _in_ci() -> bool:
    """True when the CI variable is set to anything but an explicit no."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


@functools.cache
def vcan_unavailable_reason(channel: str = CHANNEL) -> str | None:
    """Why ``channel`` cannot carry frames here, or None when it can (checked once per run)."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python/OS has no AF_CAN sockets"
    if not Path("/sys/class/net", channel).exists():
        return f"no {channel} interface (run tools/vcan-up, or tools/vcan-vm -- pytest tests/vcan)"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
    except OSError as exc:
        return f"cannot open an AF_CAN socket on {channel}: {exc.strerror or exc}"
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test of this folder ``vcan`` (the hook sees the whole session's items)."""
    for item in items:
        if item.path.resolve().is_relative_to(HERE):
            item.add_marker(pytest.mark.vcan)


@pytest.fixture(autouse=True)
def _require_vcan() -> None:
    """Skip (or, under CI, fail) a test of this folder when vcan0 is not usable."""
    reason = vcan_unavailable_reason()
    if reason is None:
        return
    if _in_ci():
        pytest.fail(f"CI is set but the vcan bus is missing: {reason}", pytrace=False)
    pytest.skip(reason)


@pytest.fixture
def vcan_channel() -> str:
    """The SocketCAN channel the tests of this folder use."""
    return CHANNEL
