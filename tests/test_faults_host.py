"""Fault matrix (hil/faults.md), the host: signals, deadline-miss storms, the recorder or the
dashboard dying, a full disk while recording.

Signals and helper deaths are injected from inside the run by a controller wrapper, at a known
step, so the reaction is counted in cycles even in lockstep.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import subprocess
import time

import can
import pytest

from rig.host import rundir
from test_faults_support import At, execute
from test_run import sine

FIRST_ENABLED = 300  # the sim rig's pre-roll is cycles 0..299


def _child(name: str) -> multiprocessing.Process:
    for proc in multiprocessing.active_children():
        if proc.name == name:
            return proc
    raise AssertionError(f"no {name} process")


def _kill_child(name: str) -> None:
    proc = _child(name)
    os.kill(proc.pid, signal.SIGKILL)
    proc.join(30)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_run_in_the_cycle_it_arrives(tmp_path, channel, sig):
    summary, run = execute(tmp_path, channel,
                           controller=lambda r: At(r.controller, 700,
                                                   lambda: os.kill(os.getpid(), sig)))
    assert summary["exit"] == f"stopped: {sig.name} received"
    assert summary["cycles"] == 700  # the 700th enabled cycle was the last, at 0 V
    assert run.embedded.emulator.valve_voltage == 0.0
    assert run.embedded.emulator.state_name == "DISABLED"
    assert signal.getsignal(sig) is not run._on_signal  # the handler was put back


class Stall:
    """Busy-waits `seconds` in every step whose index satisfies `when`, counting them."""

    def __init__(self, inner, when, seconds: float) -> None:
        self.inner, self.when, self.seconds, self.calls, self.stalls = inner, when, seconds, 0, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()

    def step(self, *args):
        if self.when(self.calls):
            self.stalls += 1
            end = time.monotonic() + self.seconds
            while time.monotonic() < end:
                pass
        self.calls += 1
        return self.inner.step(*args)


# Real-time runs on a shared machine: nothing but the limit under test may stop them (a
# descheduled process would otherwise trip the 20 ms watchdog or let the plant drift).
QUIET_OTHERWISE = {
    "limits": {"feedback_missing_max": 1000, "tracking_error_max_m": 1.0,
               "position_min_m": -0.13, "position_max_m": 0.13, "saturation_max_s": 100.0},
    "emulator": {"watchdog_s": 5.0},
}


def test_a_deadline_miss_storm_stops_at_the_per_second_limit(tmp_path, channel):
    # Real time: every 10th step from the 100th takes 2.5 ms, each a miss (skip policy).
    stalls: list[Stall] = []

    def stall(run):
        stalls.append(Stall(run.controller, lambda i: i >= 100 and i % 10 == 0, 2.5e-3))
        return stalls[0]

    summary, run = execute(tmp_path, channel, lockstep=False, experiment=sine(3.0),
                           controller=stall,
                           cycle={"max_consecutive_misses": 1000, "max_misses_per_s": 50},
                           **QUIET_OTHERWISE)
    assert summary["exit"].startswith("stopped: deadline misses: 51 in one second")
    # The 51st miss within one second stops: at most 51 stalls ran (fewer if the machine added
    # misses of its own: the stalls make 100 a second, far more than a loaded machine does).
    assert 1 <= stalls[0].stalls <= 51
    assert summary["timing"]["deadline_misses"] >= 51
    assert run.embedded.emulator.valve_voltage == 0.0


def test_consecutive_misses_stop_exactly_one_past_the_limit(tmp_path, channel):
    # test_run covers the stop itself; this pins the bound: the (N+1)-th miss in a row.
    stalls: list[Stall] = []

    def stall(run):
        stalls.append(Stall(run.controller, lambda i: i >= 200, 2.5e-3))
        return stalls[0]

    summary, _ = execute(tmp_path, channel, lockstep=False, experiment=sine(2.0),
                         controller=stall,
                         cycle={"max_consecutive_misses": 4, "max_misses_per_s": 1000},
                         **QUIET_OTHERWISE)
    assert summary["exit"] == "stopped: deadline misses: 5 consecutive (limit 4)"
    assert summary["timing"]["longest_miss_streak"] == 5
    assert stalls[0].stalls <= 5


def test_the_run_goes_on_when_the_recorder_dies_and_says_so(tmp_path, channel):
    summary, _ = execute(tmp_path, channel, record=True,
                         controller=lambda r: At(r.controller, 500,
                                                 lambda: _kill_child("rig-recorder")))
    assert summary["exit"] == "completed" and summary["cycles"] == 3000
    assert summary["helpers"]["recorder"] == (
        f"lost: exited with code {-signal.SIGKILL} during the run (the run went on)")
    recording = summary["recording"]
    assert recording["complete"] is False
    assert recording["recorder_exit"] == -signal.SIGKILL
    assert recording["recording_json"] == "missing"
    assert recording.get("cycles_recorded", 0) < 3000
    assert any(w.startswith("recording incomplete: recorder lost") for w in summary["warnings"])
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["recording"]["complete"] is False


def test_the_run_goes_on_when_the_dashboard_dies_and_says_so(tmp_path, channel):
    from rig.host.run import Run, RunRequest
    from test_faults_support import faulty_rig

    run = Run(RunRequest(rig=faulty_rig(channel), experiment=sine(3.0), lockstep=True,
                         out_dir=tmp_path / "run", record=False, dashboard=True, quiet=True))
    run.controller = At(run.controller, 500, lambda: _kill_child("rig-dashboard"))
    summary = run.execute()
    assert summary["exit"] == "completed" and summary["cycles"] == 3000
    assert summary["helpers"]["dashboard"] == (
        f"lost: exited with code {-signal.SIGKILL} during the run (the run went on)")
    assert summary["recording"]["dashboard_exit"] == -signal.SIGKILL
    assert "recorder" not in summary["helpers"]


def test_a_clean_recorded_run_reports_complete(tmp_path, channel):
    summary, _ = execute(tmp_path, channel, record=True, duration=1.0)
    assert summary["recording"]["complete"] is True
    assert summary["helpers"] == {"recorder": "ok"}
    assert "problem" not in summary["recording"]
    assert not (tmp_path / "run" / ".summary.reserve").exists()


def _assert_disk_full_reported(summary: dict, run_dir) -> None:
    recording = summary["recording"]
    assert summary["exit"] == "completed"  # the run is not stopped by a full disk
    assert recording["status"] == "disk_full"
    assert "No space left on device" in recording["error"]
    assert recording["complete"] is False
    assert recording["cycles_recorded"] < summary["cycles"]
    assert any("recording incomplete: recorder disk_full" in w for w in summary["warnings"])
    # Whichever file the disk refused first, frames.log ends in a whole line and every line of
    # it reads back (a write cut short is truncated to its last whole line).
    log = run_dir / "frames.log"
    if log.is_file():
        data = log.read_bytes()
        assert data == b"" or data.endswith(b"\n"), data[-80:]
        with can.LogReader(log) as reader:
            assert len(list(reader)) == len([ln for ln in data.splitlines() if ln.strip()])
    # Both reports reached the full disk, in the space held for them.
    assert json.loads((run_dir / "recording.json").read_text())["status"] == "disk_full"
    on_disk = json.loads((run_dir / "summary.json").read_text())
    assert on_disk["recording"]["status"] == "disk_full"


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_enospc_while_recording_is_reported_and_the_run_goes_on(tmp_path, channel,
                                                                monkeypatch):
    # Without root: frames.log is /dev/full, whose every write fails with ENOSPC (the real
    # errno from the kernel) at the recorder's first flush. It is put there once the run has
    # prepared its (new, empty) folder.
    run_dir = tmp_path / "run"
    prepare = rundir.prepare

    def prepare_on_a_full_disk(path, overwrite, owned=rundir.RUN_FILES):
        prepare(path, overwrite, owned)
        (path / "frames.log").symlink_to("/dev/full")
        return path

    monkeypatch.setattr(rundir, "prepare", prepare_on_a_full_disk)
    summary, _ = execute(tmp_path, channel, record=True, duration=2.0)
    assert summary["recording"]["status"] == "disk_full"
    assert "No space left on device" in summary["recording"]["error"]
    assert summary["recording"]["complete"] is False
    assert summary["exit"] == "completed"
    assert json.loads((run_dir / "summary.json").read_text())["recording"]["complete"] is False


@contextlib.contextmanager
def tiny_tmpfs(path, size: str):
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {done.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_a_disk_that_fills_up_mid_run_is_reported(tmp_path, channel):
    # A real full file system: a 1 MB tmpfs fills with cycles.npy and frames.log part way
    # through a 5 s run (about 2 MB of records).
    with tiny_tmpfs(tmp_path / "disk", "1m") as disk:
        summary, _ = execute(disk, channel, record=True, duration=5.0)
        _assert_disk_full_reported(summary, disk / "run")
        assert summary["recording"]["cycles_recorded"] > 0  # it did fill up part way


def test_an_emulator_that_breaks_is_a_dead_node_not_a_host_exception(tmp_path, channel):
    # A plant state driven to infinity (a load of 1e308 N did it before the fault schema
    # refused such a load) turns the in-process plant to NaN and the emulator raises; the host
    # must meet what it would on a bench (no more answers) and stop on its feedback limit.
    def load(run):
        return At(run.controller, 900,
                  lambda: setattr(run.embedded.emulator.plant, "v", float("inf")))

    summary, run = execute(tmp_path, channel, controller=load)
    assert summary["exit"].startswith("stopped: feedback missing (periods)")
    assert run.embedded.failure is not None
    assert summary["emulator_failure"] == run.embedded.failure
    assert any(w.startswith("the in-process emulator failed") for w in summary["warnings"])
    first_dead = FIRST_ENABLED + 900  # the step that injected it ran in cycle 1199
    assert summary["safety"]["trips"][0]["cycle"] - first_dead in (20, 21)


def test_another_host_on_the_bus_stops_the_run(tmp_path, channel):
    """A second node sending SYNC on our identifier: stopped in the next cycle, cause named."""
    import can

    from rig.protocol import load_protocol

    intruder = can.Bus(interface="virtual", channel=channel)
    sync = load_protocol().sync
    frame = can.Message(arbitration_id=sync.frame_id, is_extended_id=False, data=sync.encode(3))
    try:
        summary, run = execute(tmp_path, channel,
                               controller=lambda r: At(r.controller, 700,
                                                       lambda: intruder.send(frame)))
    finally:
        intruder.shutdown()
    assert summary["exit"].startswith("stopped: another host on the bus")
    assert summary["bus_counters"]["foreign_host_frames"] == 1
    # Sent during step 700; received while waiting for the next cycle's feedback.
    assert summary["cycles"] == 701
    assert run.embedded.emulator.valve_voltage == 0.0
