"""The signal conditioner and the hydraulic plant as one CAN node: what the host meets on the bus.

It knows only the frame contract (rig.protocol) and the plant model (rig.plant), exactly as the
real conditioner knows only its DBC and its sensors; it never imports the host's driver,
scheduler or controllers, so a test that passes against it says something about the contract.
The DBC comments are the specification; each role is a unit of its own:

- machine.py: the state machine (DISABLED / ENABLED / FAULT, the fault latch and its clear),
  the command watchdog and the limits (sensor range, supply low, CRC and counter errors);
- frames.py: decoding and counting the host's frames, FEEDBACK / AUX / STATUS / DIAG /
  CONFIG_REPLY out and the slow frames' schedule (params.py: the ConfigParam table);
- injection.py: the faults of faults.py in effect at run time and what they do;
- stepping.py: the plant's time (lockstep or real time) and the A/D.

`Emulator` wires them and routes each frame: SYNC -> the plant to the cycle's start, then
FEEDBACK with the sync's counter; COMMAND -> (lockstep) the plant to the dead time, the new D/A
value and the state machine's transition, the plant to the cycle's end; CONFIG_REQ -> its
reply. Unknown ids, remote/error/extended frames and the conditioner's own ids sent by someone
else are ignored and counted. Its counters and settings read as attributes (`emu.crc_errors`,
`emu.state`, ...) of the unit that owns them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from operator import attrgetter
from typing import Any

import can

from rig.emulator.config import EmulatorConfig
from rig.emulator.frames import FrameIO
from rig.emulator.injection import Injector
from rig.emulator.machine import Limits, StateMachine
from rig.emulator.stepping import PlantStepper, Sensors
from rig.plant import Plant, PlantParams, load_plant
from rig.protocol import Protocol, load_protocol

_EPS = 1e-9  # s: instants closer than this are the same instant (float sums of periods)
_RECV_MAX_S = 0.005  # real time: longest receive timeout, so the watchdog and AUX keep going
_RECV_MIN_S = 0.0005  # real time: shortest one (a blocking wait, never a poll)
_LOCKSTEP_RECV_S = 0.05  # lockstep run(): only to notice the stop event


def _read(owner: str, name: str) -> Any:
    """A read-only attribute of the emulator that is `name` of its unit `owner`."""
    return property(attrgetter(f"{owner}.{name}"), doc=f"{owner}.{name} (read only)")


class Emulator:
    """The conditioner + plant node on a python-can bus (see the module docstring).

    Drive it either with `serve_pending()` (single thread, lockstep: call it after each send)
    or `run(stop_event)` / `start_thread()` (blocking loop). Counters read as int attributes.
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
        self.plant = plant = Plant(params, dt=config.plant_dt, y0=config.y0)
        self.lockstep = config.mode == "lockstep"
        active: dict[str, Any] = {}
        self.limits = limits = Limits(config)
        self.machine = machine = StateMachine(p, config, limits, plant, active)
        sensors = Sensors(p, config, plant)
        self.injector = injector = Injector(config.faults, active, machine, sensors, params)
        self.stepper = stepper = PlantStepper(config, plant, machine, injector, clock)
        self.io = io = FrameIO(bus, p, config, machine, stepper, sensors, injector)
        injector.attach(io)
        self.rx_frames = 0
        self.rx_errors = 0  # bus.recv failures in run()
        self.syncs = 0
        self.commands = 0
        self.unknown_ids = 0
        self.ignored_frames = 0  # remote, error, extended frames; our own ids from elsewhere
        self._ids = (p.sync.frame_id, p.command.frame_id, p.config_req.frame_id)
        # The calls made on every frame or twice a cycle, bound once (the rest go through
        # their unit: the per-frame path then keeps to the emulator's own attributes).
        self._decode, self._periodic = io.decode, io.periodic
        self._advance, self._apply = stepper.advance_to, machine.apply
        self._runner: tuple[threading.Thread, threading.Event] | None = None  # start_thread()

    # The units' counters and settings, read as the emulator's own (no __getattr__: it would
    # slow every attribute access of the per-frame path).
    state = _read("machine", "state")
    fault_code = _read("machine", "fault_code")
    valve_voltage = _read("machine", "valve_voltage")
    watchdog_s = _read("machine", "watchdog_s")
    watchdog_trips = _read("machine", "watchdog_trips")
    clear_refused = _read("machine", "clear_refused")
    fault_history = _read("machine", "fault_history")
    last_sample = _read("machine", "last_sample")
    crc_errors = _read("limits", "crc_errors")
    counter_errors = _read("limits", "counter_errors")
    late_commands = _read("limits", "late_commands")
    position_min_m = _read("limits", "position_min_m")
    position_max_m = _read("limits", "position_max_m")
    pressure_max_Pa = _read("limits", "pressure_max_Pa")
    supply_min_Pa = _read("limits", "supply_min_Pa")
    error_limit = _read("limits", "error_limit")
    tx_frames = _read("io", "tx_frames")
    tx_errors = _read("io", "tx_errors")
    config_requests = _read("io", "config_requests")
    dlc_errors = _read("io", "dlc_errors")
    feedbacks_sent = _read("io", "feedbacks_sent")
    feedbacks_dropped = _read("io", "feedbacks_dropped")
    suppressed_frames = _read("io", "suppressed_frames")
    load_force = _read("injector", "load_force")

    # ---- public API --------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Emulator time [s]: the plant's integrated time (lockstep: k·T at SYNC k)."""
        return self.plant.time

    @property
    def state_name(self) -> str:
        return self.protocol.status.choice("State", self.machine.state)

    @property
    def fault_name(self) -> str:
        return self.protocol.status.choice("FaultCode", self.machine.fault_code)

    @property
    def active_faults(self) -> tuple[str, ...]:
        """Kinds of the injected faults in effect now."""
        return tuple(self.injector.active)

    def inject(self, kind: str, **params: Any) -> None:
        """Inject a fault now (or at `at_s`); params as in a [[emulator.faults]] table.

        Raises EmulatorConfigError for an unknown kind or parameter.
        """
        self.injector.inject(kind, self.plant.time, **params)

    def clear_injection(self, kind: str) -> None:
        """End an injected fault now (its side effects are undone as at its natural end)."""
        self.injector.clear(kind)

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
            self.stepper.advance_to(t - self.stepper.t0)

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
        if self._runner is not None and self._runner[0].is_alive():
            raise RuntimeError("the emulator thread is already running")
        stop = threading.Event()
        thread = threading.Thread(target=self.run, args=(stop,), name="rig-emulator", daemon=True)
        self._runner = thread, stop
        thread.start()
        return thread

    def stop(self, timeout: float = 1.0) -> None:
        """Stop the thread started by start_thread() and wait for it."""
        if self._runner is not None:
            thread, stop = self._runner
            stop.set()
            thread.join(timeout)
            self._runner = None

    # ---- routing -----------------------------------------------------------------------

    def _process(self, msg: can.Message) -> None:
        self.rx_frames += 1
        aid = msg.arbitration_id
        id_sync, id_cmd, id_cfg = self._ids
        if not self.lockstep:
            # A SYNC samples the plant as of its last whole step, at most dt before the frame
            # came (an A/D's sampling instant is no finer): a SYNC a few µs after the plant
            # was brought to the host's tick then costs no integration. Every other frame acts
            # on the plant at its exact arrival, so that no command takes effect early.
            self.stepper.catch_up(whole_steps=aid == id_sync)
            self.injector.flush_deferred()
        injector = self.injector
        if injector.next_time <= self.plant.time + _EPS:  # e.g. at_s = 0, before any advance
            injector.update(self.plant.time)
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.ignored_frames += 1
            return
        if aid == id_sync:
            self._on_sync(msg.data)
        elif aid == id_cmd:
            self._on_command(msg.data)
        elif aid == id_cfg:
            self.io.on_config(msg.data)
        elif aid in self.protocol.by_id:
            self.ignored_frames += 1
        else:
            self.unknown_ids += 1
        self._periodic()

    def _on_sync(self, data: Any) -> None:
        """SYNC: the plant to the cycle's start, then FEEDBACK with the sync's counter."""
        values = self._decode(self.protocol.sync, data)
        if values is None:
            return
        counter = values[0]
        self.syncs += 1
        limits, injector = self.limits, self.injector
        if limits.sync_check.check(counter) and limits.counter_error(self.plant.time):
            self.machine.latch("COUNTER_ERRORS")
        self.stepper.at_sync()
        if self.lockstep and injector.deferred:
            injector.flush_deferred(everything=True)
        limits.sync_counter = counter
        if injector.active:
            injector.release_held()
            slow = injector.active.get("slow_feedback")
            if slow is not None:
                self._sample_late(slow)
        self.io.send_feedback(counter)

    def _sample_late(self, slow: Any) -> None:
        """slow_feedback: the A/D samples latency_s after the SYNC (real time: the node sleeps)."""
        latency = slow.params["latency_s"]
        stepper = self.stepper
        if self.lockstep:
            stepper.advance_to(self.plant.time + latency)
        else:
            time.sleep(latency)
            stepper.advance_to(stepper.now())
        self.injector.use(slow)

    def _on_command(self, data: Any) -> None:
        """COMMAND: lockstep, old D/A value to the dead time, the new one to the cycle's end."""
        values = self._decode(self.protocol.command, data)
        if values is None:
            return
        voltage, enable, fault_clear, counter = values
        self.commands += 1
        limits, stepper = self.limits, self.stepper
        if limits.command_check.check(counter) and limits.counter_error(self.plant.time):
            self.machine.latch("COUNTER_ERRORS")
        if limits.sync_counter is not None and counter != limits.sync_counter:
            limits.late_commands += 1  # applied all the same
        if self.lockstep and not stepper.cmd_in_cycle:
            self._advance(stepper.sync_time + stepper.dead_time)  # the old D/A value until now
            self._apply(voltage, enable, fault_clear)
            stepper.cmd_in_cycle = True
            if self.injector.deferred:
                self.injector.flush_deferred(everything=True)
            self._advance(stepper.cycle_end)
        else:
            self._apply(voltage, enable, fault_clear)
            stepper.cmd_in_cycle = True  # real time: the slow frames may go out now

    # ---- real time ---------------------------------------------------------------------

    def _tick(self) -> None:
        """Real time: bring the plant to now and send what is due (deferred, periodic)."""
        self.stepper.catch_up(whole_steps=False)
        self.injector.flush_deferred()
        self.io.periodic()

    def _recv_timeout(self) -> float:
        if self.lockstep:
            return _LOCKSTEP_RECV_S
        now = self.stepper.now()
        schedule, injector, machine = self.io.schedule, self.injector, self.machine
        due = min(schedule.next, injector.next_time)
        if injector.deferred:
            due = min(due, injector.deferred[0][0])
        if machine.armed:
            due = min(due, machine.last_cmd_time + machine.watchdog_s)
        return min(_RECV_MAX_S, max(_RECV_MIN_S, due - now))
