"""No traceback from any command, and signals at any moment end cleanly (issue 14, deliverable 6).

Signals are sent to real `rig` processes at the moments the issue found fragile (while rig's
modules import, while the recorder starts, while recording); what is asserted is the outcome:
a documented exit status, no traceback from any process, the valve's last frames at 0 V
disabled, and no shared-memory segment of the process left in /dev/shm.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
import time
from functools import partial
from pathlib import Path

import can
import cantools
import pytest

from rig.cli import EXIT_INTERNAL, main
from rig.protocol import default_dbc_path
from rig.record.segment import PREFIX
from test_faults_support import realtime_rig_toml

SHM = Path("/dev/shm")
needs_shm = pytest.mark.skipif(not SHM.is_dir(), reason="needs /dev/shm")


@pytest.fixture
def rig_file(tmp_path, channel) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(realtime_rig_toml("lifecycle", channel))
    return path


def segments_of(pid: int) -> list[str]:
    """The shared-memory segments process `pid` created (rig names them rig<pid>_...)."""
    return sorted(p.name for p in SHM.glob(f"{PREFIX}{pid}_*"))


def no_segments_left(pid: int, wait_s: float = 10.0) -> list[str]:
    """Segments of `pid` still there after `wait_s` (a killed process's resource tracker
    removes them once it sees the process gone; a clean exit leaves none at all)."""
    deadline = time.monotonic() + wait_s
    while segments_of(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return segments_of(pid)


# `rig` with SIGINT at its default, as from a terminal: a test run started as a shell's
# background job has SIGINT ignored, the children would inherit that, and rig (rightly) keeps
# a signal its starter ignores ignored, so the SIGINT tests would see no SIGINT at all.
_DEFAULT_SIGINT = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
                   "os.execv(sys.executable, [sys.executable, '-m', 'rig.cli', *sys.argv[1:]])")


def rig_process(*argv: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-c", _DEFAULT_SIGINT, *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            **kw)


def last_commands(log: Path) -> list[dict]:
    db = cantools.database.load_file(str(default_dbc_path()))
    command = db.get_message_by_name("COMMAND")
    with can.LogReader(str(log)) as reader:
        return [command.decode(m.data) for m in reader if m.arbitration_id == command.frame_id]


def _loaded(pid: int, needle: str) -> bool:
    try:
        return needle in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _wait_for(moment: str, proc: subprocess.Popen, out: Path) -> None:
    """Return at `moment` of the run's start-up (or when the process has ended)."""
    conditions = {
        # numpy is first imported by the run command's modules, inside main().
        "importing": lambda: _loaded(proc.pid, "_multiarray_umath"),
        # The run folder is made just before the rings, the bus and the recorder's start.
        "recorder starting": lambda: out.exists(),
        "recording": lambda: (out / "cycles.npy").exists(),
    }
    deadline = time.monotonic() + 60
    while not conditions[moment]() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)


@needs_shm
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("moment", ["importing", "recorder starting", "recording"])
def test_a_signal_at_any_moment_of_start_up_ends_cleanly(tmp_path, rig_file, sig, moment):
    out = tmp_path / "run"
    proc = rig_process("run", "--rig", str(rig_file), "--lockstep", "--no-dashboard", "--quiet",
                       "--duration", "60", "--out", str(out), start_new_session=True)
    try:
        _wait_for(moment, proc, out)
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)  # Ctrl-C: the whole group, helpers included
        else:
            proc.send_signal(sig)  # kill PID
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in err and "leaked" not in err, err
    # Before the run began: "rig: interrupted (SIG...)", 128 + signum; once it has: the safe
    # stop and its summary, exit 1.
    assert proc.returncode in (1, 128 + sig), (proc.returncode, err)
    if proc.returncode == 128 + sig:
        assert err.strip() == f"rig: interrupted ({sig.name})"
    else:
        summary = json.loads((out / "summary.json").read_text())
        assert summary["exit"] == f"stopped: {sig.name} received"
        assert summary["recording"]["recorder_exit"] == 0
        if (out / "frames.log").exists():
            tail = last_commands(out / "frames.log")[-3:]
            assert all(c["ValveVoltage"] == 0 and c["Enable"] == 0 for c in tail)
    assert no_segments_left(proc.pid, wait_s=0.0) == []


@needs_shm
def test_sigkill_leaves_no_segment_for_long(tmp_path, rig_file):
    out = tmp_path / "run"
    proc = rig_process("run", "--rig", str(rig_file), "--lockstep", "--no-dashboard", "--quiet",
                       "--duration", "60", "--out", str(out))
    try:
        _wait_for("recording", proc, out)
        assert segments_of(proc.pid)  # the rings exist under the process's name
        proc.kill()
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert no_segments_left(proc.pid) == []


@needs_shm
def test_a_file_size_limit_below_the_rings_is_one_line_and_leaves_nothing(tmp_path, rig_file):
    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, 1 << 20))

    proc = rig_process("run", "--rig", str(rig_file), "--lockstep", "--no-dashboard",
                       "--duration", "0.3", "--out", str(tmp_path / "run"),
                       preexec_fn=small_files)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rig: error: shared memory:"), err
    assert "ulimit -f" in lines[0]
    assert segments_of(proc.pid) == []


SEND_RAISES = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    from rig.config import load_rig, parse_experiment
    from rig.host.run import RunRequest, run_experiment

    class Raising:
        '''A bus whose send raises what no driver expects once the run is under way (what
        an extra signal in COMMAND did to the fast codec).'''
        def __init__(self, bus):
            self.bus, self.sent = bus, 0
        def send(self, msg, timeout=None):
            self.sent += 1
            if self.sent > 400 and msg.arbitration_id == 0x12:
                raise TypeError("encode() takes 4 positional arguments but 5 were given")
            return self.bus.send(msg, timeout)
        def __getattr__(self, name):
            return getattr(self.bus, name)

    out = Path(sys.argv[2])
    exp = parse_experiment({"name": "raise", "duration_s": 5.0}, "<test>")
    summary = run_experiment(RunRequest(rig=load_rig(sys.argv[1]), experiment=exp,
                                        lockstep=True, out_dir=out, quiet=True,
                                        bus_wrapper=Raising))
    print(json.dumps(summary["exit"]))
""")


def test_a_driver_that_raises_in_the_cycle_and_the_safe_stop_still_ends(tmp_path, rig_file):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-c", SEND_RAISES, str(rig_file), str(out)],
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit"].startswith("stopped: TypeError in the cycle")
    assert any(p.startswith("safe stop failed: TypeError") for p in summary["stop_problems"])
    assert summary["recording"]["recorder_exit"] == 0  # joined, not left hanging
    assert "Traceback" in (out / "traceback.txt").read_text()
    assert summary["traceback_file"] == str(out / "traceback.txt")


def _one_line_naming_a_file(err: str) -> Path:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("rig: internal error: ")
    return Path(lines[0].rsplit("traceback saved in ", 1)[1].split(")")[0].split(";")[0])


def test_an_unexpected_exception_is_one_line_naming_the_saved_traceback(tmp_path):
    script = ("import sys, rig.commands.report as r\n"
              "def boom(run_dir):\n    raise RuntimeError('injected\\nover two lines')\n"
              "r.write_report = boom\n"
              "from rig.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state")}
    done = subprocess.run([sys.executable, "-c", script, "report", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, env=env)
    assert done.returncode == EXIT_INTERNAL
    path = _one_line_naming_a_file(done.stderr)
    assert "RuntimeError: injected over two lines" in done.stderr
    assert path.parent == tmp_path / "state" / "rig"
    text = path.read_text()
    assert text.startswith("Traceback") and "RuntimeError: injected" in text


def test_an_exception_in_the_cycle_stops_safely_and_names_its_traceback(tmp_path, capsys,
                                                                        rig_file, monkeypatch):
    from rig.host import cycle

    def broken(self, *args, **kwargs):
        raise ZeroDivisionError("injected into the cycle")

    monkeypatch.setattr(cycle.Cycle, "run", broken)
    out = tmp_path / "run"
    code = main(["run", "--rig", str(rig_file), "--lockstep", "--no-dashboard", "--quiet",
                 "--duration", "0.3", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == EXIT_INTERNAL
    assert _one_line_naming_a_file(err) == out / "traceback.txt"
    assert "ZeroDivisionError: injected" in (out / "traceback.txt").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exception"] == "ZeroDivisionError: injected into the cycle"
    tail = last_commands(out / "frames.log")[-3:]
    assert all(c["ValveVoltage"] == 0 and c["Enable"] == 0 for c in tail)


# ---------------------------------------------------------------- rig report's failures
@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("recorded")
    rig = tmp / "rig.toml"
    rig.write_text(realtime_rig_toml("lifecycle", f"rig-lifecycle-{os.getpid()}"))
    out = tmp / "run"
    assert main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--quiet",
                 "--duration", "0.5", "--out", str(out)]) == 0
    return out


def _report(capsys, path: Path) -> tuple[int, list[str]]:
    code = main(["report", str(path)])
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("case", ["missing", "empty", "a file", "compare folder",
                                  "header cut", "data cut"])
def test_report_on_what_is_not_a_whole_run_is_one_line(tmp_path, capsys, recorded, case):
    target = tmp_path / "target"
    if case == "empty":
        target.mkdir()
    elif case == "a file":
        target.write_text("x")
    elif case == "compare folder":
        (target / "runs").mkdir(parents=True)
        (target / "compare.json").write_text("{}")
    elif case in ("header cut", "data cut"):
        target.mkdir()
        data = (recorded / "cycles.npy").read_bytes()
        cut = 100 if case == "header cut" else len(data) - 1000
        (target / "cycles.npy").write_bytes(data[:cut])
    code, lines = _report(capsys, target)
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith(f"rig: error: {target}"), lines


def test_report_without_matplotlib_says_what_to_install(capsys, recorded, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    code, lines = _report(capsys, recorded)
    assert code == 2
    assert lines == ["rig: error: rig report needs matplotlib: pip install 'rig[report]'"]


# ---------------------------------------------------------------- every other command
VIRTUAL = 'name = "v"\n[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
COMMANDS = {
    "emulate": ["emulate", "--rig", "{rig}"],
    "monitor": ["monitor", "--rig", "{rig}"],
    "check": ["check", "--seconds", "30"],
    "goto": ["goto", "10", "--hold", "30", "--out", "{tmp}/goto"],
    "config": ["config"],
}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_ends_on_a_signal_without_a_traceback(tmp_path, channel, command, sig):
    rig = tmp_path / "rig.toml"
    rig.write_text(VIRTUAL.format(channel=channel))
    argv = [a.format(rig=rig, tmp=tmp_path) for a in COMMANDS[command]]
    proc = rig_process(*argv, start_new_session=True, cwd=tmp_path)
    try:
        _wait_for("importing", proc, tmp_path)
        time.sleep(0.5)  # somewhere in the command's work (or already done: config)
        if proc.poll() is None:
            os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Traceback" not in err, err
    # 0: done before the signal, or `rig emulate`'s normal end; 1: a move stopped safely.
    assert proc.returncode in (0, 1, 128 + sig), (proc.returncode, err)
    if proc.returncode == 128 + sig:
        assert err.strip().splitlines()[-1] == f"rig: interrupted ({sig.name})"
    assert no_segments_left(proc.pid, wait_s=0.0) == []


@needs_shm
def test_ctrl_c_ends_rig_compare_and_its_workers(tmp_path):
    out = tmp_path / "study"
    proc = rig_process("compare", "--quick", "--jobs", "2", "--out", str(out),
                       start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while (not list(out.glob("runs/*/cycles.npy")) and proc.poll() is None
               and time.monotonic() < deadline):
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Traceback" not in err, err
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "rig: interrupted (SIGINT)"
    assert not (out / "compare.json").exists()
    # No worker of the study is left running (a zombie waiting for init to reap it may be).
    deadline = time.monotonic() + 10
    while _running_in_group(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _running_in_group(proc.pid) == []


def _spawned_workers(pid: int) -> list[int]:
    """The multiprocessing workers (spawn_main) among the children of process `pid`."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []
    workers = []
    for child in children:
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmdline:
            workers.append(int(child))
    return workers


def _sigint_blocked(pid: int) -> bool:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigBlk:"):
            return bool(int(line.split()[1], 16) & (1 << (signal.SIGINT - 1)))
    raise AssertionError(f"no SigBlk in /proc/{pid}/status")


def _tune_with_two_workers(tmp_path) -> subprocess.Popen:
    pytest.importorskip("optuna")
    return rig_process("tune", "--trials", "6", "--jobs", "2", "--out", str(tmp_path / "t"),
                       start_new_session=True)


def _await_workers(proc: subprocess.Popen) -> list[int]:
    """The pids of rig tune's two spawned workers, as soon as both exist."""
    deadline = time.monotonic() + 300
    while (len(workers := _spawned_workers(proc.pid)) < 2 and proc.poll() is None
           and time.monotonic() < deadline):
        time.sleep(0.01)
    assert len(workers) == 2, proc.communicate(timeout=60)
    return workers


def test_ctrl_c_as_rig_tune_starts_its_workers_is_one_line(tmp_path):
    # The workers are spawned after the shipped trial; one still importing died of the Ctrl-C
    # with a traceback. They start with SIGINT blocked, and the tune takes it and ends them.
    proc = _tune_with_two_workers(tmp_path)
    try:
        workers = _await_workers(proc)
        blocked = [_sigint_blocked(w) for w in workers]
        os.killpg(proc.pid, signal.SIGINT)  # while they import
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert blocked == [True, True]
    assert "Traceback" not in err, err
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "rig: interrupted (SIGINT)"
    deadline = time.monotonic() + 10
    while _running_in_group(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _running_in_group(proc.pid) == []


def test_sigterm_while_rig_tune_polls_its_workers_is_one_line(tmp_path):
    # The parent polls the study while the workers score; a SIGTERM raised inside that query
    # had SQLAlchemy log a traceback. It is noted there, and the tune ends the workers.
    proc = _tune_with_two_workers(tmp_path)
    try:
        _await_workers(proc)
        time.sleep(3.0)  # imported and scoring: the parent is in its poll loop
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Traceback" not in err, err
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1] == "rig: interrupted (SIGTERM)"
    deadline = time.monotonic() + 10
    while _running_in_group(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _running_in_group(proc.pid) == []


def _running_in_group(pgid: int) -> list[str]:
    ps = subprocess.run(["ps", "-o", "stat=,cmd=", "-g", str(pgid)], capture_output=True,
                        text=True, check=False).stdout.splitlines()
    return [line for line in ps if line.strip() and not line.strip().startswith("Z")]


def test_a_signal_inside_the_import_system_is_taken_again_just_after():
    """Raised in a module lock's weakref callback, Interrupted would be printed as "Exception
    ignored" with a traceback and dropped (CI, `rig check` on SIGTERM): it is deferred."""
    import types

    from rig import cli
    from rig.errors import Interrupted

    code = types.SimpleNamespace(co_filename="<frozen importlib._bootstrap>")
    previous = signal.getsignal(signal.SIGALRM), signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, cli._interrupt)  # the command's handler outside a run
        importing = types.SimpleNamespace(f_code=code, f_back=None)
        cli._interrupt(signal.SIGTERM, importing)  # no raise here
        signal.getsignal(signal.SIGALRM)(signal.SIGALRM, importing)  # still importing:
        assert signal.getitimer(signal.ITIMER_REAL)[0] > 0.0  # deferred once more, no raise
        with pytest.raises(Interrupted) as caught:
            signal.pause()  # the deferred signal, raised again to the handler in place
        assert caught.value.signum == signal.SIGTERM
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous[0])
        signal.signal(signal.SIGTERM, previous[1])


def test_an_interrupt_raised_where_python_drops_it_is_taken_again():
    """Raised in a weakref callback (whenever the collector runs), Interrupted is printed as
    "Exception ignored" and dropped: `rig tune --jobs 2` ran to its end after a Ctrl-C."""
    import weakref

    from rig import cli
    from rig.errors import Interrupted

    class Owner:
        pass

    previous = (signal.getsignal(signal.SIGALRM), signal.getsignal(signal.SIGINT),
                sys.unraisablehook)
    try:
        signal.signal(signal.SIGINT, cli._interrupt)  # the command's handler outside a run
        sys.unraisablehook = partial(cli._unraisable, previous[2])  # as main() installs it
        owner = Owner()
        ref = weakref.ref(owner, lambda _ref: cli._interrupt(signal.SIGINT, None))
        with pytest.raises(Interrupted) as caught:
            del owner  # the callback raises Interrupted, which Python drops ...
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:  # ... and the signal comes again here
                time.sleep(0.01)
        assert caught.value.signum == signal.SIGINT
        assert ref() is None
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous[0])
        signal.signal(signal.SIGINT, previous[1])
        sys.unraisablehook = previous[2]


def test_main_hands_other_unraisables_on_and_gives_its_caller_the_hook_back(tmp_path):
    """A program (or pytest) that embeds main() keeps its own hook, before and after, and an
    unraisable that is no Interrupted still reaches it."""
    import weakref

    from rig import cli

    class Owner:
        pass

    def dropped(_ref) -> None:
        raise RuntimeError("in a weakref callback")

    seen = []
    previous = sys.unraisablehook
    try:
        sys.unraisablehook = partial(cli._unraisable, seen.append)  # as main() chains it
        owner = Owner()
        ref = weakref.ref(owner, dropped)
        del owner
        assert ref() is None and [type(a.exc_value) for a in seen] == [RuntimeError]
        sys.unraisablehook = seen.append
        main(["runs", str(tmp_path)])
        assert sys.unraisablehook == seen.append
    finally:
        sys.unraisablehook = previous


def test_a_signal_in_code_a_module_import_runs_is_deferred_too():
    """CI: SIGINT landed in dataclasses' __set_name__ while chardet was imported (by
    python-can's import of asammdf); Python wrapped the Interrupted in a RuntimeError and
    `rig goto` ended as an internal error, exit 70. Any frame under an import defers."""
    import types

    from rig import cli

    importing = types.SimpleNamespace(
        f_code=types.SimpleNamespace(co_filename="<frozen importlib._bootstrap>"), f_back=None)
    inner = types.SimpleNamespace(
        f_code=types.SimpleNamespace(co_filename="/usr/lib/python3.11/dataclasses.py"),
        f_back=types.SimpleNamespace(
            f_code=types.SimpleNamespace(co_filename="chardet/pipeline/__init__.py"),
            f_back=importing))
    assert cli._in_import_system(inner)
    assert not cli._in_import_system(inner.f_back.f_back.f_back)
    assert not cli._in_import_system(types.SimpleNamespace(
        f_code=types.SimpleNamespace(co_filename="/x/rig/host/run.py"), f_back=None))
    previous = signal.getsignal(signal.SIGALRM)
    try:
        cli._interrupt(signal.SIGINT, inner)  # no raise: deferred
        assert signal.getitimer(signal.ITIMER_REAL)[0] > 0.0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _blocked_signals(queue) -> None:
    """In a helper: the signals its mask blocks, as it starts."""
    queue.put(sorted(int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, [])))


def test_a_sigint_pending_as_the_helpers_start_still_reaches_the_host():
    # Setting SIG_IGN while the helpers start (as the host did) flushed a SIGINT already
    # pending: a Ctrl-C in that moment was lost and the run went on (exit 0, no stop).
    from multiprocessing import resource_tracker

    from rig.host.run import sigint_blocked_for_children

    resource_tracker.ensure_running()  # started already, as in a run: its start unblocks SIGINT
    got: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: got.append(signum))
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        signal.raise_signal(signal.SIGINT)  # pending: it arrived just as the helpers start
        with sigint_blocked_for_children():
            pass
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
        assert got == [signal.SIGINT]
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
        signal.signal(signal.SIGINT, previous)


def test_a_helper_started_meanwhile_has_sigint_blocked_from_its_first_instruction():
    import multiprocessing

    from rig.host.run import sigint_blocked_for_children

    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    with sigint_blocked_for_children():
        helper = ctx.Process(target=_blocked_signals, args=(queue,))
        helper.start()
    assert int(signal.SIGINT) in queue.get(timeout=60)
    helper.join(timeout=60)
    assert int(signal.SIGINT) not in signal.pthread_sigmask(signal.SIG_BLOCK, [])


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_another_thread_takes_while_children_start_is_raised_after(signum):
    """A process-directed SIGINT can land in any thread that does not block it; Python then
    runs the handler in the main thread, which had raised inside a child's start (a tune
    worker died of its half-written task). Inside the block the handler only notes it, and a
    SIGTERM too; it is raised once the block ends, to the handler that was there, which is
    back."""
    import threading

    from rig.host.run import sigint_blocked_for_children

    calls: list[str] = []

    def handler(got, _frame):
        calls.append(f"handler {got}")

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with sigint_blocked_for_children():
            other = threading.Thread(target=os.kill, args=(os.getpid(), signum))
            other.start()
            other.join()
            for _ in range(1000):  # bytecodes enough for Python to run a pending handler
                pass
            calls.append("started")
        assert calls == ["started", f"handler {signum}"]
        assert all(signal.getsignal(s) is handler for s in previous)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
