"""Append-only ``.npy`` file that stays a valid numpy array file after a kill.

Why .npy: ``numpy.load`` reads it with no code from this package (``pandas.DataFrame(np.load(
path))`` gives a table, ``mmap_mode="r"`` maps a long run without loading it), it holds the
structured records byte for byte as the cycle published them, and appending costs one
``write`` per chunk. Parquet/HDF5 would need extra dependencies and write their index at close,
so a killed recorder leaves an unreadable file; CSV is large, slow and rounds floats.

How it survives a kill: the header is written once with the shape field padded to the width
of the largest possible count. Each chunk is appended and flushed FIRST; only then is the
header's shape rewritten in place (``os.pwrite`` of the same number of bytes at offset 0).
A process killed between the two leaves extra bytes after the last counted record, which
``numpy.load`` ignores; it never leaves a header counting records that are not there.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

_MAGIC = b"\x93NUMPY"
_ALIGN = 64
_MAX_COUNT = 2**63 - 1  # widest shape the header must hold


def _header_dict(dtype: np.dtype, count: int) -> str:
    descr = np.lib.format.dtype_to_descr(dtype)
    return f"{{'descr': {descr!r}, 'fortran_order': False, 'shape': ({count},), }}"


class NpyAppender:
    """Writes a 1-D ``.npy`` array of ``dtype`` records chunk by chunk."""

    def __init__(self, path: str | Path, dtype: np.dtype, fsync: bool = False) -> None:
        self.path = Path(path)
        self.dtype = np.dtype(dtype)
        self.count = 0
        self._fsync = fsync
        widest = _header_dict(self.dtype, _MAX_COUNT)
        # magic(6) + version(2) + header_len(2 or 4) + dict + spaces + "\n", padded to 64
        version, len_size = ((1, 0), 2) if len(widest) + 11 < 65536 else ((2, 0), 4)
        total = -(-(8 + len_size + len(widest) + 1) // _ALIGN) * _ALIGN
        self._dict_len = total - 8 - len_size
        self._prefix = (
            _MAGIC + bytes(version) + struct.pack("<H" if len_size == 2 else "<I", self._dict_len)
        )
        self._file = open(self.path, "wb")  # noqa: SIM115  (lives as long as the appender)
        self._file.write(self._header(0))
        self._file.flush()

    def _header(self, count: int) -> bytes:
        text = _header_dict(self.dtype, count)
        return self._prefix + (text + " " * (self._dict_len - len(text) - 1) + "\n").encode(
            "latin1"
        )

    def append(self, records: np.ndarray) -> None:
        """Append a chunk and make it visible to readers (data first, then the count)."""
        if len(records) == 0:
            return
        if records.dtype != self.dtype:
            raise TypeError(f"{self.path}: records of {records.dtype}, file holds {self.dtype}")
        self._file.write(np.ascontiguousarray(records).data)
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self.count += len(records)
        os.pwrite(self._file.fileno(), self._header(self.count), 0)

    def close(self) -> None:
        if self._file.closed:
            return
        try:
            if self._fsync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()
