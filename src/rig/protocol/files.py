"""Reading a file an operator names (a TOML profile, an experiment, a DBC): a regular file only.

`open()` on a FIFO with no writer blocks until one comes (the command hangs with nothing
said), and a device (/dev/null, /dev/zero, a terminal) reads as an empty or an endless file.
So the file is opened without blocking and refused unless it is a regular file, before a byte
is read. Here in rig.protocol, which imports nothing of rig, so that the DBC reader and the
TOML reader share it.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class NotARegularFile(OSError):
    """The path names a FIFO, device or socket; str() says which, e.g. "is a FIFO"."""


def read_regular(path: str | Path, max_bytes: int) -> bytes:
    """At most max_bytes + 1 bytes of the regular file at path (the caller refuses more).

    FileNotFoundError, IsADirectoryError and NotARegularFile say what the path is instead;
    any other OSError is the machine's refusal (permissions, I/O).
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise IsADirectoryError(f"{path}: is a directory")
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in _KINDS if test(mode)), "a special file")
            raise NotARegularFile(f"is {kind}")
        os.set_blocking(fd, True)
        chunks, size = [], 0
        while size <= max_bytes:
            chunk = os.read(fd, max_bytes + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)
