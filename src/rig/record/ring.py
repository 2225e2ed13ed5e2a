"""Single-producer, multi-reader ring of fixed-size records in shared memory.

The cycle must publish a record every millisecond without blocking, locking, pickling or
allocating, and the recorder and the dashboard in other processes must read it at their own
pace. A seqlock-style ring does exactly that:

* one preallocated segment: a 64-byte header, then ``capacity`` slots of ``record_size`` bytes;
* the writer packs record ``i`` into slot ``i % capacity`` with ``struct.pack_into`` and only
  THEN stores ``write_seq = i + 1`` (records ever published);
* a reader remembers the next index it wants, copies the slots up to ``write_seq`` into its
  own numpy array and re-reads ``write_seq``: any copied record the writer may have overwritten
  meanwhile (index <= write_seq_after - capacity) is discarded and counted as lost. The reader
  never writes to the segment, so any number of readers can attach.

Header layout (native byte order; it never leaves the machine):

    offset  0  8s  magic b"RIGRING1"
    offset  8  Q   capacity (slots)
    offset 16  Q   record_size (bytes)
    offset 24  Q   dtype fingerprint (crc32 of the dtype description; checked on attach)
    offset 32  Q   write_seq (records published so far)
    offset 64      slot 0

``write_seq`` is stored and loaded through a native ``Q`` memoryview cell: one 8-byte store or
load at an 8-aligned address, so a reader never sees a torn or transient value. The scheme
relies on the CPU keeping the writer's stores in order and the reader's loads in order (x86-64
TSO); on weakly ordered CPUs (arm64) it is not guaranteed. Records themselves are
little-endian and packed (see ``rig.record.layout``).
"""

from __future__ import annotations

import contextlib
import struct
import zlib
from typing import Literal

import numpy as np

from rig.record.layout import struct_for
from rig.record.segment import (
    attach_segment,
    create_segment,
    discard_segment,
    unlink_segment,
)

_MAGIC = b"RIGRING1"
_HEADER = struct.Struct("@8sQQQ")
_SEQ_OFFSET = 32
HEADER_SIZE = 64


class RingError(ValueError):
    """A segment that is not a ring of the expected record type."""


def _fingerprint(dtype: np.dtype) -> int:
    return zlib.crc32(repr(dtype.descr).encode())


class Ring:
    """One shared-memory ring; the creating process is its only writer."""

    def __init__(self, shm, dtype: np.dtype, capacity: int, owner: bool) -> None:
        self._shm = shm
        self._buf = shm.buf
        self.dtype = np.dtype(dtype)
        self.name: str = shm.name
        self.capacity = capacity
        self.record_size = self.dtype.itemsize
        self._owner = owner
        self._pack_into = struct_for(self.dtype).pack_into
        # write_seq as one native u8: item access is a single 8-byte load/store. (Never
        # struct.pack_into here: it zero-fills the target before writing, and a reader could
        # catch the counter at 0 in between.)
        self._seq_cell = self._buf[_SEQ_OFFSET : _SEQ_OFFSET + 8].cast("Q")
        self._seq = self._seq_cell[0]

    @classmethod
    def create(cls, dtype, capacity: int, name: str | None = None) -> Ring:
        """Allocate a new ring (writer side). ``capacity`` >= 2 records."""
        dtype = np.dtype(dtype)
        if capacity < 2:
            raise ValueError(f"ring capacity must be >= 2, got {capacity}")
        struct_for(dtype)  # refuse padded / unsupported dtypes before allocating
        shm = create_segment(HEADER_SIZE + capacity * dtype.itemsize, name)
        try:
            _HEADER.pack_into(shm.buf, 0, _MAGIC, capacity, dtype.itemsize, _fingerprint(dtype))
            return cls(shm, dtype, capacity, owner=True)
        except BaseException:
            discard_segment(shm)
            raise

    @classmethod
    def attach(cls, name: str, dtype) -> Ring:
        """Open an existing ring by name (reader side); checks it holds ``dtype`` records."""
        dtype = np.dtype(dtype)
        shm = attach_segment(name)
        try:
            magic, capacity, size, fingerprint = _HEADER.unpack_from(shm.buf, 0)
            if magic != _MAGIC:
                raise RingError(f"shared memory {name!r}: not a rig ring (magic {magic!r})")
            if size != dtype.itemsize or fingerprint != _fingerprint(dtype):
                raise RingError(
                    f"shared memory {name!r}: holds {size}-byte records of another layout, "
                    f"expected {dtype.itemsize}-byte {dtype.descr!r}"
                )
            if shm.size < HEADER_SIZE + capacity * size:
                raise RingError(f"shared memory {name!r}: truncated ({shm.size} bytes)")
        except BaseException:
            shm.close()
            raise
        return cls(shm, dtype, capacity, owner=False)

    @property
    def write_seq(self) -> int:
        """Records published so far (the index the next record will get)."""
        return self._seq_cell[0]

    def publish(self, *values) -> None:
        """Append one record; ``values`` in dtype field order, plain Python scalars / bytes.

        Writes the slot, then bumps ``write_seq``: readers that copy a slot being rewritten
        notice it from the counter. No lock, no allocation that survives the call.
        """
        seq = self._seq
        self._pack_into(self._buf, HEADER_SIZE + (seq % self.capacity) * self.record_size, *values)
        seq += 1
        self._seq = seq
        self._seq_cell[0] = seq

    def reader(self, start: Literal["oldest", "newest", "first"] = "oldest") -> RingReader:
        """A cursor over this ring.

        ``"oldest"``: from the oldest record still held; ``"newest"``: only records published
        from now on; ``"first"``: from record 0, so records overwritten before this reader
        existed are reported as lost by the first ``read_new`` (what a recorder wants).
        """
        return RingReader(self, start)

    def _copy(self, lo: int, hi: int) -> np.ndarray:
        """Copy records [lo, hi) (indices, not slots) out of shared memory.

        The numpy views are temporary: a view that outlived the call would keep the segment
        exported and make ``close`` fail.
        """
        n = hi - lo
        a = lo % self.capacity
        first = min(n, self.capacity - a)
        size = self.record_size
        out = np.empty(n, self.dtype)
        raw = out.view(np.uint8)
        raw[: first * size] = np.frombuffer(
            self._buf, np.uint8, count=first * size, offset=HEADER_SIZE + a * size
        )
        if first < n:
            raw[first * size :] = np.frombuffer(
                self._buf, np.uint8, count=(n - first) * size, offset=HEADER_SIZE
            )
        return out

    def close(self) -> None:
        """Release this process's mapping (readers created from this ring stop working)."""
        if self._shm is None:
            return
        self._seq_cell.release()
        self._buf = None
        self._shm.close()
        self._shm = None

    def __del__(self) -> None:
        # Release the counter cell before SharedMemory's own finaliser closes the mapping
        # (it cannot while the cell still points into it).
        with contextlib.suppress(Exception):
            self.close()

    def unlink(self) -> None:
        """Remove the segment's name (the writer, at the end of the run); mappings stay valid."""
        unlink_segment(self._shm, self.name)


class RingReader:
    """A reader's position in a ring. Not shared between processes: each reader has its own."""

    def __init__(self, ring: Ring, start: str) -> None:
        if start not in ("oldest", "newest", "first"):
            raise ValueError(f"start must be 'oldest', 'newest' or 'first', got {start!r}")
        self._ring = ring
        w = ring.write_seq
        starts = {"first": 0, "oldest": max(0, w - ring.capacity + 1), "newest": w}
        self.next_index = starts[start]
        self.total_read = 0
        self.total_lost = 0

    def read_new(self, max_records: int | None = None) -> tuple[np.ndarray, int]:
        """Records published since the last call, oldest first, and how many were lost.

        Lost records are the ones the writer overwrote before this reader copied them; the
        count is exact: over the reader's life, records read + lost = records published after
        its start.
        """
        ring = self._ring
        cap = ring.capacity
        w = ring.write_seq
        # The slot of index w - capacity may be being rewritten (with index w) right now.
        lo = max(self.next_index, w - cap + 1)
        hi = w if max_records is None else min(w, lo + max(0, max_records))
        records = ring._copy(lo, hi) if hi > lo else np.empty(0, ring.dtype)
        # Re-check: whatever the writer reached meanwhile may have overwritten the oldest copies.
        valid_from = ring.write_seq - cap + 1
        if valid_from > lo:
            records = records[min(valid_from, hi) - lo :]
            lo = valid_from
        end = max(hi, lo)
        lost = lo - self.next_index
        self.next_index = end
        self.total_read += len(records)
        self.total_lost += lost
        return records, lost
