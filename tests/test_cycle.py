"""The cycle and its pacing: what each mode answers, and the record the cycle publishes.

The pacing tests run on a scripted clock (policy, not wall time). The cycle tests run the real
host stack on the embedded emulator over a virtual bus: the cycle record is read back from its
shared-memory ring by field name, so a field added to or moved in CYCLE_FIELDS that the cycle
does not follow fails here instead of shifting columns in every recording.
"""

from __future__ import annotations

import itertools
import math
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from rig.config import parse_experiment, parse_rig
from rig.host.cycle import RampedReference, Trace
from rig.host.pacing import Lockstep, RealTime, pacing_for
from rig.host.run import Run, RunRequest
from rig.host.safety import Trip
from rig.host.scheduler import Scheduler
from rig.record.layout import CYCLE_NAMES

PERIOD = 1e-3


class ScriptedClock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def scheduler(lockstep: bool, clock=time.monotonic) -> Scheduler:
    sch = Scheduler(PERIOD, 0.01, "skip", 10, 100, lockstep, clock=clock)
    sch.start(first_offset=0.0)
    return sch


def test_realtime_answers_from_the_tick_and_runs_the_idle_work():
    clock = ScriptedClock()
    sch = scheduler(False, clock)
    idled: list[float] = []
    pacing = pacing_for(sch, False, True, 0.4e-3, 0.6e-3, 2.0, idle=idled.append)
    assert isinstance(pacing, RealTime) and not pacing.lockstep
    assert not pacing.serve_on_send  # the embedded emulator is served in the idle time
    tick = pacing.tick(5)
    assert tick == pytest.approx(100.0 + 5 * PERIOD)
    assert pacing.feedback_by(tick, tick + 1e-4) == pytest.approx(tick + 0.4e-3)
    assert not pacing.late(0.6e-3) and pacing.late(0.61e-3)
    clock.now = tick + 0.9e-3
    assert not pacing.overran(tick)
    clock.now = tick + 1.1e-3
    assert pacing.overran(tick)
    clock.now = sch.tick_time(0) + 30e-6  # woke up late
    assert pacing.wait() == pytest.approx(30e-6)
    pacing.idle(tick + PERIOD)
    assert idled == [tick + PERIOD]
    # Without idle work (a real bus) every send is left as it is.
    assert pacing_for(sch, False, False, 0.4e-3, 0.6e-3, 2.0).serve_on_send


def test_lockstep_answers_from_the_sync_and_never_sleeps(monkeypatch):
    clock = ScriptedClock()
    sch = scheduler(True, clock)
    monkeypatch.setattr(time, "sleep", lambda s: pytest.fail(f"lockstep slept {s} s"))
    pacing = Lockstep(sch, 2.0, clock=clock)
    assert pacing.lockstep and pacing.serve_on_send
    clock.now += 50.0  # wall time passes: nothing is late, nothing missed
    assert pacing.wait() == 0.0
    tick = pacing.tick(7)
    assert tick == clock.now  # the cycle is reckoned from now, not from a grid
    assert pacing.feedback_by(tick, tick + 1e-5) == pytest.approx(tick + 1e-5 + 2.0)
    assert not pacing.late(10.0)
    clock.now += 10.0
    assert not pacing.overran(tick)
    assert pacing.idle(tick + PERIOD) is None
    assert pacing.finish(0.0, 1e-5, 5.0, 5.0) is None and sch.monitor.misses == 0
    # In process the FEEDBACK is queued when send_sync returns: no timeout at all.
    in_process = pacing_for(sch, True, True, 0.4e-3, 0.6e-3, 2.0)
    assert in_process.feedback_by(tick, tick) == tick
    assert pacing_for(sch, True, False, 0.4e-3, 0.6e-3, 2.0).feedback_by(tick, tick) == tick + 2.0


def test_a_pacing_refuses_a_scheduler_of_the_other_mode():
    with pytest.raises(ValueError, match="lockstep=True"):
        Lockstep(scheduler(False), 0.0)
    with pytest.raises(ValueError, match="lockstep=False"):
        RealTime(scheduler(True), 0.4e-3, 0.6e-3)


class Stack:
    """The host stack `rig run --lockstep` builds on the embedded emulator (its HostStack):
    the cycle's collaborators, each at hand to the test."""

    def __init__(self, stack: ExitStack, channel: str, tmp: Path) -> None:
        rig = parse_rig({"name": "cycle", "bus": {"interface": "virtual", "channel": channel},
                         "emulator": {"plant": "bench", "seed": 3}}, "<cycle rig>")
        exp = parse_experiment({"name": "sine", "duration_s": 1.0}, "<sine>")
        self.run = run = Run(RunRequest(rig=rig, experiment=exp, lockstep=True,
                                        out_dir=tmp / "run", record=False, quiet=True))
        self.host = host = stack.enter_context(run.open_stack())
        self.ring, self.driver, self.link = host.cycles_ring, host.driver, host.driver.link
        self.scheduler, self.pacing, self.interlocks = host.scheduler, host.pacing, host.interlocks
        self.cycle = host.make_cycle(run.controller, run.estimator, run.calibration.apply)
        self.trace = Trace(1000)

    def enable(self, n: int):
        """The conditioner's first answer sets where the reference starts; then n cycles."""
        drv = self.driver
        self.scheduler.start()
        drv.send_sync()
        assert drv.wait_feedback(time.monotonic() + 0.5)
        drv.send_command(0.0, False)
        self.scheduler.cycle = 1
        y0, pa, pb = self.run.calibration.apply(drv.position, drv.pressure_a, drv.pressure_b)
        self.run.estimator.reset(y0, pa - pb)
        self.reference = RampedReference(self.run.reference, y0, 0.5)
        return self.cycle.run(self.reference, 1, n, self.trace)


def test_the_published_record_holds_each_value_under_its_own_name(tmp_path, channel,
                                                                  monkeypatch):
    with ExitStack() as stack:
        s = Stack(stack, channel, tmp_path)
        # A lockstep cycle never sleeps (under SCHED_FIFO a sleep-free loop is what it is).
        monkeypatch.setattr(time, "sleep", lambda t: pytest.fail(f"lockstep slept {t} s"))
        drv, link, mon = s.driver, s.link, s.scheduler.monitor
        # Distinct known values in every counter the record copies (nothing in a clean
        # lockstep run changes them), so no two columns can be swapped unseen.
        drv.crc_errors, drv.counter_errors, link.error_frames = 101, 102, 103
        mon.misses, mon.longest_streak, s.cycle.feedback_missing = 105, 106, 107
        s.interlocks.trips.extend(Trip("test", 0, 0.0, 0.0, 0.0, "indicate") for _ in range(9))
        result = s.enable(60)
        records, lost = s.ring.reader("first").read_new()
        est, ctl = s.run.estimator, s.run.controller
        last = records[-1]
        y, pa, pb = s.run.calibration.apply(drv.position, drv.pressure_a, drv.pressure_b)
        truth = {
            "seq": 60, "crc_errors": 101, "counter_errors": 102, "error_frames": 103,
            "tx_errors": link.tx_errors, "deadline_misses": 105, "longest_miss_streak": 106,
            "feedback_missing": 107, "trips": 9, "flags": 0, "lateness": 0.0,
            "tx_frames": link.tx_frames, "rx_frames": link.rx_frames,
            "cond_state": drv.state, "cond_fault": drv.fault_code, "f_load": drv.load_force,
            "x1": est.x1, "x2": est.x2, "x3": est.x3, "u_raw": ctl.u_raw,
            "sigma": ctl.sigma, "F_hat": ctl.F_hat, "u": s.cycle.last_u,
            "sat": 1 if ctl.saturated else 0, "y": y, "pA": pa, "pB": pb,
        }
    assert result.stop is None and result.cycles == 60 and lost == 0 and len(records) == 60
    assert set(truth) <= set(CYCLE_NAMES)
    for name, value in truth.items():
        assert last[name] == value or (math.isnan(value) and math.isnan(last[name])), name
    assert last["tx_frames"] >= 120 and last["rx_frames"] >= 60  # SYNC + COMMAND, FEEDBACK
    n = s.trace.n
    for name in ("t", "xd", "y", "x3", "u", "sat"):
        assert np.array_equal(records[name], np.frombuffer(getattr(s.trace, name), count=n)), name
    reference = np.array([s.reference.sample(t) for t in records["t"]])
    assert np.array_equal(records["xd1"], reference[:, 1])
    assert np.array_equal(records["PL"], records["pA"] - records["pB"])
    assert (records["seq"] == np.arange(1, 61)).all()
    # The timing columns are the deadline monitor's own values, cycle for cycle.
    for name, hist in (("fb_latency", mon.feedback_latency), ("compute", mon.compute),
                       ("cmd_offset", mon.command_offset)):
        assert math.isclose(records[name].sum(), hist.total, rel_tol=1e-12), name
    assert (records["cmd_offset"] > records["compute"]).all()


def test_realtime_cycles_run_the_idle_work_once_each_with_the_next_tick(tmp_path, channel):
    rig = parse_rig({"name": "rt", "bus": {"interface": "virtual", "channel": channel},
                     "emulator": {"plant": "bench", "seed": 3}}, "<rt rig>")
    exp = parse_experiment({"name": "sine", "duration_s": 0.2}, "<sine>")
    run = Run(RunRequest(rig=rig, experiment=exp, lockstep=False, out_dir=tmp_path / "run",
                         record=False, quiet=True))
    calls: list[float] = []
    idle = run.embedded.idle

    def counting(next_tick: float) -> None:
        calls.append(next_tick)
        idle(next_tick)

    run.embedded.idle = counting
    summary = run.execute()
    # Each enabled cycle that went on gave the time up to its successor's tick to the idle
    # work: the COMMAND reached the emulator only there (a real-time send does not serve it).
    # A stop on a loaded machine (a deadline-miss storm) ends the count early, not wrongly.
    completed = summary["exit"] == "completed"
    assert completed or "deadline" in summary["exit"], summary["exit"]
    assert len(calls) == summary["cycles"] - (not completed) > 0
    assert all(b > a for a, b in itertools.pairwise(calls))
