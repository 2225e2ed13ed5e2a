"""The 1 ms cycle: sync → feedback → estimate → control → saturate → command → publish.

This is the only code on the hot path. It runs in one thread, on plain Python floats, with every
buffer allocated before the first tick; what it allocates per cycle (a few tuples and floats)
dies within the cycle, so the collector has nothing to do. Disk, rendering and everything slow
live in other processes and read the published records from shared memory.
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rig.host.client import ConditionerClient
from rig.host.outcome import StopKind, StopReason
from rig.host.pacing import Pacing
from rig.host.safety import Interlocks
from rig.record.layout import CYCLE_SLOTS, CycleFlag, empty_cycle_row
from rig.trajectory.base import Reference, product, smoothstep7

FEEDBACK_MISSING = int(CycleFlag.FEEDBACK_MISSING)
DEADLINE_MISS = int(CycleFlag.DEADLINE_MISS)
SATURATED = int(CycleFlag.SATURATED)
INTERLOCK = int(CycleFlag.INTERLOCK)
CRC_ERROR = int(CycleFlag.CRC_ERROR)
COUNTER_ERROR = int(CycleFlag.COUNTER_ERROR)
NAN = float("nan")
# The cycle record's slots, by field name (CYCLE_FIELDS): the row's indices, loaded as globals.
_slots = CYCLE_SLOTS.__getitem__
SEQ, T, XD, XD1, Y, PA, PB, PL, U, SAT = map(
    _slots, ("seq", "t", "xd", "xd1", "y", "pA", "pB", "PL", "u", "sat"))
X1, X2, X3, U_RAW, SIGMA, F_HAT, F_LOAD = map(
    _slots, ("x1", "x2", "x3", "u_raw", "sigma", "F_hat", "f_load"))
LATENESS, FB_LATENCY, COMPUTE, CMD_OFFSET, FLAGS, COND_STATE, COND_FAULT = map(
    _slots, ("lateness", "fb_latency", "compute", "cmd_offset", "flags", "cond_state",
             "cond_fault"))
TX_FRAMES, RX_FRAMES, CRC_ERRORS, COUNTER_ERRORS, ERROR_FRAMES, TX_ERRORS = map(
    _slots, ("tx_frames", "rx_frames", "crc_errors", "counter_errors", "error_frames",
             "tx_errors"))
DEADLINE_MISSES, LONGEST_STREAK, MISSING_COUNT, TRIPS = map(
    _slots, ("deadline_misses", "longest_miss_streak", "feedback_missing", "trips"))
# The one stop the cycle sees as a flag, not a trip: the operator's (or a signal's, which the
# run names from its own record of it).
REQUESTED = StopReason(StopKind.REQUEST, "stop requested")


class RampedReference:
    """The experiment's reference joined smoothly from the position the piston is at.

    xd(t) = r(t) + (y0 − r(0))·(1 − S(t/T_ramp)) with S the C3 envelope, so the loop is enabled
    with zero tracking error and zero reference velocity, acceleration and jerk mismatch, wherever
    the previous run or the operator left the piston.
    """

    def __init__(self, reference: Reference, y0: float, ramp_s: float) -> None:
        self.reference = reference
        self.offset = y0 - reference.sample(0.0)[0]
        self.ramp_s = ramp_s

    def sample(self, t: float) -> tuple[float, float, float, float]:
        r0, r1, r2, r3 = self.reference.sample(t)
        if t >= self.ramp_s or self.offset == 0.0:
            return r0, r1, r2, r3
        s0, s1, s2, s3 = smoothstep7(t, self.ramp_s)
        d0, d1, d2, d3 = product((self.offset, 0.0, 0.0, 0.0), (1.0 - s0, -s1, -s2, -s3))
        return r0 + d0, r1 + d1, r2 + d2, r3 + d3


@dataclass
class CycleResult:
    """How the enabled cycles ended: `stop` is None when they ran their duration."""

    stop: StopReason | None
    cycles: int


class Trace:
    """Preallocated per-cycle arrays the host keeps for its own metrics, a block at a time.

    A run of any length uses the same memory: when the block is full, the cycle hands it to
    `sink` (`rig run` folds it into rig.metrics.RunMetrics) and starts it again from index 0.
    `n` counts the cycles in the current block, `count` those of the whole run.
    """

    def __init__(self, capacity: int, sink: Callable[[Trace], None] | None = None) -> None:
        self.capacity = capacity
        self.sink = sink
        zeros = bytes(8 * capacity)
        self.t = array("d", zeros)
        self.xd = array("d", zeros)
        self.xd2 = array("d", zeros)
        self.y = array("d", zeros)
        self.x3 = array("d", zeros)
        self.u = array("d", zeros)
        self.sat = array("d", zeros)
        self.n = 0
        self.folded = 0

    @property
    def count(self) -> int:
        return self.folded + self.n

    def block(self) -> tuple[np.ndarray, ...]:
        """(t, xd, y, xd2, x3, sat) of the current block: numpy views, no copy."""
        n = self.n
        return tuple(np.frombuffer(a, count=n)
                     for a in (self.t, self.xd, self.y, self.xd2, self.x3, self.sat))

    def add(self, t: float, xd: float, xd2: float, y: float, x3: float, u: float,
            sat: bool) -> None:
        """One cycle's values; a full block is handed to the sink first."""
        i = self.n
        if i == self.capacity:
            i = self.fold()
        self.t[i] = t
        self.xd[i] = xd
        self.xd2[i] = xd2
        self.y[i] = y
        self.x3[i] = x3
        self.u[i] = u
        self.sat[i] = 1.0 if sat else 0.0
        self.n = i + 1

    def fold(self) -> int:
        """Hand the full block to the sink and empty it; returns the next index (0).

        Called once per `capacity` cycles, by `add` (after the cycle's command is sent).
        """
        if self.sink is not None:
            self.sink(self)
        self.folded += self.n
        self.n = 0
        return 0


class Cycle:
    """Runs enabled cycles until the duration is reached or something asks to stop.

    What differs between real time and lockstep (the waits, the FEEDBACK deadline, what is
    late, the idle work) is the Pacing's: the cycle asks it and reads no mode flag. The cycle
    record is a preallocated row whose slots are named by CYCLE_SLOTS: a field added to or
    moved in CYCLE_FIELDS moves its slot with it.
    """

    def __init__(self, driver: ConditionerClient, pacing: Pacing, controller, estimator,
                 interlocks: Interlocks, *, publish: Callable[..., None] | None,
                 stop_requested: Callable[[], bool],
                 calibrate: Callable[[float, float, float], tuple[float, float, float]]) -> None:
        self.driver = driver
        self.pacing = pacing
        self.controller = controller
        self.estimator = estimator
        self.interlocks = interlocks
        self.publish = publish
        self.stop_requested = stop_requested
        self.calibrate = calibrate
        self.row = empty_cycle_row()
        self.feedback_missing = 0
        self.saturated_cycles = 0
        self.late_commands = 0
        self.last_u = 0.0
        # The driver's CRC and counter error counts at the last record: a change is this
        # cycle's (the host receives only in the cycle's wait for FEEDBACK).
        self._crc_seen = self._counter_seen = 0

    def run(self, reference: RampedReference, first_cycle: int, n_cycles: int,
            trace: Trace) -> CycleResult:
        """Cycles from the scheduler's current one to first_cycle + n_cycles, or to a stop."""
        drv, ctl, est, ilk, pacing, row = (self.driver, self.controller, self.estimator,
                                           self.interlocks, self.pacing, self.row)
        wait, tick_of, feedback_by, late = pacing.wait, pacing.tick, pacing.feedback_by, pacing.late
        finish, idle, serve, scheduler = (pacing.finish, pacing.idle, pacing.serve_on_send,
                                          pacing.scheduler)
        sample, calibrate, stop_requested = reference.sample, self.calibrate, self.stop_requested
        link, record, clock, period = drv.link, self._record, time.monotonic, scheduler.period
        self._crc_seen, self._counter_seen = drv.crc_errors, drv.counter_errors
        k, end_cycle, u, stop = scheduler.cycle, first_cycle + n_cycles, self.last_u, None
        while k < end_cycle:
            row[LATENESS] = lateness = wait()
            tick = tick_of(k)
            # read: the SYNC, its FEEDBACK by the pacing's deadline, calibrated
            drv.send_sync()
            sent = drv.sync_sent_at
            got = drv.wait_feedback(feedback_by(tick, sent))
            t0 = clock()
            y, pa, pb = calibrate(drv.position, drv.pressure_a, drv.pressure_b)
            row[PL] = pl = pa - pb
            # update: estimate, reference, control, interlocks
            if got:
                est.update(y, pl)
                flags, fb_latency = 0, t0 - sent
            else:
                est.predict(pl)
                flags, fb_latency = FEEDBACK_MISSING, -1.0
            row[T] = t = (k - first_cycle) * period
            xd, xd1, xd2, xd3 = sample(t)
            u = ctl.step(est.x1, est.x2, est.x3, xd, xd1, xd2, xd3, pl, period)
            stop = ilk.check(k, t, y, pa, pb, xd, got, u, ctl.saturated, drv)
            if stop is not None or stop_requested():
                stop = stop or REQUESTED
                u, flags = 0.0, flags | INTERLOCK
            # write: the COMMAND, then the cycle's records
            drv.send_command(u, stop is None, serve=serve)
            row[CMD_OFFSET] = cmd_offset = drv.command_sent_at - tick
            row[COMPUTE] = compute = drv.command_sent_at - t0
            if late(cmd_offset):
                self.late_commands += 1
            trace.add(t, xd, xd2, y, est.x3, u, ctl.saturated)
            row[SEQ], row[XD], row[XD1], row[Y], row[PA], row[PB], row[U] = k, xd, xd1, y, pa, pb, u
            row[FB_LATENCY] = fb_latency if got else NAN
            record(flags, tick)
            overrun = finish(lateness, fb_latency, compute, cmd_offset)
            if stop is not None:
                break
            if overrun is not None:
                stop = StopReason(StopKind.OVERRUN, overrun)
                break
            if link.bus_down:
                stop = StopReason(StopKind.BUS, f"bus down: {link.last_error}")
                break
            k = scheduler.cycle
            idle(scheduler.tick_time(k))
        self.last_u = u
        return CycleResult(stop, scheduler.cycle - first_cycle)

    def _record(self, flags: int, tick: float) -> None:
        """The cycle's flags counted and completed, and its record published: the values the
        loop did not hold itself are read here from the objects that keep them."""
        row, drv, est, ctl = self.row, self.driver, self.estimator, self.controller
        link, monitor = drv.link, self.pacing.scheduler.monitor
        if flags & FEEDBACK_MISSING:
            self.feedback_missing += 1
        if ctl.saturated:
            self.saturated_cycles += 1
            flags |= SATURATED
        if drv.crc_errors != self._crc_seen:
            self._crc_seen, flags = drv.crc_errors, flags | CRC_ERROR
        if drv.counter_errors != self._counter_seen:
            self._counter_seen, flags = drv.counter_errors, flags | COUNTER_ERROR
        if self.pacing.overran(tick):
            flags |= DEADLINE_MISS
        row[FLAGS], row[SAT], row[X1], row[X2], row[X3] = (flags, 1 if ctl.saturated else 0,
                                                            est.x1, est.x2, est.x3)
        row[U_RAW], row[SIGMA], row[F_HAT], row[F_LOAD] = (ctl.u_raw, ctl.sigma, ctl.F_hat,
                                                           drv.load_force)
        row[COND_STATE], row[COND_FAULT] = drv.state & 0xFF, drv.fault_code & 0xFF
        row[TX_FRAMES], row[RX_FRAMES] = link.tx_frames & 0xFFFFFFFF, link.rx_frames & 0xFFFFFFFF
        row[CRC_ERRORS], row[COUNTER_ERRORS] = drv.crc_errors, drv.counter_errors
        row[ERROR_FRAMES], row[TX_ERRORS] = link.error_frames, link.tx_errors
        row[DEADLINE_MISSES], row[LONGEST_STREAK] = monitor.misses, monitor.longest_streak
        row[MISSING_COUNT], row[TRIPS] = self.feedback_missing, len(self.interlocks.trips)
        if self.publish is not None:
            self.publish(*row)
