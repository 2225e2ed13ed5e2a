"""What the host's client of the conditioner keeps beside the values the cycle reads.

`ConditionerClient` (host/client.py) keeps as its own plain attributes exactly what the 1 ms
cycle reads every cycle (position, pressures, fault and e-stop flags, the slow frames' state,
fault code, heartbeats, supply pressure and load force, the crc/counter/foreign-frame counts,
the send times): one attribute lookup each on the hot path. Everything the pre-roll, the bench
checks and the run summary read lives here, in small groups that say what belongs together:

- `OutgoingFrames`: the host's three frames, built once and refilled in place, with the SYNC
  counter; `Inbound`: where each received identifier goes.
- `LastFeedback`: the rest of the last FEEDBACK (enable and watchdog flags, when, how many).
- `SlowReport`: the rest of what STATUS, AUX, DIAG and CONFIG_REPLY said.
- `FrameErrors`: the counted receive (and encode) problems the cycle does not watch.
- `FingerprintProbe`: the pre-roll's question for the conditioner's frame contract
  fingerprint, asked again while unanswered.
"""

from __future__ import annotations

from collections.abc import Callable

from rig.protocol import COUNTER_MODULO, CounterCheck, Protocol
from rig.protocol.codec import MessageCodec
from rig.protocol.fingerprint import describe, from_config_value
from rig.protocol.frame import Frame
from rig.protocol.layout import CONFIG_PARAMS, CONFIG_STATUS

# A CONTRACT_FINGERPRINT read unanswered this long is asked again (the reply is due in 10 ms),
# each wait twice the one before, up to FINGERPRINT_RETRY_MAX_S: fewer questions on the bus
# while a slow conditioner works through them.
FINGERPRINT_RETRY_S = 0.02
FINGERPRINT_RETRY_MAX_S = 0.32
CONFIG_READ = 0
CONTRACT_FINGERPRINT = CONFIG_PARAMS.index("CONTRACT_FINGERPRINT")
CONFIG_OK = CONFIG_STATUS.index("OK")


def _frame(codec: MessageCodec) -> Frame:
    return Frame(arbitration_id=codec.frame_id, is_extended_id=False, data=bytes(codec.length))


class OutgoingFrames:
    """The host's SYNC, COMMAND and CONFIG_REQ frames, each built once and refilled in place.

    The cycle sends a SYNC and a COMMAND every millisecond: one reused frame each, and the
    SYNC's COUNTER_MODULO possible payloads encoded once, keep that path free of allocation.
    `encode_command` is an attribute so that tools/bench can time it in place.
    """

    def __init__(self, protocol: Protocol) -> None:
        self.sync = _frame(protocol.sync)
        self.command = _frame(protocol.command)
        self.config = _frame(protocol.config_req)
        # SYNC carries only the counter (and its CRC): its COUNTER_MODULO payloads, encoded once.
        self.sync_payloads = tuple(protocol.sync.encode(c) for c in range(COUNTER_MODULO))
        self.encode_command = protocol.command.encode
        self._encode_config = protocol.config_req.encode
        # Counter of the SYNC last sent: +1 per SYNC, whatever grid points the scheduler skipped,
        # so the conditioner sees an unbroken sequence (the contract's counter rule).
        self.sequence = -1
        self._config_counter = 0

    def next_config(self, op: int, param: int, value: int) -> int:
        """Fill the CONFIG_REQ frame with the next request; returns the counter it carries."""
        counter = self._config_counter
        self._config_counter = (counter + 1) % COUNTER_MODULO
        self.config.data = self._encode_config(op, param, value, counter)
        return counter


class Inbound:
    """Where each received identifier goes: the FEEDBACK decoder, and for each slow frame its
    decoder, the index of its rolling counter, that counter's check and its handler.

    The decoders are attributes so that tools/bench can time them in place. `host_ids` are the
    host's own identifiers: never echoed back on this bus, so another node sent them.
    """

    def __init__(self, protocol: Protocol,
                 handlers: dict[int, Callable[[tuple], None]]) -> None:
        self.feedback_id = protocol.feedback.frame_id
        self.decode_feedback = protocol.feedback.decode
        self.handlers = handlers
        self.slow_decode = {fid: protocol.codec_for(fid).decode for fid in handlers}
        self.slow_counter = {fid: protocol.codec_for(fid).counter_index for fid in handlers}
        self.checks = {fid: CounterCheck(protocol.codec_for(fid).name) for fid in handlers}
        self.host_ids = frozenset((protocol.sync.frame_id, protocol.command.frame_id,
                                   protocol.config_req.frame_id))


class LastFeedback:
    """What the last accepted FEEDBACK said beyond the cycle's values, and when it came.

    The bench checks read the enable and watchdog flags, the pre-roll the count, the bench
    session the time (for the feedback latency).
    """

    def __init__(self) -> None:
        self.enabled = False
        self.watchdog_tripped = False
        self.time = 0.0
        self.count = 0


class SlowReport:
    """What the slow frames said beyond the cycle's values: STATUS's protocol version,
    firmware, uptime and watchdog trips (and when the last STATUS came), AUX's oil
    temperature, DIAG's counts of the conditioner's own receive problems, the last
    CONFIG_REPLY. Read by the pre-roll's checks, `rig bench check` and the run summary.
    """

    def __init__(self) -> None:
        self.protocol_version = -1
        self.firmware = (0, 0)
        self.uptime_s = 0
        self.watchdog_trips = 0
        self.heartbeat_time = float("-inf")
        self.oil_temperature = float("nan")
        # DIAG: what the conditioner counted on its side of the bus.
        self.crc_errors = 0
        self.counter_errors = 0
        self.late_commands = 0
        self.config_reply: tuple[int, int, int, int] | None = None

    def on_status(self, proto: int, fw_major: int, fw_minor: int, uptime: int, wd_trips: int,
                  now: float) -> None:
        self.protocol_version = proto
        self.firmware = (fw_major, fw_minor)
        self.uptime_s = uptime
        self.watchdog_trips = wd_trips
        self.heartbeat_time = now

    def on_diag(self, values: tuple) -> None:
        self.crc_errors, self.counter_errors, self.late_commands, _ = values

    @property
    def firmware_text(self) -> str:
        """The firmware as the summary and the checks spell it: "major.minor"."""
        return ".".join(map(str, self.firmware))


class FrameErrors:
    """Counted problems with frames that the cycle does not watch (it watches CRC and counter
    errors and foreign host frames, which are the client's own attributes): a wrong length, an
    identifier the DBC does not define, a FEEDBACK answering an earlier SYNC, a COMMAND value
    the DBC refused to encode (sent as 0 V, disabled instead)."""

    def __init__(self) -> None:
        self.dlc_errors = 0
        self.unknown_ids = 0
        self.stale_feedback = 0
        self.encode_refused = 0


class FingerprintProbe:
    """The pre-roll's question for the conditioner's frame contract fingerprint
    (CONFIG read of CONTRACT_FINGERPRINT), asked again while unanswered: after `retry_s`,
    then after twice as long each time, up to FINGERPRINT_RETRY_MAX_S. The reply to any of
    the questions asked counts (they are the same read): when only the last one's did, a
    conditioner whose round trip was longer than the wait answered each question after the
    next had superseded it, for good (CI's vcan VM: no reply in 15 s of pre-roll).

    `fingerprint` is None until a reply with an asked counter says it; a refusal keeps its
    status name in `refusal` (and the question is asked again, in case it was transient).
    """

    def __init__(self, retry_s: float = FINGERPRINT_RETRY_S) -> None:
        self.retry_s = retry_s
        self.wait_s = retry_s  # before the next question: doubles with each one asked again
        self.fingerprint: int | None = None
        self.refusal: str | None = None
        self.counters: set[int] = set()  # of every question asked
        self.asked = float("-inf")

    @property
    def answered(self) -> bool:
        """True once the conditioner said its fingerprint or why it will not."""
        return self.fingerprint is not None or self.refusal is not None

    def ask(self, now: float, send_config: Callable[[int, int, int], int]) -> bool:
        """Send the question unless it is answered or was asked less than `wait_s` ago; each
        time it is asked again, the wait for the next doubles (up to the cap)."""
        if self.fingerprint is not None or now - self.asked < self.wait_s:
            return False
        if self.asked != float("-inf"):
            self.wait_s = min(2.0 * self.wait_s, max(self.retry_s, FINGERPRINT_RETRY_MAX_S))
        self.asked = now
        self.counters.add(send_config(CONFIG_READ, CONTRACT_FINGERPRINT, 0))
        return True

    def on_reply(self, status: int, param: int, value: int, counter: int,
                 status_name: Callable[[int], str]) -> None:
        """Take a CONFIG_REPLY to one of the questions asked (another's counter: not ours)."""
        if param != CONTRACT_FINGERPRINT or counter not in self.counters:
            return
        if status == CONFIG_OK:
            self.fingerprint = from_config_value(value)
        else:
            self.refusal = status_name(status)

    def problem(self, protocol: Protocol, peer_dbc: object = None) -> str | None:
        """Why the conditioner's frame contract is not the host's, in one line, or None.

        The fingerprints are CRC-32s of each side's normalised DBC layout: any difference in
        an identifier, length, bit position, scale, offset or range between the DBC the host
        decodes with and the one the conditioner encodes with shows here, before enabling.
        `peer_dbc` names the conditioner's DBC file where the host knows it (an emulator).
        """
        mine = protocol.fingerprint
        theirs = self.fingerprint
        host = f"host DBC {protocol.path} has fingerprint {describe(mine)}"
        if theirs is None:
            why = f"CONFIG_REPLY {self.refusal}" if self.refusal else "no CONFIG_REPLY"
            return (f"conditioner does not report its frame contract fingerprint "
                    f"(CONTRACT_FINGERPRINT: {why}); {host}: refused before enabling")
        if theirs == mine:
            return None
        where = f" (its DBC {peer_dbc})" if peer_dbc is not None else ""
        return (f"frame contract mismatch: {host}, the conditioner reports "
                f"{describe(theirs)}{where}: refused before enabling")
