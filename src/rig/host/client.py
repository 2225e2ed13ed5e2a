"""The conditioner as the host sees it: sync, feedback, command, status, configuration, safe stop.

One object owns the bus for the cycle. It reuses two preallocated frames for SYNC and COMMAND,
waits for the cycle's FEEDBACK with a bounded timeout while draining everything else (AUX,
STATUS, DIAG, CONFIG_REPLY) on the way, and keeps what it learnt: what the cycle reads every
cycle in plain attributes, the rest in small groups (rig.host.clientstate). No
Notifier thread: in the cycle's process every thread but the cycle must block, and the cycle
itself reads the bus only when it is waiting for feedback anyway.

Decode failures are counted by kind, never raised: a corrupted frame on a bench is an event to
count and, past a limit, a reason to stop safely, not a traceback.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import can

from rig.host.bus import Link
from rig.host.clientstate import (
    FingerprintProbe,
    FrameErrors,
    Inbound,
    LastFeedback,
    OutgoingFrames,
    SlowReport,
)
from rig.protocol import COUNTER_MODULO, CrcError, DlcError, EncodeRangeError, Protocol
from rig.protocol.fingerprint import describe
from rig.record.layout import CondState

SAFE_STOP_FRAMES = 3


def state_name(state: int) -> str:
    """A STATUS State value's name (CondState), or the number as text for one it does not
    define."""
    try:
        return CondState(state).name
    except ValueError:
        return str(state)


class ConditionerClient:
    """Host-side view of the signal conditioner on one bus.

    Its own attributes are what the 1 ms cycle reads every cycle, one lookup each; the rest
    is grouped (rig.host.clientstate): `out` and `inbound` (the frames), `feedback`,
    `reported` (the slow frames), `errors`, `probe` (the contract fingerprint).
    """

    def __init__(
        self,
        link: Link,
        protocol: Protocol,
        pump: Callable[[], int] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link = link
        self.protocol = protocol
        # In a single-process lockstep run the emulator is served right after each send, so
        # the whole stack is one deterministic thread; on a real bus `pump` is None.
        self.pump = pump
        self.clock = clock
        self.out = OutgoingFrames(protocol)
        self.inbound = Inbound(protocol, {
            protocol.aux.frame_id: self._on_aux,
            protocol.status.frame_id: self._on_status,
            protocol.diag.frame_id: self._on_diag,
            protocol.config_reply.frame_id: self._on_config_reply,
        })
        # Latest feedback (SI units).
        self.position = 0.0
        self.pressure_a = 0.0
        self.pressure_b = 0.0
        self.fault = False
        self.estop = False
        self.feedback = LastFeedback()
        # Slow frames: what the cycle reads (publishes, watches) here, the rest in `reported`.
        self.state: int = CondState.BOOT
        self.fault_code = 0
        self.heartbeats = 0
        self.supply_pressure = float("nan")
        self.load_force = float("nan")
        self.reported = SlowReport()
        self.probe = FingerprintProbe()
        # Counted receive problems: those the cycle watches here, the rest in `errors`.
        self.crc_errors = 0
        self.counter_errors = 0
        self.foreign_host_frames = 0
        self.errors = FrameErrors()
        # When the last SYNC / COMMAND left, before any lockstep pump ran.
        self.sync_sent_at = 0.0
        self.command_sent_at = 0.0

    # ----------------------------------------------------------------- per cycle
    def send_sync(self) -> bool:
        """Start a cycle: the next counter value, sampled by the conditioner on arrival."""
        out = self.out
        out.sequence = sequence = (out.sequence + 1) % COUNTER_MODULO
        msg = out.sync
        msg.data = out.sync_payloads[sequence]
        ok = self.link.send(msg)
        self.sync_sent_at = self.clock()
        if self.pump is not None:
            self.pump()
        return ok

    def send_command(self, voltage: float, enable: bool, fault_clear: bool = False,
                     serve: bool = True) -> bool:
        """Send the cycle's COMMAND; a value the DBC refuses is replaced by 0 V, disabled.

        serve=False leaves an in-process emulator to be served later by the caller (the
        real-time embedded rig does it in the cycle's idle time).
        """
        out = self.out
        counter = out.sequence if out.sequence >= 0 else 0
        try:
            data = out.encode_command(voltage, enable, fault_clear, counter)
        except EncodeRangeError:
            self.errors.encode_refused += 1
            data = out.encode_command(0.0, 0, 0, counter)
        msg = out.command
        msg.data = data
        ok = self.link.send(msg)
        self.command_sent_at = self.clock()
        if serve and self.pump is not None:
            self.pump()
        return ok

    def wait_feedback(self, deadline: float) -> bool:
        """Receive until FEEDBACK of the last SYNC arrives (True) or `deadline` passes (False)."""
        want = self.out.sequence
        recv = self.link.recv
        clock = self.clock
        while True:
            remaining = deadline - clock()
            message = recv(remaining if remaining > 0.0 else 0.0)
            if message is None:
                if remaining <= 0.0 or self.link.bus_down:
                    return False
                continue
            if self._dispatch(message, want):
                return True

    def drain(self, timeout: float = 0.0) -> None:
        """Process every frame already queued (and any arriving within `timeout`)."""
        deadline = self.clock() + timeout
        while True:
            remaining = deadline - self.clock()
            message = self.link.recv(remaining if remaining > 0.0 else 0.0)
            if message is None:
                if remaining <= 0.0 or self.link.bus_down:
                    return
                continue
            self._dispatch(message, -1)

    def _dispatch(self, message: can.Message, want: int) -> bool:
        """Handle one received frame; True when it is the awaited feedback."""
        fid = message.arbitration_id
        if message.is_extended_id:
            self.errors.unknown_ids += 1
            return False
        inbound = self.inbound
        if fid == inbound.feedback_id:
            values = self._checked(inbound.decode_feedback, message.data)
            if values is None:
                return False
            pos, pa, pb, counter, en, fault, wd, estop = values
            if counter != want:
                # An answer to an earlier SYNC that came after its deadline: late, not corrupt.
                # (While draining, want is -1: the safe stop's own answers are not late.)
                if want >= 0:
                    self.errors.stale_feedback += 1
                return False
            self.position = pos
            self.pressure_a = pa
            self.pressure_b = pb
            self.fault = fault == 1
            self.estop = estop == 1
            last = self.feedback
            last.enabled = en == 1
            last.watchdog_tripped = wd == 1
            last.time = self.clock()
            last.count += 1
            return True
        handler = inbound.handlers.get(fid)
        if handler is None:
            if fid in inbound.host_ids:
                # Our own identifiers, which this bus never echoes back to us: another node is
                # commanding the conditioner. The interlocks stop the run on it.
                self.foreign_host_frames += 1
            else:
                self.errors.unknown_ids += 1
            return False
        values = self._checked(inbound.slow_decode[fid], message.data)
        if values is None:
            return False
        if inbound.checks[fid].check(values[inbound.slow_counter[fid]]):
            self.counter_errors += 1
        handler(values)
        return False

    def _checked(self, decode: Callable[[bytes], tuple], data: bytes) -> tuple | None:
        """Decode, or count why not: a bad CRC or DLC is an event, not an exception."""
        try:
            return decode(data)
        except CrcError:
            self.crc_errors += 1
        except DlcError:
            self.errors.dlc_errors += 1
        return None

    # ----------------------------------------------------------------- slow frames
    def _on_aux(self, values: tuple) -> None:
        self.supply_pressure, self.load_force, self.reported.oil_temperature, _ = values

    def _on_status(self, values: tuple) -> None:
        state, _, fault_code, proto, fw_major, fw_minor, uptime, wd_trips = values
        self.state = state
        self.fault_code = fault_code
        self.reported.on_status(proto, fw_major, fw_minor, uptime, wd_trips, self.clock())
        self.heartbeats += 1

    def _on_diag(self, values: tuple) -> None:
        self.reported.on_diag(values)

    def _on_config_reply(self, values: tuple) -> None:
        status, param, value, counter = values
        self.reported.config_reply = (status, param, value, counter)
        self.probe.on_reply(status, param, value, counter, self._config_status_name)

    def _config_status_name(self, status: int) -> str:
        return self.protocol.config_reply.choice("Status", status)

    # ----------------------------------------------------------------- the contract
    def ask_fingerprint(self) -> None:
        """Pre-roll: read the conditioner's contract fingerprint, again while unanswered."""
        self.probe.ask(self.clock(), self.send_config)

    def contract_problem(self, peer_dbc: object = None) -> str | None:
        """Why the conditioner's frame contract is not the host's, in one line, or None
        (FingerprintProbe.problem; `peer_dbc` names the conditioner's DBC where known)."""
        return self.probe.problem(self.protocol, peer_dbc)

    # ----------------------------------------------------------------- helpers
    @property
    def state_name(self) -> str:
        return state_name(self.state)

    @property
    def fault_name(self) -> str:
        return self.protocol.status.choice("FaultCode", self.fault_code)

    def fault_name_now(self) -> str:
        """The latched fault's name, or why it is not known yet (no STATUS since it latched)."""
        if self.fault_code:
            return self.fault_name
        return "(cause not yet reported in STATUS)" if self.fault else "NONE"

    def send_config(self, op: int, param: int, value: int) -> int:
        """Send a CONFIG_REQ; returns the counter the reply must carry."""
        counter = self.out.next_config(op, param, value)
        self.reported.config_reply = None
        self.link.send(self.out.config)
        if self.pump is not None:
            self.pump()
        return counter

    def safe_stop(self) -> None:
        """The last frames on the bus: 0 V with enable off, a few cycles' worth to survive a
        lost frame, each after a SYNC so the conditioner's counter and late-command checks stay
        clean."""
        for _ in range(SAFE_STOP_FRAMES):
            self.send_sync()
            self.send_command(0.0, False)

    # ----------------------------------------------------------------- the run summary
    def bus_counters(self) -> dict[str, int]:
        """The summary's "bus_counters": the link's frame counts and every counted problem."""
        link = self.link
        errors = self.errors
        return {
            "tx_frames": link.tx_frames, "rx_frames": link.rx_frames,
            "tx_errors": link.tx_errors, "tx_buffer_full": link.tx_buffer_full,
            "error_frames": link.error_frames, "crc_errors": self.crc_errors,
            "counter_errors": self.counter_errors, "dlc_errors": errors.dlc_errors,
            "unknown_ids": errors.unknown_ids, "stale_feedback": errors.stale_feedback,
            "foreign_host_frames": self.foreign_host_frames,
            "encode_refused": errors.encode_refused,
        }

    def conditioner_report(self, after_stop: dict[str, Any]) -> dict[str, Any]:
        """The summary's "conditioner": what it reported, its state taken from `after_stop`
        (rig.host.stopstate.last_frames: the frames after the safe stop began) when known,
        else the last STATUS (sent every 100 ms, so often from before the stop)."""
        reported = self.reported
        fingerprint = self.probe.fingerprint
        return {
            "state": after_stop.get("state") or self.state_name,
            "state_from": after_stop.get("state_from", "last STATUS"),
            "enabled_after_stop": after_stop.get("enabled"),
            "fault": self.fault_name,
            "protocol_version": reported.protocol_version,
            "contract_fingerprint": None if fingerprint is None else describe(fingerprint),
            "firmware": reported.firmware_text,
            "watchdog_trips": reported.watchdog_trips, "heartbeats": self.heartbeats,
            "crc_errors_seen": reported.crc_errors,
            "counter_errors_seen": reported.counter_errors,
            "late_commands_seen": reported.late_commands,
        }
