"""The scheduler and deadline monitor on a scripted clock: policy decisions, not wall time."""

from __future__ import annotations

import math

import pytest

from rig.host.scheduler import DeadlineMonitor, Histogram, Scheduler


class ScriptedClock:
    """A clock the test moves by hand; `time.sleep` is never reached because `spin_s` covers it."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def make(policy: str = "skip", max_consecutive: int = 3, max_per_s: int = 10):
    clock = ScriptedClock()
    sch = Scheduler(1e-3, spin_s=0.01, policy=policy, max_consecutive=max_consecutive,
                    max_per_s=max_per_s, lockstep=False, clock=clock)
    sch.start(first_offset=0.0)
    return sch, clock


def test_histogram_percentiles_from_known_values():
    h = Histogram()
    for us in range(1, 101):  # 0.5..99.5 µs, one each
        h.add(us * 1e-6 - 0.5e-6)
    assert h.count == 100
    # Nearest rank, within the bin's width (1 ns here).
    assert h.percentile(50) == pytest.approx(49.5e-6, rel=2e-3)
    assert h.percentile(99) == pytest.approx(98.5e-6, rel=2e-3)
    assert h.max == pytest.approx(99.5e-6)
    summary = h.summary_us()
    assert summary["p50"] == pytest.approx(49.5, rel=2e-3)
    assert summary["max"] == pytest.approx(99.5)


def test_histogram_resolves_nanoseconds_not_bin_edges():
    """Lateness of tens of nanoseconds read 1.0 µs (a bin edge) before: issue 14."""
    h = Histogram()
    for i in range(1000):
        h.add(20e-9 + 60e-9 * i / 999)  # 20..80 ns evenly
    assert h.percentile(50) == pytest.approx(50e-9, abs=1.5e-9)
    assert h.percentile(99) == pytest.approx(79.4e-9, abs=1.5e-9)
    assert h.summary_us()["p50"] == pytest.approx(0.05, abs=0.002)


def test_histogram_resolution_over_the_whole_range():
    # 1 ns bins to 100 µs, 1 µs bins to 20.1 ms, then the maximum itself.
    for value in (1.5e-6, 37e-6, 0.9e-3, 0.25, 40.0):
        h = Histogram()
        for _ in range(10):
            h.add(value)
        assert h.percentile(50) == pytest.approx(value, rel=2.5e-3)


def test_histogram_overflow_reports_the_true_maximum():
    h = Histogram()
    h.add(5e-3)
    assert h.percentile(50) == pytest.approx(5e-3, rel=2.5e-3)
    h.add(1e7)  # beyond the last bin (~1100 s)
    assert h.percentile(100) == pytest.approx(1e7)
    assert math.isnan(Histogram().percentile(50))


def test_monitor_counts_misses_and_longest_streak():
    m = DeadlineMonitor(1e-3)
    pattern = [False, True, True, False, True, True, True, False]
    for k, missed in enumerate(pattern):
        m.record(k, 0.0, 1e-5, 1e-5, 2e-4, missed)
    assert m.misses == 5
    assert m.longest_streak == 3
    assert m.streak == 0


def test_on_time_cycle_advances_by_one():
    sch, clock = make()
    sch.wait()
    clock.now += 0.5e-3
    assert sch.finish(0.0, 1e-5, 1e-5, 2e-4) is None
    assert sch.cycle == 1
    assert sch.monitor.misses == 0


def test_skip_policy_jumps_to_the_next_grid_point_ahead():
    sch, clock = make("skip")
    clock.now += 3.2e-3  # cycle 0 overran into cycle 3's period
    assert sch.finish(0.0, 1e-5, 3.2e-3, 2e-4) is None
    assert sch.monitor.misses == 1
    assert sch.cycle == 4
    assert sch.monitor.skipped == 3


def test_catch_up_policy_runs_the_missed_periods():
    sch, clock = make("catch-up")
    clock.now += 3.2e-3
    assert sch.finish(0.0, 1e-5, 3.2e-3, 2e-4) is None
    assert sch.cycle == 1
    assert sch.monitor.skipped == 0


def test_stop_policy_stops_at_the_first_miss():
    sch, clock = make("stop")
    clock.now += 1.5e-3
    reason = sch.finish(0.0, 1e-5, 1.5e-3, 2e-4)
    assert reason is not None and "policy stop" in reason


def test_consecutive_misses_stop_whatever_the_policy():
    sch, clock = make("skip", max_consecutive=3)
    reasons = []
    for _ in range(5):
        clock.now = sch.tick_time(sch.cycle) + 1.5e-3
        reasons.append(sch.finish(0.0, 1e-5, 1.5e-3, 2e-4))
    assert reasons[:3] == [None, None, None]
    assert reasons[3] is not None and "4 consecutive" in reasons[3]


def test_misses_per_second_stop():
    sch, clock = make("skip", max_consecutive=100, max_per_s=4)
    reason = None
    for _ in range(20):
        clock.now = sch.tick_time(sch.cycle) + 1.5e-3  # miss
        reason = sch.finish(0.0, 1e-5, 1.5e-3, 2e-4)
        if reason:
            break
        clock.now = sch.tick_time(sch.cycle) + 0.1e-3  # on time
        assert sch.finish(0.0, 1e-5, 1e-4, 2e-4) is None
    assert reason is not None and "in one second" in reason


def test_wait_reports_lateness_against_the_absolute_tick():
    sch, clock = make()
    clock.now = sch.tick_time(0) + 250e-6  # woke up late
    assert sch.wait() == pytest.approx(250e-6)


def test_lockstep_never_misses():
    clock = ScriptedClock()
    sch = Scheduler(1e-3, 2e-4, "stop", 1, 1, lockstep=True, clock=clock)
    sch.start()
    clock.now += 1.0
    assert sch.wait() == 0.0
    assert sch.finish(0.0, 1e-5, 1.0, 2e-4) is None
    assert sch.monitor.misses == 0 and sch.cycle == 1


def test_misses_per_second_is_a_sliding_second():
    # Ten misses just before a second boundary and one just after: eleven within one second,
    # which a fixed window per grid second would split into ten and one.
    sch, clock = make("catch-up", max_consecutive=100, max_per_s=10)
    sch.cycle = 990
    reason = None
    for _ in range(11):
        clock.now = sch.tick_time(sch.cycle) + 1.5e-3
        reason = sch.finish(0.0, 1e-5, 1.5e-3, 2e-4)
        if reason:
            break
        # an on-time cycle between the misses, so none of them is consecutive with the next
        clock.now = sch.tick_time(sch.cycle) + 0.1e-3
        assert sch.finish(0.0, 1e-5, 1e-4, 2e-4) is None
    assert reason is not None and "11 in one second" in reason
    assert sch.monitor.misses == 11
