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
from rig.host.safety import Interlocks
from rig.host.scheduler import Scheduler
from rig.record.layout import CycleFlag
from rig.trajectory.base import Reference, product, smoothstep7

FEEDBACK_MISSING = int(CycleFlag.FEEDBACK_MISSING)
DEADLINE_MISS = int(CycleFlag.DEADLINE_MISS)
SATURATED = int(CycleFlag.SATURATED)
INTERLOCK = int(CycleFlag.INTERLOCK)
CRC_ERROR = int(CycleFlag.CRC_ERROR)
COUNTER_ERROR = int(CycleFlag.COUNTER_ERROR)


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
    stop_reason: str | None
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

    def fold(self) -> int:
        """Hand the full block to the sink and empty it; returns the next index (0).

        Called by the cycle once per `capacity` cycles, after the cycle's command is sent.
        """
        if self.sink is not None:
            self.sink(self)
        self.folded += self.n
        self.n = 0
        return 0


class Cycle:
    """Runs enabled cycles until the duration is reached or something asks to stop."""

    def __init__(self, driver: ConditionerClient, scheduler: Scheduler, controller, estimator,
                 interlocks: Interlocks, publish: Callable[..., None] | None,
                 stop_requested: Callable[[], bool], feedback_deadline: float,
                 lockstep_timeout: float | None, u_max: float,
                 calibrate: Callable[[float, float, float], tuple[float, float, float]],
                 idle: Callable[[float], None] | None = None) -> None:
        self.driver = driver
        self.scheduler = scheduler
        self.controller = controller
        self.estimator = estimator
        self.interlocks = interlocks
        self.publish = publish
        self.stop_requested = stop_requested
        self.feedback_deadline = feedback_deadline
        # None: real time (deadline t_k + D_fb); 0: served in-process; > 0: lockstep on a bus.
        self.lockstep_timeout = lockstep_timeout
        self.u_max = u_max
        self.calibrate = calibrate
        # Real time: called after each cycle with the next tick. The embedded emulator is
        # served there, outside the part of the cycle that must end before its deadline: it
        # takes the COMMAND (sent without serving it) and integrates its plant up to the tick.
        self.idle = idle
        self.feedback_missing = 0
        self.saturated_cycles = 0
        self.late_commands = 0
        self.heartbeat_cycle = 0
        self.last_u = 0.0

    def run(self, reference: RampedReference, first_cycle: int, n_cycles: int, trace: Trace,
            command_deadline: float) -> CycleResult:
        drv = self.driver
        sch = self.scheduler
        ctl = self.controller
        est = self.estimator
        ilk = self.interlocks
        publish = self.publish
        stop_requested = self.stop_requested
        clock = time.monotonic
        period = sch.period
        fb_deadline = self.feedback_deadline
        lockstep_timeout = self.lockstep_timeout
        sample = reference.sample
        link = drv.link
        fault_name = drv.fault_name_now
        last_hb = drv.heartbeats
        idle = self.idle if lockstep_timeout is None else None
        u = self.last_u
        end_cycle = first_cycle + n_cycles
        k = sch.cycle
        stop_reason: str | None = None
        while k < end_cycle:
            lateness = sch.wait()
            tick = sch.tick_time(k) if lockstep_timeout is None else clock()
            crc0 = drv.crc_errors
            cnt0 = drv.counter_errors
            drv.send_sync()
            sent = drv.sync_sent_at
            if lockstep_timeout is None:
                got = drv.wait_feedback(tick + fb_deadline)
            else:
                got = drv.wait_feedback(sent + lockstep_timeout)
            t_fb = clock()
            t0 = t_fb
            flags = 0
            if drv.heartbeats != last_hb:
                last_hb = drv.heartbeats
                self.heartbeat_cycle = k
            y, pa, pb = self.calibrate(drv.position, drv.pressure_a, drv.pressure_b)
            pl = pa - pb
            if got:
                est.update(y, pl)
                fb_latency = t_fb - sent
            else:
                est.predict(pl)
                self.feedback_missing += 1
                flags |= FEEDBACK_MISSING
                fb_latency = -1.0
            t = (k - first_cycle) * period
            xd, xd1, xd2, xd3 = sample(t)
            x1 = est.x1
            x3 = est.x3
            u = ctl.step(x1, est.x2, x3, xd, xd1, xd2, xd3, pl, period)
            sat = ctl.saturated
            if sat:
                self.saturated_cycles += 1
                flags |= SATURATED
            reason = ilk.check(
                k, t, y, pa, pb, xd - y, xd, got, sat, drv.supply_pressure,
                (k - self.heartbeat_cycle) * period, drv.fault, drv.estop, fault_name,
                drv.foreign_host_frames,
            )
            if reason is not None or stop_requested():
                u = 0.0
                flags |= INTERLOCK
                stop_reason = reason or "stop requested"
            drv.send_command(u, stop_reason is None, serve=idle is None)
            t_cmd = drv.command_sent_at
            cmd_offset = t_cmd - tick
            if cmd_offset > command_deadline and lockstep_timeout is None:
                self.late_commands += 1
            compute = t_cmd - t0
            if drv.crc_errors != crc0:
                flags |= CRC_ERROR
            if drv.counter_errors != cnt0:
                flags |= COUNTER_ERROR
            i = trace.n
            if i == trace.capacity:
                i = trace.fold()
            trace.t[i] = t
            trace.xd[i] = xd
            trace.xd2[i] = xd2
            trace.y[i] = y
            trace.x3[i] = x3
            trace.u[i] = u
            trace.sat[i] = 1.0 if sat else 0.0
            trace.n = i + 1
            if lockstep_timeout is None and clock() > tick + period:
                flags |= DEADLINE_MISS
            mon = sch.monitor
            if publish is not None:
                publish(
                    k, t, xd, xd1, y, x1, est.x2, x3, pa, pb, pl, u, ctl.u_raw, 1 if sat else 0,
                    ctl.sigma, ctl.F_hat, drv.load_force, lateness,
                    fb_latency if fb_latency >= 0.0 else float("nan"), compute, cmd_offset,
                    flags, drv.state & 0xFF, drv.fault_code & 0xFF,
                    link.tx_frames & 0xFFFFFFFF, link.rx_frames & 0xFFFFFFFF,
                    drv.crc_errors, drv.counter_errors, link.error_frames, link.tx_errors,
                    mon.misses,
                    mon.longest_streak, self.feedback_missing, len(ilk.trips),
                )
            if stop_reason is not None:
                sch.finish(lateness, fb_latency, compute, cmd_offset)
                break
            overrun = sch.finish(lateness, fb_latency, compute, cmd_offset)
            if overrun is not None:
                stop_reason = overrun
                break
            if link.bus_down:
                stop_reason = f"bus down: {link.last_error}"
                break
            k = sch.cycle
            if idle is not None:
                idle(sch.tick_time(k))
        self.last_u = u
        return CycleResult(stop_reason, sch.cycle - first_cycle)
