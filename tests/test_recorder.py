"""The recorder process: exact recording, kills at any moment, full disk, the candump log."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import signal
import time
from pathlib import Path

import can
import numpy as np
import pytest

from rig.record.layout import CYCLE_DTYPE, FRAME_DTYPE, FRAME_STRUCT
from rig.record.npyfile import NpyAppender
from rig.record.recorder import (
    CYCLES_FILE,
    FRAMES_LOG,
    PAGE_BYTES,
    RECORDING_JSON,
    REORDER_WINDOW_S,
    FrameLog,
    frames_to_messages,
    start_recorder,
)
from rig.record.replay import ReplayError, replay
from rig.record.ring import Ring
from rig.record.runcontrol import RecorderStatus, RunControl, RunState

SPAWN = multiprocessing.get_context("spawn")
NAMES = CYCLE_DTYPE.names
T0 = 1_700_000_000.0
FRAME_IDS = (0x080, 0x181, 0x201, 0x381, 0x7FF, 0x1ABCDE)  # the last needs 29 bits


def cycle_values(i: int) -> tuple:
    """A plausible cycle record k = i, every field a known function of i."""
    t = i * 1e-3
    xd = 0.06 * math.sin(2 * math.pi * t)
    return (
        i, t, xd, 0.12 * math.pi * math.cos(2 * math.pi * t), xd - 1e-4, xd - 1e-4, 0.1, 0.0,
        5e6 + i, 4e6 - i, 1e6 + 2 * i, (i % 4801 - 2400) / 100, (i % 4801 - 2400) / 90,
        int(i % 97 == 0), 1e-3 * (i % 11), 50.0 + i % 7, math.nan if i % 2 else 40.0,
        1e-6 * (i % 13), 2e-4, 2e-5, 3e-4, i % 64, 2, 0,
        3 * i, 2 * i, i // 1000, i // 2000, 0, i // 4000, i // 500, 1, i // 3000, 0,
    )  # fmt: skip


def expected_cycles(n: int, start: int = 0) -> np.ndarray:
    return np.array([cycle_values(i) for i in range(start, start + n)], dtype=CYCLE_DTYPE)


def frame_values(i: int) -> tuple:
    """Frame i: IDs in rotation, every DLC, both directions, an error frame now and then."""
    arb = FRAME_IDS[i % len(FRAME_IDS)]
    dlc = i % 9
    data = bytes((i + k) % 256 for k in range(dlc))
    return (T0 + i * 1e-4, arb, dlc, i % 2, int(i % 1000 == 999), data)


def assert_cycles_equal(got: np.ndarray, want: np.ndarray) -> None:
    assert len(got) == len(want)
    for name in NAMES:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)  # NaN == NaN here


def assert_log_matches(path: Path, n: int, channel: str) -> None:
    """The candump log re-reads with can.LogReader to frames 0..n-1."""
    messages = list(can.LogReader(path))
    assert len(messages) == n
    for i, msg in enumerate(messages):
        ts, arb, dlc, is_rx, is_err, data = frame_values(i)
        assert msg.timestamp == pytest.approx(ts, abs=1e-6)  # candump keeps microseconds
        assert msg.is_error_frame == bool(is_err)
        if is_err:
            continue
        assert msg.channel == channel
        assert msg.arbitration_id == arb
        assert msg.is_extended_id == (arb > 0x7FF)
        assert msg.dlc == dlc and bytes(msg.data) == data
        assert msg.is_rx == bool(is_rx)


class Host:
    """The host's side of recording: owns the rings and the control block."""

    def __init__(self, cycle_capacity: int = 1 << 16, frame_capacity: int = 1 << 16) -> None:
        self.cycles = Ring.create(CYCLE_DTYPE, cycle_capacity)
        self.frames = Ring.create(FRAME_DTYPE, frame_capacity)
        self.control = RunControl.create()
        self.control.write_meta({"experiment": "test", "bus": {"channel": "vcan0"}})

    def start_recorder(self, run_dir: Path, **options) -> multiprocessing.Process:
        proc = start_recorder(
            run_dir, self.cycles.name, self.frames.name, self.control.name, **options
        )
        while self.control.recorder_heartbeat == 0:
            assert proc.is_alive(), "recorder died while starting"
            time.sleep(0.01)
        return proc

    def publish(self, start: int, n: int, frames_per_cycle: int = 1) -> None:
        for i in range(start, start + n):
            self.cycles.publish(*cycle_values(i))
            for f in range(frames_per_cycle):
                self.frames.publish(*frame_values(i * frames_per_cycle + f))

    def close(self) -> None:
        for seg in (self.cycles, self.frames, self.control):
            seg.close()
            seg.unlink()


@pytest.fixture
def host():
    h = Host()
    yield h
    h.close()


def finish(proc: multiprocessing.Process) -> None:
    proc.join(60)
    if proc.is_alive():
        proc.kill()
        pytest.fail("recorder did not finish")


# --- the whole stream ------------------------------------------------------------------------
def test_sixty_seconds_of_cycles_are_recorded_exactly(host, tmp_path):
    n = 60_000
    proc = host.start_recorder(tmp_path)
    host.control.state = RunState.RUNNING
    for start in range(0, n, 1000):  # 1 s of cycles at a time, like a host running fast
        host.publish(start, 1000)
        time.sleep(0.005)
    host.control.state = RunState.DONE
    finish(proc)
    assert proc.exitcode == 0

    info = json.loads((tmp_path / RECORDING_JSON).read_text())
    assert info["status"] == "done" and info["end"] == "run_done" and info["error"] is None
    assert info["cycles_recorded"] == n and info["lost_records"] == 0
    assert (info["first_seq"], info["last_seq"]) == (0, n - 1)
    assert info["frames_recorded"] == n and info["frames_lost"] == 0
    assert info["channel"] == "vcan0"
    assert host.control.recorder_status == RecorderStatus.DONE
    assert host.control.recorder_info == info

    cycles = np.load(tmp_path / CYCLES_FILE)  # plain numpy, nothing from rig
    assert cycles.dtype == CYCLE_DTYPE
    assert_cycles_equal(cycles, expected_cycles(n))
    assert_log_matches(tmp_path / FRAMES_LOG, n, "vcan0")


def test_lapped_recorder_reports_what_it_lost(tmp_path):
    host = Host(cycle_capacity=100, frame_capacity=100)
    try:
        host.publish(0, 1000)  # before the recorder attaches: it can only get the last 99
        proc = host.start_recorder(tmp_path)
        host.control.state = RunState.DONE
        finish(proc)
        info = json.loads((tmp_path / RECORDING_JSON).read_text())
        # it records the 99 the ring still holds and counts the 901 overwritten before
        assert info["cycles_recorded"] == 99 and info["lost_records"] == 901
        assert info["frames_recorded"] == 99 and info["frames_lost"] == 901
        assert (info["first_seq"], info["last_seq"]) == (901, 999)
        assert_cycles_equal(np.load(tmp_path / CYCLES_FILE), expected_cycles(99, start=901))
    finally:
        host.close()


# --- kills -------------------------------------------------------------------------------------
def _doomed_host(names, ready, go) -> None:
    """A host that publishes until it is SIGKILLed."""
    host = Host()
    names.put((host.cycles.name, host.frames.name, host.control.name))
    go.wait()
    host.control.state = RunState.RUNNING
    i = 0
    while True:
        host.publish(i, 200)
        i += 200
        if i >= 2000:
            ready.set()
        time.sleep(0.002)


def test_sigkill_of_the_host_leaves_complete_files(tmp_path):
    names, ready, go = SPAWN.Queue(), SPAWN.Event(), SPAWN.Event()
    writer = SPAWN.Process(target=_doomed_host, args=(names, ready, go))
    writer.start()
    cycle_name, frame_name, control_name = names.get(timeout=60)
    control = RunControl.attach(control_name)
    proc = start_recorder(tmp_path, cycle_name, frame_name, control_name)
    try:
        while control.recorder_heartbeat == 0:
            time.sleep(0.01)
        go.set()
        assert ready.wait(60)
        while control.recorder_info.get("cycles_recorded", 0) == 0:
            time.sleep(0.01)  # at least one chunk on disk: the kill is mid-stream
        os.kill(writer.pid, signal.SIGKILL)
        finish(proc)
        writer.join(60)
        published = Ring.attach(cycle_name, CYCLE_DTYPE)
        frames_published = Ring.attach(frame_name, FRAME_DTYPE)
        n, m = published.write_seq, frames_published.write_seq
        info = json.loads((tmp_path / RECORDING_JSON).read_text())
        assert info["end"] == "host_lost" and info["status"] == "done"
        # the host died, the records it published were in shared memory: none is missing (the
        # kill may land between a cycle's record and its frame's: one frame fewer, then)
        assert info["cycles_recorded"] == n and info["frames_recorded"] == m
        assert n - 1 <= m <= n
        assert_cycles_equal(np.load(tmp_path / CYCLES_FILE), expected_cycles(n))
        assert_log_matches(tmp_path / FRAMES_LOG, m, "vcan0")
        for seg in (published, frames_published):
            seg.close()
            seg.unlink()
    finally:
        if proc.is_alive():
            proc.kill()
        control.close()
        control.unlink()


def test_sigkill_of_the_recorder_leaves_readable_files(host, tmp_path):
    proc = host.start_recorder(tmp_path, flush_interval=0.05)
    host.control.state = RunState.RUNNING
    i = 0
    reported = 0
    while reported < 3000:  # several chunks on disk
        host.publish(i, 100)
        i += 100
        time.sleep(0.001)
        reported = host.control.recorder_info.get("cycles_recorded", 0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.join(60)
    reported_info = host.control.recorder_info
    host.publish(i, 100)  # the host carries on, unaware
    cycles = np.load(tmp_path / CYCLES_FILE)
    # everything the recorder had reported as written is in the file, as a clean prefix
    assert reported_info["cycles_recorded"] <= len(cycles) <= i
    assert_cycles_equal(cycles, expected_cycles(len(cycles)))
    frames = list(can.LogReader(tmp_path / FRAMES_LOG))
    assert reported_info["frames_recorded"] <= len(frames) <= i
    assert_log_matches(tmp_path / FRAMES_LOG, len(frames), "vcan0")
    assert not (tmp_path / RECORDING_JSON).exists()


def test_sigterm_finishes_cleanly(host, tmp_path):
    proc = host.start_recorder(tmp_path)
    host.publish(0, 500)
    os.kill(proc.pid, signal.SIGTERM)
    finish(proc)
    info = json.loads((tmp_path / RECORDING_JSON).read_text())
    assert info["end"] == "terminated" and info["cycles_recorded"] == 500


# --- disk full -------------------------------------------------------------------------------
@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (ENOSPC on write)")
def test_disk_full_stops_recording_not_the_run(host, tmp_path):
    (tmp_path / CYCLES_FILE).symlink_to("/dev/full")  # every write there fails with ENOSPC
    proc = host.start_recorder(tmp_path)
    host.control.state = RunState.RUNNING
    for start in range(0, 3000, 500):
        host.publish(start, 500)  # the writer never notices
        time.sleep(0.01)
    assert host.control.recorder_status == RecorderStatus.DISK_FULL
    assert proc.is_alive()  # still draining (and beating) until the end
    host.control.state = RunState.DONE
    finish(proc)
    assert proc.exitcode == 0
    info = json.loads((tmp_path / RECORDING_JSON).read_text())
    assert info["status"] == "disk_full" and "No space left" in info["error"]
    assert info["cycles_recorded"] == 0
    assert host.control.recorder_info["status"] == "disk_full"


# --- formats ---------------------------------------------------------------------------------
def test_npy_file_ignores_a_chunk_cut_by_a_kill(tmp_path):
    path = tmp_path / "c.npy"
    out = NpyAppender(path, CYCLE_DTYPE)
    assert np.load(path).shape == (0,)
    out.append(expected_cycles(10))
    out.append(expected_cycles(5, start=10))
    # what a kill between "data written" and "header updated" leaves behind
    with open(path, "ab") as f:
        f.write(expected_cycles(3, start=15).tobytes()[:-7])
    assert_cycles_equal(np.load(path), expected_cycles(15))
    assert np.load(path, mmap_mode="r").shape == (15,)
    with pytest.raises(TypeError, match="records of"):
        out.append(np.zeros(2, FRAME_DTYPE))
    out.close()


def test_frames_become_can_messages():
    packed = b"".join(FRAME_STRUCT.pack(*frame_values(i)) for i in range(20))
    frames = np.frombuffer(packed, FRAME_DTYPE)
    msgs = frames_to_messages(frames, channel="can0")
    assert [m.arbitration_id for m in msgs[:6]] == list(FRAME_IDS)
    assert msgs[5].is_extended_id and not msgs[4].is_extended_id
    assert bytes(msgs[3].data) == bytes([3, 4, 5]) and msgs[3].dlc == 3
    assert msgs[3].is_rx and not msgs[2].is_rx and msgs[0].channel == "can0"


def test_replay_sends_the_recorded_frames(host, tmp_path):
    proc = host.start_recorder(tmp_path)
    host.publish(0, 300)
    host.control.state = RunState.DONE
    finish(proc)
    recorded = [m for m in can.LogReader(tmp_path / FRAMES_LOG) if not m.is_error_frame]
    with (
        can.Bus(interface="virtual", channel="replay-test") as tx,
        can.Bus(interface="virtual", channel="replay-test") as rx,
    ):
        sent = replay(tmp_path, tx, speed=10.0, direction="rx")
        got = []
        while (msg := rx.recv(timeout=0)) is not None:
            got.append(msg)
        with pytest.raises(ReplayError, match="no recorded frames"):
            replay(tmp_path / "nothing", tx)
    want = [m for m in recorded if m.is_rx]
    assert sent == len(want) == len(got) == 150
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in want
    ]


# --- frames.log: whole lines, time order -----------------------------------------------------
def packed_frames(values: list[tuple]) -> np.ndarray:
    return np.frombuffer(b"".join(FRAME_STRUCT.pack(*v) for v in values), FRAME_DTYPE)


def assert_whole_lines(path: Path) -> list[can.Message]:
    """The file ends in a whole line and can.LogReader reads every line of it."""
    data = path.read_bytes()
    assert data == b"" or data.endswith(b"\n"), data[-80:]
    lines = [line for line in data.splitlines() if line.strip()]
    messages = list(can.LogReader(path))
    assert len(messages) == len(lines)
    return messages


def spaced(i: int) -> tuple:
    """frame_values(i) stamped 10 ms apart: a few hundred frames span the reorder window."""
    return (T0 + i * 1e-2, *frame_values(i)[1:])


def test_a_write_cut_at_any_page_boundary_leaves_whole_lines(tmp_path):
    """What a kill (SIGKILL while the kernel copies a write) or a full disk can leave: the
    kernel stops a write at a page boundary of the file, so every such prefix must end in a
    whole line that can.LogReader reads, holding the first frames in order."""
    log = FrameLog(tmp_path / FRAMES_LOG, "vcan0")
    n = 4000
    for start in range(0, n, 700):  # chunks of different sizes, lines of different lengths
        log.add(packed_frames([frame_values(i) for i in range(start, min(start + 700, n))]))
        log.flush(final=True)
    log.close()
    data = (tmp_path / FRAMES_LOG).read_bytes()
    assert len(data) > 40 * PAGE_BYTES
    cut = tmp_path / "cut.log"
    seen = 0
    for end in range(PAGE_BYTES, len(data), PAGE_BYTES):
        cut.write_bytes(data[:end])
        messages = assert_whole_lines(cut)
        assert len(messages) >= seen
        seen = len(messages)
        assert_log_matches(cut, seen, "vcan0")
    assert_log_matches(tmp_path / FRAMES_LOG, n, "vcan0")


def test_frames_published_out_of_time_order_are_written_in_order(tmp_path):
    """A received frame keeps its arrival stamp but is published when the host reads it,
    after frames it sent later: the log sorts within REORDER_WINDOW_S."""
    values = [frame_values(i) for i in range(3000)]
    rng = np.random.default_rng(5)
    lag = int(0.5 * REORDER_WINDOW_S / 1e-4)  # frames are 0.1 ms apart
    order = np.argsort(np.arange(3000) + rng.integers(0, lag, 3000), kind="stable")
    log = FrameLog(tmp_path / FRAMES_LOG, "vcan0")
    for start in range(0, 3000, 250):
        log.add(packed_frames([values[k] for k in order[start:start + 250]]))
        log.flush()
    log.flush(final=True)
    log.close()
    assert (log.written, log.late) == (3000, 0)
    assert_log_matches(tmp_path / FRAMES_LOG, 3000, "vcan0")
    # One stamped before a line already written (beyond the window) is kept and counted.
    log = FrameLog(tmp_path / "late.log", "vcan0")
    log.add(packed_frames([spaced(i) for i in range(3000) if i != 500]))
    log.flush()
    log.add(packed_frames([spaced(500)]))
    log.flush(final=True)
    log.close()
    assert (log.written, log.late) == (3000, 1)
    stamps = [m.timestamp for m in can.LogReader(tmp_path / "late.log")]
    late = [k for k, ts in enumerate(stamps) if ts == pytest.approx(spaced(500)[0], abs=1e-6)]
    assert len(late) == 1 and late[0] > 500  # after lines stamped later, its stamp kept
    del stamps[late[0]]
    assert stamps == sorted(stamps)


def _recorder_with_file_size_limit(limit: int, host: Host, run_dir: Path):
    """The recorder as its own program with RLIMIT_FSIZE: a write past `limit` bytes comes
    back short, the next one fails with EFBIG (Python ignores SIGXFSZ)."""
    import resource
    import subprocess
    import sys

    def limit_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.Popen(
        [sys.executable, "-m", "rig.record.recorder", str(run_dir), "--cycles", host.cycles.name,
         "--frames", host.frames.name, "--control", host.control.name, "--flush-interval",
         "0.05"], preexec_fn=limit_files, stderr=subprocess.PIPE)


def test_a_file_size_limit_mid_line_leaves_whole_lines(host, tmp_path):
    limit = 50_000 + 17  # 20 frames (~1 kB of log) per cycle of 203 bytes: the log fills first
    proc = _recorder_with_file_size_limit(limit, host, tmp_path)
    try:
        while host.control.recorder_heartbeat == 0:
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.01)
        host.control.state = RunState.RUNNING
        for i in range(200):
            host.cycles.publish(*cycle_values(i))
            for f in range(20):
                host.frames.publish(*spaced(20 * i + f))
            time.sleep(0.002)
        host.control.state = RunState.DONE
        proc.wait(60)
    finally:
        proc.kill()
    info = json.loads((tmp_path / RECORDING_JSON).read_text())
    assert info["status"] == "failed" and "File too large" in info["error"], info
    assert (tmp_path / FRAMES_LOG).stat().st_size <= limit
    messages = assert_whole_lines(tmp_path / FRAMES_LOG)
    assert len(messages) > 0 and len(messages) >= info["frames_recorded"]
    want = [spaced(i)[0] for i in range(len(messages))]
    assert [m.timestamp for m in messages] == pytest.approx(want, abs=1e-6)
