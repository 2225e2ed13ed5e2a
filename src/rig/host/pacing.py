"""How the host's cycles are paced: one object per mode, chosen once, asked the same questions.

A cycle is read → update → write whatever the mode; only the waiting differs. Real time waits
for the tick on the wall clock, gives the conditioner until tick + D_fb to answer, counts late
commands and missed deadlines, and spends the rest of the period on idle work (serving the
embedded emulator). Lockstep has no wall clock: the conditioner's time is the cycle count, the
FEEDBACK is due as soon as the SYNC was served (in-process) or within a timeout (over a bus),
and nothing is late. Every caller that paces cycles (the run's pre-roll and enabled cycles, the
safe stop's wait for STATUS, the bench sessions) asks its Pacing instead of reading flags, so a
new mode is a new class here and nowhere else (as ros2_control keeps one sleeping policy per
mode around one read → update → write).

The answers are asked every millisecond: where one is a scheduler's method as it stands
(`wait`, `tick`, `finish` in real time) it is bound once as an attribute, so the cycle pays one
call for it, not two.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from rig.host.scheduler import Scheduler


class Pacing:
    """The questions a cycle asks about time; subclasses answer them for one mode."""

    lockstep = False
    # Whether send_command serves an in-process emulator at once (lockstep), or leaves it to
    # the idle work after the cycle (real time on the embedded rig: outside the deadline).
    serve_on_send = True

    def __init__(self, scheduler: Scheduler) -> None:
        if scheduler.lockstep != self.lockstep:
            raise ValueError(f"{type(self).__name__} pacing needs a scheduler with "
                             f"lockstep={self.lockstep}")
        self.scheduler = scheduler
        # The scheduler's monitor and overrun policy close every cycle, in both modes: the
        # deadline figures are the same numbers whoever paces.
        self.finish: Callable[[float, float, float, float], str | None] = scheduler.finish

    def wait(self) -> float:
        """Wait for the current cycle's tick; returns how late the wake-up was (s)."""
        raise NotImplementedError

    def tick(self, cycle: int) -> float:
        """The time the cycle is reckoned from (its tick, or now in lockstep)."""
        raise NotImplementedError

    def feedback_by(self, tick: float, sync_sent: float) -> float:
        """The monotonic time until which the cycle waits for its FEEDBACK."""
        raise NotImplementedError

    def late(self, command_offset: float) -> bool:
        """Whether a COMMAND sent `command_offset` after the tick counts as late."""
        return False

    def overran(self, tick: float) -> bool:
        """Whether the cycle that started at `tick` ran past the next one (a deadline miss)."""
        return False

    def idle(self, next_tick: float) -> None:
        """Work for the time between this cycle's COMMAND and the next tick."""


class RealTime(Pacing):
    """Wall-clock ticks t_k = t_0 + k·T; FEEDBACK due by t_k + D_fb; late and missed counted."""

    def __init__(self, scheduler: Scheduler, feedback_deadline_s: float,
                 command_deadline_s: float,
                 idle: Callable[[float], None] | None = None) -> None:
        super().__init__(scheduler)
        self.feedback_deadline_s = feedback_deadline_s
        self.command_deadline_s = command_deadline_s
        self.period = scheduler.period
        self.clock = scheduler.clock
        self.wait = scheduler.wait
        self.tick = scheduler.tick_time
        if idle is not None:
            self.idle = idle
        self.serve_on_send = idle is None

    def feedback_by(self, tick: float, sync_sent: float) -> float:
        return tick + self.feedback_deadline_s

    def late(self, command_offset: float) -> bool:
        return command_offset > self.command_deadline_s

    def overran(self, tick: float) -> bool:
        return self.clock() > tick + self.period


class Lockstep(Pacing):
    """Time is the cycle count: each SYNC is answered before the next is sent; never sleeps.

    timeout_s is how long a FEEDBACK may take over a bus (the emulator's process must be
    scheduled); 0 for the emulator served in this process, whose FEEDBACK is queued by the
    time send_sync returns.
    """

    lockstep = True

    def __init__(self, scheduler: Scheduler, timeout_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(scheduler)
        self.timeout_s = timeout_s
        self.clock = clock

    def wait(self) -> float:
        return 0.0

    def tick(self, cycle: int) -> float:
        return self.clock()

    def feedback_by(self, tick: float, sync_sent: float) -> float:
        return sync_sent + self.timeout_s


def pacing_for(scheduler: Scheduler, lockstep: bool, in_process: bool,
               feedback_deadline_s: float, command_deadline_s: float, lockstep_timeout_s: float,
               idle: Callable[[float], None] | None = None) -> Pacing:
    """The pacing of one mode: real time; lockstep with the emulator served in this process
    (`in_process`); lockstep over a bus. `idle` is the real-time idle work (the embedded
    emulator's), unused in lockstep, where the emulator is served on every send."""
    if not lockstep:
        return RealTime(scheduler, feedback_deadline_s, command_deadline_s, idle)
    return Lockstep(scheduler, 0.0 if in_process else lockstep_timeout_s)
