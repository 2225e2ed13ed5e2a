"""The run's control block: a small shared-memory segment beside the rings.

Everything the host, the recorder and the dashboard must tell each other without a lock or a
pipe: a stop request the cycle can test with a single byte read, the run state, heartbeats so
the host notices a dead helper (and the helpers a dead host), and two JSON documents written
rarely (run metadata by the host at start/end/trips; the recorder's status by the recorder).

Layout (native byte order, one machine):

    offset  0  8s  magic b"RIGCTL01"
    offset  8  B   stop_request   0 = none, else the StopSource that asked first
    offset  9  B   state          RunState
    offset 10  B   recorder_status RecorderStatus
    offset 16  Q   host_pid       pid of the creating (host) process
    offset 24  Q   recorder_heartbeat   incremented by the recorder every poll (~20 ms)
    offset 32  Q   dashboard_heartbeat  incremented by the dashboard every refresh
    offset 40  d   time.monotonic() of the last recorder beat (CLOCK_MONOTONIC is system-wide)
    offset 48  d   time.monotonic() of the last dashboard beat
    offset 64      meta JSON slot (host writes): Q version, 2 x I length, 2 x 32 KiB of UTF-8
    then           recorder JSON slot (recorder writes): same header, 2 x 4 KiB

Each JSON slot has one writer and two areas (see ``_JsonSlot``): the writer fills the idle
area and then flips the version, so readers never see half a document, even from a writer
killed mid-write.
"""

from __future__ import annotations

import contextlib
import enum
import json
import os
import time
from typing import Any

from rig.record.segment import (
    attach_segment,
    create_segment,
    discard_segment,
    unlink_segment,
)

_MAGIC = b"RIGCTL01"
STOP_OFFSET = 8
_STATE = 9
_RECORDER_STATUS = 10
# 8-byte fields, as indices into the header's u8 / f8 views (offset // 8). They are read and
# written through memoryview cells, one 8-byte load/store each: struct.pack_into would zero
# the field before writing it, and a reader could catch the transient 0.
_HOST_PID = 2
_REC_BEAT, _DASH_BEAT = 3, 4
_REC_TIME, _DASH_TIME = 5, 6
META_CAPACITY = 32 * 1024
RECORDER_INFO_CAPACITY = 4 * 1024
_META_SLOT = 64


class RunState(enum.IntEnum):
    """Where the run is; the host moves it forward, DONE tells the helpers to finish."""

    STARTING = 0
    RUNNING = 1
    STOPPING = 2
    DONE = 3


class StopSource(enum.IntEnum):
    """Who requested the safe stop (the value of ``stop_request``)."""

    NONE = 0
    DASHBOARD_KEY = 1  # 's' or 'q' in the dashboard
    DASHBOARD_INTERRUPT = 2  # Ctrl-C in the dashboard
    HOST = 3  # the host itself (signal, CLI)
    EXTERNAL = 4  # any other process


class RecorderStatus(enum.IntEnum):
    """The recorder's condition, mirrored in ``recording.json``."""

    NOT_STARTED = 0
    RECORDING = 1
    DONE = 2
    DISK_FULL = 3  # stopped writing (ENOSPC); the run goes on
    FAILED = 4  # stopped on another error; details in recorder_info["error"]


class ControlError(ValueError):
    """A segment that is not a control block, or metadata that does not fit."""


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (a SIGKILLed child before reaping)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True  # no procfs: existence is all we know
    return state not in (b"Z", b"X")


class _JsonSlot:
    """One single-writer JSON document inside the control segment, double-buffered.

    Header: Q version, I length of area 0, I length of area 1; then two areas of ``capacity``
    bytes. Version v's document is in area v % 2. The writer fills the other area, then
    publishes it by storing version v + 1, so a writer killed mid-write leaves the previous
    document intact (a plain seqlock would leave readers spinning on an odd version). A reader
    copies area v % 2 and retries if the version moved meanwhile.
    """

    HEADER_SIZE = 16

    def __init__(self, buf: memoryview, offset: int, capacity: int, label: str) -> None:
        self._buf = buf
        self._offset = offset
        self._version = buf[offset : offset + 8].cast("Q")
        self._lengths = buf[offset + 8 : offset + 16].cast("I")
        self._capacity = capacity
        self._label = label

    @classmethod
    def size(cls, capacity: int) -> int:
        return cls.HEADER_SIZE + 2 * capacity

    def _area(self, version: int) -> int:
        return self._offset + self.HEADER_SIZE + (version % 2) * self._capacity

    def release(self) -> None:
        self._version.release()
        self._lengths.release()

    def write(self, doc: dict[str, Any]) -> None:
        data = json.dumps(doc, allow_nan=True, default=str).encode()
        if len(data) > self._capacity:
            raise ControlError(
                f"control block {self._label}: {len(data)} bytes of JSON exceed {self._capacity}"
            )
        version = self._version[0] + 1
        start = self._area(version)
        self._buf[start : start + len(data)] = data
        self._lengths[version % 2] = len(data)
        self._version[0] = version  # publish

    def read(self) -> dict[str, Any]:
        while True:
            version = self._version[0]
            length = min(self._lengths[version % 2], self._capacity)
            start = self._area(version)
            data = bytes(self._buf[start : start + length])
            if self._version[0] == version:
                return json.loads(data) if version else {}


_RECORDER_SLOT = _META_SLOT + _JsonSlot.size(META_CAPACITY)
_SIZE = _RECORDER_SLOT + _JsonSlot.size(RECORDER_INFO_CAPACITY)


class RunControl:
    """Stop flag, run state, heartbeats and metadata shared by host, recorder and dashboard."""

    def __init__(self, shm) -> None:
        self._shm = shm
        self.buf: memoryview = shm.buf
        self.name: str = shm.name
        self._q = self.buf[:64].cast("Q")
        self._d = self.buf[:64].cast("d")
        self._meta = _JsonSlot(self.buf, _META_SLOT, META_CAPACITY, "meta")
        self._recorder = _JsonSlot(
            self.buf, _RECORDER_SLOT, RECORDER_INFO_CAPACITY, "recorder info"
        )

    @classmethod
    def create(cls, name: str | None = None, host_pid: int | None = None) -> RunControl:
        """New block (host side) in state STARTING, owned by ``host_pid`` (default: this pid)."""
        shm = create_segment(_SIZE, name)
        try:
            shm.buf[0:8] = _MAGIC
            control = cls(shm)
            control._q[_HOST_PID] = os.getpid() if host_pid is None else host_pid
            control._d[_REC_TIME] = control._d[_DASH_TIME] = float("-inf")
        except BaseException:
            discard_segment(shm)  # none left behind, whatever interrupted the set-up
            raise
        return control

    @classmethod
    def attach(cls, name: str) -> RunControl:
        """Open an existing block (recorder, dashboard, tests)."""
        shm = attach_segment(name)
        if shm.size < _SIZE or bytes(shm.buf[0:8]) != _MAGIC:
            shm.close()
            raise ControlError(f"shared memory {name!r}: not a rig control block")
        return cls(shm)

    # --- stop request: the cycle polls this every period -------------------------------
    @property
    def stop_requested(self) -> bool:
        """True once anyone asked for a safe stop (one byte read)."""
        return self.buf[STOP_OFFSET] != 0

    @property
    def stop_source(self) -> StopSource:
        return StopSource(self.buf[STOP_OFFSET])

    def request_stop(self, source: StopSource = StopSource.EXTERNAL) -> None:
        """Ask the host to stop safely; the first source to ask is kept."""
        if self.buf[STOP_OFFSET] == 0:
            self.buf[STOP_OFFSET] = int(source)

    # --- run state -----------------------------------------------------------------------
    @property
    def state(self) -> RunState:
        return RunState(self.buf[_STATE])

    @state.setter
    def state(self, value: RunState) -> None:
        self.buf[_STATE] = int(value)

    @property
    def host_pid(self) -> int:
        return self._q[_HOST_PID]

    def host_alive(self) -> bool:
        """Whether the process that created the block still runs."""
        return pid_alive(self.host_pid)

    # --- heartbeats ------------------------------------------------------------------------
    @property
    def recorder_heartbeat(self) -> int:
        return self._q[_REC_BEAT]

    @property
    def dashboard_heartbeat(self) -> int:
        return self._q[_DASH_BEAT]

    def beat_recorder(self) -> None:
        self._q[_REC_BEAT] += 1
        self._d[_REC_TIME] = time.monotonic()

    def beat_dashboard(self) -> None:
        self._q[_DASH_BEAT] += 1
        self._d[_DASH_TIME] = time.monotonic()

    def recorder_silence(self) -> float:
        """Seconds since the recorder's last heartbeat (inf if it never beat)."""
        return time.monotonic() - self._d[_REC_TIME]

    def dashboard_silence(self) -> float:
        """Seconds since the dashboard's last heartbeat (inf if it never beat)."""
        return time.monotonic() - self._d[_DASH_TIME]

    # --- metadata --------------------------------------------------------------------------
    @property
    def meta(self) -> dict[str, Any]:
        """The host's run metadata (experiment, controller, trajectory, duration_s, policy,
        plant, bus; at the end stop_reason, exit, last_trip)."""
        return self._meta.read()

    def write_meta(self, meta: dict[str, Any]) -> None:
        """Replace the metadata (host only). Not for the 1 ms path: it encodes JSON."""
        self._meta.write(meta)

    def update_meta(self, **items: Any) -> dict[str, Any]:
        """Merge ``items`` into the metadata (host only) and return the result."""
        meta = self.meta
        meta.update(items)
        self._meta.write(meta)
        return meta

    @property
    def recorder_status(self) -> RecorderStatus:
        return RecorderStatus(self.buf[_RECORDER_STATUS])

    @property
    def recorder_info(self) -> dict[str, Any]:
        """The recorder's last report (same keys as recording.json)."""
        return self._recorder.read()

    def write_recorder_info(self, status: RecorderStatus, info: dict[str, Any]) -> None:
        """Recorder only: publish its status and report."""
        self._recorder.write(info)
        self.buf[_RECORDER_STATUS] = int(status)

    def close(self) -> None:
        if self._shm is None:
            return
        for view in (self._q, self._d):
            view.release()
        self._meta.release()
        self._recorder.release()
        self._meta = self._recorder = None
        self.buf = None
        self._shm.close()
        self._shm = None

    def __del__(self) -> None:
        # Release the field cells before SharedMemory's own finaliser closes the mapping.
        with contextlib.suppress(Exception):
            self.close()

    def unlink(self) -> None:
        """Remove the segment's name (host, at the end of the run)."""
        unlink_segment(self._shm, self.name)
