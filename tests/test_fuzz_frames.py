"""Fuzzing the decoders: random and mutated frames for every ID (and random IDs and DLCs).

Into the host: the frames go out on the virtual bus from a second node while the host waits for
its FEEDBACK (`ConditionerClient.wait_feedback`, then `drain`), so they pass through python-can, the
Link and `ConditionerClient._dispatch` exactly as on a bench. Into the emulator: the same, served by
`serve_pending`. Nothing may raise, and every frame must land in exactly one counter: the
expected counter comes from an oracle independent of the compiled codec (the DBC's DLC and
`rig.protocol.frame_crc`, the reference CRC).
"""

from __future__ import annotations

import itertools
import os

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.emulator import Emulator, EmulatorConfig
from rig.host.bus import Link
from rig.host.client import ConditionerClient
from rig.protocol import frame_crc, load_protocol

P = load_protocol()
CODECS = {c.frame_id: c for c in P.by_id.values()}
HOST_OWN = (P.sync.frame_id, P.command.frame_id, P.config_req.frame_id)
CONDITIONER_OWN = (P.feedback.frame_id, P.aux.frame_id, P.status.frame_id, P.diag.frame_id,
                   P.config_reply.frame_id)
_channels = itertools.count()
FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def valid(frame_id: int, body: bytes) -> bytes:
    """A frame of that ID with the DBC's length and the right CRC (any signal values)."""
    body = (body + bytes(8))[: CODECS[frame_id].length - 1]
    return body + bytes((frame_crc(frame_id, body),))


@st.composite
def frames(draw, ids: tuple[int, ...]):
    """(arbitration_id, data, extended, remote): valid, mutated or random."""
    how = draw(st.sampled_from(("valid", "bitflip", "resize", "random", "wrong_id")))
    extended = draw(st.booleans()) if how == "random" else False
    remote = how == "random" and draw(st.integers(0, 9)) == 0
    if how == "random":
        fid = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
        data = draw(st.binary(min_size=0, max_size=8))
        return fid, b"" if remote else data, extended, remote
    fid = draw(st.sampled_from(ids))
    data = valid(fid, draw(st.binary(min_size=7, max_size=7)))
    if how == "bitflip":
        bit = draw(st.integers(0, 8 * len(data) - 1))
        data = bytearray(data)
        data[bit // 8] ^= 1 << (bit % 8)
        data = bytes(data)
    elif how == "resize":
        size = draw(st.integers(0, 8).filter(lambda n, d=data: n != len(d)))
        data = (data + bytes(8))[:size]
    elif how == "wrong_id":
        fid = draw(st.sampled_from([i for i in CODECS if i != fid]))
    return fid, data, False, False


def expected_bucket(fid: int, data: bytes, extended: bool) -> str:
    """Where a frame must be counted, decided from the DBC and the reference CRC alone."""
    if extended or fid not in CODECS:
        return "unknown"
    codec = CODECS[fid]
    if len(data) != codec.length:
        return "dlc"
    if frame_crc(fid, data[:-1]) != data[-1]:
        return "crc"
    return "valid"


@pytest.fixture
def pair():
    channel = f"fuzz-{os.getpid()}-{next(_channels)}"
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    yield a, b
    a.shutdown()
    b.shutdown()


def _send(bus: can.BusABC, batch) -> None:
    for fid, data, extended, remote in batch:
        bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=extended,
                             is_remote_frame=remote, dlc=len(data), check=False))


@FUZZ
@given(batch=st.lists(frames(CONDITIONER_OWN), min_size=1, max_size=40))
def test_host_decoder_counts_every_bad_frame_and_never_raises(pair, batch):
    # The host's own IDs (SYNC, COMMAND, CONFIG_REQ) from another node: counted apart, below.
    batch = [f for f in batch if f[2] or f[0] not in HOST_OWN]
    host_bus, node = pair
    host = ConditionerClient(Link(host_bus), P)
    host.send_sync()  # the host now waits for FEEDBACK with this SYNC's counter
    want = host.out.sequence
    _send(node, batch)
    got = host.wait_feedback(host.clock() + 0.05)
    host.drain(0.0)
    buckets = {"unknown": 0, "dlc": 0, "crc": 0, "valid": 0}
    awaited = stale = 0
    for fid, data, extended, _ in batch:
        bucket = expected_bucket(fid, data, extended)
        buckets[bucket] += 1
        if bucket == "valid" and fid == P.feedback.frame_id:
            if awaited:
                continue  # read by drain() after wait_feedback returned: not awaited, not late
            if P.feedback.decode_dict(data)["Counter"] == want:
                awaited = 1  # the one wait_feedback returned on
            else:
                stale += 1  # an answer to another SYNC, read while waiting: late
    assert got == bool(awaited)
    assert host.errors.unknown_ids == buckets["unknown"]
    assert host.errors.dlc_errors == buckets["dlc"]
    assert host.crc_errors == buckets["crc"]
    assert host.errors.stale_feedback == stale
    assert host.feedback.count == awaited
    # Every frame accounted for, once: the bad ones in the error counters, the rest used.
    assert host.link.rx_frames == len(batch)
    errors = host.errors
    bad = errors.unknown_ids + errors.dlc_errors + host.crc_errors + errors.stale_feedback
    assert bad == len(batch) - buckets["valid"] + stale


def test_frames_with_the_hosts_own_ids_from_another_node_are_counted(pair):
    host_bus, node = pair
    host = ConditionerClient(Link(host_bus), P)
    _send(node, [(P.sync.frame_id, valid(P.sync.frame_id, bytes(7)), False, False),
                 (P.command.frame_id, valid(P.command.frame_id, bytes(7)), False, False)])
    host.drain(0.05)
    assert host.foreign_host_frames == 2 and host.errors.unknown_ids == 0


@FUZZ
@given(batch=st.lists(frames(tuple(CODECS)), min_size=1, max_size=40))
def test_emulator_decoder_counts_every_frame_and_never_raises(pair, batch):
    host_bus, emu_bus = pair
    emulator = Emulator(emu_bus, EmulatorConfig(mode="lockstep"), protocol=P)
    _send(host_bus, batch)
    served = emulator.serve_pending()
    assert served == len(batch) == emulator.rx_frames
    # A partition of what arrived: applied host frames, discarded bad ones, ignored ones.
    assert emulator.rx_frames == (emulator.syncs + emulator.commands + emulator.config_requests
                                  + emulator.crc_errors + emulator.unknown_ids
                                  + emulator.ignored_frames)
    host_frames = [f for f in batch if not f[2] and not f[3] and f[0] in HOST_OWN]
    bad = sum(expected_bucket(fid, data, False) in ("dlc", "crc")
              for fid, data, _, _ in host_frames)
    assert emulator.crc_errors == bad  # DLC errors are counted there too (and in dlc_errors)
    assert emulator.dlc_errors == sum(expected_bucket(fid, data, False) == "dlc"
                                      for fid, data, _, _ in host_frames)
    unknown = sum(1 for fid, _, ext, remote in batch
                  if not ext and not remote and fid not in CODECS)
    assert emulator.unknown_ids == unknown
    # It still answers a clean cycle afterwards: the fuzz left it working.
    while host_bus.recv(0.0) is not None:
        pass  # what it answered to the fuzz
    host_bus.send(can.Message(arbitration_id=P.sync.frame_id, is_extended_id=False,
                              data=P.sync.encode(3)))
    emulator.serve_pending()
    msg = host_bus.recv(0.0)
    while msg is not None and msg.arbitration_id != P.feedback.frame_id:
        msg = host_bus.recv(0.0)
    assert msg is not None and P.feedback.decode_dict(msg.data)["Counter"] == 3
