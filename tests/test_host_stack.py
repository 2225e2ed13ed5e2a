"""The host stack (rig.host.stack.HostStack): built in one place, left with the safe stop.

Every command that talks to the conditioner enters the same HostStack, so these are the
guarantees each of them inherits: the safe stop (0 V, enable off) is the last frame sent
whatever the body did, nothing is opened when the input or the machine is refused, and the
benchmark times the very Cycle and Pacing that `rig run` runs.
"""

from __future__ import annotations

import errno
import os
import signal
import sys
from pathlib import Path

import can
import pytest

from rig.config import load_experiment, load_rig, parse_experiment, parse_rig
from rig.errors import ConfigError, RigError
from rig.host.embedded import EmbeddedRig
from rig.host.outcome import StopKind
from rig.host.pacing import Lockstep, RealTime
from rig.host.run import Run, RunRequest
from rig.host.stack import HostStack
from rig.protocol import load_protocol
from rig.record import Ring
from test_faults_support import execute, fault

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _rig(channel: str, **extra):
    return parse_rig({"name": "stack", "bus": {"interface": "virtual", "channel": channel},
                      "emulator": {"plant": "bench", "seed": 3}, **extra}, "<stack rig>")


def _embedded(rig, lockstep: bool = True) -> EmbeddedRig:
    return EmbeddedRig.from_profile(rig, parse_experiment({"name": "t"}, "<t>"), lockstep)


class Sent:
    """A frame tap that keeps every frame the host sent, decoded by the host's DBC."""

    def __init__(self) -> None:
        self.protocol = load_protocol()
        self.frames: list[tuple[str, dict]] = []

    def __call__(self, message: can.Message, is_rx: bool) -> None:
        if not is_rx:
            self.frames.append(self.protocol.decode_any(message.arbitration_id,
                                                        bytes(message.data)))


@pytest.mark.parametrize("lockstep", [True, False])
def test_the_safe_stop_is_the_last_frame_sent_even_when_the_body_raises(channel, lockstep):
    rig = _rig(channel)
    sent = Sent()
    with (pytest.raises(RuntimeError, match="the body failed"),
          HostStack(rig, lockstep=lockstep, embedded=_embedded(rig, lockstep), tap=sent) as host):
        host.scheduler.start()
        host.driver.send_sync()
        host.driver.send_command(5.0, True)  # energised when the body fails
        raise RuntimeError("the body failed")
    names = [name for name, _ in sent.frames]
    assert names[-1] == "COMMAND"
    last = sent.frames[-1][1]
    assert last["ValveVoltage"] == 0.0 and last["Enable"] == 0
    energised = max(i for i, (name, v) in enumerate(sent.frames)
                    if name == "COMMAND" and v["Enable"])
    after = sent.frames[energised + 1:]
    assert any(name == "COMMAND" for name, _ in after)
    assert all(v["Enable"] == 0 and v["ValveVoltage"] == 0.0
               for name, v in after if name == "COMMAND")


def test_a_safe_stop_already_sent_is_not_repeated_on_exit(channel):
    rig = _rig(channel)
    sent = Sent()
    with HostStack(rig, lockstep=True, embedded=_embedded(rig), tap=sent) as host:
        host.safe_stop()
        stopped = len(sent.frames)
    assert stopped > 0 and len(sent.frames) == stopped


def test_a_bad_request_opens_no_bus(channel, bus_spy, tmp_path):
    rig = _rig(channel)
    experiment = parse_experiment({"name": "bad", "trajectory": {
        "kind": "sine", "amplitude_m": 0.5, "frequency_hz": 1.0}}, "<bad>")
    with pytest.raises(ConfigError, match="soft limits"):
        Run(RunRequest(rig=rig, experiment=experiment, lockstep=True, out_dir=tmp_path / "r"))
    assert bus_spy == []


def test_rings_that_cannot_be_created_open_no_bus(channel, bus_spy, monkeypatch):
    def full(*_args, **_kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Ring, "create", full)
    rig = _rig(channel)
    with (pytest.raises(RigError, match=r"/dev/shm is full"),
          HostStack(rig, lockstep=True, embedded=_embedded(rig), rings=True)):
        pass
    assert bus_spy == []


def test_the_benchmark_runs_the_cycle_and_pacing_of_rig_run(monkeypatch, tmp_path):
    built = []
    original = HostStack.make_cycle

    def recorded(self, *args, **kwargs):
        cycle = original(self, *args, **kwargs)
        built.append((type(cycle), type(self.pacing), self.pacing.timeout_s,
                      cycle.publish is not None, self.control is not None))
        return cycle

    monkeypatch.setattr(HostStack, "make_cycle", recorded)
    rig, experiment = load_rig(None), load_experiment(None)
    summary = Run(RunRequest(rig=rig, experiment=experiment, lockstep=True, duration_s=0.05,
                             record=False, quiet=True, out_dir=tmp_path / "run")).execute()
    assert summary["exit"] == "completed"
    monkeypatch.syspath_prepend(str(TOOLS))
    from benchlib.stack import build

    bench = build(0.05)
    try:
        result, _wall = bench.run_cycles()
    finally:
        bench.close()
        sys.modules.pop("benchlib.stack", None)
    assert result.cycles == 50
    assert len(built) == 2 and built[0] == built[1]
    assert built[0][1] is Lockstep and built[0][2] == 0.0  # served in-process


def test_the_pacing_follows_the_mode(channel):
    rig = _rig(channel)
    with HostStack(rig, lockstep=False, embedded=_embedded(rig, False)) as host:
        assert type(host.pacing) is RealTime and not host.pacing.serve_on_send
    bus_rig = parse_rig({"name": "bus", "bus": {"interface": "virtual", "channel": channel}},
                        "<bus rig>")
    with HostStack(bus_rig, lockstep=True) as host:
        assert type(host.pacing) is Lockstep
        assert host.pacing.timeout_s == bus_rig.cycle.lockstep_timeout_s


def test_the_preroll_on_a_silent_bus_names_what_it_missed(channel):
    rig = parse_rig({"name": "silent", "bus": {"interface": "virtual", "channel": channel},
                     "cycle": {"lockstep_timeout_s": 0.001}}, "<silent rig>")
    with HostStack(rig, lockstep=True) as host:
        cycle = host.make_cycle(None, None, lambda y, a, b: (y, a, b))
        host.scheduler.start()
        stop = host.preroll(cycle)
    assert stop is not None and stop.kind is StopKind.PREROLL
    assert stop.text.startswith("no conditioner heartbeat")
    assert host.scheduler.cycle < 10  # cut short: nothing answered at all


def _sigint_after(run: Run, at: int):
    """The run's controller, asking the run to stop (as SIGINT would) in its step `at`."""
    inner, calls = run.controller, []

    class Interrupting:
        def __getattr__(self, name):
            return getattr(inner, name)

        def reset(self) -> None:
            inner.reset()

        def step(self, *args):
            calls.append(1)
            if len(calls) == at:
                os.kill(os.getpid(), signal.SIGINT)  # the run's handler is installed
            return inner.step(*args)

    return Interrupting()


def test_the_outcome_is_typed_and_the_summary_keeps_its_words(channel, tmp_path):
    rig = _rig(channel)
    experiment = parse_experiment({"name": "sine", "duration_s": 0.5}, "<sine>")
    run = Run(RunRequest(rig=rig, experiment=experiment, lockstep=True, record=False,
                         quiet=True, out_dir=tmp_path / "signal"))
    run.controller = _sigint_after(run, 20)
    summary = run.execute()
    assert run.outcome.reason.kind is StopKind.SIGNAL
    assert summary["exit"] == "stopped: SIGINT received" == run.outcome.exit
    assert summary["safety"]["stop_reason"] == "SIGINT received"
    assert summary["safety"]["stop_kind"] == "signal"
    assert summary["safety"]["stop_signal"] == signal.SIGINT == run.outcome.reason.signum
    done = Run(RunRequest(rig=rig, experiment=experiment, lockstep=True, duration_s=0.1,
                          record=False, quiet=True, out_dir=tmp_path / "done"))
    summary = done.execute()
    assert done.outcome.completed and summary["exit"] == "completed"
    assert summary["safety"]["stop_reason"] is None and summary["safety"]["stop_kind"] is None


def test_a_latched_fault_is_named_on_the_trip_that_stopped_the_run(tmp_path, channel):
    summary, run = execute(tmp_path, channel, [fault("supply_loss", duration_s=1.0)])
    reason = run.outcome.reason
    assert reason.kind is StopKind.CONDITIONER
    trip = summary["safety"]["trips"][-1]
    assert trip["name"] == "conditioner fault" and "SUPPLY_LOW latched" in trip["cause"]
    assert summary["safety"]["stop_reason"] == trip["cause"] == reason.text
    assert summary["safety"]["stop_kind"] == "conditioner"
