"""The conditioner as the host sees it: sync, feedback, command, status, configuration, safe stop.

One object owns the bus for the cycle. It reuses two preallocated frames for SYNC and COMMAND,
waits for the cycle's FEEDBACK with a bounded timeout while draining everything else (AUX,
STATUS, DIAG, CONFIG_REPLY) on the way, and keeps what it learnt in plain attributes. No
Notifier thread: in the cycle's process every thread but the cycle must block, and the cycle
itself reads the bus only when it is waiting for feedback anyway.

Decode failures are counted by kind, never raised: a corrupted frame on a bench is an event to
count and, past a limit, a reason to stop safely, not a traceback.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from rig.host.bus import Link
from rig.protocol import (
    COUNTER_MODULO,
    CounterCheck,
    CrcError,
    DlcError,
    EncodeRangeError,
    Protocol,
)
from rig.protocol.fingerprint import describe, from_config_value
from rig.protocol.frame import Frame
from rig.protocol.layout import CONFIG_PARAMS, CONFIG_STATUS, STATES

STATE_NAMES = STATES
SAFE_STOP_FRAMES = 3
# A CONTRACT_FINGERPRINT read unanswered this long is asked again (the reply is due in 10 ms).
FINGERPRINT_RETRY_S = 0.02
_READ = 0
_FINGERPRINT = CONFIG_PARAMS.index("CONTRACT_FINGERPRINT")
_OK = CONFIG_STATUS.index("OK")


class ConditionerClient:
    """Host-side view of the signal conditioner on one bus."""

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
        p = protocol
        self._sync_msg = Frame(arbitration_id=p.sync.frame_id, is_extended_id=False,
                               data=bytes(p.sync.length))
        self._cmd_msg = Frame(arbitration_id=p.command.frame_id, is_extended_id=False,
                              data=bytes(p.command.length))
        self._cfg_msg = Frame(arbitration_id=p.config_req.frame_id, is_extended_id=False,
                              data=bytes(p.config_req.length))
        # SYNC carries only the counter (and its CRC): its COUNTER_MODULO payloads, encoded once.
        self._sync_payloads = tuple(p.sync.encode(c) for c in range(COUNTER_MODULO))
        self._encode_cmd = p.command.encode
        self._fb_id = p.feedback.frame_id
        self._decode_fb = p.feedback.decode
        self._slow = {
            p.aux.frame_id: self._on_aux,
            p.status.frame_id: self._on_status,
            p.diag.frame_id: self._on_diag,
            p.config_reply.frame_id: self._on_config_reply,
        }
        self._slow_decode = {fid: p.codec_for(fid).decode for fid in self._slow}
        self._slow_counter = {fid: p.codec_for(fid).counter_index for fid in self._slow}
        self._checks = {fid: CounterCheck(p.codec_for(fid).name) for fid in self._slow}
        # Latest feedback (SI units) and when it came.
        self.position = 0.0
        self.pressure_a = 0.0
        self.pressure_b = 0.0
        self.enabled = False
        self.fault = False
        self.watchdog_tripped = False
        self.estop = False
        self.feedback_time = 0.0
        self.feedback_count = 0
        # Slow frames.
        self.supply_pressure = float("nan")
        self.load_force = float("nan")
        self.oil_temperature = float("nan")
        self.state = 0
        self.fault_code = 0
        self.protocol_version = -1
        self.firmware = (0, 0)
        self.uptime_s = 0
        self.watchdog_trips = 0
        self.heartbeat_time = float("-inf")
        self.heartbeats = 0
        self.cond_crc_errors = 0
        self.cond_counter_errors = 0
        self.cond_late_commands = 0
        self.config_reply: tuple[int, int, int, int] | None = None
        # The conditioner's frame contract fingerprint (CONFIG CONTRACT_FINGERPRINT), or why
        # it is not known: None until a reply says, then the refusal's status name.
        self.contract_fingerprint: int | None = None
        self.contract_refusal: str | None = None
        self._fingerprint_counter = -1
        self._fingerprint_asked = float("-inf")
        # Counted receive problems.
        self.crc_errors = 0
        self.dlc_errors = 0
        self.counter_errors = 0
        self.unknown_ids = 0
        self.foreign_host_frames = 0
        self._host_ids = frozenset((p.sync.frame_id, p.command.frame_id, p.config_req.frame_id))
        self.stale_feedback = 0
        self.encode_refused = 0
        self._cfg_counter = 0
        # Counter of the SYNC last sent: +1 per SYNC, whatever grid points the scheduler skipped,
        # so the conditioner sees an unbroken sequence (the contract's counter rule).
        self.sequence = -1
        # When the last SYNC / COMMAND left, before any lockstep pump ran.
        self.sync_sent_at = 0.0
        self.command_sent_at = 0.0

    # ----------------------------------------------------------------- per cycle
    def send_sync(self) -> bool:
        """Start a cycle: the next counter value, sampled by the conditioner on arrival."""
        self.sequence = sequence = (self.sequence + 1) % COUNTER_MODULO
        self._sync_msg.data = self._sync_payloads[sequence]
        ok = self.link.send(self._sync_msg)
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
        counter = self.sequence if self.sequence >= 0 else 0
        try:
            data = self._encode_cmd(voltage, enable, fault_clear, counter)
        except EncodeRangeError:
            self.encode_refused += 1
            data = self._encode_cmd(0.0, 0, 0, counter)
        self._cmd_msg.data = data
        ok = self.link.send(self._cmd_msg)
        self.command_sent_at = self.clock()
        if serve and self.pump is not None:
            self.pump()
        return ok

    def wait_feedback(self, deadline: float) -> bool:
        """Receive until FEEDBACK of the last SYNC arrives (True) or `deadline` passes (False)."""
        want = self.sequence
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
            self.unknown_ids += 1
            return False
        if fid == self._fb_id:
            values = self._checked(self._decode_fb, message.data)
            if values is None:
                return False
            pos, pa, pb, counter, en, fault, wd, estop = values
            if counter != want:
                # An answer to an earlier SYNC that came after its deadline: late, not corrupt.
                # (While draining, want is -1: the safe stop's own answers are not late.)
                if want >= 0:
                    self.stale_feedback += 1
                return False
            self.position = pos
            self.pressure_a = pa
            self.pressure_b = pb
            self.enabled = en == 1
            self.fault = fault == 1
            self.watchdog_tripped = wd == 1
            self.estop = estop == 1
            self.feedback_time = self.clock()
            self.feedback_count += 1
            return True
        handler = self._slow.get(fid)
        if handler is None:
            if fid in self._host_ids:
                # Our own identifiers, which this bus never echoes back to us: another node is
                # commanding the conditioner. The interlocks stop the run on it.
                self.foreign_host_frames += 1
            else:
                self.unknown_ids += 1
            return False
        values = self._checked(self._slow_decode[fid], message.data)
        if values is None:
            return False
        if self._checks[fid].check(values[self._slow_counter[fid]]):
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
            self.dlc_errors += 1
        return None

    # ----------------------------------------------------------------- slow frames
    def _on_aux(self, values: tuple) -> None:
        self.supply_pressure, self.load_force, self.oil_temperature, _ = values

    def _on_status(self, values: tuple) -> None:
        state, _, fault_code, proto, fw_major, fw_minor, uptime, wd_trips = values
        self.state = state
        self.fault_code = fault_code
        self.protocol_version = proto
        self.firmware = (fw_major, fw_minor)
        self.uptime_s = uptime
        self.watchdog_trips = wd_trips
        self.heartbeat_time = self.clock()
        self.heartbeats += 1

    def _on_diag(self, values: tuple) -> None:
        self.cond_crc_errors, self.cond_counter_errors, self.cond_late_commands, _ = values

    def _on_config_reply(self, values: tuple) -> None:
        status, param, value, counter = values
        self.config_reply = (status, param, value, counter)
        if param == _FINGERPRINT and counter == self._fingerprint_counter:
            if status == _OK:
                self.contract_fingerprint = from_config_value(value)
            else:
                self.contract_refusal = self.protocol.config_reply.choice("Status", status)

    # ----------------------------------------------------------------- the contract
    def ask_fingerprint(self) -> None:
        """Pre-roll: read the conditioner's contract fingerprint, again while unanswered."""
        now = self.clock()
        if self.contract_fingerprint is not None or now - self._fingerprint_asked < (
                FINGERPRINT_RETRY_S):
            return
        self._fingerprint_asked = now
        self._fingerprint_counter = self.send_config(_READ, _FINGERPRINT, 0)

    def contract_problem(self, peer_dbc: object = None) -> str | None:
        """Why the conditioner's frame contract is not the host's, in one line, or None.

        The fingerprints are CRC-32s of each side's normalised DBC layout: any difference in
        an identifier, length, bit position, scale, offset or range between the DBC the host
        decodes with and the one the conditioner encodes with shows here, before enabling.
        `peer_dbc` names the conditioner's DBC file where the host knows it (an emulator).
        """
        mine = self.protocol.fingerprint
        theirs = self.contract_fingerprint
        host = f"host DBC {self.protocol.path} has fingerprint {describe(mine)}"
        if theirs is None:
            why = (f"CONFIG_REPLY {self.contract_refusal}" if self.contract_refusal
                   else "no CONFIG_REPLY")
            return (f"conditioner does not report its frame contract fingerprint "
                    f"(CONTRACT_FINGERPRINT: {why}); {host}: refused before enabling")
        if theirs == mine:
            return None
        where = f" (its DBC {peer_dbc})" if peer_dbc is not None else ""
        return (f"frame contract mismatch: {host}, the conditioner reports "
                f"{describe(theirs)}{where}: refused before enabling")

    # ----------------------------------------------------------------- helpers
    @property
    def state_name(self) -> str:
        return STATE_NAMES[self.state] if 0 <= self.state < len(STATE_NAMES) else str(self.state)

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
        counter = self._cfg_counter
        self._cfg_counter = (counter + 1) % COUNTER_MODULO
        self.config_reply = None
        self._cfg_msg.data = self.protocol.config_req.encode(op, param, value, counter)
        self.link.send(self._cfg_msg)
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
