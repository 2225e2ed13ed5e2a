"""Named shared-memory segments that only their creator owns.

Python < 3.13 registers every ``SharedMemory`` it opens with the resource tracker, also the
ones it merely attaches to, and the tracker unlinks them when that process exits. A dashboard
started in another terminal would then delete the host's rings when it quits. Readers here
attach without registering (``track=False`` on 3.13+, the same effect by suppressing the
registration call before); only the creating side registers, so a crashed host's segments are
still cleaned up by its tracker.
"""

from __future__ import annotations

import sys
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory


def create_segment(size: int, name: str | None = None) -> SharedMemory:
    """A new zero-filled segment of ``size`` bytes (name generated when None), every page of
    it already in memory.

    The segment's pages are otherwise allocated at their first write, one page fault every
    ~20 cycles in the 1 ms cycle's first pass through a ring (571 in 10,000 cycles of a
    real-time run); on a virtual machine a fault can take far longer than a cycle. Writing
    the zeros here takes them at creation instead (~3 ms for the run's two rings).
    """
    shm = SharedMemory(name=name, create=True, size=size)
    shm.buf[:size] = bytes(size)
    return shm


def attach_segment(name: str) -> SharedMemory:
    """Open an existing segment without taking ownership of it (never unlinked by us)."""
    if sys.version_info >= (3, 13):
        return SharedMemory(name=name, track=False)
    register = resource_tracker.register
    resource_tracker.register = _no_register
    try:
        return SharedMemory(name=name)
    finally:
        resource_tracker.register = register


def unlink_segment(owned: SharedMemory | None, name: str) -> None:
    """Remove a segment's name: through our own mapping if we have one, else by attaching.

    The host unlinks the run's segments at the end; a process that only attached (or already
    closed its mapping) can still remove the name, and every mapping stays valid until closed.
    """
    if owned is not None:
        owned.unlink()
        return
    shm = attach_segment(name)
    try:
        shm.unlink()
    finally:
        shm.close()


def _no_register(name: str, rtype: str) -> None:
    """Stand-in for ``resource_tracker.register`` while attaching."""
