"""Shared fixtures: a fresh virtual channel per test so in-process buses never cross-talk."""

from __future__ import annotations

import itertools
import os

import pytest

_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    """A virtual CAN channel name unique to this test (and this worker process)."""
    return f"rig-test-{os.getpid()}-{next(_channels)}"
