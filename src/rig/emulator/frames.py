"""The conditioner's frame I/O: decode and count what it receives, encode and send what it owes.

Why a unit of its own: this is the node's side of the frame contract (rig.protocol's compiled
codec), apart from what the frames mean to the state machine and the plant.

- Received host frames (SYNC, COMMAND, CONFIG_REQ) with a bad CRC or a wrong DLC are discarded
  and counted (DIAG.CrcErrors; the limits may latch CRC_ERRORS).
- FEEDBACK on each SYNC; AUX every 10 ms, STATUS and DIAG every 100 ms (emulator time), each
  with its own counter (`SlowSchedule`), never between a SYNC and its FEEDBACK; in real time
  they wait for the cycle's COMMAND (or 0.7 ms after the SYNC) as dbc/README.md section 3 asks;
  in lockstep those due at the end of a cycle follow its COMMAND (or, when none came, the next
  FEEDBACK).
- CONFIG_REQ is answered by CONFIG_REPLY with the request's counter (rig.emulator.params).
- Nothing goes out while a `silent` fault is in effect; a failed bus.send is counted.
"""

from __future__ import annotations

from typing import Any

import can

from rig.emulator.config import EmulatorConfig
from rig.emulator.injection import Injector
from rig.emulator.machine import StateMachine
from rig.emulator.params import FIRMWARE, ParamTable
from rig.emulator.stepping import PlantStepper, Sensors
from rig.protocol import COUNTER_MODULO, CrcError, DlcError, Protocol
from rig.protocol.frame import Frame

AUX_PERIOD_S = 0.010
STATUS_PERIOD_S = 0.100
DIAG_PERIOD_S = 0.100
QUIET_AFTER_SYNC_S = 0.0007  # real time: slow frames wait this long for the cycle's COMMAND
AUX, STATUS, DIAG = 1, 2, 4  # bits of SlowSchedule.due


class SlowSchedule:
    """When AUX, STATUS and DIAG are next due (`next` is the earliest of the three), and the
    rolling counter each of them carries next."""

    __slots__ = ("aux_counter", "diag_counter", "next", "next_aux", "next_diag", "next_status",
                 "status_counter")

    def __init__(self) -> None:
        self.next_aux = self.next_status = self.next_diag = self.next = 0.0
        self.aux_counter = self.status_counter = self.diag_counter = 0

    def due(self, now: float) -> int:
        """The frames due at `now` (AUX | STATUS | DIAG bits), each rescheduled."""
        due = 0
        if now >= self.next_aux:
            self.next_aux = _next_due(self.next_aux, AUX_PERIOD_S, now)
            due |= AUX
        if now >= self.next_status:
            self.next_status = _next_due(self.next_status, STATUS_PERIOD_S, now)
            due |= STATUS
        if now >= self.next_diag:
            self.next_diag = _next_due(self.next_diag, DIAG_PERIOD_S, now)
            due |= DIAG
        self.next = min(self.next_aux, self.next_status, self.next_diag)
        return due


def _next_due(due: float, period: float, now: float) -> float:
    """The next send time of a periodic frame: one period on, or a period from now if late."""
    due += period
    return due if due > now else now + period


class FrameIO:
    """Encodes, sends and counts the conditioner's frames; decodes the host's."""

    __slots__ = (
        "_sample",
        "active",
        "bus",
        "config_requests",
        "dlc_errors",
        "feedbacks_dropped",
        "feedbacks_sent",
        "force_lim",
        "id_fb",
        "injector",
        "machine",
        "msgs",
        "oil_temperature",
        "params",
        "plant",
        "protocol",
        "schedule",
        "sensors",
        "stepper",
        "suppressed_frames",
        "tx_errors",
        "tx_frames",
    )

    def __init__(self, bus: can.BusABC, protocol: Protocol, config: EmulatorConfig,
                 machine: StateMachine, stepper: PlantStepper, sensors: Sensors,
                 injector: Injector) -> None:
        self.bus, self.protocol = bus, protocol
        self.machine, self.stepper, self.sensors, self.injector = (
            machine, stepper, sensors, injector)
        self.plant = stepper.plant
        self.active = injector.active
        self.params = ParamTable(protocol, machine, sensors)
        aux = protocol.aux.signals
        self.force_lim = (aux["LoadForce"].minimum, aux["LoadForce"].maximum)
        self.oil_temperature = min(aux["OilTemperature"].maximum,
                                   max(aux["OilTemperature"].minimum, config.oil_temperature_C))
        self.msgs = {
            c.frame_id: Frame(arbitration_id=c.frame_id, is_extended_id=False, dlc=c.length,
                              data=bytes(c.length))
            for c in (protocol.feedback, protocol.aux, protocol.status, protocol.diag,
                      protocol.config_reply)
        }
        self.id_fb = protocol.feedback.frame_id
        self._sample = sensors.sample
        self.schedule = SlowSchedule()
        self.tx_frames = 0
        self.tx_errors = 0  # bus.send failures (buffer full, bus down)
        self.config_requests = 0
        self.dlc_errors = 0
        self.feedbacks_sent = 0
        self.feedbacks_dropped = 0
        self.suppressed_frames = 0  # frames not sent because the node is silent

    # ---- receive ---------------------------------------------------------------------------

    def decode(self, codec: Any, data: Any) -> tuple | None:
        """Decode a host frame; a bad CRC or DLC discards it and counts as a CRC error."""
        try:
            return codec.decode(data)
        except DlcError:
            self.dlc_errors += 1
        except CrcError:
            pass
        if self.machine.limits.crc_error(self.plant.time):
            self.machine.latch("CRC_ERRORS")
        return None

    def on_config(self, data: Any) -> None:
        values = self.decode(self.protocol.config_req, data)
        if values is None:
            return
        op, param, value, counter = values
        self.config_requests += 1
        limits = self.machine.limits
        if limits.config_check.check(counter) and limits.counter_error(self.plant.time):
            self.machine.latch("COUNTER_ERRORS")
        status, param, value = self.params.request(op, param, value)
        reply = self.protocol.config_reply.encode(self.params.status[status], param, value, counter)
        self.send(self.protocol.config_reply.frame_id,
                  self.injector.corrupt("CONFIG_REPLY", reply))

    # ---- transmit --------------------------------------------------------------------------

    def send(self, frame_id: int, data: bytes) -> None:
        if "silent" in self.active:
            self.suppressed_frames += 1
            return
        msg = self.msgs[frame_id]
        msg.data = data
        try:
            self.bus.send(msg)
        except can.CanError:
            self.tx_errors += 1
            return
        self.tx_frames += 1

    def send_feedback_frame(self, data: bytes, count: bool = True) -> None:
        self.send(self.id_fb, data)
        if count:
            self.feedbacks_sent += 1

    def send_feedback(self, counter: int) -> None:
        """Sample the A/D, check the limits and send FEEDBACK with the SYNC's counter."""
        sample = self._sample()
        active = self.active
        if active:
            sample = self.injector.sample(sample)
        machine = self.machine
        machine.check_sample(sample)
        machine.check_supply()
        fault_code = machine.fault_code
        y, pa, pb = sample
        data = self.protocol.feedback.encode(
            y, pa, pb, counter, machine.state == machine.ENABLED, fault_code != machine.NONE,
            fault_code == machine.WATCHDOG, "estop" in active)
        if not active:
            self.send(self.id_fb, data)
            self.feedbacks_sent += 1
            return
        self.injector.send_feedback(data)

    def periodic(self) -> None:
        """Send the slow frames that are due (not in the quiet time after a real-time SYNC)."""
        now = self.plant.time + 1e-9
        if now < self.schedule.next:
            return
        stepper = self.stepper
        if not (stepper.lockstep or stepper.cmd_in_cycle) and \
                now < stepper.sync_time + QUIET_AFTER_SYNC_S:
            return  # real time: keep the bus free for the cycle's COMMAND
        due = self.schedule.due(now)
        if due & AUX:
            self.send_aux()
        if due & STATUS:
            self.send_status()
        if due & DIAG:
            self.send_diag()

    def send_aux(self) -> None:
        self.machine.check_supply()
        lo, hi = self.force_lim
        force = min(hi, max(lo, self.injector.aux_load_force()))
        schedule = self.schedule
        data = self.protocol.aux.encode(
            self.sensors.q_supply(self.plant.params.Ps), force, self.oil_temperature,
            schedule.aux_counter)
        schedule.aux_counter = (schedule.aux_counter + 1) % COUNTER_MODULO
        self.send(self.protocol.aux.frame_id, self.injector.corrupt("AUX", data))

    def send_status(self) -> None:
        silent_heart = self.active.get("no_heartbeat")
        if silent_heart is not None:
            self.injector.use(silent_heart)
            return
        wrong = self.active.get("wrong_protocol_version")
        version = self.protocol.version
        if wrong is not None:
            version = wrong.params.get("version", (version + 1) % 256)
        m, schedule = self.machine, self.schedule
        data = self.protocol.status.encode(
            m.state, schedule.status_counter, m.fault_code, version, FIRMWARE[0], FIRMWARE[1],
            min(65535, int(self.plant.time)), min(255, m.watchdog_trips))
        schedule.status_counter = (schedule.status_counter + 1) % COUNTER_MODULO
        self.send(self.protocol.status.frame_id, self.injector.corrupt("STATUS", data))

    def send_diag(self) -> None:
        lim, schedule = self.machine.limits, self.schedule
        data = self.protocol.diag.encode(
            min(65535, lim.crc_errors), min(65535, lim.counter_errors),
            min(65535, lim.late_commands), schedule.diag_counter)
        schedule.diag_counter = (schedule.diag_counter + 1) % COUNTER_MODULO
        self.send(self.protocol.diag.frame_id, self.injector.corrupt("DIAG", data))
