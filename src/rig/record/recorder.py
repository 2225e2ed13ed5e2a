"""The recorder: a process of its own that turns the shared-memory rings into files.

The cycle never touches the disk. This process attaches to the cycle ring, the frame ring and
the control block, polls them every ``poll_interval`` and writes, in the run directory:

``cycles.npy``
    every cycle record (``rig.record.layout.CYCLE_DTYPE``) as a 1-D structured ``.npy`` array,
    appended in chunks at least every ``flush_interval`` and valid after a kill at any moment
    (see ``rig.record.npyfile`` for the format and why). ``np.load("cycles.npy")`` reads it.
``frames.log``
    every CAN frame the host sent or received, in candump ``-L`` format written by python-can's
    ``can.CanutilsLogWriter`` (``(timestamp) channel ID#DATA R|T``); readable with
    ``can.LogReader`` and canutils. In timestamp order, and always ending in a whole line:
    see ``FrameLog``.
``frames.blf``
    optional (``blf=True``): the same frames with ``can.BLFWriter``; complete only after a clean
    end (BLF writes its object count at close).
``recording.json``
    written at the end: ``status`` (done / disk_full / failed), ``end`` (run_done / host_lost /
    terminated), ``cycles_recorded``, ``first_seq``, ``last_seq``, ``lost_records`` (cycle
    records the writer lapped before they were read), ``frames_recorded``, ``frames_lost``,
    ``frames_late`` (frames stamped more than ``REORDER_WINDOW_S`` before a line already
    written, so written out of order), ``channel``, ``files``, ``error``. The same document is
    mirrored in the control block (``RunControl.recorder_info``) at every flush, so the host
    has it even when the disk is full.

It finishes when the control block says DONE (after draining the rings), when the host process
is gone (a SIGKILLed host loses nothing the ring still holds), or on SIGTERM. It ignores SIGINT:
Ctrl-C in the terminal reaches every process of the group, and the host, not the recorder,
decides when the run ends. On ENOSPC it stops writing, reports ``disk_full`` and keeps draining
the rings until the end, so the host never blocks on it.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import io
import json
import math
import multiprocessing
import os
import signal
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from rig.record.layout import CYCLE_DTYPE, FRAME_DTYPE
from rig.record.npyfile import NpyAppender
from rig.record.ring import Ring
from rig.record.runcontrol import RecorderStatus, RunControl, RunState

CYCLES_FILE = "cycles.npy"
FRAMES_LOG = "frames.log"
FRAMES_BLF = "frames.blf"
RECORDING_JSON = "recording.json"
# Space held from the start and released just before recording.json is written, so that the
# report of a full disk (status disk_full) still fits on it.
RESERVE_FILE = ".recording.reserve"
RESERVE_BYTES = 16 * 1024
DEFAULT_CHANNEL = "vcan0"
# How far back in time a frame may be stamped behind the newest one and still be written in
# order. The host publishes frames as it handles them: a received frame keeps the time it
# arrived (python-can's, or the kernel's, stamp), a sent one the time it was sent, and a frame
# that waited in the receive queue while the host sent (an AUX read in the next cycle) comes
# after lines stamped later than itself. The log holds frames back this long and sorts them.
REORDER_WINDOW_S = 1.0
# A write the kernel cuts short (SIGKILL while it copies, a full disk, a file size limit) stops
# at a page boundary of the file (4 KiB, or a multiple of it for large folios).
PAGE_BYTES = 4096


def _channel_from_meta(meta: dict[str, Any]) -> str:
    """The bus channel the host wrote in its metadata (``meta["bus"]["channel"]``)."""
    bus = meta.get("bus")
    channel = bus.get("channel") if isinstance(bus, dict) else meta.get("channel")
    if channel is None or str(channel).strip() == "":
        return DEFAULT_CHANNEL
    return "_".join(str(channel).split())  # a space would break the candump line format


def frames_to_messages(frames: np.ndarray, channel: str | None = None) -> list[can.Message]:
    """``can.Message`` objects for FRAME records (11-bit IDs unless the ID needs 29 bits)."""
    raw = frames["data"].tobytes()
    messages = []
    for i, (ts, arb, dlc, is_rx, is_err) in enumerate(
        zip(
            frames["timestamp"].tolist(),
            frames["arbitration_id"].tolist(),
            frames["dlc"].tolist(),
            frames["is_rx"].tolist(),
            frames["is_error"].tolist(),
            strict=True,
        )
    ):
        n = min(dlc, 8)
        messages.append(
            can.Message(
                timestamp=ts,
                arbitration_id=arb,
                is_extended_id=arb > 0x7FF,
                is_error_frame=bool(is_err),
                is_rx=bool(is_rx),
                dlc=n,
                data=raw[8 * i : 8 * i + n],
                channel=channel,
                check=False,
            )
        )
    return messages


def page_aligned(lines: list[bytes], offset: int) -> bytes:
    """``lines`` laid out from file ``offset`` so that none crosses a PAGE_BYTES boundary.

    A line that would is preceded by a filler line of spaces ending at the boundary, so a write
    cut short at any page boundary still ends with a whole line. can.LogReader skips blank
    lines and candump readers skip lines that do not start with ``(``. A line longer than a
    page (it cannot happen with candump lines) is left as it is.
    """
    out = []
    pos = offset
    for line in lines:
        room = PAGE_BYTES - pos % PAGE_BYTES
        if room < len(line) <= PAGE_BYTES:
            out.append(b" " * (room - 1) + b"\n")
            pos += room
        out.append(line)
        pos += len(line)
    return b"".join(out)


class FrameLog:
    """frames.log: candump lines in timestamp order; the file always ends in a whole line.

    Order: frames are held for REORDER_WINDOW_S behind the newest stamp seen and written
    sorted (a stable sort: frames stamped alike keep the host's order); the rest at close.
    A frame stamped before a line already written is written anyway, counted in ``late``.
    Whole lines: each chunk is laid out by ``page_aligned`` and written with ``os.write``;
    a short write or an error (ENOSPC, EFBIG) truncates the file back to its last whole line
    before the error is raised, and a kill can only cut a write at a page boundary.
    """

    def __init__(self, path: Path, channel: str, fsync: bool = False,
                 blf: can.BLFWriter | None = None) -> None:
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.channel = channel
        self.offset = 0
        self.written = 0
        self.late = 0
        self._fsync = fsync
        self._blf = blf
        self._held = np.zeros(0, FRAME_DTYPE)
        self._last_ts = -math.inf
        self._text = io.StringIO()
        self._writer = can.CanutilsLogWriter(self._text, channel=channel)

    def add(self, frames: np.ndarray) -> None:
        """Frames read from the ring (in the host's order); written by the next flush()."""
        self._held = np.concatenate((self._held, frames))

    def flush(self, final: bool = False) -> int:
        """Write the held frames older than the window (all of them if final); returns how
        many were written."""
        held = self._held
        if not len(held):
            return 0
        held = held[np.argsort(held["timestamp"], kind="stable")]
        stamps = held["timestamp"]
        cut = len(held) if final else int(
            np.searchsorted(stamps, stamps[-1] - REORDER_WINDOW_S, side="right"))
        out, self._held = held[:cut], held[cut:]
        if not cut:
            return 0
        self.late += int(np.count_nonzero(out["timestamp"] < self._last_ts))
        self._last_ts = max(self._last_ts, float(out["timestamp"][-1]))
        for msg in frames_to_messages(out):
            self._writer.on_message_received(msg)
            if self._blf is not None:
                self._blf.on_message_received(msg)
        text = self._text.getvalue()
        self._text.seek(0)
        self._text.truncate()
        self._write(page_aligned(text.encode().splitlines(keepends=True), self.offset))
        self.written += cut
        return cut

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        done = 0
        try:
            while done < len(data):
                done += os.write(self.fd, view[done:])
        except OSError:
            whole = data.rfind(b"\n", 0, done) + 1  # 0 when no line got through
            with contextlib.suppress(OSError):
                os.ftruncate(self.fd, self.offset + whole)
            raise
        self.offset += done
        if self._fsync:
            os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


class _StopWriting(Exception):
    """Internal: the disk refused a write; stop writing files, keep draining."""


class Recorder:
    """Drains the rings into the run directory. ``run()`` blocks until the run ends."""

    def __init__(
        self,
        run_dir: str | Path,
        cycle_ring_name: str,
        frame_ring_name: str | None,
        control_name: str,
        *,
        flush_interval: float = 0.25,
        poll_interval: float = 0.02,
        blf: bool = False,
        fsync: bool = False,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.control = RunControl.attach(control_name)
        self.cycles = Ring.attach(cycle_ring_name, CYCLE_DTYPE)
        self.frames = Ring.attach(frame_ring_name, FRAME_DTYPE) if frame_ring_name else None
        self.flush_interval = flush_interval
        self.poll_interval = poll_interval
        self._blf = blf
        self._fsync = fsync
        # from record 0: whatever the ring overwrote before we attached counts as lost
        self._cycle_reader = self.cycles.reader("first")
        self._frame_reader = self.frames.reader("first") if self.frames else None
        self._npy: NpyAppender | None = None
        self._log: FrameLog | None = None
        self._blf_writer: can.BLFWriter | None = None
        self._pending: list[np.ndarray] = []
        self._writing = True
        self._terminate = False
        self.status = RecorderStatus.RECORDING
        self.info: dict[str, Any] = {
            "status": "recording",
            "end": None,
            "cycles_recorded": 0,
            "first_seq": None,
            "last_seq": None,
            "lost_records": 0,
            "frames_recorded": 0,
            "frames_lost": 0,
            "frames_late": 0,
            "channel": None,
            "files": {"cycles": CYCLES_FILE, "frames_log": FRAMES_LOG},
            "error": None,
        }
        if blf:
            self.info["files"]["frames_blf"] = FRAMES_BLF

    def request_terminate(self, *_args: object) -> None:
        """Finish at the next poll (SIGTERM handler)."""
        self._terminate = True

    # --- files -----------------------------------------------------------------------------
    def _open_files(self) -> None:
        self._npy = NpyAppender(self.run_dir / CYCLES_FILE, CYCLE_DTYPE, fsync=self._fsync)
        if self.frames is None:
            return
        channel = _channel_from_meta(self.control.meta)
        self.info["channel"] = channel
        if self._blf:
            self._blf_writer = can.BLFWriter(self.run_dir / FRAMES_BLF, channel=1)
        self._log = FrameLog(self.run_dir / FRAMES_LOG, channel, self._fsync, self._blf_writer)

    def _guard(self, action, *args) -> None:
        """Run a file operation; on OSError stop writing for good and say why."""
        try:
            action(*args)
        except OSError as exc:
            disk_full = exc.errno == errno.ENOSPC
            self.status = RecorderStatus.DISK_FULL if disk_full else RecorderStatus.FAILED
            self.info["status"] = self.status.name.lower()
            self.info["error"] = f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": ")
            self._writing = False
            self._pending = []
            self._close_files()
            self._publish_info()
            raise _StopWriting from exc

    def _flush(self, final: bool = False) -> None:
        """Append pending cycles and the frames out of the reorder window (all of them when
        `final`); update the counters."""
        if self._pending:
            chunk = np.concatenate(self._pending) if len(self._pending) > 1 else self._pending[0]
            self._pending = []
            self._npy.append(chunk)
            if self.info["first_seq"] is None:
                self.info["first_seq"] = int(chunk["seq"][0])
            self.info["last_seq"] = int(chunk["seq"][-1])
            self.info["cycles_recorded"] = self._npy.count
        if self._log is not None:
            self._log.flush(final)
            self.info["frames_recorded"] = self._log.written
            self.info["frames_late"] = self._log.late

    def _close_files(self) -> None:
        for close in (
            self._npy.close if self._npy else None,
            self._log.close if self._log is not None else None,
            self._blf_writer.stop if self._blf_writer else None,
        ):
            if close is None:
                continue
            with contextlib.suppress(OSError):
                close()
        self._npy = None
        self._log = None
        self._blf_writer = None

    # --- loop ------------------------------------------------------------------------------
    def _poll(self) -> int:
        """Read both rings once; returns how many records arrived."""
        records, lost = self._cycle_reader.read_new()
        self.info["lost_records"] += lost
        arrived = len(records)
        if self._writing and arrived:
            self._pending.append(records)
        if self._frame_reader is not None:
            frames, flost = self._frame_reader.read_new()
            self.info["frames_lost"] += flost
            arrived += len(frames)
            if self._writing and len(frames) and self._log is not None:
                self._log.add(frames)
        return arrived

    def _publish_info(self) -> None:
        self.control.write_recorder_info(self.status, self.info)

    def run(self) -> dict[str, Any]:
        """Record until the run ends; returns the recording.json document."""
        self._publish_info()
        with contextlib.suppress(OSError):
            (self.run_dir / RESERVE_FILE).write_bytes(bytes(RESERVE_BYTES))
        with contextlib.suppress(_StopWriting):  # status already says why
            self._guard(self._open_files)
        last_flush = time.monotonic()
        end = None
        while end is None:
            self.control.beat_recorder()
            if self.control.state == RunState.DONE:
                end = "run_done"
            elif self._terminate:
                end = "terminated"
            elif not self.control.host_alive():
                end = "host_lost"
            try:
                arrived = self._poll()
                while end is not None and arrived:  # at the end, drain what the rings hold
                    arrived = self._poll()
                now = time.monotonic()
                if self._writing and (end is not None or now - last_flush >= self.flush_interval):
                    self._guard(self._flush, end is not None)
                    last_flush = now
                    self._publish_info()
            except _StopWriting:
                pass  # the status says why; keep draining so the host is never held up
            if end is None:
                time.sleep(self.poll_interval)
        return self._finish(end)

    def _finish(self, end: str) -> dict[str, Any]:
        self._close_files()
        if self.status == RecorderStatus.RECORDING:
            self.status = RecorderStatus.DONE
        self.info["status"] = self.status.name.lower()
        self.info["end"] = end
        with contextlib.suppress(OSError):
            (self.run_dir / RESERVE_FILE).unlink()
        try:
            with open(self.run_dir / RECORDING_JSON, "w") as f:
                json.dump(self.info, f, indent=2)
                f.write("\n")
        except OSError as exc:
            if self.info["error"] is None:
                self.info["error"] = f"{RECORDING_JSON}: {exc.strerror or exc}"
        self._publish_info()
        self.close()
        return self.info

    def close(self) -> None:
        """Detach from the shared memory (the host owns and unlinks it)."""
        for seg in (self.cycles, self.frames, self.control):
            if seg is not None:
                seg.close()


def run_recorder(
    run_dir: str | Path,
    cycle_ring_name: str,
    frame_ring_name: str | None,
    control_name: str,
    **options: Any,
) -> dict[str, Any]:
    """Record in this process until the run ends (SIGINT ignored, SIGTERM finishes cleanly)."""
    recorder = Recorder(run_dir, cycle_ring_name, frame_ring_name, control_name, **options)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, recorder.request_terminate)
    try:
        return recorder.run()
    except BaseException as exc:
        recorder.info["status"] = "failed"
        recorder.info["error"] = f"{type(exc).__name__}: {exc}"
        # The control block may be closed already; the exception itself still propagates.
        with contextlib.suppress(Exception):
            recorder.control.write_recorder_info(RecorderStatus.FAILED, recorder.info)
        raise


def start_recorder(
    run_dir: str | Path,
    cycle_ring_name: str,
    frame_ring_name: str | None,
    control_name: str,
    **options: Any,
) -> multiprocessing.Process:
    """Start the recorder in a new 'spawn' process (no fork of the host's state) and return it.

    ``options``: ``flush_interval`` (s, default 0.25), ``poll_interval`` (s, 0.02), ``blf``
    (also write frames.blf), ``fsync`` (fsync after every chunk). The host can wait for
    ``control.recorder_heartbeat > 0`` to know it is attached.
    """
    ctx = multiprocessing.get_context("spawn")
    proc = ctx.Process(
        target=run_recorder,
        args=(str(run_dir), cycle_ring_name, frame_ring_name, control_name),
        kwargs=options,
        name="rig-recorder",
        daemon=False,
    )
    proc.start()
    return proc


def main(argv: list[str] | None = None) -> int:
    """``python -m rig.record.recorder RUN_DIR --cycles NAME --frames NAME --control NAME``."""
    parser = argparse.ArgumentParser(
        prog="python -m rig.record.recorder", description=__doc__.split("\n")[0]
    )
    parser.add_argument("run_dir")
    parser.add_argument("--cycles", required=True, help="cycle ring shared-memory name")
    parser.add_argument("--frames", default=None, help="frame ring shared-memory name")
    parser.add_argument("--control", required=True, help="control block shared-memory name")
    parser.add_argument("--flush-interval", type=float, default=0.25)
    parser.add_argument("--blf", action="store_true", help="also write frames.blf")
    parser.add_argument("--fsync", action="store_true")
    args = parser.parse_args(argv)
    info = run_recorder(
        args.run_dir,
        args.cycles,
        args.frames,
        args.control,
        flush_interval=args.flush_interval,
        blf=args.blf,
        fsync=args.fsync,
    )
    return 0 if info["status"] == "done" else 1


if __name__ == "__main__":
    raise SystemExit(main())
