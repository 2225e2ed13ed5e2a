"""`rig monitor` and `rig replay` on in-process buses."""

from __future__ import annotations

import io
import re
import threading

import can
import pytest
from rich.console import Console

from rig.commands.monitor import monitor
from rig.commands.replay import replay_run
from rig.config import parse_experiment, parse_rig
from rig.emulator.conditioner import Emulator
from rig.emulator.config import EmulatorConfig
from rig.errors import ConfigError
from rig.host.run import Run, RunRequest


def test_monitor_sees_a_run_started_elsewhere(tmp_path, channel):
    host_rig = parse_rig({"name": "h", "bus": {"interface": "virtual", "channel": channel},
                          "emulator": {"plant": "bench"}}, "<host>")
    # The monitor's own profile has no [emulator]: it only listens.
    watch_rig = parse_rig({"name": "w", "bus": {"interface": "virtual", "channel": channel}},
                          "<watch>")
    out = io.StringIO()
    console = Console(file=out, width=120, force_terminal=False)
    result: list[int] = []
    watcher = threading.Thread(
        target=lambda: result.append(monitor(watch_rig, duration_s=4.0, once=True,
                                             console=console)))
    watcher.start()
    exp = parse_experiment({"name": "sine", "duration_s": 2.0}, "<exp>")
    Run(RunRequest(rig=host_rig, experiment=exp, lockstep=False, out_dir=tmp_path / "r",
                   record=False, quiet=True)).execute()
    watcher.join(timeout=30)
    assert result == [0]
    counts = frame_counts(out.getvalue())
    for name in ("SYNC", "FEEDBACK", "COMMAND", "STATUS"):
        assert counts[name] > 0, name


def frame_counts(text: str) -> dict[str, int]:
    """The monitor's closing "frames seen" table as {message: count}."""
    rows = re.findall(r"^│ (\w+)\s+│\s+(\d+) │$", text, flags=re.MULTILINE)
    return {name: int(n) for name, n in rows}


def watch_an_idle_conditioner(channel: str, *faults: str) -> str:
    """What `rig monitor --once` shows over 0.5 s of a real-time emulator with no host (and
    `faults` injected); the monitor must exit 0."""
    emu_bus = can.Bus(interface="virtual", channel=channel)
    emulator = Emulator(emu_bus, EmulatorConfig(mode="realtime", plant="bench"))
    for kind in faults:
        emulator.inject(kind)
    emulator.start_thread()
    rig = parse_rig({"name": "w", "bus": {"interface": "virtual", "channel": channel}}, "<w>")
    out = io.StringIO()
    try:
        assert monitor(rig, duration_s=0.5, once=True,
                       console=Console(file=out, width=80, height=24)) == 0
    finally:
        emulator.stop()
        emu_bus.shutdown()
    return out.getvalue()


def test_monitor_decodes_an_idle_conditioner(channel):
    """No host on the bus: only the conditioner's STATUS, AUX and DIAG. The monitor shows its
    state, fault and heartbeat from them, and offers no key it does not act on."""
    text = watch_an_idle_conditioner(channel, "no_heartbeat")
    counts = frame_counts(text)
    assert counts["STATUS"] == 0 and counts["FEEDBACK"] == 0 and counts["AUX"] > 0
    assert "none seen" in text  # no STATUS yet: the heartbeat is missing, not "—"


def test_monitor_shows_the_conditioner_status(channel):
    text = watch_an_idle_conditioner(channel)
    assert frame_counts(text)["STATUS"] >= 2  # every 100 ms
    header = text.splitlines()[0]
    assert "MONITOR" in header and "conditioner DISABLED" in header
    assert re.search(r"state\s+DISABLED", text) and re.search(r"fault\s+NONE", text)
    age = float(re.search(r"heartbeat\s+([\d.]+) s ago", text).group(1))
    assert 0.0 <= age < 0.5
    assert "safe stop" not in text and "Ctrl-C: leave" in text


def test_monitor_on_a_silent_bus_says_so(channel):
    rig = parse_rig({"name": "w", "bus": {"interface": "virtual", "channel": channel}}, "<w>")
    out = io.StringIO()
    assert monitor(rig, duration_s=0.3, once=True, console=Console(file=out)) == 1


def test_replay_refuses_the_virtual_bus_and_missing_folders(tmp_path):
    with pytest.raises(ConfigError, match="no such run folder"):
        replay_run(tmp_path / "nope", None)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "frames.log").write_text("(0.0) vcan0 010#0045 R\n")
    with pytest.raises(ConfigError, match="virtual bus"):
        replay_run(run_dir, None, interface="virtual", channel="x")


def test_replay_sends_the_recorded_frames(tmp_path, channel, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "frames.log").write_text(
        "(1000.000000) rig 010#0045 T\n(1000.000100) rig 011#0102030405060708 R\n")
    # A udp_multicast-free way to reach a listener: python-can's virtual bus is per process,
    # so replay onto it through an explicit interface name shared with the listener.
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        from rig.record.replay import replay

        bus = can.Bus(interface="virtual", channel=channel)
        try:
            assert replay(run_dir, bus, speed=100.0) == 2
        finally:
            bus.shutdown()
        got = [listener.recv(1.0) for _ in range(2)]
        assert [m.arbitration_id for m in got] == [0x10, 0x11]
        assert bytes(got[1].data) == bytes(range(1, 9))
    finally:
        listener.shutdown()
