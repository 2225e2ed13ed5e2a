"""Shared fixtures: a fresh virtual channel per test so in-process buses never cross-talk, and
the emulator tests' hosts."""

from __future__ import annotations

import functools
import itertools
import os

import pytest

_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    """A virtual CAN channel name unique to this test (and this worker process)."""
    return f"rig-test-{os.getpid()}-{next(_channels)}"


@pytest.fixture
def bus_spy(monkeypatch) -> list[dict]:
    """Every construction of python-can's virtual bus class, recorded (the spy is on
    python-can's own VirtualBus.__init__, so it sees any way rig might open a bus)."""
    import can.interfaces.virtual

    made: list[dict] = []
    original = can.interfaces.virtual.VirtualBus.__init__

    @functools.wraps(original)  # its signature too: rig checks [bus] options against it
    def spy(self, *args, **kwargs):
        made.append(kwargs)
        original(self, *args, **kwargs)

    monkeypatch.setattr(can.interfaces.virtual.VirtualBus, "__init__", spy)
    return made


@pytest.fixture
def make_host():
    """make_host(**config): an emulator test host (test_emulator_support.Host), closed after
    the test."""
    from test_emulator_support import Host

    hosts = []

    def make(**config):
        host = Host(**config)
        hosts.append(host)
        return host

    yield make
    for host in hosts:
        host.close()
