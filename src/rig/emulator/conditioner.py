"""The signal conditioner and the hydraulic plant as one CAN node: what the host meets on the bus.

It knows only the frame contract (rig.protocol) and the plant model (rig.plant), exactly as the
real conditioner knows only its DBC and its sensors; it never imports the host's driver,
scheduler or controllers, so a test that passes against it says something about the contract.

Behaviour (the DBC comments are the specification):

- SYNC: the A/D samples position and both chamber pressures (16-bit codes, the DBC's scales,
  seeded Gaussian noise) and FEEDBACK goes out at once with the sync's counter and status bits.
- COMMAND: applied to the D/A on arrival. Enable=1 with no fault latched -> ENABLED and the
  valve gets ValveVoltage; Enable=0 -> DISABLED, 0 V; a latched fault -> 0 V whatever it says.
  FaultClear=1 clears the latch only with ValveVoltage = 0 and Enable = 0 (-> DISABLED, never
  straight to ENABLED); a cause still present (e-stop open, sensor out of range) re-latches at
  once. A command whose counter is not the last SYNC's arrived after the next SYNC: it is
  applied and counted late (LateCommands). Every command with a good DLC and CRC is applied
  (codes beyond +-32000 clamped to +-24 V) and feeds the watchdog.
- Watchdog: runs while ENABLED (armed by the command that enables). No command for watchdog_s
  (plant time in lockstep) -> 0 V, FAULT/WATCHDOG latched, WatchdogTrips + 1. A conditioner
  that is disabled - never commanded, or disabled by the host - has nothing to protect and
  sits DISABLED without a fault.
- Errors: host frames (SYNC, COMMAND, CONFIG_REQ) with a bad CRC or a wrong DLC are discarded
  and counted in DIAG.CrcErrors; rolling-counter jumps of each host stream (last + 1 expected)
  in DIAG.CounterErrors. error_limit of one kind within 1 s (emulator time) latches
  CRC_ERRORS / COUNTER_ERRORS; a fault clear empties the windows and resynchronises the
  counters. Unknown ids, remote/error/extended frames and the conditioner's own ids sent by
  someone else are ignored and counted. Late commands do not latch a fault (a slow host is the
  host's deadline monitor's business).
- Plausibility: a sample outside [position_min, position_max] or a pressure above pressure_max
  latches SENSOR_RANGE (in any state: a broken sensor should be seen before enabling); supply
  below supply_min latches SUPPLY_LOW while ENABLED only (the pump may be off while idle).
- AUX every 10 ms, STATUS and DIAG every 100 ms (emulator time), each with its own counter,
  never between a SYNC and its FEEDBACK; in real time they wait for the cycle's COMMAND (or
  0.7 ms after the SYNC) as dbc/README.md section 3 asks; in lockstep those due at the end of a
  cycle follow its COMMAND (or, when none came, the next FEEDBACK).
- CONFIG_REQ: READ/WRITE of the ConfigParam table, answered by CONFIG_REPLY with the request's
  counter (see `_config`). FIRMWARE_VERSION reads as major·256 + minor; CONTRACT_FINGERPRINT
  as the fingerprint of the emulator's own DBC (rig.protocol.fingerprint), as an int32.

Timing (docs/architecture.md, "The three ways to pace a run"): in lockstep the plant is at
exactly k·T when SYNC k arrives (k counted from the first SYNC); the COMMAND of the cycle
advances the plant by dead_time_s with the old D/A value, applies the new one and advances to
(k+1)·T; a cycle without a command is completed with the held value by the next SYNC. In real
time the plant follows time.monotonic (or the `clock` given) across every bus event and receive
timeout.
"""

from __future__ import annotations

import dataclasses
import math
import random
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can

from rig.emulator.config import EmulatorConfig
from rig.emulator.faults import (
    KINDS,
    ActiveFault,
    EmulatorConfigError,
    FaultEvent,
    fault_event,
    load_force_at,
)
from rig.plant import Plant, PlantParams, load_plant
from rig.protocol import COUNTER_MODULO, CounterCheck, CrcError, DlcError, Protocol, load_protocol
from rig.protocol.fingerprint import as_config_value
from rig.protocol.frame import Frame

FIRMWARE = (1, 0)
READ_ONLY_PARAMS = ("PROTOCOL_VERSION", "FIRMWARE_VERSION", "CONTRACT_FINGERPRINT")
AUX_PERIOD_S = 0.010
STATUS_PERIOD_S = 0.100
DIAG_PERIOD_S = 0.100
ERROR_WINDOW_S = 1.0
_EPS = 1e-9  # s: instants closer than this are the same instant (float sums of periods)
_MAX_LOAD_SEGMENT_S = 1e-3  # a time-varying load force is held at most this long
_RECV_MAX_S = 0.005  # real time: longest receive timeout, so the watchdog and AUX keep going
_RECV_MIN_S = 0.0005  # real time: shortest one (a blocking wait, never a poll)
_LOCKSTEP_RECV_S = 0.05  # lockstep run(): only to notice the stop event
_QUIET_AFTER_SYNC_S = 0.0007  # slow frames wait this long for the cycle's COMMAND


def _codes(codec: Any, signal: str) -> dict[str, int]:
    """Name -> code of an enumerated signal's value table in the DBC."""
    return {name: code for code, name in codec.signals[signal].choices.items()}


class _Quantiser:
    """A 16-bit A/D channel on the DBC's grid: physical value -> nearest code -> physical value."""

    __slots__ = ("hi", "lo", "max_code", "scale")

    def __init__(self, spec: Any) -> None:
        self.lo = spec.minimum
        self.hi = spec.maximum
        self.scale = spec.scale
        self.max_code = round((spec.maximum - spec.minimum) / spec.scale)

    def __call__(self, x: float) -> float:
        code = round((x - self.lo) / self.scale)
        if code <= 0:
            return self.lo
        if code >= self.max_code:
            return self.hi
        v = self.lo + code * self.scale
        return v if v < self.hi else self.hi


class Emulator:
    """The conditioner + plant node on a python-can bus (see the module docstring).

    Drive it either with `serve_pending()` (single thread, lockstep: call it after each send)
    or `run(stop_event)` / `start_thread()` (blocking loop). Counters are plain int attributes.
    """

    def __init__(
        self,
        bus: can.BusABC,
        config: EmulatorConfig | None = None,
        *,
        protocol: Protocol | None = None,
        plant_params: PlantParams | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.config = config = config if config is not None else EmulatorConfig()
        self.protocol = p = protocol if protocol is not None else load_protocol(config.dbc)
        params = plant_params if plant_params is not None else load_plant(config.plant)
        self.plant = Plant(params, dt=config.plant_dt, y0=config.y0)
        self._base_params = params
        self.lockstep = config.mode == "lockstep"
        self._clock = clock
        self._t0 = clock()
        self._rng = random.Random(config.seed)

        self._states = _codes(p.status, "State")
        self._fault_codes = _codes(p.status, "FaultCode")
        self._params = _codes(p.config_req, "Param")
        self._cfg_status = _codes(p.config_reply, "Status")
        self._st_disabled = self._states["DISABLED"]
        self._st_enabled = self._states["ENABLED"]
        self._st_fault = self._states["FAULT"]
        self._fc_none = self._fault_codes["NONE"]

        fb = p.feedback.signals
        self._q_pos = _Quantiser(fb["Position"])
        self._q_pa = _Quantiser(fb["PressureA"])
        self._q_pb = _Quantiser(fb["PressureB"])
        self._q_supply = _Quantiser(p.aux.signals["SupplyPressure"])
        self._force_lim = (p.aux.signals["LoadForce"].minimum, p.aux.signals["LoadForce"].maximum)
        self._temp_lim = (p.aux.signals["OilTemperature"].minimum,
                          p.aux.signals["OilTemperature"].maximum)
        self._pos_noise = config.position_noise_m
        self._p_noise = config.pressure_noise_Pa

        # Conditioner settings (CONFIG_REQ can change them).
        self.watchdog_s = config.watchdog_s
        self.position_min_m = config.position_min_m
        self.position_max_m = config.position_max_m
        self.pressure_max_Pa = config.pressure_max_Pa
        self.supply_min_Pa = config.supply_min_Pa
        self.error_limit = config.error_limit

        # Outputs and state.
        self.state = self._st_disabled
        self.fault_code = self._fc_none
        self.valve_voltage = 0.0  # the D/A output [V]
        self.load_force = 0.0  # f(t) applied to the plant [N]
        self.last_sample = (0.0, 0.0, 0.0)  # (position m, pA Pa, pB Pa) of the last FEEDBACK

        # Counters.
        self.rx_frames = 0
        self.tx_frames = 0
        self.tx_errors = 0  # bus.send failures (buffer full, bus down)
        self.rx_errors = 0  # bus.recv failures in run()
        self.syncs = 0
        self.commands = 0
        self.config_requests = 0
        self.crc_errors = 0
        self.counter_errors = 0
        self.late_commands = 0
        self.dlc_errors = 0
        self.unknown_ids = 0
        self.ignored_frames = 0  # remote, error, extended frames; our own ids from elsewhere
        self.watchdog_trips = 0
        self.clear_refused = 0
        self.feedbacks_sent = 0
        self.feedbacks_dropped = 0
        self.suppressed_frames = 0  # frames not sent because the node is silent
        self.fault_history: list[tuple[float, str]] = []  # (time, FaultCode name) per latch

        # Timing.
        self._period = config.period_s
        self._dead_time = config.dead_time_s
        self._first_sync: float | None = None
        self._cycle = -1
        self._sync_time = 0.0
        self._cycle_end = 0.0
        self._cmd_in_cycle = True
        self._sync_counter: int | None = None
        self._armed = False
        self._last_cmd_time = 0.0
        self._next_aux = 0.0
        self._next_status = 0.0
        self._next_diag = 0.0
        self._aux_counter = 0
        self._status_counter = 0
        self._diag_counter = 0
        self._sync_check = CounterCheck("SYNC")
        self._config_check = CounterCheck("CONFIG_REQ")
        self._command_check = CounterCheck("COMMAND")
        cmd = p.command.signals["ValveVoltage"]
        self._u_lo, self._u_hi = cmd.minimum, cmd.maximum
        self._crc_window: deque[float] = deque(maxlen=self.error_limit)
        self._counter_window: deque[float] = deque(maxlen=self.error_limit)

        # Fault injection.
        self._pending: list[FaultEvent] = sorted(config.faults, key=lambda e: e.at_s)
        self._active: dict[str, ActiveFault] = {}
        self._next_fault_time = self._pending[0].at_s if self._pending else math.inf
        self._deferred: deque[tuple[float, bytes]] = deque()  # delayed FEEDBACK (due, data)
        self._held: bytes | None = None  # FEEDBACK held back by reorder_feedback

        self._msgs = {
            c.frame_id: Frame(arbitration_id=c.frame_id, is_extended_id=False, dlc=c.length,
                              data=bytes(c.length))
            for c in (p.feedback, p.aux, p.status, p.diag, p.config_reply)
        }
        self._id_sync = p.sync.frame_id
        self._id_cmd = p.command.frame_id
        self._id_cfg = p.config_req.frame_id
        self._id_fb = p.feedback.frame_id
        self._thread: threading.Thread | None = None
        self._stop_event: threading.Event | None = None

    # ---- public API --------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Emulator time [s]: the plant's integrated time (lockstep: k·T at SYNC k)."""
        return self.plant.time

    @property
    def state_name(self) -> str:
        return self.protocol.status.choice("State", self.state)

    @property
    def fault_name(self) -> str:
        return self.protocol.status.choice("FaultCode", self.fault_code)

    @property
    def active_faults(self) -> tuple[str, ...]:
        """Kinds of the injected faults in effect now."""
        return tuple(self._active)

    def inject(self, kind: str, **params: Any) -> None:
        """Inject a fault now (or at `at_s`); params as in a [[emulator.faults]] table.

        Raises EmulatorConfigError for an unknown kind or parameter.
        """
        event = fault_event({"kind": kind, **params}, "inject")
        if "at_s" not in params:
            event = dataclasses.replace(event, at_s=self.time)
        self._pending.append(event)
        self._pending.sort(key=lambda e: e.at_s)
        self._next_fault_time = min(self._next_fault_time, event.at_s)
        if event.at_s <= self.time + _EPS:
            self._update_faults(self.time)

    def clear_injection(self, kind: str) -> None:
        """End an injected fault now (its side effects are undone as at its natural end)."""
        if kind not in KINDS:
            raise EmulatorConfigError(f"clear_injection: kind: unknown fault {kind!r}")
        active = self._active.pop(kind, None)
        if active is not None:
            self._end_fault(active)

    def serve_pending(self) -> int:
        """Process every frame already queued on the bus (recv(timeout=0) until empty).

        For a single-threaded run: the host calls it right after each of its sends. In real
        time mode it also advances the plant to now and sends what is due. Returns the number
        of frames processed.
        """
        recv = self.bus.recv
        process = self._process
        n = 0
        msg = recv(0.0)
        while msg is not None:
            process(msg)
            n += 1
            msg = recv(0.0)
        if n == 0 and not self.lockstep:
            self._tick()  # (each frame processed did the same on its arrival)
        return n

    def catch_up(self) -> None:
        """Real time, served cooperatively: bring the plant, the watchdog and the periodic
        frames up to now with no frame to process (a node whose host has gone quiet)."""
        if not self.lockstep:
            self._tick()

    def integrate_until(self, t: float) -> None:
        """Real time, served cooperatively: integrate the plant ahead of the clock, up to `t`
        (this emulator's clock, e.g. the host's next tick), with the D/A held.

        Exact as long as no frame arrives before `t`, and in the embedded rig none does: the
        host sends nothing until its next SYNC. Scheduled faults, load steps and the watchdog
        deadline split the integration at their own instants whatever the clock says. The
        embedded rig calls it in the host's idle time, after the cycle: the next SYNC then
        costs a sample instead of a millisecond of integration inside the part of the cycle
        that must finish before its deadline.
        """
        if not self.lockstep:
            self._advance_to(t - self._t0)

    def run(self, stop_event: threading.Event | None = None) -> None:
        """Serve the bus until stop_event is set, blocking in bus.recv(timeout) (never polling).

        Real time: the timeout is at most 5 ms, so the watchdog, AUX, STATUS and scheduled
        faults keep going when the host is silent.
        """
        stop = stop_event if stop_event is not None else threading.Event()
        recv = self.bus.recv
        while not stop.is_set():
            try:
                msg = recv(self._recv_timeout())
            except can.CanError:
                self.rx_errors += 1
                stop.wait(_RECV_MAX_S)
                continue
            if msg is not None:
                self._process(msg)
            if not self.lockstep:
                self._tick()

    def start_thread(self) -> threading.Thread:
        """Run `run()` in a daemon thread (an in-process real-time emulator); see stop()."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the emulator thread is already running")
        self._stop_event = threading.Event()
        self._thread = threading.Thread(
            target=self.run, args=(self._stop_event,), name="rig-emulator", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self, timeout: float = 1.0) -> None:
        """Stop the thread started by start_thread() and wait for it."""
        if self._stop_event is not None:
            self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    # ---- frame dispatch ----------------------------------------------------------------

    def _process(self, msg: can.Message) -> None:
        self.rx_frames += 1
        if not self.lockstep:
            # A SYNC samples the plant as of its last whole step, at most dt before the frame
            # came (an A/D's sampling instant is no finer): a SYNC a few µs after the plant
            # was brought to the host's tick then costs no integration. Every other frame acts
            # on the plant at its exact arrival, so that no command takes effect early.
            self._catch_up(whole_steps=msg.arbitration_id == self._id_sync)
            self._flush_deferred()
        if self._next_fault_time <= self.plant.time + _EPS:  # e.g. at_s = 0, before any advance
            self._update_faults(self.plant.time)
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.ignored_frames += 1
            return
        aid = msg.arbitration_id
        if aid == self._id_sync:
            self._on_sync(msg.data)
        elif aid == self._id_cmd:
            self._on_command(msg.data)
        elif aid == self._id_cfg:
            self._on_config(msg.data)
        elif aid in self.protocol.by_id:
            self.ignored_frames += 1
        else:
            self.unknown_ids += 1
        self._periodic()

    def _decode(self, codec: Any, data: Any) -> tuple | None:
        """Decode a host frame; a bad CRC or DLC discards it and counts as a CRC error."""
        try:
            return codec.decode(data)
        except DlcError:
            self.dlc_errors += 1
        except CrcError:
            pass
        self.crc_errors += 1
        if self._window(self._crc_window):
            self._latch("CRC_ERRORS")
        return None

    def _window(self, window: deque[float]) -> bool:
        """Record an error now; True when error_limit of them fell within ERROR_WINDOW_S."""
        now = self.plant.time
        window.append(now)
        return len(window) == window.maxlen and now - window[0] <= ERROR_WINDOW_S

    def _counter_error(self) -> None:
        self.counter_errors += 1
        if self._window(self._counter_window):
            self._latch("COUNTER_ERRORS")

    # ---- SYNC -> FEEDBACK ----------------------------------------------------------------

    def _on_sync(self, data: Any) -> None:
        values = self._decode(self.protocol.sync, data)
        if values is None:
            return
        counter = values[0]
        self.syncs += 1
        if self._sync_check.check(counter):
            self._counter_error()
        plant = self.plant
        if self.lockstep:
            if self._first_sync is None:
                self._first_sync = plant.time
            else:
                self._advance_to(self._cycle_end)  # a cycle without a command: hold the D/A
            self._flush_deferred(everything=True)
            self._cycle += 1
            self._sync_time = plant.time
            self._cycle_end = self._first_sync + (self._cycle + 1) * self._period
        else:
            self._sync_time = plant.time
        self._sync_counter = counter
        self._cmd_in_cycle = False
        if self._held is not None and "reorder_feedback" not in self._active:
            self._send(self._id_fb, self._held)
            self._held = None
        slow = self._active.get("slow_feedback")
        if slow is not None:
            latency = slow.params["latency_s"]
            if self.lockstep:
                self._advance_to(plant.time + latency)
            else:
                time.sleep(latency)
                self._advance_to(self._clock() - self._t0)
            self._use(slow)
        self._send_feedback(counter)

    def _sample(self) -> tuple[float, float, float]:
        """A/D: position, pA, pB with noise, on the DBC grid, with sensor faults applied."""
        plant = self.plant
        y, pa, pb = plant.y, plant.pA, plant.pB
        if self._pos_noise:
            y += self._rng.gauss(0.0, self._pos_noise)
        if self._p_noise:
            gauss = self._rng.gauss
            pa += gauss(0.0, self._p_noise)
            pb += gauss(0.0, self._p_noise)
        y, pa, pb = self._q_pos(y), self._q_pa(pa), self._q_pb(pb)
        active = self._active
        if active:
            frozen = active.get("freeze_sensor")
            if frozen is not None:
                if frozen.value is None:
                    frozen.value = (y, pa, pb)
                y, pa, pb = _select(frozen.params["sensor"], (y, pa, pb), frozen.value)
            broken = active.get("sensor_out_of_range")
            if broken is not None:
                rail = self._out_of_range_values(broken.params)
                y, pa, pb = _select(broken.params["sensor"], (y, pa, pb), rail)
        return y, pa, pb

    def _out_of_range_values(self, params: dict[str, Any]) -> tuple[float, float, float]:
        """The A/D readings of a broken sensor: the given value or the channel's upper rail."""
        value = params.get("value")
        qs = (self._q_pos, self._q_pa, self._q_pb)
        if value is None:
            return qs[0].hi, qs[1].hi, qs[2].hi
        return qs[0](value), qs[1](value), qs[2](value)

    def _send_feedback(self, counter: int) -> None:
        y, pa, pb = sample = self._sample()
        self.last_sample = sample
        if self._out_of_range(y, pa, pb):
            self._latch("SENSOR_RANGE")
        self._check_supply()
        fault = self.fault_code != self._fc_none
        estop = "estop" in self._active
        data = self.protocol.feedback.encode(
            y, pa, pb, counter, self.state == self._st_enabled, fault,
            self.fault_code == self._fault_codes["WATCHDOG"], estop)
        active = self._active
        if not active:
            self._send(self._id_fb, data)
            self.feedbacks_sent += 1
            return
        drop = active.get("drop_feedback")
        if drop is not None:
            self.feedbacks_dropped += 1
            self._use(drop)
            return
        data = self._maybe_corrupt("FEEDBACK", data)
        reorder = active.get("reorder_feedback")
        if reorder is not None:
            if self._held is None:
                self._held = data
                return
            held, self._held = self._held, None
            self._send(self._id_fb, data)
            self._send(self._id_fb, held)
            self.feedbacks_sent += 2
            self._use(reorder)
            return
        delay = active.get("delay_feedback")
        if delay is not None:
            self._deferred.append((self.plant.time + delay.params["delay_s"], data))
            self._use(delay)
            return
        self._send(self._id_fb, data)
        self.feedbacks_sent += 1
        duplicate = active.get("duplicate_feedback")
        if duplicate is not None:
            self._send(self._id_fb, data)
            self.feedbacks_sent += 1
            self._use(duplicate)

    def _flush_deferred(self, everything: bool = False) -> None:
        """Send delayed FEEDBACK frames that are due (lockstep: all of them, at the command)."""
        deferred = self._deferred
        now = self.plant.time
        while deferred and (everything or deferred[0][0] <= now + _EPS):
            self._send(self._id_fb, deferred.popleft()[1])
            self.feedbacks_sent += 1

    # ---- COMMAND -------------------------------------------------------------------------

    def _on_command(self, data: Any) -> None:
        values = self._decode(self.protocol.command, data)
        if values is None:
            return
        voltage, enable, fault_clear, counter = values
        self.commands += 1
        if self._command_check.check(counter):
            self._counter_error()
        if self._sync_counter is not None and counter != self._sync_counter:
            self.late_commands += 1
        if self.lockstep and not self._cmd_in_cycle:
            self._advance_to(self._sync_time + self._dead_time)  # old D/A value until now
            self._apply(voltage, enable, fault_clear)
            self._cmd_in_cycle = True
            self._flush_deferred(everything=True)
            self._advance_to(self._cycle_end)
        else:
            self._apply(voltage, enable, fault_clear)
            self._cmd_in_cycle = True  # real time: the slow frames may go out now

    def _apply(self, voltage: float, enable: int, fault_clear: int) -> None:
        """The D/A and the state machine on a valid command (see the module docstring)."""
        self._last_cmd_time = self.plant.time
        if fault_clear and self.fault_code != self._fc_none:
            if voltage == 0.0 and not enable:
                self._clear_fault()
            else:
                self.clear_refused += 1
        if self.fault_code != self._fc_none:
            self.valve_voltage = 0.0
        elif enable:
            if self.state != self._st_enabled:
                self.state = self._st_enabled
                self._armed = True
            lo, hi = self._u_lo, self._u_hi
            self.valve_voltage = lo if voltage < lo else (hi if voltage > hi else voltage)
        else:
            self.state = self._st_disabled
            self._armed = False
            self.valve_voltage = 0.0

    def _clear_fault(self) -> None:
        """FAULT -> DISABLED; fresh error windows and counters; a cause still present re-latches."""
        self.fault_code = self._fc_none
        self.state = self._st_disabled
        self._crc_window.clear()
        self._counter_window.clear()
        for check in (self._sync_check, self._command_check, self._config_check):
            check.expected = None
        y, pa, pb = self.last_sample
        if "estop" in self._active:
            self._latch("ESTOP")
        elif self._out_of_range(y, pa, pb):
            self._latch("SENSOR_RANGE")

    def _out_of_range(self, y: float, pa: float, pb: float) -> bool:
        return (not self.position_min_m <= y <= self.position_max_m
                or pa > self.pressure_max_Pa or pb > self.pressure_max_Pa)

    def _latch(self, name: str) -> None:
        """Latch a fault (the first one wins until cleared): 0 V, FAULT, watchdog disarmed."""
        if self.fault_code != self._fc_none:
            return
        self.fault_code = self._fault_codes[name]
        self.state = self._st_fault
        self.valve_voltage = 0.0
        self._armed = False
        self.fault_history.append((self.plant.time, name))

    def _check_supply(self) -> None:
        if self.state == self._st_enabled and self.plant.params.Ps < self.supply_min_Pa:
            self._latch("SUPPLY_LOW")

    # ---- plant time ----------------------------------------------------------------------

    def _advance_to(self, target: float) -> None:
        """Integrate the plant to `target` with the D/A held, stopping at the instants where
        something happens (watchdog deadline, fault start/end, load step) so that they take
        effect at their exact time in both modes."""
        plant = self.plant
        while target - plant.time > _EPS:
            t = plant.time
            end = target
            watching = self._armed and "disable_watchdog" not in self._active
            if watching:
                deadline = self._last_cmd_time + self.watchdog_s
                if deadline < end:
                    end = deadline
            if self._next_fault_time < end:
                end = self._next_fault_time
            load = self._active.get("load_force")
            if load is not None:
                if (load.params["profile"] in ("sine", "combined")
                        and end - t > _MAX_LOAD_SEGMENT_S):
                    end = t + _MAX_LOAD_SEGMENT_S
                self.load_force = load_force_at(load.params, load.start, 0.5 * (t + end))
            if end - t > _EPS:
                plant.advance(self.valve_voltage, end - t, self.load_force)
            now = plant.time if end - t > _EPS else t
            if watching and now >= self._last_cmd_time + self.watchdog_s - _EPS:
                self._trip_watchdog()
            if self._next_fault_time <= now + _EPS:
                self._update_faults(now)

    def _trip_watchdog(self) -> None:
        self.watchdog_trips += 1
        self._latch("WATCHDOG")

    def _tick(self) -> None:
        """Real time: bring the plant to now and send what is due (deferred, periodic)."""
        self._catch_up(whole_steps=False)
        self._flush_deferred()
        self._periodic()

    def _catch_up(self, whole_steps: bool) -> None:
        """Real time: integrate the plant to now, or to its last whole integration step
        before now (it then lags the clock by less than one step, dt)."""
        plant = self.plant
        target = self._clock() - self._t0
        if whole_steps:
            steps = math.floor((target - plant.time) / plant.dt)
            if steps <= 0:
                return
            target = plant.time + steps * plant.dt
        self._advance_to(target)

    def _recv_timeout(self) -> float:
        if self.lockstep:
            return _LOCKSTEP_RECV_S
        now = self._clock() - self._t0
        due = min(self._next_aux, self._next_status, self._next_diag, self._next_fault_time)
        if self._deferred:
            due = min(due, self._deferred[0][0])
        if self._armed:
            due = min(due, self._last_cmd_time + self.watchdog_s)
        return min(_RECV_MAX_S, max(_RECV_MIN_S, due - now))

    # ---- periodic frames -----------------------------------------------------------------

    def _periodic(self) -> None:
        now = self.plant.time + _EPS
        if not (self.lockstep or self._cmd_in_cycle) and \
                now < self._sync_time + _QUIET_AFTER_SYNC_S:
            return  # real time: keep the bus free for the cycle's COMMAND
        if now >= self._next_aux:
            self._next_aux = _next_due(self._next_aux, AUX_PERIOD_S, now)
            self._send_aux()
        if now >= self._next_status:
            self._next_status = _next_due(self._next_status, STATUS_PERIOD_S, now)
            self._send_status()
        if now >= self._next_diag:
            self._next_diag = _next_due(self._next_diag, DIAG_PERIOD_S, now)
            self._send_diag()

    def _send_aux(self) -> None:
        self._check_supply()
        load = self._active.get("load_force")
        if load is not None:  # the load cell reads f(now), not the last segment's mid-value
            self.load_force = load_force_at(load.params, load.start, self.plant.time)
        lo, hi = self._force_lim
        force = min(hi, max(lo, self.load_force))
        tlo, thi = self._temp_lim
        temp = min(thi, max(tlo, self.config.oil_temperature_C))
        data = self.protocol.aux.encode(
            self._q_supply(self.plant.params.Ps), force, temp, self._aux_counter)
        self._aux_counter = (self._aux_counter + 1) % COUNTER_MODULO
        self._send(self.protocol.aux.frame_id, self._maybe_corrupt("AUX", data))

    def _send_status(self) -> None:
        silent_heart = self._active.get("no_heartbeat")
        if silent_heart is not None:
            self._use(silent_heart)
            return
        wrong = self._active.get("wrong_protocol_version")
        version = self.protocol.version
        if wrong is not None:
            version = wrong.params.get("version", (version + 1) % 256)
        data = self.protocol.status.encode(
            self.state, self._status_counter, self.fault_code, version, FIRMWARE[0],
            FIRMWARE[1], min(65535, int(self.plant.time)), min(255, self.watchdog_trips))
        self._status_counter = (self._status_counter + 1) % COUNTER_MODULO
        self._send(self.protocol.status.frame_id, self._maybe_corrupt("STATUS", data))

    def _send_diag(self) -> None:
        data = self.protocol.diag.encode(
            min(65535, self.crc_errors), min(65535, self.counter_errors),
            min(65535, self.late_commands), self._diag_counter)
        self._diag_counter = (self._diag_counter + 1) % COUNTER_MODULO
        self._send(self.protocol.diag.frame_id, self._maybe_corrupt("DIAG", data))

    # ---- CONFIG_REQ -> CONFIG_REPLY --------------------------------------------------------

    def _on_config(self, data: Any) -> None:
        values = self._decode(self.protocol.config_req, data)
        if values is None:
            return
        op, param, value, counter = values
        self.config_requests += 1
        if self._config_check.check(counter):
            self._counter_error()
        status, param, value = self._config(op, param, value)
        reply = self.protocol.config_reply.encode(self._cfg_status[status], param, value, counter)
        self._send(self.protocol.config_reply.frame_id, self._maybe_corrupt("CONFIG_REPLY", reply))

    def _config(self, op: int, param: int, value: int) -> tuple[str, int, int]:
        """(status name, param, value after the request). Writes are refused while ENABLED."""
        names = self.protocol.config_req.signals["Param"].choices
        name = names.get(param)
        if name is None:  # not encodable in CONFIG_REPLY.Param either
            return "UNKNOWN_PARAM", self._params["NONE"], 0
        if name == "NONE":
            return "UNKNOWN_PARAM", param, 0
        current = self._read_param(name)
        if op == 0:
            return "OK", param, current
        if name in READ_ONLY_PARAMS:
            return "READ_ONLY", param, current
        if self.state == self._st_enabled:
            return "NOT_WHILE_ENABLED", param, current
        refusal = self._write_param(name, value)
        if refusal is not None:
            return refusal, param, current
        return "OK", param, self._read_param(name)

    def _read_param(self, name: str) -> int:
        if name == "WATCHDOG_TIMEOUT_US":
            return round(self.watchdog_s * 1e6)
        if name == "POSITION_MIN_UM":
            return round(self.position_min_m * 1e6)
        if name == "POSITION_MAX_UM":
            return round(self.position_max_m * 1e6)
        if name == "PRESSURE_MAX_PA":
            return round(self.pressure_max_Pa)
        if name == "SUPPLY_MIN_PA":
            return round(self.supply_min_Pa)
        if name == "ERROR_LIMIT":
            return self.error_limit
        if name == "PROTOCOL_VERSION":
            return self.protocol.version
        if name == "CONTRACT_FINGERPRINT":
            # Computed from this conditioner's own DBC, as firmware bakes in its build's.
            return as_config_value(self.protocol.fingerprint)
        return FIRMWARE[0] * 256 + FIRMWARE[1]

    def _write_param(self, name: str, value: int) -> str | None:
        """Apply a write; the refusal status (nothing changed) or None when done.

        Accepted ranges: watchdog 1 ms .. 10 s; positions within the A/D range with
        min < max (else BAD_REQUEST); pressures within the A/D range; error limit 1 .. 65535.
        """
        pos_lo, pos_hi = round(self._q_pos.lo * 1e6), round(self._q_pos.hi * 1e6)
        p_hi = round(self._q_pa.hi)
        if name == "WATCHDOG_TIMEOUT_US":
            if not 1000 <= value <= 10_000_000:
                return "OUT_OF_RANGE"
            self.watchdog_s = value * 1e-6
        elif name in ("POSITION_MIN_UM", "POSITION_MAX_UM"):
            if not pos_lo <= value <= pos_hi:
                return "OUT_OF_RANGE"
            lo_um = value if name == "POSITION_MIN_UM" else round(self.position_min_m * 1e6)
            hi_um = value if name == "POSITION_MAX_UM" else round(self.position_max_m * 1e6)
            if lo_um >= hi_um:
                return "BAD_REQUEST"
            self.position_min_m, self.position_max_m = lo_um * 1e-6, hi_um * 1e-6
        elif name in ("PRESSURE_MAX_PA", "SUPPLY_MIN_PA"):
            if not 0 <= value <= p_hi:
                return "OUT_OF_RANGE"
            if name == "PRESSURE_MAX_PA":
                self.pressure_max_Pa = float(value)
            else:
                self.supply_min_Pa = float(value)
        else:  # ERROR_LIMIT
            if not 1 <= value <= 65535:
                return "OUT_OF_RANGE"
            self.error_limit = value
            self._crc_window = deque(self._crc_window, maxlen=value)
            self._counter_window = deque(self._counter_window, maxlen=value)
        return None

    # ---- transmit and fault bookkeeping ----------------------------------------------------

    def _send(self, frame_id: int, data: bytes) -> None:
        if "silent" in self._active:
            self.suppressed_frames += 1
            return
        msg = self._msgs[frame_id]
        msg.data = data
        try:
            self.bus.send(msg)
        except can.CanError:
            self.tx_errors += 1
            return
        self.tx_frames += 1

    def _maybe_corrupt(self, name: str, data: bytes) -> bytes:
        corrupt = self._active.get("corrupt_crc")
        if corrupt is None or name not in corrupt.params["frames"]:
            return data
        self._use(corrupt)
        return data[:-1] + bytes((data[-1] ^ 0xFF,))

    def _use(self, active: ActiveFault) -> None:
        """A counted fault affected one more frame; it ends when its count is spent."""
        active.use()
        if active.spent and self._active.get(active.event.kind) is active:
            del self._active[active.event.kind]
            self._end_fault(active)

    def _update_faults(self, now: float) -> None:
        """Start the events that are due and end the ones whose duration is over."""
        for kind, active in list(self._active.items()):
            if active.end <= now + _EPS:
                del self._active[kind]
                self._end_fault(active)
        pending = self._pending
        while pending and pending[0].at_s <= now + _EPS:
            event = pending.pop(0)
            previous = self._active.pop(event.kind, None)
            if previous is not None:
                self._end_fault(previous)
            active = ActiveFault(event, now)
            self._active[event.kind] = active
            self._start_fault(active)
        nxt = pending[0].at_s if pending else math.inf
        for active in self._active.values():
            nxt = min(nxt, active.end)
            if (active.event.kind == "load_force"
                    and active.params["profile"] in ("step", "combined")):
                onset = active.start + active.params["step_s"]
                if onset > now + _EPS:
                    nxt = min(nxt, onset)
        self._next_fault_time = nxt

    def _start_fault(self, active: ActiveFault) -> None:
        kind = active.event.kind
        if kind == "estop":
            self._latch("ESTOP")
        elif kind == "supply_loss":
            self._set_supply(active.params["pressure_Pa"])
            self._check_supply()
        elif kind == "load_force":
            self.load_force = load_force_at(active.params, active.start, self.plant.time)

    def _end_fault(self, active: ActiveFault) -> None:
        kind = active.event.kind
        if kind == "supply_loss":
            self._set_supply(self._base_params.Ps)
        elif kind == "load_force":
            self.load_force = 0.0
        elif kind == "reorder_feedback" and self._held is not None:
            self._send(self._id_fb, self._held)
            self._held = None

    def _set_supply(self, ps: float) -> None:
        """Change the plant's supply pressure (PlantParams needs Ps > 0: a lost supply is 1 Pa)."""
        self.plant.params = dataclasses.replace(self.plant.params, Ps=max(ps, 1.0))


def _select(sensor: str, live: tuple[float, float, float],
            other: tuple[float, float, float]) -> tuple[float, float, float]:
    """Replace one channel of (position, pA, pB) by the same channel of `other`."""
    if sensor == "position":
        return other[0], live[1], live[2]
    if sensor == "pressure_a":
        return live[0], other[1], live[2]
    return live[0], live[1], other[2]


def _next_due(due: float, period: float, now: float) -> float:
    """The next send time of a periodic frame: one period on, or a period from now if late."""
    due += period
    return due if due > now else now + period
