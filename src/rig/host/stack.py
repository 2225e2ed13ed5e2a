"""The host's stack, wired in one place: rings, bus, link, embedded emulator, client, pacing.

Every command that talks to the conditioner (`rig run`, the bench commands, the benchmarks,
identify, margins) needs the same parts in the same order: the shared-memory rings and the
run-control block before the bus (a machine that cannot hold them is refused before anything
is sent), the bus and its optional test wrapper, the Link with its frame tap, the embedded
emulator when the rig is simulated, the ConditionerClient, the Scheduler, the mode's Pacing and
the interlocks. `HostStack` builds them on entry and, on exit, whatever the body did, sends the
safe stop (0 V, enable off) as the last frames and closes everything in reverse order. It also
offers the pre-roll and the enable step, so a benchmark times exactly what `rig run` runs.
"""

from __future__ import annotations

import errno
import os
import time
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

import can
import numpy as np

from rig.config import RigProfile
from rig.errors import RigError
from rig.host.bus import Link, open_bus
from rig.host.client import ConditionerClient
from rig.host.cycle import Cycle, CycleResult, RampedReference, Trace
from rig.host.embedded import EmbeddedRig
from rig.host.outcome import StopReason
from rig.host.pacing import Pacing, pacing_for
from rig.host.preroll import PrerollCheck, await_status, preroll
from rig.host.safety import Interlocks
from rig.host.scheduler import Scheduler
from rig.protocol import Protocol, default_dbc_path, load_protocol
from rig.record import CYCLE_DTYPE, FRAME_DTYPE, Ring, RunControl
from rig.trajectory.base import Reference

RING_SECONDS = 8.0
FRAME_RING_FACTOR = 8
RAMP_S = 0.5  # the reference's ramp-in from where the piston is (RampedReference)
# Real time: how long the safe stop listens for the STATUS that names a latched fault.
STATUS_LISTEN_S = 0.15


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


def create_control(stack: ExitStack) -> RunControl:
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


def frame_tap(publish_frame: Callable[..., None]) -> Callable[[can.Message, bool], None]:
    """The Link tap that publishes every frame sent and received to the frame ring (raw log).

    A received frame keeps the time python-can stamped on it; a sent one gets the wall time
    now. The payload (bytes or bytearray) and the two flags (bools are the ints 1 and 0) go to
    struct.pack_into as they are: no copy per frame.
    """
    now = time.time

    def tap(message: can.Message, is_rx: bool) -> None:
        publish_frame(message.timestamp if is_rx else now(), message.arbitration_id,
                      message.dlc, is_rx, message.is_error_frame, message.data)

    return tap


class HostStack:
    """`with HostStack(rig, lockstep=...) as host:` the stack is open; leaving it stops safely.

    rig is a validated profile; `embedded` the in-process emulator of a simulated rig (None on
    a real bus). Options: `rings` (cycle and frame rings, the frames tapped into the latter),
    `meta` (a run-control block is created and the run's metadata written to it, before the
    bus opens), `tap` (another frame tap, when there are no rings), `bus_wrapper` (the test
    seam of rig.host.run.RunRequest), `misses` (the overrun policy and its two limits instead
    of the profile's), `interrupted` (a signal arrived: part of stop_requested).
    """

    def __init__(self, rig: RigProfile, *, lockstep: bool, embedded: EmbeddedRig | None = None,
                 protocol: Protocol | None = None, rings: bool = False,
                 meta: dict[str, Any] | None = None,
                 tap: Callable[[can.Message, bool], None] | None = None,
                 bus_wrapper: Callable[[can.BusABC], can.BusABC] | None = None,
                 misses: tuple[str, int, int] | None = None,
                 interrupted: Callable[[], bool] | None = None,
                 scheduler_class: type[Scheduler] = Scheduler) -> None:
        self.rig = rig
        self.lockstep = lockstep
        self.embedded = embedded
        self.protocol = protocol
        self.options = {"rings": rings, "meta": meta, "tap": tap, "bus_wrapper": bus_wrapper,
                        "misses": misses, "scheduler_class": scheduler_class}
        self._interrupted = interrupted or (lambda: False)
        self.exits = ExitStack()  # callbacks run in reverse order on exit (helpers go here)
        self.cycles_ring: Ring | None = None
        self.frames_ring: Ring | None = None
        self.control: RunControl | None = None
        self.driver: ConditionerClient
        self.scheduler: Scheduler
        self.pacing: Pacing
        self.interlocks: Interlocks
        self._stopped_at: int | None = None  # link.tx_frames right after the last safe stop

    # ------------------------------------------------------------------ context
    def __enter__(self) -> HostStack:
        try:
            self._open()
        except BaseException:
            self.exits.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            driver = getattr(self, "driver", None)
            if driver is not None and self._stopped_at != driver.link.tx_frames:
                self.safe_stop()
        finally:
            self.exits.close()

    def close(self) -> None:
        """Leave the stack as `with` does (for owners that open it in one method and close it
        in another: a bench session, a benchmark)."""
        self.__exit__(None, None, None)

    def _open(self) -> None:
        rig, opts, exits = self.rig, self.options, self.exits
        tap = opts["tap"]
        if opts["rings"]:  # shared memory before the bus
            self.cycles_ring, self.frames_ring = create_rings(exits, rig.cycle.period_s)
            tap = frame_tap(self.frames_ring.publish)
        if opts["meta"] is not None:
            self.control = create_control(exits)
            self.control.write_meta(opts["meta"])
        bus = open_bus(rig.bus, source=rig.source)
        exits.callback(bus.shutdown)
        if opts["bus_wrapper"] is not None:
            bus = opts["bus_wrapper"](bus)
            exits.callback(bus.shutdown)
        pump = self.embedded.start(exits) if self.embedded is not None else None
        protocol = self.protocol or load_protocol(rig.dbc_file)
        self.driver = ConditionerClient(Link(bus, tap=tap), protocol, pump=pump)
        c = rig.cycle
        policy, consecutive, per_s = opts["misses"] or (
            c.policy, c.max_consecutive_misses, c.max_misses_per_s)
        self.scheduler = opts["scheduler_class"](c.period_s, c.spin_s, policy, consecutive,
                                                 per_s, self.lockstep)
        self.pacing = pacing_for(self.scheduler, self.lockstep, pump is not None,
                                 c.feedback_deadline_s, c.command_deadline_s,
                                 c.lockstep_timeout_s,
                                 idle=self.embedded.idle if pump is not None else None)
        self.interlocks = Interlocks(rig.limits, c.period_s, rig.conditioner.heartbeat_timeout_s)

    # ------------------------------------------------------------------ cycles
    def stop_requested(self) -> bool:
        """A signal arrived, or the control block (dashboard key, `rig stop`) asks to stop."""
        control = self.control
        return self._interrupted() or (control is not None and control.stop_requested)

    def make_cycle(self, controller, estimator,
                   calibrate: Callable[[float, float, float], tuple[float, float, float]]
                   ) -> Cycle:
        """The enabled cycles' loop on this stack: the one place a Cycle is built."""
        publish = self.cycles_ring.publish if self.cycles_ring is not None else None
        return Cycle(self.driver, self.pacing, controller, estimator, self.interlocks,
                     publish=publish, stop_requested=self.stop_requested, calibrate=calibrate)

    def run_cycles(self, cycle: Cycle, reference: Reference, n_cycles: int,
                   trace: Trace) -> CycleResult:
        """`n_cycles` enabled cycles from the scheduler's current one (what the benchmarks
        time); the result's `stop` says why they stopped early."""
        return cycle.run(reference, self.scheduler.cycle, n_cycles, trace)

    # ------------------------------------------------------------------ phases
    def preroll(self, cycle: Cycle, clear_fault: bool = False) -> StopReason | None:
        """Disabled cycles until the conditioner may be enabled (rig.host.preroll); None if
        it may, else why not."""
        embedded = self.embedded
        peer = (embedded.config.dbc or default_dbc_path()) if embedded is not None else None

        def seen(k: int) -> None:
            cycle.interlocks.heard(k, self.driver.heartbeats)

        return preroll(self.driver, self.pacing, PrerollCheck(self.rig, clear_fault, peer),
                       self.stop_requested, seen)

    def enable(self, cycle: Cycle, reference: Reference,
               ramp_s: float = RAMP_S) -> RampedReference:
        """Controller and estimator reset at the measured state; the reference ramped in from
        the current position; the experiment's load disturbance applied from now."""
        drv = self.driver
        cycle.controller.reset()
        y0 = cycle.calibrate(drv.position, drv.pressure_a, drv.pressure_b)
        cycle.estimator.reset(y0[0], y0[1] - y0[2])
        ramped = RampedReference(reference, y0[0], ramp_s)
        if self.embedded is not None:
            self.embedded.on_enable()
        return ramped

    def safe_stop(self, listen_s: float = 0.0, name_fault: bool = False) -> None:
        """0 V with enable off as the last frames; then listen `listen_s` (real time) for the
        STATUS that names a latched fault, or with `name_fault` in lockstep cycle disabled
        until it comes (the conditioner's time passes only with cycles)."""
        drv = self.driver
        try:
            drv.safe_stop()
            drv.drain(0.0 if self.lockstep else listen_s)
            if name_fault and self.lockstep and drv.fault and not drv.fault_code:
                await_status(drv, self.pacing)
        finally:  # one that failed is not tried again on exit: its caller has the exception
            self._stopped_at = drv.link.tx_frames
