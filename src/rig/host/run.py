"""`rig run`: one experiment from configuration to summary, with the safe stop on every path.

Order matters and is the point of this module:
1. everything is built and validated (profile, experiment, controller, reference, model) before
   the bus is opened, so bad input sends nothing;
2. the host stack opens (rig.host.stack.HostStack: the shared-memory rings and control block
   first, then the bus, the emulator when the rig is simulated, the client and the pacing);
   the recorder and dashboard processes attach to the rings;
3. pre-roll: cycles with the output disabled until the conditioner is seen (heartbeat, protocol
   and firmware versions, no latched fault, feedback answering syncs);
4. enable: controller and estimator reset, reference ramped in from the current position;
5. the enabled cycles;
6. whatever ended them — duration, interlock, overrun policy, signal, exception — the safe stop:
   0 V with enable off as the last frames, then the summary next to the recorded data.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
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

from rig.config import Experiment, RigProfile
from rig.control import IdealState, Observer, make_controller
from rig.control.gains import ControlConfigError
from rig.errors import ConfigError, Interrupted, RigError
from rig.host import rundir, summary
from rig.host.calibration import Calibration, load_calibration
from rig.host.client import ConditionerClient
from rig.host.cycle import Cycle, Trace
from rig.host.embedded import EmbeddedRig
from rig.host.outcome import RunOutcome, StopKind, StopReason
from rig.host.safety import FAULT_TRIP, Interlocks
from rig.host.scheduler import Scheduler, apply_realtime, restore_realtime
from rig.host.stack import STATUS_LISTEN_S, HostStack
from rig.host.stopstate import last_frames
from rig.metrics import RunMetrics
from rig.plant import PlantConfigError, load_plant
from rig.protocol import Protocol, load_protocol
from rig.record import Ring, RunControl, RunState
from rig.trajectory import (
    Envelope,
    TrajectoryConfigError,
    feasibility_warnings,
    make_reference,
    reference_envelope,
)
from rig.trajectory.base import Reference

# Cycles per block of the host's own trace (rig.host.cycle.Trace): the fixed memory its metrics use
# whatever the duration (7 arrays of 8-byte floats: 0.46 MB). Each full block is folded into
# the running metrics after its last cycle's command, in well under a period.
TRACE_BLOCK = 8192
# Space kept free in the run folder for summary.json and config.json (released, and the files
# written into it, when the disk is full at the end of the run).
RESERVE_BYTES = 64 * 1024
RESERVE_FILE = ".summary.reserve"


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
    # What the run's maker adds to config.json, beside the rig and the experiment (identify's
    # perturbation: what a refit of the recording must know of it).
    extra_config: dict[str, Any] = field(default_factory=dict)
    # Test seam (fault injection at the interface): wraps the host's bus after it is opened,
    # e.g. a can.BusABC whose send raises ENOBUFS or whose recv returns error frames, which
    # python-can's virtual bus cannot produce. None on every real run.
    bus_wrapper: Callable[[can.BusABC], can.BusABC] | None = None
    # A programmatic reference (rig goto's move) in place of the experiment's [trajectory],
    # which is then not built. Its feasibility warnings are the run's as for any reference;
    # its soft limits are its maker's to check (a move starts wherever the piston is).
    reference: Reference | None = None
    # Wraps the controller once the run is built (margins' gain factor, identify's excitation,
    # a tool's recording tap), called with the controller and the run; None on a plain run.
    controller_wrapper: Callable[[Any, Run], Any] | None = None


@contextlib.contextmanager
def signals_noted():
    """While inside, a SIGINT or SIGTERM is only noted in the list this yields, not raised:
    for code that an Interrupted must not cut in two (a child's start, a database query).
    Python's handler of each, when there is one in the main thread, is swapped for the noting
    one and put back after; SIG_IGN and SIG_DFL are left alone (children inherit them)."""
    noted: list[int] = []
    main = threading.current_thread() is threading.main_thread()
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
    swapped = {s: h for s, h in previous.items() if callable(h)}
    for signum in swapped:
        signal.signal(signum, lambda got, _frame: noted.append(got))
    try:
        yield noted
    finally:
        for signum, handler in swapped.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def sigint_blocked_for_children():
    """Start processes that SIGINT cannot reach from their first instruction.

    Ctrl-C reaches every process of the terminal's group, helpers included, and a helper
    still importing (~0.35 s) would die of it with a traceback. A blocked signal mask is
    inherited across fork and exec, so SIGINT is blocked while the child starts: the child
    keeps it pending until it ignores it (the recorder) or for good. The disposition is not
    set to SIG_IGN: that discards a SIGINT already pending (POSIX flushes a pending signal
    whose action becomes SIG_IGN), and a Ctrl-C in that moment was lost. (The resource tracker
    is started first: starting it unblocks SIGINT.)

    The mask is this thread's: a process-directed SIGINT still reaches another thread (rich's
    refresh, for one), and Python then runs the handler in this one, between two bytecodes of
    a child's start: `rig tune` raised Interrupted after a worker existed and before it had its
    pickled task, and the worker died of the empty pipe with a traceback. So the signal is only
    noted while the children start (`signals_noted`, SIGTERM too), and raised again once they
    have.
    """
    resource_tracker.ensure_running()
    with signals_noted() as noted:
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
    if noted:
        signal.raise_signal(noted[0])


def stopped_by_signal(doc: Any) -> int | None:
    """The signal that stopped a run, read from its summary (None: no signal stopped it)."""
    safety = summary.RunSummary.from_dict(doc).safety
    signum = None if safety is None else safety.stop_signal
    return signum if isinstance(signum, int) and not isinstance(signum, bool) else None


def raise_if_interrupted(doc: dict[str, Any]) -> None:
    """A run stopped by SIGINT or SIGTERM (it stops safely and returns) ends the command that
    ran it (a tune, a margins search), as it ends `rig run`: it says nothing about the loop,
    so it must not be scored as a trip or read as a limit cycle."""
    signum = stopped_by_signal(doc)
    if signum is not None:
        raise Interrupted(signum)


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
        self.lockstep = self._mode()
        self.model = self._load_model()
        self.controller = self._make_controller()
        self.reference, self.warnings = self._make_reference()
        self.estimator = self._make_estimator()
        self.calibration: Calibration = self._load_calibration()
        self.protocol = self._load_protocol()
        self.embedded = EmbeddedRig.from_profile(rig, exp, self.lockstep) if rig.emulated else None
        if request.out_dir is not None:
            rundir.check(request.out_dir, request.overwrite)
        self.out_dir = request.out_dir or rundir.default_run_dir(
            request.out_label or f"{exp.name}-{self.controller_name}")
        self.n_cycles = round(self.duration_s / rig.cycle.period_s)
        self.summary = summary.RunSummary()
        self._signal: int | None = None
        self._exception: Exception | None = None
        self.outcome = RunOutcome()  # until execute() ends: completed, or why it stopped
        if request.controller_wrapper is not None:
            self.controller = request.controller_wrapper(self.controller, self)
        self.realtime_report: dict[str, list[str]] | None = None

    # ------------------------------------------------------------------ build (validates)
    @property
    def _where(self) -> str:
        return str(self.request.experiment.source or "<experiment>")

    def _mode(self) -> bool:
        """Lockstep or real time: the request's, else the experiment's, else the emulator's."""
        rig, exp = self.request.rig, self.request.experiment
        lockstep = self.request.lockstep if self.request.lockstep is not None else exp.lockstep
        if lockstep is None and rig.emulated:
            lockstep = rig.emulator.get("mode", "realtime") == "lockstep"
        return bool(lockstep)

    def _load_model(self):
        rig = self.request.rig
        try:
            return load_plant(rig.model_plant)
        except PlantConfigError as exc:
            raise ConfigError(f"{rig.source or '<rig>'}: model.plant: {exc}") from None

    def _make_controller(self):
        exp = self.request.experiment
        try:
            return make_controller(self.controller_name, self.model, exp.gains, exp.gain_set)
        except ControlConfigError as exc:
            raise ConfigError(f"{self._where}: controller: {exc}") from None
        except UNCHECKED as exc:
            raise _unchecked(f"{self._where}: controller", exc) from None

    def _make_reference(self) -> tuple[Reference, list[str]]:
        """The request's programmatic reference, or the experiment's built and kept inside the
        soft limits; checked against the cycle rate; with its feasibility warnings."""
        request, where = self.request, self._where
        period = request.rig.cycle.period_s
        reference = request.reference or self._experiment_reference()
        _check_rates(request.experiment, period, where)
        try:
            envelope = reference_envelope(reference, self.model, self.duration_s, dt=period)
        except UNCHECKED as exc:
            raise _unchecked(f"{where}: trajectory", exc) from None
        if request.reference is None:
            _check_soft_limits(envelope, request.rig, where)
        # Force, velocity and voltage stay warnings: the paper's printed quasi-sine needs more
        # than the cylinder has, and running it is the point of that experiment.
        return reference, feasibility_warnings(envelope, self.model)

    def _experiment_reference(self) -> Reference:
        traj = dict(self.request.experiment.trajectory)
        kind = traj.pop("kind")
        try:
            return make_reference(kind, **traj)
        except TrajectoryConfigError as exc:
            raise ConfigError(f"{self._where}: trajectory.{exc}") from None
        except UNCHECKED as exc:
            raise _unchecked(f"{self._where}: trajectory", exc) from None

    def _make_estimator(self) -> Observer:
        rig, exp = self.request.rig, self.request.experiment
        if exp.observer == "ideal" and not rig.emulated:
            raise ConfigError(f"{self._where}: observer.kind: 'ideal' needs the embedded "
                              "emulator (the true plant state exists only in simulation)")
        return Observer(self.model, exp.observer_bandwidth_hz, rig.cycle.period_s)

    def _load_calibration(self) -> Calibration:
        rig = self.request.rig
        try:
            return load_calibration(rig.calibration_file)
        except ConfigError as exc:
            raise ConfigError(f"{rig.source or '<rig>'}: calibration.file: {exc}") from None
        except OSError as exc:  # e.g. a name too long: not a file that can exist
            raise ConfigError(f"{rig.source or '<rig>'}: calibration.file: cannot read "
                              f"{rig.calibration_file}: {exc.strerror or exc}") from None

    @property
    def exception(self) -> Exception | None:
        """The exception that stopped the run or failed a step of its stop, if any."""
        return getattr(self, "_exception", None)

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
        self._signal = signum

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
        if self.request.out_dir is None:
            self.out_dir = rundir.claim_default(self.out_dir)
        else:
            self.out_dir = rundir.prepare(self.out_dir, self.request.overwrite)
        self._reserve_space()
        started = datetime.now(timezone.utc)
        with self.open_stack() as host:
            if self.request.experiment.observer == "ideal" and self.embedded is not None:
                self.estimator = IdealState(self.embedded.emulator.plant)
            helpers = self._start_helpers(host.exits, host.cycles_ring, host.frames_ring,
                                          host.control)
            cycle = host.make_cycle(self.controller, self.estimator, self.calibration.apply)
            self.trace = self._new_trace()
            rt_report = None
            try:
                rt_report = self._apply_realtime()
                self.outcome = RunOutcome(self._named(self._cycles(host, cycle), host.control))
            except BaseException as exc:  # the safe stop below must happen whatever this was
                self.outcome = RunOutcome(StopReason(
                    StopKind.EXCEPTION, f"{type(exc).__name__} in the cycle: {exc}"))
                if not isinstance(exc, Exception):
                    raise
                self._exception = exc
            finally:
                self._stop(started, host, cycle, helpers, rt_report)
        return self.summary.to_dict()

    def open_stack(self, scheduler_class: type[Scheduler] = Scheduler) -> HostStack:
        """The run's stack (not yet entered): rings and control block, with the run's
        metadata, before the bus. tools/bench enters the same one (a timing scheduler class)."""
        return HostStack(self.request.rig, lockstep=self.lockstep, embedded=self.embedded,
                         protocol=self.protocol, rings=True, meta=self._meta(),
                         bus_wrapper=self.request.bus_wrapper,
                         interrupted=lambda: self._signal is not None,
                         scheduler_class=scheduler_class)

    def _apply_realtime(self):
        """The profile's real-time set-up, or None. Lockstep never sleeps: under SCHED_FIFO it
        would be a busy loop the kernel throttles, holding a core from everything else (rig
        compare runs several)."""
        rt = self.request.rig.realtime
        if not rt.enabled or self.lockstep:
            return None
        report = apply_realtime(rt.priority, rt.cpu, rt.lock_memory, rt.freeze_gc)
        for item in report.refused:
            self._say(f"rig: real-time set-up refused: {item}")
        return report

    def _cycles(self, host: HostStack, cycle: Cycle) -> StopReason | None:
        """Pre-roll, enable, the enabled cycles; why they stopped early, or None."""
        control = host.control
        host.scheduler.start()
        control.state = RunState.STARTING
        stop = host.preroll(cycle, self.request.clear_fault)
        if stop is None:
            control.state = RunState.RUNNING
            ramped = host.enable(cycle, self.reference)
            stop = host.run_cycles(cycle, ramped, self.n_cycles, self.trace).stop
        return stop

    def _named(self, stop: StopReason | None, control: RunControl) -> StopReason | None:
        """A stop request named for where it came from: a signal, or the control block's
        source (the dashboard's key, `rig stop`)."""
        if stop is None or stop.kind is not StopKind.REQUEST:
            return stop
        if self._signal is not None:
            return StopReason(StopKind.SIGNAL,
                              f"{signal.Signals(self._signal).name} received", self._signal)
        if control.stop_requested:
            return StopReason(StopKind.REQUEST,
                              f"stop requested ({control.stop_source.name.lower()})")
        return stop

    def _stop_words(self) -> dict[str, Any]:
        """The outcome as the summary's words: `safety.stop_reason` and `exit`."""
        reason = self.outcome.reason
        return {"stop_reason": None if reason is None else reason.text,
                "exit": self.outcome.exit}

    def _stop(self, started: datetime, host: HostStack, cycle: Cycle,
              helpers: dict[str, Any], rt_report) -> None:
        """The end of every run: safe stop, helpers ended, summary written.

        Each step runs whatever the one before it raised (a driver that cannot encode, a
        recorder that hangs): the failure is noted in the summary, the steps after it still
        happen, and the process always gets to exit.
        """
        problems: list[str] = []
        control, interlocks, driver = host.control, host.interlocks, host.driver
        control.state = RunState.STOPPING
        mark = host.frames_ring.write_seq  # frames from here on came after the safe stop began
        self._attempt("safe stop", problems, self._safe_stop, host)
        if rt_report is not None:
            self._attempt("restoring the scheduling policy", problems, restore_realtime,
                          rt_report)
            self.realtime_report = rt_report.as_dict()
        self._attempt("control block", problems, lambda: control.update_meta(
            **self._stop_words(),
            last_trip=interlocks.trips[-1].describe() if interlocks.trips else None))
        lost = {name: proc.exitcode for name, proc in helpers.items() if not proc.is_alive()}
        control.state = RunState.DONE
        recording = self._finish_helpers(helpers, control)
        last = self._attempt("reading back the last frames", problems, last_frames,
                             host.frames_ring, mark, self.protocol)
        built = self._attempt("summary", problems, self._summary, started, host.scheduler,
                              cycle, interlocks, driver, self.trace, recording, last or {})
        self.summary = built or summary.RunSummary.from_dict({
            "experiment": self.request.experiment.name, "controller": self.controller_name,
            "exit": self.outcome.exit, "run_dir": str(self.out_dir), "recording": recording})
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

    def _safe_stop(self, host: HostStack) -> None:
        """0 V, disabled, as the last frames; then the STATUS that names a latched fault, and
        the conditioner-fault trip renamed for it (the run's stop too, when that trip is what
        stopped the run)."""
        host.safe_stop(STATUS_LISTEN_S, name_fault=True)
        driver = host.driver
        if not driver.fault_code:
            return
        trips = host.interlocks.trips
        stop = self.outcome.reason
        for trip in trips:
            if trip.name == FAULT_TRIP:
                trip.detail = f"{driver.fault_name} latched"
                if stop is not None and stop.kind is StopKind.CONDITIONER and trip is trips[-1]:
                    self.outcome = RunOutcome(StopReason(StopKind.CONDITIONER, trip.describe()))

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

            with sigint_blocked_for_children():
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

            with sigint_blocked_for_children():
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

    def _summary(self, started: datetime, scheduler: Scheduler, cycle: Cycle,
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
            **summary.stop_fields(self.outcome))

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
        for doc in (rig, exp):  # the paths inside: file_relative
            if doc["source"] is not None:
                doc["source"] = Path(doc["source"]).absolute()
        return summary.clean({"rig": rig, "experiment": exp, "lockstep": self.lockstep,
                       "controller": self.controller_name, "duration_s": self.duration_s,
                       "calibration": self.calibration.as_dict(),
                       **self.request.extra_config})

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
