"""Host and emulator as two processes on SocketCAN vcan0, each started through the real CLI.

Why: the in-process tests share one interpreter between host and emulator; only a kernel bus
between separate processes shows that the frame contract alone carries a whole experiment, that
the conditioner's watchdog protects the plant from a host that dies, that the host's
interlocks react to what really arrives, and that `rig monitor` and `rig replay` work on a
live bus. Everything the tests look at comes out of the processes: summary.json, the raw
frame log, the CLIs' printed output, and frames a third node (this test process) receives.

Cost: every Python start takes 5–8 s under qemu TCG (tools/vcan-vm), so each scenario starts
its processes once, runs to the end and stops them, and the tests that read different
aspects of the same scenario share its result (`_scenario`). Lockstep is used wherever the
point is not wall time, so nothing depends on how fast the machine is; the one real-time
scenario (the watchdog) has limits lenient enough for Python 15x slower than usual. All waits
are bounded and generous, and no test asserts on a duration.
"""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import can
import pytest

from rig.config import LimitSettings, load_rig
from rig.protocol import COUNTER_MODULO, Protocol, load_protocol

CHANNEL = "vcan0"  # the channel of this folder's conftest (vcan_channel)
WAIT_S = 120.0  # bound for a process to start or to take one step under TCG; never asserted
RUN_TIMEOUT_S = 900.0  # bound for one `rig run` (a 2 s lockstep run takes ~35 s in the VM)
EXIT_OK, EXIT_STOPPED = 0, 1  # `rig run`: completed / stopped safely

BUS = f'[bus]\ninterface = "socketcan"\nchannel = "{CHANNEL}"\n'


@cache
def protocol() -> Protocol:
    return load_protocol()


# ------------------------------------------------------------------------------ processes


class Node:
    """One `rig` CLI in its own process; stdout/stderr go to files, so no pipe can fill up."""

    def __init__(self, name: str, args: list[str], work: Path) -> None:
        self.name = name
        self.out = work / f"{name}.out"
        self.err = work / f"{name}.err"
        self.unresponsive = ""  # set by stop() when the process ignored the signal
        with open(self.out, "w") as out, open(self.err, "w") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "rig.cli", *args],
                stdin=subprocess.DEVNULL, stdout=out, stderr=err, cwd=work,
            )

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        return self.out.read_text(errors="replace")

    def describe(self) -> str:
        """The process's state and the tail of its output, for a failure message."""
        status = "running" if self.alive else f"exit {self.proc.returncode}"
        status += self.unresponsive
        out = self.output()[-1500:]
        err = self.err.read_text(errors="replace")[-1500:]
        return f"{self.name} ({status})\n--- stdout:\n{out}\n--- stderr:\n{err}"

    def wait_output(self, text: str, timeout: float = WAIT_S) -> bool:
        """Wait until `text` appears in stdout; False if the process ends or the bound passes."""
        deadline = time.monotonic() + timeout
        while text not in self.output():
            if not self.alive or time.monotonic() > deadline:
                return text in self.output()
            time.sleep(0.1)
        return True

    def finish(self, timeout: float) -> int:
        """Wait for the process to end by itself; kill it and fail after `timeout`."""
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"did not finish within {timeout:g} s: {self.describe()}", pytrace=False)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = WAIT_S) -> int:
        """Send `sig` if it still runs and wait for the end (SIGKILL if it ignores it)."""
        if self.alive:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.unresponsive = f", killed: still running {timeout:g} s after {sig!r}"
            self.kill()
            return self.proc.returncode

    def kill(self) -> None:
        if self.alive:
            self.proc.kill()
        self.proc.wait()


def start_emulator(work: Path, *args: str) -> Node:
    """`rig emulate ARGS` on vcan0, returned once its bus is open (frames are queued from then).

    The `--` keeps the options for the emulator: `rig emulate` hands the rest of the line over.
    """
    node = Node("emulator", ["emulate", "--", *args], work)
    if not node.wait_output("rig emulate: bus "):
        node.kill()
        pytest.fail(f"the emulator did not start: {node.describe()}", pytrace=False)
    return node


TALLY = re.compile(
    r"syncs (?P<syncs>\d+) commands (?P<commands>\d+) watchdog trips (?P<watchdog_trips>\d+) "
    r"crc errors (?P<crc_errors>\d+) counter errors (?P<counter_errors>\d+) "
    r"late commands (?P<late_commands>\d+).*; faults: (?P<faults>.*)$", re.MULTILINE)


def emulator_tally(outcome: Outcome) -> dict[str, Any]:
    """The counters of the emulator's final line ("rig emulate: stopped after ...")."""
    match = TALLY.search(outcome.emulator_output)
    assert match, f"no tally in the emulator's output: {outcome.extra['emulator']}"
    tally: dict[str, Any] = {k: int(v) for k, v in match.groupdict().items() if k != "faults"}
    tally["faults"] = match["faults"].strip()
    return tally


STATUS_LINE = re.compile(
    r"^t\s+\S+ s\s+(?P<state>[A-Z]+)\s+fault (?P<fault>[A-Z_]+)\s+y\s+\S+ mm"
    r"\s+u\s+(?P<u>[+-]\d+\.\d+) V", re.MULTILINE)


def emulator_states(output: str) -> list[tuple[str, str, float]]:
    """(state, fault, D/A volts) of each status line the emulator printed (one a second and
    one on every change of state)."""
    return [(m["state"], m["fault"], float(m["u"])) for m in STATUS_LINE.finditer(output)]


def write_rig(path: Path, name: str, body: str) -> Path:
    """A rig profile on vcan0; `body` holds the other tables (both CLIs read the same file)."""
    path.write_text(f'name = "{name}"\n{BUS}{body}')
    return path


def read_summary(run_dir: Path, host: Node) -> dict[str, Any]:
    path = run_dir / "summary.json"
    if not path.is_file():
        pytest.fail(f"no summary.json in {run_dir}: {host.describe()}", pytrace=False)
    return json.loads(path.read_text())


# ------------------------------------------------------------------------------ a third node


class Listener:
    """A node in the test process: receives the given ids (kernel filter) in a thread, in order.

    The socket's receive buffer is enlarged: a replay sends thousands of frames and this
    thread shares two slow virtual CPUs with the sender.
    """

    def __init__(self, ids: list[int]) -> None:
        filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
        self.bus = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=filters)
        sock = self.bus.socket
        try:  # root may exceed net.core.rmem_max (SO_RCVBUFFORCE); others get up to it
            sock.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 1 << 23)
        except OSError:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
        self.frames: list[can.Message] = []
        self._changed = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, name="listener", daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is not None:
                with self._changed:
                    self.frames.append(msg)
                    self._changed.notify_all()

    def wait_for(self, predicate: Callable[[can.Message], bool], start: int = 0,
                 timeout: float = WAIT_S, while_: Callable[[], bool] | None = None) -> int | None:
        """Index of the first frame at or after `start` that satisfies `predicate`, or None
        when `timeout` passes (or `while_` turns False) first."""
        deadline = time.monotonic() + timeout
        i = start
        with self._changed:
            while True:
                while i < len(self.frames):
                    if predicate(self.frames[i]):
                        return i
                    i += 1
                if time.monotonic() > deadline or (while_ is not None and not while_()):
                    return None
                self._changed.wait(0.2)

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.shutdown()

    def __enter__(self) -> Listener:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def decoded(msg: can.Message) -> dict[str, float]:
    return protocol().codec_for(msg.arbitration_id).decode_dict(msg.data)


def is_status(msg: can.Message, state: str, fault: str) -> bool:
    p = protocol()
    if msg.arbitration_id != p.status.frame_id:
        return False
    values = decoded(msg)
    return (p.status.choice("State", values["State"]) == state
            and p.status.choice("FaultCode", values["FaultCode"]) == fault)


# ------------------------------------------------------------------------------ scenarios

_results: dict[str, Any] = {}


def _scenario(name: str, run: Callable[[], Any]) -> Any:
    """Run a scenario once per session; later tests get its result (or its failure) again."""
    if name not in _results:
        try:
            _results[name] = run()
        except BaseException as exc:
            _results[name] = exc
            raise
    result = _results[name]
    if isinstance(result, BaseException):
        raise result
    return result


@dataclass
class Outcome:
    """What a scenario left behind for the tests to look at."""

    work: Path
    rig: Path
    run_dir: Path
    host_rc: int | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    emulator_output: str = ""
    emulator_rc: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def lockstep_experiment(work: Path, rig_body: str, emulator_args: list[str], run_args: list[str],
                        ) -> Outcome:
    """Emulator (lockstep) + one `rig run --lockstep` on vcan0, both to the end."""
    rig = write_rig(work / "rig.toml", work.name, rig_body)
    outcome = Outcome(work, rig, work / "run")
    emulator = start_emulator(work, "--lockstep", "--channel", CHANNEL,
                              "--interface", "socketcan", *emulator_args)
    try:
        host = Node("host", ["run", "--lockstep", "--rig", str(rig), "--no-dashboard",
                             "--out", str(outcome.run_dir), *run_args], work)
        outcome.host_rc = host.finish(RUN_TIMEOUT_S)
        outcome.summary = read_summary(outcome.run_dir, host)
        outcome.extra["host"] = host.describe()
    finally:
        outcome.emulator_rc = emulator.stop()
        outcome.emulator_output = emulator.output()
        outcome.extra["emulator"] = emulator.describe()
    return outcome


@pytest.fixture
def clean_run(tmp_path_factory: pytest.TempPathFactory) -> Outcome:
    """A complete 2 s lockstep experiment with the recorder, against a fresh emulator.

    The emulator gets no rig file (defaults, as an operator would start it); the host's rig
    allows 5 s per feedback, far beyond what a slow VM needs, so no feedback can be missed.
    """
    return _scenario("clean", lambda: lockstep_experiment(
        tmp_path_factory.mktemp("clean"), "[cycle]\nlockstep_timeout_s = 5.0\n",
        [], ["--duration", "2"]))


# Lockstep over a bus waits lockstep_timeout_s for every feedback that never comes, so the
# fault scenarios use 1 s (still ~100x the VM's round trip) to keep their dropped frames cheap.
# Their faults start at emulator time 0.8 s: after the 0.3 s pre-roll, inside the enabled run.
FAULT_CYCLE = "[cycle]\nlockstep_timeout_s = 1.0\n"


def fault_rig(limits: str, fault: str) -> str:
    return (f"{FAULT_CYCLE}[limits]\n{limits}\n"
            f'[emulator]\nmode = "lockstep"\nseed = 3\n[[emulator.faults]]\n{fault}\n')


@pytest.fixture
def dropped_feedback_run(tmp_path_factory: pytest.TempPathFactory) -> Outcome:
    """8 FEEDBACK frames in a row not sent; the host stops after more than 5 missing."""
    work = tmp_path_factory.mktemp("drop")
    body = fault_rig("feedback_missing_max = 5",
                     'kind = "drop_feedback"\nat_s = 0.8\ncount = 8')
    return _scenario("drop", lambda: lockstep_experiment(
        work, body, ["--rig", str(work / "rig.toml")], ["--duration", "1.5", "--no-record"]))


@pytest.fixture
def corrupted_crc_run(tmp_path_factory: pytest.TempPathFactory) -> Outcome:
    """4 FEEDBACK frames in a row with a bad CRC; the missing-feedback limit only indicates."""
    work = tmp_path_factory.mktemp("crc")
    body = fault_rig('feedback_missing_max = { value = 2, action = "indicate" }',
                     'kind = "corrupt_crc"\nat_s = 0.8\ncount = 4')
    return _scenario("crc", lambda: lockstep_experiment(
        work, body, ["--rig", str(work / "rig.toml")], ["--duration", "1.0", "--no-record"]))


# Real time on a VM that runs Python ~15x slower: a 10 ms period with deadlines the VM can meet
# most of the time once warm (a pre-roll of 5 s, up to 15 s, for the first answers in time:
# the first cycles of fresh processes are the slowest), and host limits that never stop the
# run (feedback is often late there; that is not what this scenario is about): the schema keeps
# the soft limits inside the stroke, so they only indicate (a piston that lags to its end stop
# on a starved VM read 0.125004 m and stopped the host before the kill). The emulator's
# watchdog is 20 s so that a host starved of CPU (`rig monitor` starting beside it in the VM
# while the machine under the VM is loaded: a 10.9 s stall was measured with a 1 s watchdog,
# which tripped before the kill) cannot trip it; the trip after the kill still comes well
# inside the listener's bound. Its error limit and plausibility limits are open so that no other
# fault can latch first (a real-time emulator that falls behind on a loaded VM loses frames:
# counter errors). The emulator integrates its plant in steps of 1 ms, not 0.1 ms: RK4 at 0.1 ms
# costs ~0.07 s of CPU per second of plant time on the host, ~1 s under TCG, so a real-time
# emulator in a VM that shares its CPUs falls behind the clock and never catches up (its
# console shows the same plant time for seconds, the host never gets a FEEDBACK in time); at
# 1 ms it needs a tenth of that, and the piston follows the 5 mm sine the same to 0.02 mm.
REALTIME_RIG = """\
[cycle]
period_s = 0.01
feedback_deadline_s = 0.008
command_deadline_s = 0.009
spin_s = 0.0005
policy = "skip"
max_consecutive_misses = 100000
max_misses_per_s = 100000
preroll_s = 5.0
[limits]
position_min_m = { value = -0.125, action = "indicate" }
position_max_m = { value = 0.125, action = "indicate" }
pressure_max_pa = { value = 2.6e7, action = "indicate" }
tracking_error_max_m = { value = 0.25, action = "indicate" }
feedback_missing_max = 100000
saturation_max_s = { value = 100.0, action = "indicate" }
oscillation = { value = 0.0035, action = "indicate" }
[conditioner]
heartbeat_timeout_s = 10.0
[emulator]
mode = "realtime"
plant = "paper"
seed = 2
watchdog_s = 20.0
error_limit = 100000
position_min_m = -1.0
position_max_m = 1.0
pressure_max_Pa = 1e8
plant_dt = 1e-3
"""
# A gentle loop for that period: proportional only (crossover ~1.5 rad/s, so the VM's delays of
# up to a few hundred ms cannot make it oscillate; kp = 100 did, end stop to end stop), an
# observer slow enough for 10 ms, a 5 mm sine: the piston stays near mid-stroke. 1200 s outlasts
# the scenario by far (the host is killed), yet costs the host little to set up: its start-up
# checks of the reference grow with the duration (3600 s took ~3.4 s on the host, ~50 s in
# the VM, on top of the imports).
REALTIME_EXPERIMENT = """\
name = "hold"
duration_s = 1200.0
[controller]
name = "pid"
gains = { kp = 10.0, ki = 0.0, kd = 0.0 }
[trajectory]
kind = "sine"
amplitude_m = 0.005
frequency_hz = 0.2
[observer]
bandwidth_hz = 5.0
"""


def realtime_kill(work: Path) -> Outcome:
    """Emulator and host in real time; `rig monitor` attached while the host is enabled; then
    the host is SIGKILLed and this process watches STATUS/FEEDBACK for the watchdog's work."""
    p = protocol()
    rig = write_rig(work / "rig.toml", "vcan-realtime", REALTIME_RIG)
    experiment = work / "hold.toml"
    experiment.write_text(REALTIME_EXPERIMENT)
    outcome = Outcome(work, rig, work / "run")
    ids = [p.status.frame_id, p.feedback.frame_id]
    with Listener(ids) as listener:
        emulator = start_emulator(work, "--rig", str(rig))
        host = None
        try:
            host = Node("host", ["run", str(experiment), "--rig", str(rig), "--no-dashboard",
                                 "--no-record", "--out", str(outcome.run_dir)], work)
            # Start-up, then a pre-roll of up to 15 s of real time: bounded by the host itself
            # (it exits when the pre-roll gives up), so the bound here can be generous.
            enabled = listener.wait_for(
                lambda m: m.arbitration_id == p.feedback.frame_id and decoded(m)["Enabled"] == 1,
                timeout=3 * WAIT_S, while_=lambda: host.alive)
            if enabled is None:
                pytest.fail(f"the conditioner was never enabled: {host.describe()}\n"
                            f"{emulator.describe()}", pytrace=False)
            monitor = Node("monitor", ["monitor", "--rig", str(rig), "--duration", "3", "--once"],
                           work)
            outcome.extra["monitor_rc"] = monitor.finish(2 * WAIT_S)  # start-up + 3 s
            outcome.extra["monitor_output"] = monitor.output()
            outcome.extra["host_alive_at_kill"] = host.alive
            outcome.extra["host"] = host.describe()
            kill_index = len(listener.frames)
            statuses = [m for m in listener.frames if m.arbitration_id == p.status.frame_id]
            outcome.extra["status_before_kill"] = decoded(statuses[-1]) if statuses else None
            host.stop(signal.SIGKILL)
            outcome.host_rc = host.proc.returncode
            tripped = listener.wait_for(lambda m: is_status(m, "FAULT", "WATCHDOG"), kill_index)
            outcome.extra["tripped_status"] = (
                decoded(listener.frames[tripped]) if tripped is not None else None)
            # FEEDBACK only answers a SYNC: send one, as a host would, and read the bits.
            feedbacks = [m for m in listener.frames if m.arbitration_id == p.feedback.frame_id]
            counter = (int(decoded(feedbacks[-1])["Counter"]) + 1) % COUNTER_MODULO
            start = len(listener.frames)
            listener.send(can.Message(arbitration_id=p.sync.frame_id, is_extended_id=False,
                                      data=p.sync.encode(counter)))
            answer = listener.wait_for(
                lambda m: m.arbitration_id == p.feedback.frame_id
                and decoded(m)["Counter"] == counter, start)
            outcome.extra["feedback_after"] = (
                decoded(listener.frames[answer]) if answer is not None else None)
            # Its console polls the state every 0.1 s: let it print the change before the stop.
            emulator.wait_output("fault WATCHDOG")
        finally:
            if host is not None:
                host.kill()
            outcome.emulator_rc = emulator.stop()
            outcome.emulator_output = emulator.output()
            outcome.extra["emulator"] = emulator.describe()
    return outcome


@pytest.fixture
def killed_host(tmp_path_factory: pytest.TempPathFactory) -> Outcome:
    return _scenario("realtime", lambda: realtime_kill(tmp_path_factory.mktemp("realtime")))


# ------------------------------------------------------------------------------ the tests


def test_complete_lockstep_experiment(clean_run: Outcome) -> None:
    s = clean_run.summary
    period = load_rig(clean_run.rig).cycle.period_s
    assert clean_run.host_rc == EXIT_OK, clean_run.extra["host"]
    assert s["exit"] == "completed"
    assert s["mode"] == "lockstep"
    assert s["bus"] == f"socketcan:{CHANNEL}"
    assert s["cycles"] == round(2.0 / period)
    assert s["timing"]["feedback_missing"] == 0
    counters = s["bus_counters"]
    for key in ("crc_errors", "counter_errors", "dlc_errors", "stale_feedback", "tx_errors"):
        assert counters[key] == 0, (key, counters)
    # The paper's sine (60 mm, 1 Hz) under ABSMC on the bench plant: M_e ~0.24 mm here.
    assert 0.0 < s["metrics"]["M_e_mm"] < 1.0
    cond = s["conditioner"]
    assert cond["heartbeats"] > 0 and cond["protocol_version"] == 2 and cond["firmware"] == "1.0"
    # The last STATUS the host read: during the run, or one of the safe stop's few cycles.
    assert cond["state"] in ("ENABLED", "DISABLED") and cond["fault"] == "NONE", cond
    assert cond["watchdog_trips"] == 0
    assert (cond["crc_errors_seen"], cond["counter_errors_seen"]) == (0, 0)
    safety = s["safety"]
    assert safety == {"stop_reason": None, "stop_kind": None, "trips": [], "stop_signal": None,
                      "oscillation_peak_m": safety["oscillation_peak_m"], "near_misses": []}
    assert 0.0 <= safety["oscillation_peak_m"] < 0.5 * LimitSettings().oscillation.value
    assert s["recording"]["cycles_recorded"] == s["cycles"]
    # The other process's own account agrees with the host's: every SYNC the host logged
    # arrived, every COMMAND in its cycle, nothing corrupted, no fault.
    tally = emulator_tally(clean_run)
    assert clean_run.emulator_rc == 0
    sync_id = protocol().sync.frame_id
    with can.LogReader(clean_run.run_dir / "frames.log") as reader:
        syncs_logged = sum(1 for m in reader if m.arbitration_id == sync_id and not m.is_rx)
    assert tally["syncs"] == tally["commands"] == syncs_logged > s["cycles"]
    assert (tally["crc_errors"], tally["counter_errors"], tally["late_commands"]) == (0, 0, 0)
    assert (tally["watchdog_trips"], tally["faults"]) == (0, "none")
    states = emulator_states(clean_run.emulator_output)
    assert ("ENABLED", "NONE") in [(st, f) for st, f, _ in states]
    assert states[-1] == ("DISABLED", "NONE", 0.0)  # left by the safe stop: disabled at 0 V


def test_dropped_feedback_stops_the_run(dropped_feedback_run: Outcome) -> None:
    s = dropped_feedback_run.summary
    assert dropped_feedback_run.host_rc == EXIT_STOPPED, dropped_feedback_run.extra["host"]
    assert s["exit"].startswith("stopped: feedback missing (periods): 6 beyond 5 at t="), s["exit"]
    trips = s["safety"]["trips"]
    assert [(t["name"], t["value"], t["limit"], t["action"]) for t in trips] == [
        ("feedback missing (periods)", 6, 5, "stop")]
    assert s["timing"]["feedback_missing"] >= 6
    assert s["cycles"] < round(1.5 / 1e-3)  # stopped before the end
    assert s["bus_counters"]["crc_errors"] == 0  # dropped, not corrupted
    # The host stopped in order (0 V, disabled): the conditioner never needed its watchdog.
    tally = emulator_tally(dropped_feedback_run)
    assert (tally["watchdog_trips"], tally["faults"]) == (0, "none")
    assert dropped_feedback_run.emulator_rc == 0
    assert emulator_states(dropped_feedback_run.emulator_output)[-1] == ("DISABLED", "NONE", 0.0)


def test_corrupted_crc_counted_and_indicated(corrupted_crc_run: Outcome) -> None:
    s = corrupted_crc_run.summary
    assert corrupted_crc_run.host_rc == EXIT_OK, corrupted_crc_run.extra["host"]
    assert s["exit"] == "completed"
    assert s["cycles"] == round(1.0 / 1e-3)
    assert s["bus_counters"]["crc_errors"] == 4
    assert s["timing"]["feedback_missing"] >= 4  # a frame with a bad CRC is no feedback
    assert s["safety"]["stop_reason"] is None
    trips = s["safety"]["trips"]
    assert [(t["name"], t["value"], t["limit"], t["action"]) for t in trips] == [
        ("feedback missing (periods)", 3, 2, "indicate")]
    tally = emulator_tally(corrupted_crc_run)
    assert corrupted_crc_run.emulator_rc == 0
    assert (tally["crc_errors"], tally["watchdog_trips"], tally["faults"]) == (0, 0, "none")


def test_watchdog_after_host_killed(killed_host: Outcome) -> None:
    x = killed_host.extra
    assert x["host_alive_at_kill"], x["host"]
    assert killed_host.host_rc == -signal.SIGKILL
    before = x["status_before_kill"]
    p = protocol()
    assert before is not None
    assert p.status.choice("State", before["State"]) == "ENABLED"
    assert p.status.choice("FaultCode", before["FaultCode"]) == "NONE"
    tripped = x["tripped_status"]
    assert tripped is not None, f"no STATUS FAULT/WATCHDOG after the kill\n{x['host']}"
    assert tripped["WatchdogTrips"] == before["WatchdogTrips"] + 1
    fb = x["feedback_after"]
    assert fb is not None, "no FEEDBACK answered the listener's SYNC"
    assert (fb["Enabled"], fb["Fault"], fb["WatchdogTripped"], fb["EStop"]) == (0, 1, 1, 0)
    # The emulator's own account: a status line in FAULT/WATCHDOG with the D/A at 0 V, and
    # the trip in its final tally.
    out = killed_host.emulator_output
    states = emulator_states(out)
    assert ("ENABLED", "NONE") in [(st, f) for st, f, _ in states], out[-1500:]
    tripped_lines = [u for st, f, u in states if (st, f) == ("FAULT", "WATCHDOG")]
    assert tripped_lines and all(u == 0.0 for u in tripped_lines), out[-1500:]
    assert states[-1][:2] == ("FAULT", "WATCHDOG")  # latched until someone clears it
    tally = emulator_tally(killed_host)
    assert killed_host.emulator_rc == 0
    assert tally["watchdog_trips"] == 1
    assert re.fullmatch(r"WATCHDOG@\d+\.\d+s", tally["faults"]), tally["faults"]


def monitor_counts(output: str) -> dict[str, int]:
    """The `frames seen` table of `rig monitor --once`: message name -> count."""
    assert "frames seen" in output, output[-1500:]
    table = output[output.rindex("frames seen"):]
    return {m[1]: int(m[2]) for m in re.finditer(r"^\W*([A-Z_]+)\W+(\d+)\W*$", table, re.M)}


def test_monitor_sees_live_traffic(killed_host: Outcome) -> None:
    x = killed_host.extra
    assert x["monitor_rc"] == 0, x["monitor_output"][-1500:]
    counts = monitor_counts(x["monitor_output"])
    for name in ("SYNC", "FEEDBACK", "COMMAND", "STATUS", "AUX"):
        assert counts.get(name, 0) > 0, (name, counts)


def test_replay_puts_the_recorded_commands_back(clean_run: Outcome, tmp_path: Path) -> None:
    command_id = protocol().command.frame_id
    with can.LogReader(clean_run.run_dir / "frames.log") as reader:
        logged = list(reader)
    recorded = [bytes(m.data) for m in logged if m.arbitration_id == command_id and not m.is_rx]
    assert len(recorded) == emulator_tally(clean_run)["commands"]
    with Listener([command_id]) as listener:
        replay = Node("replay", ["replay", str(clean_run.run_dir), "--rig", str(clean_run.rig),
                                 "--speed", "4"], tmp_path)
        assert replay.finish(RUN_TIMEOUT_S) == 0, replay.describe()
        listener.wait_for(lambda m: True, len(recorded) - 1)  # still in flight
        got = [bytes(m.data) for m in listener.frames]
    assert len(got) == len(recorded)
    assert got == recorded
    assert f"rig replay: {len(logged)} frames from" in replay.output()
