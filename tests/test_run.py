"""`rig run` end to end over the in-process virtual bus with the emulator (issue: the 1 ms cycle).

Lockstep runs are deterministic and fast; the few real-time runs assert only what the machine's
noise cannot change (a 3 ms stall in a 1 ms period is always a miss).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest

from rig.config import parse_experiment, parse_rig
from rig.host.run import Run, RunRequest


def sim_rig(channel: str, **tables):
    doc = {"name": "test-sim", "bus": {"interface": "virtual", "channel": channel},
           "emulator": {"plant": "bench", "seed": 3}}
    for key, value in tables.items():
        if isinstance(value, dict) and isinstance(doc.get(key), dict):
            doc[key] = {**doc[key], **value}
        else:
            doc[key] = value
    return parse_rig(doc, "<test rig>")


# Real-time runs share a noisy machine: only the limit a test is about may stop them.
LENIENT = {
    # A descheduled host lets the plant run on the held voltage into its end stops (±125 mm).
    "limits": {"feedback_missing_max": 100_000, "tracking_error_max_m": 1.0,
               "position_min_m": -0.13, "position_max_m": 0.13, "saturation_max_s": 100.0},
    "cycle": {"max_consecutive_misses": 100_000, "max_misses_per_s": 100_000},
    "emulator": {"watchdog_s": 5.0},
}


def realtime_rig(channel: str, **tables):
    merged = {key: dict(value) for key, value in LENIENT.items()}
    for key, value in tables.items():
        merged[key] = {**merged.get(key, {}), **value}
    return sim_rig(channel, **merged)


def sine(duration: float = 3.0, **extra):
    return parse_experiment({"name": "sine", "duration_s": duration,
                             "metrics": {"start_s": min(1.0, duration / 2)}, **extra},
                            "<test experiment>")


def make_run(tmp_path: Path, channel: str, lockstep: bool = True, record: bool = False,
             experiment=None, rig=None, **kw) -> Run:
    return Run(RunRequest(rig=rig or sim_rig(channel), experiment=experiment or sine(),
                          lockstep=lockstep, out_dir=tmp_path / "run", record=record,
                          quiet=True, **kw))


class Stalling:
    """Wraps a controller and sleeps `seconds` in the steps whose index is in `stall_at`."""

    def __init__(self, inner, stall_at, seconds: float) -> None:
        self.inner = inner
        self.stall_at = stall_at
        self.seconds = seconds
        self.calls = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()

    def step(self, *args):
        if self.stall_at(self.calls):
            end = time.monotonic() + self.seconds
            while time.monotonic() < end:
                pass
        self.calls += 1
        return self.inner.step(*args)


def test_lockstep_sine_tracks_within_a_millimetre(tmp_path, channel):
    run = make_run(tmp_path, channel)
    summary = run.execute()
    assert summary["exit"] == "completed"
    assert summary["cycles"] == 3000
    assert summary["controller"] == "absmc" and summary["plant"] == "bench"
    # ABSMC with the bench gains on the bench plant, observer states, 16-bit sensors.
    assert summary["metrics"]["M_e_mm"] < 1.0
    assert summary["metrics"]["mu_e_mm"] < 0.2
    assert summary["timing"]["feedback_missing"] == 0
    assert summary["saturation"]["fraction"] == 0.0
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["metrics"] == summary["metrics"]
    for key in ("experiment", "controller", "trajectory", "plant", "bus", "mode", "duration_s",
                "cycles", "metrics", "saturation", "timing", "safety", "exit"):
        assert key in on_disk


def test_lockstep_is_deterministic(tmp_path, channel):
    a = make_run(tmp_path / "a", channel).execute()
    b = make_run(tmp_path / "b", channel + "-b").execute()
    assert a["metrics"] == b["metrics"]


def test_pid_tracks_worse_than_absmc(tmp_path, channel):
    absmc = make_run(tmp_path / "a", channel).execute()
    pid = make_run(tmp_path / "p", channel + "-p", controller="pid").execute()
    assert pid["metrics"]["M_e_mm"] > 5 * absmc["metrics"]["M_e_mm"]


def test_realtime_run_fills_in_the_timing(tmp_path, channel):
    summary = make_run(tmp_path, channel, lockstep=False, experiment=sine(1.5),
                       rig=realtime_rig(channel)).execute()
    assert summary["mode"] == "realtime"
    timing = summary["timing"]
    # Whatever the machine's noise, every cycle was measured and each figure is filled in.
    measured = summary["cycles"]
    assert measured > 0
    for block in ("lateness_us", "compute_us", "command_offset_us"):
        for key in ("p50", "p99", "p999", "max"):
            assert timing[block][key] is not None and timing[block][key] >= 0
    assert timing["deadline_misses"] >= 0 and timing["longest_miss_streak"] >= 0
    assert summary["exit"] == "completed"
    # Every grid point of the 1.5 s was either run or skipped (a skip past the end counts too).
    assert summary["cycles"] + timing["skipped_periods"] >= 1500


def test_embedded_real_time_rig_takes_the_command_in_the_idle_time(channel):
    # The cycle sends its COMMAND without serving the emulator; the idle hook after the
    # cycle serves it and integrates the plant to the next tick, so the next SYNC's
    # FEEDBACK needs no integration inside the cycle.
    from contextlib import ExitStack

    from rig.host.bus import Link, open_bus
    from rig.host.client import ConditionerClient
    from rig.host.embedded import EmbeddedRig
    from rig.protocol import load_protocol

    rig = realtime_rig(channel)
    embedded = EmbeddedRig.from_profile(rig, sine(), lockstep=False)
    with ExitStack() as stack:
        bus = open_bus(rig.bus)
        stack.callback(bus.shutdown)
        driver = ConditionerClient(Link(bus), load_protocol(), pump=embedded.start(stack))
        emulator = embedded.emulator
        driver.send_sync()
        assert driver.wait_feedback(time.monotonic() + 0.5)
        driver.send_command(0.5, True, serve=False)
        assert emulator.commands == 0  # sent, not yet taken
        before = emulator.time
        embedded.idle(time.monotonic() + 0.05)  # the next tick, far enough for a slow machine
        assert emulator.commands == 1 and emulator.state_name == "ENABLED"
        ahead = emulator.time
        assert ahead > before
        driver.send_sync()  # before the tick the plant was brought to: nothing to integrate
        assert driver.wait_feedback(time.monotonic() + 0.5)
        assert emulator.time == ahead and emulator.syncs == 2


def test_one_stalled_cycle_is_a_miss_handled_by_skip(tmp_path, channel):
    run = make_run(tmp_path, channel, lockstep=False, experiment=sine(1.0),
                   rig=realtime_rig(channel))
    run.controller = Stalling(run.controller, lambda i: i == 300, 3e-3)
    summary = run.execute()
    timing = summary["timing"]
    assert timing["deadline_misses"] >= 1
    # skip: the 3 ms stall costs at least two grid points, which are skipped, not run late.
    assert timing["skipped_periods"] >= 2
    assert summary["exit"] == "completed"
    assert summary["cycles"] + timing["skipped_periods"] >= 1000


def test_consecutive_stalls_stop_the_run_safely(tmp_path, channel):
    rig = realtime_rig(channel, cycle={"max_consecutive_misses": 3})
    run = make_run(tmp_path, channel, lockstep=False, experiment=sine(2.0), rig=rig)
    run.controller = Stalling(run.controller, lambda i: i >= 200, 2e-3)
    summary = run.execute()
    assert summary["exit"].startswith("stopped: deadline misses")
    assert "consecutive" in summary["safety"]["stop_reason"]
    assert summary["timing"]["longest_miss_streak"] >= 4
    emulator = run.embedded.emulator
    assert emulator.valve_voltage == 0.0
    assert emulator.state_name == "DISABLED"


def test_feedback_loss_trips_the_interlock_within_its_limit(tmp_path, channel):
    limit = 5
    rig = sim_rig(channel, limits={"feedback_missing_max": limit},
                  emulator={"faults": [{"at_s": 1.5, "kind": "drop_feedback", "count": 1000}]})
    run = make_run(tmp_path, channel, rig=rig)
    summary = run.execute()
    assert summary["exit"].startswith("stopped: feedback missing")
    trip = summary["safety"]["trips"][0]
    assert trip["name"].startswith("feedback missing")
    # The drop starts at emulator time 1.5 s; the pre-roll took the first part of that.
    missing = summary["timing"]["feedback_missing"]
    assert missing == limit + 1
    assert run.embedded.emulator.valve_voltage == 0.0


def test_controller_exception_ends_in_the_safe_stop(tmp_path, channel):
    run = make_run(tmp_path, channel)

    class Broken(Stalling):
        def step(self, *args):
            self.calls += 1
            if self.calls == 500:
                raise ZeroDivisionError("gain schedule hit zero")
            return self.inner.step(*args)

    run.controller = Broken(run.controller, lambda i: False, 0.0)
    summary = run.execute()
    assert summary["exit"].startswith("stopped: ZeroDivisionError in the cycle")
    assert summary["cycles"] == 499
    emulator = run.embedded.emulator
    assert emulator.valve_voltage == 0.0 and emulator.state_name == "DISABLED"


def test_conditioner_fault_stops_and_names_the_cause(tmp_path, channel):
    rig = sim_rig(channel, emulator={"faults": [{"at_s": 1.0, "kind": "estop",
                                                 "duration_s": 5.0}]})
    summary = make_run(tmp_path, channel, rig=rig).execute()
    assert summary["exit"].startswith("stopped: conditioner e-stop")
    assert not math.isnan(summary["metrics"]["M_e_mm"])


def test_recorded_run_leaves_its_files(tmp_path, channel):
    summary = make_run(tmp_path, channel, record=True, experiment=sine(2.0)).execute()
    run_dir = tmp_path / "run"
    assert summary["recording"]["cycles_recorded"] == summary["cycles"]
    assert summary["recording"]["lost_records"] == 0
    for name in ("summary.json", "config.json", "cycles.npy", "frames.log"):
        assert (run_dir / name).exists(), name


@pytest.mark.parametrize("policy", ["skip", "catch-up"])
def test_policies_accepted_in_profile(channel, policy):
    rig = sim_rig(channel, cycle={"policy": policy})
    assert rig.cycle.policy == policy
