"""Named shared-memory segments that only their creator owns.

Python < 3.13 registers every ``SharedMemory`` it opens with the resource tracker, also the
ones it merely attaches to, and the tracker unlinks them when that process exits. A dashboard
started in another terminal would then delete the host's rings when it quits. Readers here
attach without registering (``track=False`` on 3.13+, the same effect by suppressing the
registration call before); only the creating side registers, so a crashed host's segments are
still cleaned up by its tracker.
"""

from __future__ import annotations

import contextlib
import errno
import os
import resource
import secrets
import sys
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory

PREFIX = "rig"


def segment_name(pid: int | None = None) -> str:
    """A fresh name, ``rig<pid>_<random>``: whose segment it is shows in /dev/shm, so a leak
    can be traced (and tested for) by the creating process's id."""
    return f"{PREFIX}{os.getpid() if pid is None else pid}_{secrets.token_hex(6)}"


def create_segment(size: int, name: str | None = None) -> SharedMemory:
    """A new zero-filled segment of ``size`` bytes (name generated when None), every page of
    it already in memory; on any failure none is left behind.

    The segment's pages are otherwise allocated at their first write, one page fault every
    ~20 cycles in the 1 ms cycle's first pass through a ring (571 in 10,000 cycles of a
    real-time run); on a virtual machine a fault can take far longer than a cycle. Writing
    the zeros here takes them at creation instead (~3 ms for the run's two rings). The space
    is reserved with posix_fallocate first: a full /dev/shm is then an ENOSPC here, where a
    write to a page that cannot be backed would be a SIGBUS.
    """
    _check_size_limit(size)
    while True:
        try:
            shm = SharedMemory(name=name or segment_name(), create=True, size=size)
            break
        except FileExistsError:
            if name is not None:
                raise
    try:
        fd = getattr(shm, "_fd", -1)
        if fd >= 0 and hasattr(os, "posix_fallocate"):
            os.posix_fallocate(fd, 0, size)
        shm.buf[:size] = bytes(size)
    except BaseException:
        discard_segment(shm)
        raise
    return shm


def _check_size_limit(size: int) -> None:
    """EFBIG now for a segment larger than the file size limit (`ulimit -f`).

    SharedMemory would meet it in its own ftruncate and clean up by unregistering a name it
    had not registered yet, which the resource tracker reports with a traceback of its own.
    """
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY and size > limit:
        raise OSError(errno.EFBIG, os.strerror(errno.EFBIG))


def discard_segment(shm: SharedMemory) -> None:
    """Close and unlink a segment this process created, whatever state it is in."""
    with contextlib.suppress(Exception):
        shm.close()
    with contextlib.suppress(FileNotFoundError):
        shm.unlink()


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
    A name already gone is not an error: unlinking is the last step of every exit path.
    """
    if owned is not None:
        with contextlib.suppress(FileNotFoundError):  # removed already: nothing left behind
            owned.unlink()
        return
    try:
        shm = attach_segment(name)
    except FileNotFoundError:
        return
    try:
        shm.unlink()
    finally:
        shm.close()


def _no_register(name: str, rtype: str) -> None:
    """Stand-in for ``resource_tracker.register`` while attaching."""
