"""`rig run`: one experiment from configuration to summary, with the safe stop on every path.

Order matters and is the point of this module:
1. everything is built and validated (profile, experiment, controller, reference, model) before
   the bus is opened, so bad input sends nothing;
2. the bus opens, the emulator starts when the rig is simulated, the recorder and dashboard
   processes attach to the shared-memory rings;
3. pre-roll: cycles with the output disabled until the conditioner is seen (heartbeat, protocol
   and firmware versions, no latched fault, feedback answering syncs);
4. enable: controller and estimator reset, reference ramped in from the current position;
5. the enabled cycles;
6. whatever ended them — duration, interlock, overrun policy, signal, exception — the safe stop:
   0 V with enable off as the last frames, then the summary next to the recorded data.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import datetime, timezone
from multiprocessing import resource_tracker
from pathlib import Path
from typing import Any

import can
import numpy as np

from rig.config import Experiment, RigProfile
from rig.control import IdealState, Observer, make_controller
from rig.control.gains import ControlConfigError
from rig.errors import ConfigError, RigError
from rig.host import rundir, summary
from rig.host.bus import Link, open_bus
from rig.host.calibration import Calibration, load_calibration
from rig.host.client import ConditionerClient
from rig.host.cycle import Cycle, RampedReference, Trace
from rig.host.embedded import EmbeddedRig
from rig.host.pacing import pacing_for
from rig.host.safety import Interlocks
from rig.host.scheduler import Scheduler, apply_realtime, restore_realtime
from rig.host.stopstate import last_frames
from rig.metrics import RunMetrics
from rig.plant import PlantConfigError, load_plant
from rig.protocol import Protocol, default_dbc_path, load_protocol
from rig.record import CYCLE_DTYPE, FRAME_DTYPE, Ring, RunControl, RunState
from rig.record.layout import CondState
from rig.trajectory import (
    Envelope,
    TrajectoryConfigError,
    feasibility_warnings,
    make_reference,
    reference_envelope,
)

RING_SECONDS = 8.0
# Cycles per block of the host's own trace (rig.host.cycle.Trace): the fixed memory its metrics use
# whatever the duration (7 arrays of 8-byte floats: 0.46 MB). Each full block is folded into
# the running metrics after its last cycle's command, in well under a period.
TRACE_BLOCK = 8192
FRAME_RING_FACTOR = 8
RAMP_S = 0.5
# Lockstep: how long (conditioner time, i.e. cycles) to keep cycling disabled after the safe
# stop for the STATUS that names a latched fault (STATUS comes every 100 ms).
STATUS_WAIT_S = 0.15
# Lockstep over a bus: SYNCs in a row answered by nothing at all before the pre-roll gives up
# (each waits lockstep_timeout_s; a conditioner sends STATUS every 100 ms whatever it does).
PREROLL_SILENT_SYNCS = 3


@dataclass
class RunRequest:
    """What the operator asked for, after the CLI has parsed it."""

    rig: RigProfile
    experiment: Experiment
    lockstep: bool | None = None
    controller: str | None = None
    duration_s: float | None = None
    out_dir: Path | None = None
    dashboard: bool = False
    record: bool = True
    clear_fault: bool = False
    quiet: bool = False
    # An existing non-empty out_dir is refused unless this is set; then the run files the
    # folder holds are removed first (rig.host.rundir).
    overwrite: bool = False
    # The default folder's name after its time stamp (default: <experiment>-<controller>).
    out_label: str | None = None
    extra_meta: dict[str, Any] = field(default_factory=dict)
    # Test seam (fault injection at the interface): wraps the host's bus after it is opened,
    # e.g. a can.BusABC whose send raises ENOBUFS or whose recv returns error frames, which
    # python-can's virtual bus cannot produce. None on every real run.
    bus_wrapper: Callable[[can.BusABC], can.BusABC] | None = None


def create_rings(stack: ExitStack, period_s: float) -> tuple[Ring, Ring]:
    """The run's cycle ring (RING_SECONDS of records) and raw-frame ring, both closed and
    unlinked when `stack` closes."""
    cycles = max(1024, int(RING_SECONDS / period_s))
    rings = []
    for dtype, capacity in ((CYCLE_DTYPE, cycles), (FRAME_DTYPE, cycles * FRAME_RING_FACTOR)):
        try:
            ring = Ring.create(dtype, capacity)
        except OSError as exc:
            raise _shm_error(exc, capacity * np.dtype(dtype).itemsize) from None
        stack.callback(ring.unlink)
        stack.callback(ring.close)
        rings.append(ring)
    return rings[0], rings[1]


def _create_control(stack: ExitStack) -> RunControl:
    """The run's control block, closed and unlinked when `stack` closes."""
    try:
        control = RunControl.create(host_pid=os.getpid())
    except OSError as exc:
        raise _shm_error(exc, 4096) from None
    stack.callback(control.unlink)
    stack.callback(control.close)
    return control


def _shm_error(exc: OSError, size: int) -> RigError:
    hint = {errno.EFBIG: " (the file size limit, ulimit -f, is below it)",
            errno.ENOSPC: " (/dev/shm is full)", errno.ENOMEM: " (out of memory)"}
    return RigError(f"shared memory: cannot create a {size / 1e6:.1f} MB segment in /dev/shm: "
                    f"{exc.strerror or exc}{hint.get(exc.errno, '')}")


@contextlib.contextmanager
def sigint_ignored_by_children():
    """Start processes with SIGINT ignored from their first instruction.

    Ctrl-C reaches every process of the terminal's group, helpers included, and a helper
    still importing (~0.35 s) would die of it with a traceback. A disposition of SIG_IGN is
    inherited across fork and exec, so it is set while the child starts; SIGINT is blocked
    meanwhile, so one that arrives then stays pending for the host and reaches its handler
    when restored. (The resource tracker is started first: starting it unblocks SIGINT.)
    """
    resource_tracker.ensure_running()
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


def _end_processes(helpers: dict[str, Any]) -> None:
    """Join the helpers (told DONE already), then terminate and at last kill what still runs:
    a helper that hangs must not keep the host from exiting."""
    for name, join_s in (("dashboard", 3.0), ("recorder", 30.0)):
        proc = helpers.get(name)
        if proc is None:
            continue
        proc.join(timeout=join_s)
        for end in (proc.terminate, proc.kill):
            if not proc.is_alive():
                break
            end()
            proc.join(timeout=5.0)


def frame_tap(publish_frame: Callable[..., None]) -> Callable[[can.Message, bool], None]:
    """The Link tap that publishes every frame sent and received to the frame ring (raw log).

    A received frame keeps the time python-can stamped on it; a sent one gets the wall time
    now. The payload (bytes or bytearray) and the two flags (bools are the ints 1 and 0) go to
    struct.pack_into as they are: no copy per frame. A module-level factory, so tools/bench
    times the very tap `rig run` uses.
    """
    now = time.time

    def tap(message: can.Message, is_rx: bool) -> None:
        publish_frame(message.timestamp if is_rx else now(), message.arbitration_id,
                      message.dlc, is_rx, message.is_error_frame, message.data)

    return tap


# What a builder fed values its own checks let through raises (1e308 Hz, a 300-character
# file name, a 1e12 s stochastic record): still bad input, so still a one-line ConfigError.
UNCHECKED = (ValueError, ArithmeticError, OSError, MemoryError)


def _unchecked(where: str, exc: BaseException) -> ConfigError:
    reason = " ".join(str(exc).split()) or "out of range"
    return ConfigError(f"{where}: cannot be built from these values "
                       f"({type(exc).__name__}: {reason[:200]})")


def _check_rates(exp: Experiment, period: float, where: str) -> None:
    """Nothing the cycle samples may be faster than half its rate: the observer's bandwidth
    and the reference's frequencies (beyond it the host sees an alias, not the signal)."""
    nyquist = 0.5 / period
    if exp.observer_bandwidth_hz > nyquist:
        raise ConfigError(f"{where}: observer.bandwidth_hz: {exp.observer_bandwidth_hz:g} Hz is "
                          f"beyond half the cycle rate ({nyquist:g} Hz)")
    for key in ("frequency_hz", "frequencies_hz", "f_high_hz", "lowpass_hz"):
        value = exp.trajectory.get(key)
        values = value if isinstance(value, list) else [value]
        for v in values:
            if isinstance(v, (int, float)) and v > nyquist:
                raise ConfigError(f"{where}: trajectory.{key}: {v:g} Hz is beyond half the "
                                  f"cycle rate ({nyquist:g} Hz)")


def _check_soft_limits(envelope: Envelope, rig: RigProfile, where: str) -> None:
    """Refuse a reference whose position leaves the soft limits: the interlock would stop the
    run there anyway, after driving the piston to the limit at the reference's speed."""
    lo, hi = rig.limits.position_min_m.value, rig.limits.position_max_m.value
    if envelope.x_min < lo or envelope.x_max > hi:
        raise ConfigError(
            f"{where}: trajectory: xd spans [{envelope.x_min * 1e3:.1f}, "
            f"{envelope.x_max * 1e3:.1f}] mm, outside the soft limits [{lo * 1e3:.1f}, "
            f"{hi * 1e3:.1f}] mm of {rig.source or 'the rig'}")


class Run:
    """One experiment on one rig; build (validates everything), then `execute()`."""

    def __init__(self, request: RunRequest) -> None:
        self.request = request
        rig, exp = request.rig, request.experiment
        self.controller_name = request.controller or exp.controller
        self.duration_s = request.duration_s if request.duration_s is not None else exp.duration_s
        if not self.duration_s > 0:
            raise ConfigError(f"--duration: must be > 0 s, got {self.duration_s}")
        lockstep = request.lockstep if request.lockstep is not None else exp.lockstep
        if lockstep is None and rig.emulated:
            lockstep = rig.emulator.get("mode", "realtime") == "lockstep"
        self.lockstep = bool(lockstep)
        where = str(exp.source or "<experiment>")
        try:
            self.model = load_plant(rig.model_plant)
        except PlantConfigError as exc:
            raise ConfigError(f"{rig.source or '<rig>'}: model.plant: {exc}") from None
        try:
            self.controller = make_controller(self.controller_name, self.model, exp.gains,
                                              exp.gain_set)
        except ControlConfigError as exc:
            raise ConfigError(f"{where}: controller: {exc}") from None
        except UNCHECKED as exc:
            raise _unchecked(f"{where}: controller", exc) from None
        traj = dict(exp.trajectory)
        kind = traj.pop("kind")
        try:
            self.reference = make_reference(kind, **traj)
        except TrajectoryConfigError as exc:
            raise ConfigError(f"{where}: trajectory.{exc}") from None
        except UNCHECKED as exc:
            raise _unchecked(f"{where}: trajectory", exc) from None
        period = rig.cycle.period_s
        _check_rates(exp, period, where)
        if exp.observer == "ideal" and not rig.emulated:
            raise ConfigError(f"{where}: observer.kind: 'ideal' needs the embedded emulator "
                              "(the true plant state exists only in simulation)")
        self.estimator = Observer(self.model, exp.observer_bandwidth_hz, period)
        try:
            self.calibration: Calibration = load_calibration(rig.calibration_file)
        except ConfigError as exc:
            raise ConfigError(f"{rig.source or '<rig>'}: calibration.file: {exc}") from None
        except OSError as exc:  # e.g. a name too long: not a file that can exist
            raise ConfigError(f"{rig.source or '<rig>'}: calibration.file: cannot read "
                              f"{rig.calibration_file}: {exc.strerror or exc}") from None
        self.protocol = self._load_protocol()
        self.embedded = EmbeddedRig.from_profile(rig, exp, self.lockstep) if rig.emulated else None
        try:
            envelope = reference_envelope(self.reference, self.model, self.duration_s, dt=period)
        except UNCHECKED as exc:
            raise _unchecked(f"{where}: trajectory", exc) from None
        _check_soft_limits(envelope, rig, where)
        # Force, velocity and voltage stay warnings: the paper's printed quasi-sine needs more
        # than the cylinder has, and running it is the point of that experiment.
        self.warnings = feasibility_warnings(envelope, self.model)
        if request.out_dir is not None:
            rundir.check(request.out_dir, request.overwrite)
        self.out_dir = request.out_dir or rundir.default_run_dir(
            request.out_label or f"{exp.name}-{self.controller_name}")
        self.n_cycles = round(self.duration_s / period)
        self.summary = summary.RunSummary()
        self._signal: str | None = None
        self.realtime_report: dict[str, list[str]] | None = None

    # ------------------------------------------------------------------ helpers
    def _load_protocol(self) -> Protocol:
        """The host's frame contract ([protocol] dbc), whose version the profile may restate."""
        rig = self.request.rig
        protocol = load_protocol(rig.dbc_file)
        want = rig.conditioner.protocol_version
        if want is not None and want != protocol.version:
            raise ConfigError(f"{rig.source or '<rig>'}: conditioner.protocol_version: {want}, "
                              f"but the DBC {protocol.path} is protocol {protocol.version}")
        return protocol

    def _on_signal(self, signum: int, _frame: object) -> None:
        self._signal = signal.Signals(signum).name

    def _say(self, text: str) -> None:
        if not self.request.quiet:
            print(text, file=sys.stderr, flush=True)

    def _meta(self) -> dict[str, Any]:
        rig, exp = self.request.rig, self.request.experiment
        return {
            "rig": rig.name,
            "experiment": exp.name,
            "controller": self.controller_name,
            "gain_set": exp.gain_set,
            "trajectory": exp.trajectory.get("kind"),
            "duration_s": self.duration_s,
            "plant": self.embedded.plant_name if self.embedded else None,
            "model": self.model.name,
            "bus": rig.bus.describe(),
            "channel": rig.bus.channel,
            "mode": "lockstep" if self.lockstep else "realtime",
            "policy": rig.cycle.policy,
            "period_s": rig.cycle.period_s,
            **self.request.extra_meta,
        }

    # ------------------------------------------------------------------ run
    def execute(self) -> dict[str, Any]:
        """Run the experiment; always ends with the safe stop and summary.json in out_dir.

        From here on SIGINT and SIGTERM only set a flag, which the pre-roll and the cycle see
        and stop on safely: a signal during the set-up must not unwind it half-way (a helper
        left running, a shared-memory segment left behind, no summary).
        """
        signals = (signal.SIGINT, signal.SIGTERM)
        previous = {s: signal.signal(s, self._on_signal) for s in signals}
        try:
            return self._execute()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def _execute(self) -> dict[str, Any]:
        rig = self.request.rig
        if self.request.out_dir is None:
            self.out_dir = rundir.claim_default(self.out_dir)
        else:
            self.out_dir = rundir.prepare(self.out_dir, self.request.overwrite)
        self._reserve_space()
        protocol = self.protocol
        started = datetime.now(timezone.utc)
        state: dict[str, Any] = {"phase": "open", "stop_reason": None, "exit": None}
        with ExitStack() as stack:
            # Shared memory before the bus: a machine that cannot hold the rings (/dev/shm
            # full, `ulimit -f` below their size) is refused before anything is sent.
            cycles_ring, frames_ring = create_rings(stack, rig.cycle.period_s)
            control = _create_control(stack)
            control.write_meta(self._meta())
            bus = open_bus(rig.bus, source=rig.source)
            stack.callback(bus.shutdown)
            if self.request.bus_wrapper is not None:
                bus = self.request.bus_wrapper(bus)
                stack.callback(bus.shutdown)
            link = Link(bus, tap=frame_tap(frames_ring.publish))
            pump = None
            if self.embedded is not None:
                pump = self.embedded.start(stack)
            driver = ConditionerClient(link, protocol, pump=pump)
            if self.request.experiment.observer == "ideal" and self.embedded is not None:
                self.estimator = IdealState(self.embedded.emulator.plant)
            helpers = self._start_helpers(stack, cycles_ring, frames_ring, control)
            scheduler = Scheduler(
                rig.cycle.period_s, rig.cycle.spin_s, rig.cycle.policy,
                rig.cycle.max_consecutive_misses, rig.cycle.max_misses_per_s, self.lockstep,
            )
            interlocks = Interlocks(rig.limits, rig.cycle.period_s,
                                    rig.conditioner.heartbeat_timeout_s)
            pacing = pacing_for(scheduler, self.lockstep, pump is not None,
                                rig.cycle.feedback_deadline_s, rig.cycle.command_deadline_s,
                                rig.cycle.lockstep_timeout_s,
                                idle=self.embedded.idle if pump is not None else None)

            def stop_requested() -> bool:
                return self._signal is not None or control.stop_requested

            cycle = Cycle(driver, pacing, self.controller, self.estimator, interlocks,
                          publish=cycles_ring.publish, stop_requested=stop_requested,
                          calibrate=self.calibration.apply)
            self.trace = trace = self._new_trace()
            rt_report = None
            try:
                # Lockstep never sleeps: under SCHED_FIFO it would be a busy loop the kernel
                # throttles, holding a core from everything else (rig compare runs several).
                if rig.realtime.enabled and not self.lockstep:
                    rt = rig.realtime
                    rt_report = apply_realtime(rt.priority, rt.cpu, rt.lock_memory, rt.freeze_gc)
                    for item in rt_report.refused:
                        self._say(f"rig: real-time set-up refused: {item}")
                scheduler.start()
                control.state = RunState.STARTING
                state["phase"] = "preroll"
                reason = self._preroll(driver, scheduler, cycle, stop_requested)
                if reason is None:
                    state["phase"] = "enabled"
                    control.state = RunState.RUNNING
                    self.controller.reset()
                    y0 = self.calibration.apply(driver.position, driver.pressure_a,
                                                driver.pressure_b)
                    self.estimator.reset(y0[0], y0[1] - y0[2])
                    ramped = RampedReference(self.reference, y0[0], RAMP_S)
                    if self.embedded is not None:
                        self.embedded.on_enable()
                    result = cycle.run(ramped, scheduler.cycle, self.n_cycles, trace)
                    reason = None if result.stop is None else result.stop.text
                if reason is None:
                    state["exit"] = "completed"
                else:
                    if self._signal is not None and reason == "stop requested":
                        reason = f"{self._signal} received"
                    elif control.stop_requested and reason == "stop requested":
                        reason = f"stop requested ({control.stop_source.name.lower()})"
                    state["stop_reason"] = reason
                    state["exit"] = f"stopped: {reason}"
            except BaseException as exc:  # the safe stop below must happen whatever this was
                reason = f"{type(exc).__name__} in the cycle: {exc}"
                state["stop_reason"] = reason
                state["exit"] = f"stopped: {reason}"
                if not isinstance(exc, Exception):
                    raise
                self._exception = exc
            finally:
                self._stop(state, started, scheduler, cycle, interlocks, driver, helpers,
                           control, frames_ring, protocol, rt_report)
        return self.summary.to_dict()

    def _stop(self, state: dict, started: datetime, scheduler: Scheduler, cycle: Cycle,
              interlocks: Interlocks, driver: ConditionerClient, helpers: dict[str, Any],
              control: RunControl, frames: Ring, protocol, rt_report) -> None:
        """The end of every run: safe stop, helpers ended, summary written.

        Each step runs whatever the one before it raised (a driver that cannot encode, a
        recorder that hangs): the failure is noted in the summary, the steps after it still
        happen, and the process always gets to exit.
        """
        problems: list[str] = []
        control.state = RunState.STOPPING
        mark = frames.write_seq  # frames from here on came after the safe stop began
        self._attempt("safe stop", problems, self._safe_stop, driver, interlocks, state)
        if rt_report is not None:
            self._attempt("restoring the scheduling policy", problems, restore_realtime,
                          rt_report)
            self.realtime_report = rt_report.as_dict()
        self._attempt("control block", problems, lambda: control.update_meta(
            stop_reason=state["stop_reason"], exit=state["exit"],
            last_trip=interlocks.trips[-1].describe() if interlocks.trips else None))
        lost = {name: proc.exitcode for name, proc in helpers.items() if not proc.is_alive()}
        control.state = RunState.DONE
        recording = self._finish_helpers(helpers, control)
        last = self._attempt("reading back the last frames", problems, last_frames, frames,
                             mark, protocol)
        built = self._attempt("summary", problems, self._summary, state, started, scheduler,
                                cycle, interlocks, driver, self.trace, recording, last or {})
        self.summary = built or summary.RunSummary.from_dict({
            "experiment": self.request.experiment.name, "controller": self.controller_name,
            "exit": state["exit"], "run_dir": str(self.out_dir), "recording": recording})
        self._attempt("helpers report", problems, self._report_helpers, lost)
        if self.embedded is not None and self.embedded.failure is not None:
            failure = f"the in-process emulator failed: {self.embedded.failure}"
            self.summary.emulator_failure = self.embedded.failure
            problems.append(failure)
        self._keep_traceback()
        if problems:
            self.summary.stop_problems = problems
            self.summary.warn(*problems)
        self._write_json(rundir.RunFolder.SUMMARY, self.summary.to_dict())
        config = self._attempt("resolved configuration", problems, self._resolved_config)
        if config is not None:
            self._write_json(rundir.RunFolder.CONFIG, config)
        self.folder.release_space()

    def _keep_traceback(self) -> None:
        """An unexpected exception (not a RigError) stopped the run or failed a step of its
        stop: its traceback goes to the run folder and the summary names it."""
        exc = getattr(self, "_exception", None)
        if exc is None or isinstance(exc, RigError):
            return
        path = self.folder.traceback
        self.summary.exception = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        try:
            path.write_text("".join(traceback.format_exception(exc)))
        except OSError:
            return
        self.summary.traceback_file = str(path)

    def _attempt(self, what: str, problems: list[str], action: Callable[..., Any],
                 *args: Any) -> Any:
        """action(*args), or None with `what` and the exception noted in `problems`."""
        try:
            return action(*args)
        except Exception as exc:  # the stop's later steps must still run
            problems.append(f"{what} failed: {type(exc).__name__}: {exc}")
            if getattr(self, "_exception", None) is None:
                self._exception = exc
            self._say(f"rig: {problems[-1]}")
            return None

    def _safe_stop(self, driver: ConditionerClient, interlocks: Interlocks, state: dict) -> None:
        """0 V, disabled, as the last frames; then the STATUS that names a latched fault."""
        driver.safe_stop()
        # Real time: listen a little longer, for the STATUS that names a fault's cause.
        driver.drain(0.0 if self.lockstep else 0.15)
        if self.lockstep and driver.fault and not driver.fault_code:
            self._await_status(driver)
        if driver.fault_code:
            for trip in interlocks.trips:
                if trip.name == "conditioner fault":
                    old = trip.describe()
                    trip.detail = f"{driver.fault_name} latched"
                    if state["stop_reason"] == old:
                        state["stop_reason"] = trip.describe()
                        state["exit"] = f"stopped: {trip.describe()}"

    def _preroll(self, driver: ConditionerClient, scheduler: Scheduler, cycle: Cycle,
                 stop_requested) -> str | None:
        """Disabled cycles until the conditioner is seen, checked and fault-free."""
        rig = self.request.rig
        period = rig.cycle.period_s
        n = max(int(rig.cycle.preroll_s / period), int(0.25 / period))
        lockstep = self.lockstep
        timeout = (0.0 if driver.pump is not None else rig.cycle.lockstep_timeout_s)
        cleared = False
        for _ in range(3 * n):
            scheduler.wait()
            k = scheduler.cycle
            driver.send_sync()
            deadline = (time.monotonic() + timeout) if lockstep else (
                scheduler.tick_time(k) + rig.cycle.feedback_deadline_s)
            got = driver.wait_feedback(deadline)
            if got and driver.heartbeats:
                cycle.interlocks.heard(k, driver.heartbeats)
            if (lockstep and driver.pump is None and driver.link.rx_frames == 0
                    and k + 1 >= PREROLL_SILENT_SYNCS):
                driver.send_command(0.0, False)
                break  # nothing answers at all: say so now, not after 3·n lockstep timeouts
            clear = (self.request.clear_fault and driver.fault and driver.heartbeats > 0
                     and not cleared)
            driver.send_command(0.0, False, fault_clear=clear)
            cleared = cleared or clear
            if driver.heartbeats:
                driver.ask_fingerprint()
            scheduler.cycle = k + 1
            if stop_requested():
                return "stop requested"
            if driver.link.bus_down:
                return f"bus down: {driver.link.last_error}"
            if k + 1 >= n and driver.heartbeats > 0 and driver.feedback.count > 0 and (
                    driver.probe.answered) and (
                    not driver.fault or not self.request.clear_fault or cleared) and (
                    not driver.fault or k + 1 >= 2 * n):
                break
        return self._conditioner_problem(driver)

    def _await_status(self, driver: ConditionerClient) -> None:
        """Lockstep: cycle on, disabled at 0 V, until a STATUS names the latched fault.

        In real time the host listens 150 ms after the safe stop for it; in lockstep the
        conditioner's time passes only with cycles, so the same wait is STATUS_WAIT_S of them.
        """
        rig = self.request.rig
        timeout = 0.0 if driver.pump is not None else rig.cycle.lockstep_timeout_s
        seen = driver.heartbeats
        for _ in range(math.ceil(STATUS_WAIT_S / rig.cycle.period_s)):
            driver.send_sync()
            got = driver.wait_feedback(time.monotonic() + timeout)
            driver.send_command(0.0, False)
            if driver.heartbeats != seen or not got or driver.link.bus_down:
                break
        driver.drain(0.0)

    def _conditioner_problem(self, driver: ConditionerClient) -> str | None:
        rig = self.request.rig
        bus = rig.bus.describe()
        if driver.heartbeats == 0:
            return f"no conditioner heartbeat (STATUS) on {bus}"
        if driver.feedback.count == 0:
            return f"no FEEDBACK answering SYNC on {bus}"
        want = driver.protocol.version  # the host's DBC's
        speaks = driver.reported.protocol_version
        if speaks != want:
            return (f"conditioner speaks protocol {speaks}, rig needs {want} "
                    f"(host DBC {driver.protocol.path})")
        contract = driver.contract_problem(self.embedded.config.dbc or default_dbc_path()
                                           if self.embedded is not None else None)
        if contract is not None:
            return contract
        if driver.reported.firmware < rig.conditioner.firmware_min:
            fw = driver.reported.firmware_text
            need = ".".join(map(str, rig.conditioner.firmware_min))
            return f"conditioner firmware {fw} is older than {need}"
        if driver.estop:
            return "conditioner e-stop is open"
        if driver.fault or driver.state == CondState.FAULT:
            hint = "" if self.request.clear_fault else " (check the bench, then --clear-fault)"
            return f"conditioner fault {driver.fault_name} latched{hint}"
        return None

    # ------------------------------------------------------------------ helpers
    def _start_helpers(self, stack: ExitStack, cycles: Ring, frames: Ring,
                       control: RunControl) -> dict[str, Any]:
        """Recorder and dashboard processes, ended (DONE, then terminated) when `stack` closes
        whatever path leads there; they never see the terminal's Ctrl-C (the host decides)."""
        helpers: dict[str, Any] = {}

        def end() -> None:
            control.state = RunState.DONE
            _end_processes(helpers)

        stack.callback(end)
        if self.request.record:
            from rig.record.recorder import start_recorder

            with sigint_ignored_by_children():
                helpers["recorder"] = start_recorder(self.out_dir, cycles.name, frames.name,
                                                     control.name,
                                                     blf=self.request.rig.record_blf)
            deadline = time.monotonic() + 10.0
            while (control.recorder_heartbeat == 0 and time.monotonic() < deadline
                   and self._signal is None):
                if not helpers["recorder"].is_alive():
                    break
                time.sleep(0.01)
        if self.request.dashboard:
            from rig.dashboard import start_dashboard

            with sigint_ignored_by_children():
                helpers["dashboard"] = start_dashboard(cycles.name, control.name)
        return helpers

    def _finish_helpers(self, helpers: dict[str, Any], control: RunControl) -> dict[str, Any]:
        recording: dict[str, Any] = {}
        _end_processes(helpers)
        dashboard = helpers.get("dashboard")
        if dashboard is not None:
            recording["dashboard_exit"] = dashboard.exitcode
        recorder = helpers.get("recorder")
        if recorder is not None:
            info_path = self.folder.recording
            try:
                recording.update(self.folder.read_json(rundir.RunFolder.RECORDING))
            except (OSError, ValueError):
                # Missing or cut short (a full disk, a killed recorder): the recorder mirrors
                # the same document in the control block at every flush.
                recording.update(control.recorder_info)
                recording["recording_json"] = ("unreadable" if info_path.exists()
                                               else "missing")
            recording["recorder_exit"] = recorder.exitcode
        return recording

    def _summary(self, state: dict, started: datetime, scheduler: Scheduler, cycle: Cycle,
                 interlocks: Interlocks, driver: ConditionerClient, trace: Trace,
                 recording: dict, last: dict[str, Any]) -> summary.RunSummary:
        self._run_metrics.add(*trace.block())  # the last block, not full: the sink has not seen it
        rig = self.request.rig
        facts = summary.RunFacts(
            self.request.experiment, self.controller_name,
            self.embedded.plant_name if self.embedded else None, self.model.name,
            rig.bus.describe(), self.lockstep, self.duration_s, self.out_dir,
            rig.realtime.enabled)
        return summary.build_summary(
            facts, started=started, scheduler=scheduler, cycle=cycle, interlocks=interlocks,
            driver=driver, scored=self._run_metrics, cycles=trace.count, recording=recording,
            last=last, warnings=self.warnings, realtime=self.realtime_report,
            stop_reason=state["stop_reason"], stop_kind=state.get("stop_kind"),
            exit=state["exit"])

    def _report_helpers(self, lost: dict[str, int | None]) -> None:
        warning = summary.report_helpers(self.summary, lost, record=self.request.record,
                                         dashboard=self.request.dashboard)
        if warning is not None:
            self._say(warning)

    @property
    def folder(self) -> rundir.RunFolder:
        """The run's folder (`out_dir` is claimed, so final, once `execute` has begun)."""
        return rundir.RunFolder(self.out_dir)

    def _reserve_space(self) -> None:
        self.folder.reserve_space()

    def _new_trace(self) -> Trace:
        """The run's trace (TRACE_BLOCK cycles), whose full blocks feed its running metrics
        over the scoring window; step indices once the step was run."""
        exp = self.request.experiment
        step = (float(exp.trajectory.get("t_step_s", 0.0))
                if exp.trajectory.get("kind") == "step" else None)
        acceleration = getattr(self.reference, "quantity", "position") == "acceleration"
        self._run_metrics = scored = RunMetrics(exp.metrics_start_s, acceleration, step)
        return Trace(TRACE_BLOCK, sink=lambda trace: scored.add(*trace.block()))

    def _resolved_config(self) -> dict[str, Any]:
        from dataclasses import asdict

        rig = asdict(self.request.rig)
        exp = asdict(self.request.experiment)
        return summary.clean({"rig": rig, "experiment": exp, "lockstep": self.lockstep,
                       "controller": self.controller_name, "duration_s": self.duration_s,
                       "calibration": self.calibration.as_dict()})

    def _write_json(self, name: str, doc: dict[str, Any]) -> None:
        error = self.folder.write_json(name, doc)
        if error is not None:
            self._say(f"rig: cannot write {self.out_dir / name}: {error}")


def run_experiment(request: RunRequest) -> dict[str, Any]:
    """Build and execute; configuration errors are raised before anything touches the bus."""
    run = Run(request)
    for warning in run.warnings:
        run._say(f"rig: warning: {warning}")
    return run.execute()
