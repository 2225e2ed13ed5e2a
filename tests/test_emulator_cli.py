"""`rig emulate` (rig.emulator.main): start-up line, status lines, tally; one-line errors."""

from __future__ import annotations

import can
import pytest

from rig.emulator import main
from rig.protocol import load_protocol


def test_runs_for_a_duration_and_prints_a_tally(capsys):
    assert main(["--interface", "virtual", "--channel", "cli-a", "--duration", "0.3",
                 "--plant", "paper", "--seed", "4"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("rig emulate: bus virtual:cli-a, plant paper, mode realtime, seed 4")
    assert any(" DISABLED " in line and "fault NONE" in line for line in out[1:-1])
    assert out[-1].startswith("rig emulate: stopped after") and "faults: none" in out[-1]


def test_answers_a_host_while_running(tmp_path, capsys):
    """The emulator thread serves SYNCs from another bus end while main() runs."""
    import threading

    p = load_protocol()
    rig = tmp_path / "rig.toml"
    rig.write_text('[bus]\ninterface = "virtual"\nchannel = "cli-b"\n[emulator]\n'
                   'mode = "lockstep"\nseed = 2\n[[emulator.faults]]\nkind = "estop"\n',
                   encoding="utf-8")
    codes = []
    worker = threading.Thread(target=lambda: codes.append(main(["--rig", str(rig),
                                                                 "--duration", "0.5"])))
    worker.start()
    host = can.Bus(interface="virtual", channel="cli-b", receive_own_messages=False)
    try:
        got = None
        for _ in range(200):
            host.send(can.Message(arbitration_id=p.sync.frame_id, data=p.sync.encode(3),
                                  is_extended_id=False))
            msg = host.recv(0.05)
            while msg is not None and msg.arbitration_id != p.feedback.frame_id:
                msg = host.recv(0.05)
            if msg is not None:
                got = p.feedback.decode_dict(msg.data)
                break
    finally:
        worker.join(5)
        host.shutdown()
    assert codes == [0]
    assert got is not None and got["Counter"] == 3 and got["EStop"] == 1 and got["Fault"] == 1
    out = capsys.readouterr().out
    assert "mode lockstep, seed 2" in out and "ESTOP@0.000s" in out


def test_errors_are_one_line_with_status_2(tmp_path, capsys):
    cases = [
        ["--bogus"],
        ["--interface", "no-such-interface", "--channel", "x"],
        ["--interface", "virtual", "--plant", "nosuch"],
        ["--rig", str(tmp_path / "missing.toml")],
        ["--interface", "virtual", "--duration", "-1"],
    ]
    bad = tmp_path / "bad.toml"
    bad.write_text("[emulator]\nwatchdog = 1\n", encoding="utf-8")
    cases.append(["--rig", str(bad)])
    for argv in cases:
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("rig emulate: error: "), (argv, lines)
        assert "Traceback" not in captured.err


def test_rig_emulate_takes_its_options_first_and_after_a_double_dash(capsys):
    from rig.cli import main as rig_main

    for argv in (["emulate", "--lockstep", "--interface", "virtual", "--channel", "cli-a",
                  "--duration", "0.05"],
                 ["emulate", "--", "--lockstep", "--interface", "virtual", "--channel", "cli-b",
                  "--duration", "0.05"]):
        assert rig_main(argv) == 0
        out = capsys.readouterr().out
        assert "mode lockstep" in out and "stopped after" in out
    assert rig_main(["emulate", "--no-such-option"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--no-such-option" in err[0]


def _lock_calls(handler, *args) -> list[str]:
    """The C functions of lock objects `handler(*args)` calls (acquire, __enter__, ...)."""
    import sys
    import threading

    lock_types = (type(threading.Lock()), type(threading.RLock()))
    calls: list[str] = []

    def profile(frame, event, arg):
        if event == "c_call" and isinstance(getattr(arg, "__self__", None), lock_types):
            calls.append(arg.__qualname__)

    sys.setprofile(profile)
    try:
        handler(*args)
    finally:
        sys.setprofile(None)
    return calls


def test_the_stop_signal_handlers_take_no_lock():
    """A handler runs in the main thread between two bytecodes: one that takes a lock the main
    thread may hold at that moment (threading.Event.set in the console's Event.wait did)
    deadlocks, and the emulator hangs without its tally (the flaky vcan test)."""
    import signal
    import threading

    from rig.emulator.cli import _StopRequest

    event = threading.Event()
    assert _lock_calls(lambda *_: event.set(), signal.SIGTERM, None)  # the check can fail
    request = _StopRequest()
    previous = request.install()
    try:
        handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    finally:
        request.restore(previous)
    for signum, handler in handlers.items():
        assert _lock_calls(handler, signum, None) == [], signal.Signals(signum).name
    assert request.requested


def test_sigterm_and_sigint_end_with_the_tally_and_status_0(tmp_path):
    """`rig emulate` as its own process, stopped as the vcan tests and an operator stop it."""
    import signal
    import subprocess
    import sys
    import time

    for signum in (signal.SIGTERM, signal.SIGINT):
        out = tmp_path / f"{signum}.out"
        with open(out, "w") as f:
            proc = subprocess.Popen(
                [sys.executable, "-m", "rig.cli", "emulate", "--interface", "virtual",
                 "--channel", f"cli-sig-{signum}"], stdout=f, stderr=subprocess.PIPE,
                stdin=subprocess.DEVNULL, text=True)
        try:
            deadline = time.monotonic() + 60
            while "rig emulate: bus" not in out.read_text() and time.monotonic() < deadline:
                assert proc.poll() is None, proc.stderr.read()
                time.sleep(0.05)
            proc.send_signal(signum)
            _, err = proc.communicate(timeout=60)
        finally:
            proc.kill()
        assert proc.returncode == 0, err
        assert err == ""
        lines = out.read_text().splitlines()
        assert lines[-1].startswith("rig emulate: stopped after"), lines[-3:]


def load_text(name: str) -> str:
    """A shipped plant set's TOML text."""
    from importlib import resources

    return (resources.files("rig") / "data" / "plants" / f"{name}.toml").read_text("utf-8")


def _profile(tmp_path, channel, bus="", emulator=""):
    rig = tmp_path / "profiles" / "rig.toml"
    rig.parent.mkdir(exist_ok=True)
    rig.write_text(f'[bus]\ninterface = "virtual"\nchannel = "{channel}"\n{bus}'
                   f'[emulator]\nmode = "lockstep"\n{emulator}')
    return rig


def test_a_profile_is_read_as_rig_run_reads_it(tmp_path, channel, capsys, monkeypatch):
    # `rig emulate --rig` read [emulator] plant from the working folder, not the profile's
    # (as `rig run` does): "p.toml: no such file".
    plant = tmp_path / "profiles" / "p.toml"
    plant.parent.mkdir()
    plant.write_text(load_text("bench").replace('name = "bench"', 'name = "mine"'))
    monkeypatch.chdir(tmp_path)
    rig = _profile(tmp_path, channel, emulator='plant = "p.toml"\n')
    assert main(["--rig", str(rig.relative_to(tmp_path)), "--duration", "0.05"]) == 0
    assert ", plant mine, " in capsys.readouterr().out.splitlines()[0]


@pytest.mark.parametrize(("bus", "emulator", "where"), [
    # a misspelt channel put this node on vcan0, whatever the host's profile said
    ('chanel = "other"\n', "", "rig.toml: bus.chanel: unknown key"),
    # a step rig run refuses for the plant's 1000 Hz spool (RK4 unstable): accepted here
    ("", 'plant = "fast.toml"\nplant_dt = 0.001\n', "rig.toml: emulator.plant_dt: "),
    # refused only after the bus was opened
    ("", "y0 = 0.2\n", "rig.toml: emulator.y0: 0.2 m is outside"),
    ("", 'plant = "nosuch"\n', "rig.toml: emulator.plant: nosuch: no shipped plant"),
])
def test_what_rig_run_refuses_in_a_profile_is_refused_before_the_bus(
        tmp_path, channel, capsys, bus_spy, bus, emulator, where):
    (tmp_path / "profiles").mkdir()
    (tmp_path / "profiles" / "fast.toml").write_text(
        load_text("bench").replace("valve_bw_hz = 100.0", "valve_bw_hz = 1000.0"))
    rig = _profile(tmp_path, channel, bus, emulator)
    assert main(["--rig", str(rig), "--duration", "0.05"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"rig emulate: error: {rig.parent}/"), err
    assert where in err[0], err
    assert bus_spy == []


def test_a_signal_while_the_emulator_is_built_still_shuts_the_bus(channel, monkeypatch):
    # CI once sent rig emulate its SIGINT while the Emulator was being constructed, after the
    # bus had opened: the bus was never shut down (python-can's "VirtualBus was not properly
    # shut down" came after "rig: interrupted").
    import signal

    import rig.emulator.cli as cli
    from rig.errors import Interrupted

    opened: list[can.BusABC] = []
    real_bus = can.Bus

    def bus(**kwargs):
        opened.append(real_bus(**kwargs))
        return opened[-1]

    def interrupted(*args, **kwargs):
        raise Interrupted(signal.SIGINT)

    monkeypatch.setattr(cli.can, "Bus", bus)
    monkeypatch.setattr(cli, "Emulator", interrupted)
    with pytest.raises(Interrupted):
        main(["--interface", "virtual", "--channel", channel, "--duration", "0.1"])
    (made,) = opened
    assert made._is_shutdown
