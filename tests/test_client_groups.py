"""The groups of the host's client of the conditioner (rig.host.clientstate), each on its own and
fed through a real python-can virtual bus and the Link, as the cycle feeds them."""

from __future__ import annotations

import itertools
import os

import can
import pytest

from rig.host.bus import Link
from rig.host.client import ConditionerClient, state_name
from rig.host.clientstate import (
    CONFIG_OK,
    CONFIG_READ,
    CONTRACT_FINGERPRINT,
    FingerprintProbe,
    Inbound,
    OutgoingFrames,
)
from rig.protocol import COUNTER_MODULO, load_protocol
from rig.protocol.fingerprint import as_config_value, describe
from rig.record.layout import CondState

P = load_protocol()
_channels = itertools.count()
NOT_SUPPORTED = P.config_reply.signals["Status"].choices
REFUSED = next(k for k, name in NOT_SUPPORTED.items() if name != "OK")


@pytest.fixture
def pair():
    """The client on one node of a virtual bus, and a second node playing the conditioner."""
    channel = f"client-groups-{os.getpid()}-{next(_channels)}"
    host_bus = can.Bus(interface="virtual", channel=channel)
    node = can.Bus(interface="virtual", channel=channel)
    yield ConditionerClient(Link(host_bus), P), node
    host_bus.shutdown()
    node.shutdown()


def _send(node: can.BusABC, codec, *values) -> None:
    node.send(can.Message(arbitration_id=codec.frame_id, is_extended_id=False,
                          data=codec.encode(*values)))


def _received(node: can.BusABC) -> list[can.Message]:
    frames = []
    while (msg := node.recv(0.0)) is not None:
        frames.append(msg)
    return frames


# ---------------------------------------------------------------------- OutgoingFrames
def test_the_sync_payloads_carry_each_counter_value_once() -> None:
    out = OutgoingFrames(P)
    assert [P.sync.decode_dict(d)["Counter"] for d in out.sync_payloads] == list(
        range(COUNTER_MODULO))
    assert out.sequence == -1  # nothing sent yet: the first SYNC carries 0


def test_config_requests_count_their_counter_round_and_fill_the_frame() -> None:
    out = OutgoingFrames(P)
    counters = [out.next_config(CONFIG_READ, CONTRACT_FINGERPRINT, 7)
                for _ in range(COUNTER_MODULO + 2)]
    assert counters == [*range(COUNTER_MODULO), 0, 1]
    values = P.config_req.decode_dict(bytes(out.config.data))
    assert (values["Param"], values["Value"], values["Counter"]) == (CONTRACT_FINGERPRINT, 7, 1)
    assert out.config.arbitration_id == P.config_req.frame_id


def test_sync_and_command_reuse_one_frame_each(pair) -> None:
    client, node = pair
    sync, command = client.out.sync, client.out.command
    for _ in range(3):
        client.send_sync()
        client.send_command(1.5, True)
    assert client.out.sync is sync and client.out.command is command
    sent = _received(node)
    assert [P.sync.decode_dict(m.data)["Counter"] for m in sent[::2]] == [0, 1, 2]
    cmd = P.command.decode_dict(sent[-1].data)
    assert (cmd["ValveVoltage"], cmd["Enable"], cmd["Counter"]) == (pytest.approx(1.5), 1, 2)


# ---------------------------------------------------------------------- Inbound
def test_inbound_routes_every_slow_frame_and_knows_the_hosts_own_ids() -> None:
    seen = []
    slow = (P.aux, P.status, P.diag, P.config_reply)
    inbound = Inbound(P, {c.frame_id: seen.append for c in slow})
    assert inbound.feedback_id == P.feedback.frame_id
    assert {fid: inbound.slow_counter[fid] for fid in inbound.handlers} == {
        c.frame_id: c.counter_index for c in slow}
    assert inbound.host_ids == {P.sync.frame_id, P.command.frame_id, P.config_req.frame_id}
    data = P.diag.encode(1, 2, 3, 4)
    inbound.handlers[P.diag.frame_id](inbound.slow_decode[P.diag.frame_id](data))
    assert seen == [(1, 2, 3, 4)]


# ---------------------------------------------------------------------- LastFeedback
def test_the_awaited_feedback_fills_the_cycle_values_and_the_last_feedback(pair) -> None:
    client, node = pair
    client.send_sync()
    _send(node, P.feedback, 0.01, 2e6, 1e6, 0, 1, 0, 1, 0)
    assert client.wait_feedback(client.clock() + 0.5)
    assert (client.position, client.pressure_a, client.pressure_b) == pytest.approx(
        (0.01, 2e6, 1e6), rel=1e-3)
    assert (client.fault, client.estop) == (False, False)
    last = client.feedback
    assert (last.enabled, last.watchdog_tripped, last.count) == (True, True, 1)
    assert 0.0 < last.time <= client.clock()
    _send(node, P.feedback, 0.02, 0.0, 0.0, 0, 0, 1, 0, 1)  # counter 0 again: already used
    client.send_sync()  # now waiting for counter 1: the repeat is stale
    assert not client.wait_feedback(client.clock() + 0.05)
    assert (client.errors.stale_feedback, last.count, client.position) == (
        1, 1, pytest.approx(0.01, rel=1e-3))


# ---------------------------------------------------------------------- SlowReport
def test_slow_frames_fill_the_cycle_values_and_the_report(pair) -> None:
    client, node = pair
    _send(node, P.status, 3, 0, 6, P.version, 2, 7, 99, 4)
    _send(node, P.aux, 20e6, -150.0, 41.0, 0)
    _send(node, P.diag, 5, 6, 7, 0)
    client.drain(0.05)
    assert (client.state, client.fault_code, client.heartbeats) == (3, 6, 1)
    assert (client.supply_pressure, client.load_force) == pytest.approx((20e6, -150.0), rel=1e-3)
    r = client.reported
    assert (r.protocol_version, r.firmware, r.firmware_text) == (P.version, (2, 7), "2.7")
    assert (r.uptime_s, r.watchdog_trips) == (99, 4)
    assert r.oil_temperature == pytest.approx(41.0, abs=1.0)
    assert (r.crc_errors, r.counter_errors, r.late_commands) == (5, 6, 7)
    assert r.heartbeat_time > float("-inf")


def test_a_config_request_forgets_the_last_reply_until_the_next(pair) -> None:
    client, node = pair
    _send(node, P.config_reply, CONFIG_OK, 3, 42, 0)
    client.drain(0.05)
    assert client.reported.config_reply == (CONFIG_OK, 3, 42, 0)
    assert client.send_config(CONFIG_READ, 3, 0) == 0
    assert client.reported.config_reply is None


# ---------------------------------------------------------------------- FrameErrors
def test_a_command_the_dbc_refuses_is_counted_and_sent_as_0_v_disabled(pair) -> None:
    client, node = pair
    client.send_sync()
    client.send_command(float("inf"), True)
    cmd = P.command.decode_dict(_received(node)[-1].data)
    assert (cmd["ValveVoltage"], cmd["Enable"]) == (0.0, 0)
    assert client.errors.encode_refused == 1


def test_receive_errors_land_in_the_counter_of_their_kind(pair) -> None:
    client, node = pair
    good = P.diag.encode(0, 0, 0, 0)
    bad_crc = good[:-1] + bytes(((good[-1] + 1) & 0xFF,))
    for fid, data, extended in ((P.diag.frame_id, bad_crc, False),
                                (P.diag.frame_id, good[:-2], False),
                                (0x7F0, good, False), (P.diag.frame_id, good, True),
                                (P.command.frame_id, P.command.encode(0.0, 0, 0, 0), False)):
        node.send(can.Message(arbitration_id=fid, data=data, is_extended_id=extended))
    client.drain(0.05)
    e = client.errors
    assert (client.crc_errors, e.dlc_errors, e.unknown_ids, client.foreign_host_frames) == (
        1, 1, 2, 1)


# ---------------------------------------------------------------------- FingerprintProbe
def test_the_probe_asks_again_only_while_unanswered_and_after_its_retry_time() -> None:
    asked = []

    def send(op: int, param: int, value: int) -> int:
        asked.append((op, param, value))
        return len(asked) - 1  # the counter each request carried

    probe = FingerprintProbe(retry_s=0.02)
    assert probe.ask(1.000, send) and not probe.ask(1.015, send)
    assert probe.ask(1.021, send)
    assert asked == [(CONFIG_READ, CONTRACT_FINGERPRINT, 0)] * 2
    probe.on_reply(CONFIG_OK, CONTRACT_FINGERPRINT, as_config_value(0x1234), 7, str)
    assert probe.fingerprint is None and not probe.answered  # a counter never asked with
    probe.on_reply(CONFIG_OK, CONTRACT_FINGERPRINT - 1, as_config_value(0x1234), 1, str)
    assert probe.fingerprint is None  # another parameter's reply
    probe.on_reply(CONFIG_OK, CONTRACT_FINGERPRINT, as_config_value(0xDEADBEEF), 0, str)
    assert probe.fingerprint == 0xDEADBEEF and probe.answered  # the first question's counts
    assert not probe.ask(5.0, send) and len(asked) == 2


def test_a_conditioner_slower_than_the_retry_is_still_heard() -> None:
    # Each reply comes 70 ms after its question, 3.5x the first wait: when only the last
    # question's reply counted, every reply came after the next question had superseded it.
    probe = FingerprintProbe(retry_s=0.02)
    pending: list[tuple[float, int]] = []  # (due, counter)
    asked_at = []
    t = 0.0
    while probe.fingerprint is None and t < 2.0:
        if probe.ask(t, lambda op, param, value: len(asked_at)):
            pending.append((t + 0.070, len(asked_at)))  # the counter the question was sent with
            asked_at.append(t)
        for due, counter in [p for p in pending if p[0] <= t]:
            pending.remove((due, counter))
            probe.on_reply(CONFIG_OK, CONTRACT_FINGERPRINT, as_config_value(0xBEEF), counter,
                           str)
        t = round(t + 0.001, 3)
    assert probe.fingerprint == 0xBEEF
    waits = [b - a for a, b in itertools.pairwise(asked_at)]
    assert waits == pytest.approx([0.02, 0.04, 0.08][:len(waits)], abs=1.5e-3)
    assert t < 0.08  # the first question's reply, 70 ms after it


def test_a_refusal_answers_the_probe_and_is_asked_again() -> None:
    probe = FingerprintProbe(retry_s=0.02)
    probe.ask(0.0, lambda op, param, value: 9)
    probe.on_reply(REFUSED, CONTRACT_FINGERPRINT, 0, 9, NOT_SUPPORTED.get)
    assert probe.answered and probe.refusal == NOT_SUPPORTED[REFUSED]
    assert probe.ask(0.05, lambda op, param, value: 10)
    why = probe.problem(P)
    assert f"CONTRACT_FINGERPRINT: CONFIG_REPLY {NOT_SUPPORTED[REFUSED]}" in why
    assert why.endswith("refused before enabling")


def test_the_probe_names_a_mismatch_and_accepts_the_hosts_own_fingerprint() -> None:
    probe = FingerprintProbe()
    assert "no CONFIG_REPLY" in probe.problem(P)
    probe.fingerprint = P.fingerprint ^ 1
    assert probe.problem(P, "their.dbc").startswith("frame contract mismatch: host DBC ")
    assert "(its DBC their.dbc)" in probe.problem(P, "their.dbc")
    probe.fingerprint = P.fingerprint
    assert probe.problem(P) is None


def test_the_client_reads_the_fingerprint_through_the_bus(pair) -> None:
    client, node = pair
    client.ask_fingerprint()
    req = P.config_req.decode_dict(_received(node)[-1].data)
    assert (req["Op"], req["Param"]) == (CONFIG_READ, CONTRACT_FINGERPRINT)
    _send(node, P.config_reply, CONFIG_OK, CONTRACT_FINGERPRINT,
          as_config_value(P.fingerprint), req["Counter"])
    client.drain(0.05)
    assert client.probe.fingerprint == P.fingerprint and client.contract_problem() is None


# ---------------------------------------------------------------------- the run summary's parts
def test_bus_counters_are_the_links_counts_and_every_counted_problem(pair) -> None:
    client, node = pair
    good = P.diag.encode(0, 0, 0, 0)
    node.send(can.Message(arbitration_id=P.diag.frame_id, data=good[:-1] + bytes(
        ((good[-1] + 1) & 0xFF,)), is_extended_id=False))
    node.send(can.Message(arbitration_id=0x7F0, data=good, is_extended_id=False))
    node.send(can.Message(arbitration_id=P.sync.frame_id, data=P.sync.encode(0),
                          is_extended_id=False))
    client.send_sync()
    client.send_command(float("nan"), True)
    client.drain(0.05)
    counters = client.bus_counters()
    assert list(counters) == [
        "tx_frames", "rx_frames", "tx_errors", "tx_buffer_full", "error_frames", "crc_errors",
        "counter_errors", "dlc_errors", "unknown_ids", "stale_feedback", "foreign_host_frames",
        "encode_refused"]
    assert counters == {"tx_frames": 2, "rx_frames": 3, "tx_errors": 0, "tx_buffer_full": 0,
                        "error_frames": 0, "crc_errors": 1, "counter_errors": 0,
                        "dlc_errors": 0, "unknown_ids": 1, "stale_feedback": 0,
                        "foreign_host_frames": 1, "encode_refused": 1}


def test_the_conditioner_report_prefers_the_state_seen_after_the_stop(pair) -> None:
    client, node = pair
    _send(node, P.status, 2, 0, 0, P.version, 1, 3, 5, 2)
    _send(node, P.diag, 4, 5, 6, 0)
    client.drain(0.05)
    report = client.conditioner_report({})
    assert report == {
        "state": "ENABLED", "state_from": "last STATUS", "enabled_after_stop": None,
        "fault": "NONE", "protocol_version": P.version, "contract_fingerprint": None,
        "firmware": "1.3", "watchdog_trips": 2, "heartbeats": 1, "crc_errors_seen": 4,
        "counter_errors_seen": 5, "late_commands_seen": 6}
    client.probe.fingerprint = 0xABCD0123
    after = client.conditioner_report({"state": "DISABLED", "enabled": False,
                                       "state_from": "FEEDBACK after the safe stop"})
    assert (after["state"], after["state_from"], after["enabled_after_stop"]) == (
        "DISABLED", "FEEDBACK after the safe stop", False)
    assert after["contract_fingerprint"] == describe(0xABCD0123)


# ---------------------------------------------------------------------- CondState
def test_cond_state_is_the_dbcs_state_value_table() -> None:
    assert P.status.signals["State"].choices == {s.value: s.name for s in CondState}


def test_the_state_is_named_by_cond_state_and_an_undefined_value_by_its_number(pair) -> None:
    client, node = pair
    assert (client.state, client.state_name) == (CondState.BOOT, "BOOT")
    _send(node, P.status, CondState.FAULT, 0, 0, P.version, 1, 0, 0, 0)
    client.drain(0.05)
    assert client.state == CondState.FAULT and client.state_name == "FAULT"
    assert state_name(CondState.DISABLED) == "DISABLED" and state_name(9) == "9"
