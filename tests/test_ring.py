"""The shared-memory ring and control block: layout, exact delivery, lapping, other processes."""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import struct
import time

import numpy as np
import pytest

from rig.record.layout import (
    CYCLE_DTYPE,
    CYCLE_FIELDS,
    CYCLE_FORMAT,
    CYCLE_STRUCT,
    FRAME_DTYPE,
    FRAME_STRUCT,
    CycleFlag,
    make_cycle_records,
    struct_for,
)
from rig.record.ring import Ring, RingError
from rig.record.runcontrol import (
    ControlError,
    RecorderStatus,
    RunControl,
    RunState,
    StopSource,
    pid_alive,
)

SPAWN = multiprocessing.get_context("spawn")
KINDS = [CYCLE_DTYPE.fields[name][0] for name in CYCLE_DTYPE.names]


def values_for(i: int) -> tuple:
    """A cycle record whose every field is a distinct function of i (detects torn records)."""
    out = []
    for j, dt in enumerate(KINDS):
        if dt.kind == "f":
            out.append(i + 0.25 * j)
        elif dt.itemsize == 1:
            out.append((i + j) % 256)
        elif dt.itemsize == 4:
            out.append((i * 7 + j) % 2**32)
        else:
            out.append(i)
    return tuple(out)


def expected(indices: np.ndarray) -> np.ndarray:
    """values_for for many indices at once, as records."""
    out = np.zeros(len(indices), CYCLE_DTYPE)
    i = indices.astype(np.int64)
    for j, (name, dt) in enumerate(zip(CYCLE_DTYPE.names, KINDS, strict=True)):
        if dt.kind == "f":
            out[name] = i + 0.25 * j
        elif dt.itemsize == 1:
            out[name] = (i + j) % 256
        elif dt.itemsize == 4:
            out[name] = (i * 7 + j) % 2**32
        else:
            out[name] = i
    return out


def consistent(records: np.ndarray) -> np.ndarray:
    """Per record: does every field agree with its seq (no mix of two writes)?"""
    want = expected(records["seq"])
    ok = np.ones(len(records), bool)
    for name in CYCLE_DTYPE.names:
        ok &= records[name] == want[name]
    return ok


@pytest.fixture
def ring():
    r = Ring.create(CYCLE_DTYPE, 64)
    yield r
    r.close()
    r.unlink()


# --- layout ------------------------------------------------------------------------------------
def test_struct_format_is_derived_from_the_dtype_and_packs_the_same_bytes():
    assert CYCLE_STRUCT.size == CYCLE_DTYPE.itemsize == struct.calcsize(CYCLE_FORMAT)
    assert FRAME_STRUCT.size == FRAME_DTYPE.itemsize
    assert CYCLE_DTYPE.names == tuple(name for name, _ in CYCLE_FIELDS)
    vals = list(values_for(12345))
    vals[CYCLE_DTYPE.names.index("f_load")] = math.nan
    rec = np.frombuffer(CYCLE_STRUCT.pack(*vals), CYCLE_DTYPE)[0]
    for name, v in zip(CYCLE_DTYPE.names, vals, strict=True):
        if name == "f_load":
            assert math.isnan(rec[name])
        else:
            assert rec[name] == v, name
    frame = np.frombuffer(FRAME_STRUCT.pack(1.5, 0x181, 3, 1, 0, b"\x01\x02\x03"), FRAME_DTYPE)[0]
    assert frame["arbitration_id"] == 0x181 and list(frame["data"]) == [1, 2, 3, 0, 0, 0, 0, 0]


def test_layout_is_little_endian_and_packed():
    assert CYCLE_FORMAT.startswith("<")
    assert all(dt.str[0] in "<|" for dt in KINDS)
    with pytest.raises(ValueError, match="not packed"):
        struct_for(np.dtype([("a", "u1"), ("b", "<f8")], align=True))


def test_flags_and_partial_records():
    assert CycleFlag.DEADLINE_MISS | CycleFlag.SATURATED == 0b10010
    recs = make_cycle_records([{"seq": 3, "xd": 0.06, "flags": int(CycleFlag.INTERLOCK)}])
    assert recs["seq"][0] == 3 and recs["xd"][0] == 0.06 and recs["flags"][0] == 32
    assert math.isnan(recs["u"][0]) and recs["tx_frames"][0] == 0


# --- in-process ring behaviour -------------------------------------------------------------
def test_reader_gets_every_record_in_order_across_the_wrap(ring):
    reader = ring.reader()
    got = []
    for i in range(200):
        ring.publish(*values_for(i))
        if i % 37 == 0:
            recs, lost = reader.read_new()
            assert lost == 0
            got.append(recs)
    recs, lost = reader.read_new()
    got.append(recs)
    allrecs = np.concatenate(got)
    np.testing.assert_array_equal(allrecs["seq"], np.arange(200))
    assert consistent(allrecs).all()
    assert ring.write_seq == 200


def test_max_records_reads_in_chunks_without_loss(ring):
    reader = ring.reader()
    for i in range(50):
        ring.publish(*values_for(i))
    first, lost1 = reader.read_new(max_records=20)
    second, lost2 = reader.read_new(max_records=20)
    rest, lost3 = reader.read_new()
    assert (lost1, lost2, lost3) == (0, 0, 0)
    assert list(first["seq"]) == list(range(20))
    assert list(second["seq"]) == list(range(20, 40))
    assert list(rest["seq"]) == list(range(40, 50))
    empty, lost = reader.read_new()
    assert len(empty) == 0 and lost == 0 and empty.dtype == CYCLE_DTYPE


def test_lapped_reader_counts_exactly_what_it_lost(ring):
    reader = ring.reader()
    for i in range(1000):
        ring.publish(*values_for(i))
    recs, lost = reader.read_new()
    # a full ring minus the one slot the writer may be rewriting
    assert len(recs) == ring.capacity - 1
    assert lost == 1000 - (ring.capacity - 1)
    assert list(recs["seq"]) == list(range(1000 - 63, 1000))
    assert reader.total_read + reader.total_lost == 1000


def test_start_positions(ring):
    for i in range(100):
        ring.publish(*values_for(i))
    recs, lost = ring.reader("first").read_new()
    assert (recs["seq"][0], len(recs), lost) == (37, 63, 37)
    recs, lost = ring.reader("oldest").read_new()
    assert (recs["seq"][0], len(recs), lost) == (37, 63, 0)
    with pytest.raises(ValueError, match="start must be"):
        ring.reader("latest")


def test_newest_reader_skips_the_past(ring):
    for i in range(10):
        ring.publish(*values_for(i))
    reader = ring.reader("newest")
    assert len(reader.read_new()[0]) == 0
    ring.publish(*values_for(10))
    recs, lost = reader.read_new()
    assert list(recs["seq"]) == [10] and lost == 0


def test_attach_checks_the_record_layout(ring):
    with pytest.raises(RingError, match="another layout"):
        Ring.attach(ring.name, FRAME_DTYPE)
    with pytest.raises(FileNotFoundError):
        Ring.attach("rig_no_such_ring_segment", CYCLE_DTYPE)
    with pytest.raises(ValueError, match="capacity"):
        Ring.create(CYCLE_DTYPE, 1)


# --- other processes ---------------------------------------------------------------------------
def _reader_proc(name: str, ready, go, done_name: str, out) -> None:
    ring = Ring.attach(name, CYCLE_DTYPE)
    control = RunControl.attach(done_name)
    reader = ring.reader("oldest")
    ready.set()
    go.wait()
    seqs, lost, bad = [], 0, 0
    while True:
        finished = control.state == RunState.DONE
        recs, n_lost = reader.read_new()
        lost += n_lost
        bad += int((~consistent(recs)).sum())
        seqs.append(recs["seq"].copy())
        if finished and len(recs) == 0:
            break
    seqs = np.concatenate(seqs)
    out.put((seqs.tolist(), lost, bad))
    ring.close()
    control.close()


def _run_readers(n_readers: int, capacity: int, n_records: int, concurrent: bool):
    ring = Ring.create(CYCLE_DTYPE, capacity)
    control = RunControl.create()
    out = SPAWN.Queue()
    go = SPAWN.Event()
    readies = [SPAWN.Event() for _ in range(n_readers)]
    procs = [
        SPAWN.Process(target=_reader_proc, args=(ring.name, r, go, control.name, out))
        for r in readies
    ]
    try:
        for p in procs:
            p.start()
        for r in readies:
            assert r.wait(60)
        if concurrent:
            go.set()
        for i in range(n_records):
            ring.publish(*values_for(i))
        control.state = RunState.DONE
        go.set()
        results = [out.get(timeout=60) for _ in procs]
        for p in procs:
            p.join(60)
            assert p.exitcode == 0
        return results
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
        ring.close()
        ring.unlink()
        control.close()
        control.unlink()


def test_readers_in_other_processes_see_every_record_in_order():
    # capacity above the record count: nothing can be lapped, whatever the scheduling
    for seqs, lost, bad in _run_readers(2, 1 << 15, 20_000, concurrent=True):
        assert lost == 0 and bad == 0
        assert seqs == list(range(20_000))


def test_reader_in_another_process_counts_lapping_exactly():
    # the reader starts only after the writer lapped it many times: the count is known
    ((seqs, lost, bad),) = _run_readers(1, 100, 1000, concurrent=False)
    assert bad == 0
    assert seqs == list(range(901, 1000))
    assert lost == 901


def test_concurrent_lapping_loses_nothing_silently():
    # a small ring and a writer running flat out: whatever the reader misses is counted, and
    # no record it does return is a mix of two writes
    for seqs, lost, bad in _run_readers(2, 32, 50_000, concurrent=True):
        assert bad == 0
        assert seqs, "the last records are always still in the ring at the end"
        steps = np.diff(seqs)
        assert (steps > 0).all()
        # every index the reader skipped is one it reported lost, and nothing else
        skipped = seqs[0] + int((steps - 1).sum()) + (50_000 - 1 - seqs[-1])
        assert lost == skipped
        assert len(seqs) + lost == 50_000


def _watch_counters(ring_name: str, control_name: str, ready, out) -> None:
    ring = Ring.attach(ring_name, CYCLE_DTYPE)
    control = RunControl.attach(control_name)
    ready.set()
    last_seq = last_beat = 0
    backwards = 0
    while control.state != RunState.DONE:
        seq, beat = ring.write_seq, control.recorder_heartbeat
        backwards += (seq < last_seq) + (beat < last_beat)
        last_seq, last_beat = seq, beat
    out.put(backwards)


def test_counters_never_read_backwards_while_written():
    # struct.pack_into zero-fills before writing; counters written that way were seen at 0
    # by a concurrent reader, which then trusted torn records
    ring = Ring.create(CYCLE_DTYPE, 64)
    control = RunControl.create()
    ready, out = SPAWN.Event(), SPAWN.Queue()
    p = SPAWN.Process(target=_watch_counters, args=(ring.name, control.name, ready, out))
    p.start()
    try:
        assert ready.wait(60)
        for i in range(100_000):
            ring.publish(*values_for(i))
            control.beat_recorder()
        control.state = RunState.DONE
        assert out.get(timeout=60) == 0
        p.join(60)
    finally:
        if p.is_alive():
            p.kill()
        for seg in (ring, control):
            seg.close()
            seg.unlink()


# --- control block ---------------------------------------------------------------------------
def _control_child(name: str) -> None:
    control = RunControl.attach(name)
    meta = control.meta
    control.request_stop(StopSource.DASHBOARD_KEY)
    control.beat_dashboard()
    control.write_recorder_info(RecorderStatus.DONE, {"seen": meta["experiment"]})
    control.close()


def test_control_block_between_processes():
    control = RunControl.create()
    try:
        assert control.state == RunState.STARTING and not control.stop_requested
        assert control.host_pid == os.getpid() and control.host_alive()
        assert control.dashboard_silence() == math.inf
        control.write_meta({"experiment": "sine60", "duration_s": 10.0, "plant": {"A1": 1e-3}})
        control.state = RunState.RUNNING
        p = SPAWN.Process(target=_control_child, args=(control.name,))
        p.start()
        p.join(60)
        assert p.exitcode == 0
        assert control.stop_requested and control.stop_source == StopSource.DASHBOARD_KEY
        control.request_stop(StopSource.HOST)  # the first requester is kept
        assert control.stop_source == StopSource.DASHBOARD_KEY
        assert control.dashboard_heartbeat == 1 and control.dashboard_silence() < math.inf
        assert control.recorder_status == RecorderStatus.DONE
        assert control.recorder_info == {"seen": "sine60"}
        merged = control.update_meta(stop_reason="operator", exit=0)
        assert merged["plant"] == {"A1": 1e-3} and control.meta["stop_reason"] == "operator"
        with pytest.raises(ControlError, match="exceed"):
            control.write_meta({"blob": "x" * 40_000})
        assert control.meta["experiment"] == "sine60"  # a refused write leaves the old one
    finally:
        control.close()
        control.unlink()


def _sleep_forever() -> None:
    signal.pause()


def test_pid_alive_sees_a_killed_child_before_it_is_reaped():
    p = SPAWN.Process(target=_sleep_forever)
    p.start()
    assert pid_alive(p.pid)
    os.kill(p.pid, signal.SIGKILL)
    # not joined yet: a zombie, which os.kill(pid, 0) alone would call alive
    for _ in range(100_000):
        if not pid_alive(p.pid):
            break
        time.sleep(0.001)
    assert not pid_alive(p.pid)
    p.join(60)
    assert not pid_alive(p.pid)


def _rss_shmem() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("RssShmem:"):
                return int(line.split()[1]) * 1024
    pytest.skip("no RssShmem in /proc/self/status")


def test_a_new_ring_is_in_memory_before_the_first_publish():
    # The cycle's first lap through a ring must not page-fault: its pages are written at
    # creation, so publishing a lap of records maps nothing new.
    before = _rss_shmem()
    ring = Ring.create(FRAME_DTYPE, 1 << 17)
    try:
        size = ring.capacity * ring.record_size
        created = _rss_shmem()
        assert created - before >= size
        for i in range(ring.capacity):
            ring.publish(float(i), 0x11, 8, True, False, bytes(8))
        assert _rss_shmem() == created
    finally:
        ring.close()
        ring.unlink()
