"""The 1 ms cycle's clock and its deadline monitor.

Deadlines are absolute, t_k = t_0 + k·T, so lateness never accumulates. The wait sleeps to
`spin_s` before the deadline and spins the rest: time.sleep already uses clock_nanosleep on an
absolute monotonic deadline here, but wakes ~75–100 µs late; the spin takes that to ~0.2 µs. The
spin is never longer than `spin_s` (a fraction of the period), because a pure spin under
SCHED_FIFO is throttled by the kernel's real-time cap into ~50 ms stalls.

Everything measured per cycle goes into fixed-size histograms (preallocated lists of ints), so
the monitor allocates nothing that lives past the cycle and the collector never wakes.
"""

from __future__ import annotations

import bisect
import contextlib
import ctypes
import ctypes.util
import gc
import itertools
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass


class Histogram:
    """Counts of durations in 1 ns bins below 100 µs, then 1 µs bins to 20.1 ms, plus an
    overflow bin (whose values are reported by the maximum).

    A cycle's wake-up lateness is tens of nanoseconds in lockstep, its compute time tens of
    microseconds: 1 µs bins read 0.03 µs as "1 µs", a bin edge. Nanosecond bins resolve what
    time.monotonic resolves, and `add` stays one multiply and one compare for every value
    below 100 µs (the 1 ms path's budget allows nothing more), at ~1 MB of counts.
    """

    FINE = 100_000  # 1 ns bins: [0, 100 µs)
    COARSE = 20_000  # 1 µs bins: [100 µs, 20.1 ms)

    def __init__(self) -> None:
        self.overflow = self.FINE + self.COARSE
        self.counts = [0] * (self.overflow + 1)
        self.count = 0
        self.max = 0.0
        self.total = 0.0

    def add(self, value: float) -> None:
        index = int(value * 1e9) if value > 0.0 else 0
        if index >= 100_000:
            index = 99_900 + int(value * 1e6)  # FINE - 100 µs, in µs bins
            if index > self.overflow:
                index = self.overflow
        self.counts[index] += 1
        self.count += 1
        self.total += value
        if value > self.max:
            self.max = value

    def bin_edges(self, index: int) -> tuple[float, float]:
        """Lower edge and width of bin `index`, in seconds."""
        if index < self.FINE:
            return index * 1e-9, 1e-9
        return (index - self.FINE + 100) * 1e-6, 1e-6

    def percentile(self, q: float, cumulative: list[int] | None = None) -> float:
        """The q-th percentile (0 < q <= 100, nearest rank) in seconds, interpolated within its
        bin as if the bin's values were evenly spread; never above the largest value seen.
        (`cumulative`: the running sum of the counts, when the caller has it already.)"""
        if self.count == 0:
            return math.nan
        cum = cumulative if cumulative is not None else list(itertools.accumulate(self.counts))
        rank = max(1, math.ceil(q / 100.0 * self.count - 1e-9))
        index = bisect.bisect_left(cum, rank)
        if index >= self.overflow:
            return self.max
        n = self.counts[index]
        lower, width = self.bin_edges(index)
        return min(lower + width * (rank - (cum[index] - n) - 0.5) / n, self.max)

    def summary_us(self) -> dict[str, float]:
        """p50/p99/p99.9/max and mean in microseconds, to the nanosecond (NaN when nothing was
        measured)."""
        def us(x: float) -> float:
            return round(x * 1e6, 3) if math.isfinite(x) else math.nan

        cum = list(itertools.accumulate(self.counts))
        return {
            "p50": us(self.percentile(50, cum)),
            "p99": us(self.percentile(99, cum)),
            "p999": us(self.percentile(99.9, cum)),
            "max": us(self.max if self.count else math.nan),
            "mean": us(self.total / self.count if self.count else math.nan),
        }


class DeadlineMonitor:
    """Per-cycle timing: lateness, sync→feedback latency, compute time, command offset, misses."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.lateness = Histogram()
        self.feedback_latency = Histogram()
        self.compute = Histogram()
        self.command_offset = Histogram()
        self.cycles = 0
        self.misses = 0
        self.streak = 0
        self.longest_streak = 0
        self.skipped = 0

    def record(self, cycle: int, lateness: float, fb_latency: float, compute: float,
               cmd_offset: float, missed: bool) -> None:
        self.cycles += 1
        self.lateness.add(lateness)
        if fb_latency >= 0.0:
            self.feedback_latency.add(fb_latency)
        self.compute.add(compute)
        self.command_offset.add(cmd_offset)
        if missed:
            self.misses += 1
            self.streak += 1
            if self.streak > self.longest_streak:
                self.longest_streak = self.streak
        else:
            self.streak = 0

    def summary(self) -> dict:
        return {
            "lateness_us": self.lateness.summary_us(),
            "feedback_latency_us": self.feedback_latency.summary_us(),
            "compute_us": self.compute.summary_us(),
            "command_offset_us": self.command_offset.summary_us(),
            "deadline_misses": self.misses,
            "miss_fraction": self.misses / self.cycles if self.cycles else 0.0,
            "longest_miss_streak": self.longest_streak,
            "skipped_periods": self.skipped,
        }


class Scheduler:
    """Absolute-deadline pacing with an overrun policy.

    policy "skip": after a miss, resume at the next grid point still ahead (the default: the
    reference stays on wall time). "catch-up": run the missed periods back to back. "stop": stop
    at the first miss. Whatever the policy, more than `max_consecutive` misses in a row or more
    than `max_per_s` in one second stops the run safely (a deadline-miss storm).
    In lockstep there is no waiting and no miss: time is the cycle count.
    """

    def __init__(self, period: float, spin_s: float, policy: str, max_consecutive: int,
                 max_per_s: int, lockstep: bool,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.period = period
        self.spin_s = spin_s
        self.policy = policy
        self.max_consecutive = max_consecutive
        self.max_per_s = max_per_s
        self.lockstep = lockstep
        self.clock = clock
        self.monitor = DeadlineMonitor(period)
        self.cycle = 0
        self.t0 = 0.0
        # The grid cycles of the last max_per_s misses, the oldest at _miss_next: a new miss less
        # than a second of grid after it makes max_per_s + 1 in one second. A sliding second,
        # so a burst that straddles a second boundary counts whole.
        self._cycles_per_s = max(1, round(1.0 / period))
        # A limit of a second's worth of cycles or more can never be passed: no ring then.
        self._miss_cycles = ([-(1 << 62)] * max_per_s
                             if max_per_s < self._cycles_per_s else [])
        self._miss_next = 0

    def start(self, first_offset: float = 1e-3) -> None:
        self.t0 = self.clock() + first_offset
        self.cycle = 0

    def tick_time(self, cycle: int) -> float:
        return self.t0 + cycle * self.period

    def wait(self) -> float:
        """Wait for the current cycle's tick; returns how late the wake-up was (s)."""
        if self.lockstep:
            return 0.0
        target = self.t0 + self.cycle * self.period
        clock = self.clock
        now = clock()
        ahead = target - now - self.spin_s
        if ahead > 0.0:
            time.sleep(ahead)
        now = clock()
        while now < target:
            now = clock()
        return now - target

    def finish(self, lateness: float, fb_latency: float, compute: float,
               cmd_offset: float) -> str | None:
        """Close the cycle, choose the next one; returns a stop reason or None."""
        cycle = self.cycle
        if self.lockstep:
            self.monitor.record(cycle, 0.0, fb_latency, compute, cmd_offset, False)
            self.cycle = cycle + 1
            return None
        end = self.clock()
        next_tick = self.t0 + (cycle + 1) * self.period
        missed = end > next_tick
        monitor = self.monitor
        monitor.record(cycle, lateness, fb_latency, compute, cmd_offset, missed)
        if not missed:
            self.cycle = cycle + 1
            return None
        if self.policy == "stop":
            return "deadline miss (policy stop)"
        if monitor.streak > self.max_consecutive:
            return f"deadline misses: {monitor.streak} consecutive (limit {self.max_consecutive})"
        ring, i = self._miss_cycles, self._miss_next
        oldest = ring[i] if ring else cycle - self._cycles_per_s
        if ring:
            ring[i] = cycle
            self._miss_next = (i + 1) % len(ring)
        if cycle - oldest < self._cycles_per_s:
            return (
                f"deadline misses: {self.max_per_s + 1} in one second "
                f"(limit {self.max_per_s})"
            )
        if self.policy == "catch-up":
            self.cycle = cycle + 1
        else:
            ahead = int((end - self.t0) / self.period) + 1
            monitor.skipped += ahead - cycle - 1
            self.cycle = ahead
        return None


@dataclass
class RealtimeReport:
    applied: list[str]
    refused: list[str]
    # What to put back after the run (None: unchanged).
    policy: tuple[int, int] | None = None
    affinity: set[int] | None = None
    gc_frozen: bool = False

    def as_dict(self) -> dict[str, list[str]]:
        return {"applied": list(self.applied), "refused": list(self.refused)}


def apply_realtime(priority: int, cpu: int, lock_memory: bool, freeze_gc: bool) -> RealtimeReport:
    """Best-effort real-time set-up of this process; every refusal is reported, none raises."""
    report = RealtimeReport([], [])
    try:
        previous = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        report.policy = previous
        report.applied.append(f"SCHED_FIFO priority {priority}")
    except (OSError, AttributeError) as exc:
        report.refused.append(f"SCHED_FIFO priority {priority}: {exc}")
    if cpu >= 0:
        try:
            previous_cpus = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            report.affinity = previous_cpus
            report.applied.append(f"CPU affinity {cpu}")
        except (OSError, AttributeError, ValueError) as exc:
            report.refused.append(f"CPU affinity {cpu}: {exc}")
    if lock_memory:
        libc_name = ctypes.util.find_library("c")
        libc = ctypes.CDLL(libc_name, use_errno=True) if libc_name else None
        mcl_current, mcl_future = 1, 2
        if libc is not None and libc.mlockall(mcl_current | mcl_future) == 0:
            report.applied.append("memory locked (mlockall)")
        else:
            err = ctypes.get_errno() if libc is not None else 0
            report.refused.append(f"mlockall: {os.strerror(err) if err else 'no libc'}")
    if freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        report.gc_frozen = True
        report.applied.append("garbage collector frozen and disabled")
    return report


def restore_realtime(report: RealtimeReport) -> None:
    """Put the process back as it was before `apply_realtime` (memory stays locked)."""
    if report.policy is not None:
        policy, priority = report.policy
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, os.sched_param(priority))
    if report.affinity is not None:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, report.affinity)
    if report.gc_frozen:
        gc.unfreeze()
        gc.enable()
