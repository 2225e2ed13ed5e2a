"""Smoke test of the vcan set-up: two processes exchange frames over SocketCAN with python-can.

Why: every vcan test relies on frames crossing a process boundary through the kernel bus
(host in one process, emulator in another). If this fails, the others cannot mean anything.
The peer transforms what it receives, so an answer proves the other process read the frame.
Waits are bounded generously (Python under qemu TCG starts ~15x slower) and never asserted on.
"""

from __future__ import annotations

import contextlib
import select
import subprocess
import sys
from collections.abc import Iterator

import can
import pytest

REQUEST_ID = 0x120
REPLY_ID = 0x121
BURST_ID = 0x1ABCDE0  # 29-bit, to cover extended identifiers too
N_FRAMES = 50
WAIT_S = 120.0  # bound for the peer's start-up and each frame under emulation

# The peer: opens its own bus, says "ready" once its filter is bound (no frame can be missed
# after that), then either echoes N requests transformed or sends a burst, and exits.
PEER = """
import sys
import can

channel, mode = sys.argv[1], sys.argv[2]
n, req, rep, burst, wait = (int(a) for a in sys.argv[3:])
if mode == "echo":
    filters = [{"can_id": req, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="socketcan", channel=channel, can_filters=filters) as bus:
        print("ready", flush=True)
        for _ in range(n):
            msg = bus.recv(wait)
            if msg is None:
                sys.exit("peer: request missing")
            bus.send(can.Message(arbitration_id=rep, is_extended_id=False,
                                 data=bytes(0xFF - b for b in msg.data)))
else:
    with can.Bus(interface="socketcan", channel=channel) as bus:
        print("ready", flush=True)
        sys.stdin.readline()  # go
        for k in range(n):
            bus.send(can.Message(arbitration_id=burst, is_extended_id=True,
                                 data=k.to_bytes(2, "big") + bytes(range(6))))
"""


@contextlib.contextmanager
def peer_process(channel: str, mode: str) -> Iterator[subprocess.Popen[str]]:
    """Run the peer; wait (bounded) for "ready"; on exit require its success, or kill it."""
    args = [str(v) for v in (N_FRAMES, REQUEST_ID, REPLY_ID, BURST_ID, int(WAIT_S))]
    proc = subprocess.Popen(
        [sys.executable, "-c", PEER, channel, mode, *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    readable, _, _ = select.select([proc.stdout], [], [], WAIT_S)
    if not readable or proc.stdout.readline().strip() != "ready":
        proc.kill()
        pytest.fail(f"peer did not start: {proc.communicate()[1].strip()}")
    try:
        yield proc
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    try:
        _, err = proc.communicate(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail("peer did not exit")
    assert proc.returncode == 0, err


@pytest.fixture
def bus(vcan_channel: str) -> Iterator[can.BusABC]:
    with can.Bus(interface="socketcan", channel=vcan_channel) as b:
        yield b


def test_request_reply_across_processes(bus: can.BusABC, vcan_channel: str) -> None:
    bus.set_filters([{"can_id": REPLY_ID, "can_mask": 0x7FF, "extended": False}])
    with peer_process(vcan_channel, "echo"):
        for k in range(N_FRAMES):
            payload = bytes([k, 0x00, 0xFF, 0x5A, k ^ 0xA5])
            bus.send(can.Message(arbitration_id=REQUEST_ID, is_extended_id=False, data=payload))
            reply = bus.recv(WAIT_S)
            assert reply is not None, f"no reply to request {k}"
            assert reply.arbitration_id == REPLY_ID
            assert not reply.is_extended_id
            assert bytes(reply.data) == bytes(0xFF - b for b in payload)


def test_burst_arrives_complete_and_in_order(bus: can.BusABC, vcan_channel: str) -> None:
    bus.set_filters([{"can_id": BURST_ID, "can_mask": 0x1FFFFFFF, "extended": True}])
    with peer_process(vcan_channel, "burst") as peer:
        peer.stdin.write("go\n")
        peer.stdin.flush()
        got = []
        for _ in range(N_FRAMES):
            msg = bus.recv(WAIT_S)
            assert msg is not None, f"burst stopped after {len(got)} frames"
            assert msg.is_extended_id and msg.arbitration_id == BURST_ID
            assert bytes(msg.data[2:]) == bytes(range(6))
            got.append(int.from_bytes(msg.data[:2], "big"))
    assert got == list(range(N_FRAMES))
