"""`rig run` from the command line: bad input is one line and exit 2, signals end safely."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import pytest

from rig.cli import main
from rig.protocol import default_dbc_path

RIG = """
name = "cli-test"
[bus]
interface = "virtual"
channel = "{channel}"
[cycle]
max_consecutive_misses = 1000
max_misses_per_s = 1000
[limits]
# The test asserts the SIGINT path: a loaded shared machine must not stop the run first.
feedback_missing_max = 100000
tracking_error_max_m = 0.25  # the whole stroke
[emulator]
plant = "bench"
watchdog_s = 5.0
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def run_cli(capsys, *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    err = capsys.readouterr().err
    return code, err


@pytest.fixture
def rig_file(tmp_path, channel) -> Path:
    return write(tmp_path / "rig.toml", RIG.format(channel=channel))


@pytest.mark.parametrize(
    ("experiment", "needle"),
    [
        ('name = "x"\nduration_s = 1\n[trajectory]\nkind = "sine"\namplitde_m = 0.05\n',
         "amplitde_m"),
        ('name = "x"\nduration_s = -1\n', "duration_s"),
        ('name = "x"\n[controller]\nname = "lqr"\n', "controller.name"),
        ('name = "x"\n[trajectory]\nkind = "sine"\n[controller]\nname = "absmc"\n'
         '[controller.gains]\nfoo = 1.0\n', "foo"),
        ('name = "x"\nduration_s = [1\n', "malformed TOML"),
        ('name = "x"\nspeed = 3\n', "speed: unknown key"),
    ],
)
def test_bad_experiment_is_one_line_naming_file_and_key(tmp_path, capsys, rig_file,
                                                       experiment, needle):
    exp = write(tmp_path / "exp.toml", experiment)
    code, err = run_cli(capsys, "run", str(exp), "--rig", str(rig_file), "--no-dashboard")
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(exp) in lines[0] and needle in lines[0]
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("table", "replacement", "needle"),
    [
        ("[limits]\n", "[limits]\nu_max_v = 30.0\n", "u_max_v"),
        ("[limits]\n", "[limits]\nposition_min_m = 0.1\nposition_max_m = 0.05\n",
         "position_min_m"),
        ("[cycle]\n", "[cycle]\npolicy = \"retry\"\n", "cycle.policy"),
        ("[bus]\n", "[bus]\nbitrate = \"fast\"\n", "bus.bitrate"),
        ("[emulator]\n", "[emulator]\nwatchdog = 3\n", "watchdog"),
    ],
)
def test_bad_rig_profile_is_one_line(tmp_path, capsys, channel, table, replacement, needle):
    text = RIG.format(channel=channel).replace(table, replacement, 1)
    rig = write(tmp_path / "rig.toml", text)
    code, err = run_cli(capsys, "run", "--rig", str(rig), "--no-dashboard")
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert str(rig) in err and needle in err


def test_missing_files_and_unknown_options(tmp_path, capsys, rig_file):
    code, err = run_cli(capsys, "run", str(tmp_path / "nope.toml"), "--rig", str(rig_file))
    assert code == 2 and "nope.toml: no such file" in err
    with pytest.raises(SystemExit) as exc:
        main(["run", "--controller", "lqr"])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    with pytest.raises(SystemExit):
        main(["run", "--duration", "-3"])
    assert "--duration" in capsys.readouterr().err


def test_bus_that_cannot_be_opened(tmp_path, capsys):
    rig = write(tmp_path / "rig.toml",
                'name = "b"\n[bus]\ninterface = "socketcan"\nchannel = "nocan7"\n')
    code, err = run_cli(capsys, "run", "--rig", str(rig), "--no-dashboard", "--duration", "1")
    assert code == 2
    assert err.startswith(f"rig: error: {rig}: bus socketcan:nocan7: cannot open")
    assert len(err.strip().splitlines()) == 1


def test_nothing_reaches_the_bus_before_the_configuration_is_valid(tmp_path, capsys,
                                                                   rig_file, channel):
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        exp = write(tmp_path / "exp.toml", 'name = "x"\n[trajectory]\nkind = "spiral"\n')
        code, err = run_cli(capsys, "run", str(exp), "--rig", str(rig_file))
        assert code == 2 and "trajectory" in err
        assert listener.recv(timeout=0.2) is None
    finally:
        listener.shutdown()


def _frames(log: Path):
    db = cantools.database.load_file(str(default_dbc_path()))
    command = db.get_message_by_name("COMMAND")
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            if msg.arbitration_id == command.frame_id:
                yield command.decode(msg.data)


def test_sigint_in_a_subprocess_ends_at_zero_volts_with_a_summary(tmp_path, rig_file):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", "--rig", str(rig_file), "--duration", "30",
         "--no-dashboard", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 60
        while not (out / "cycles.npy").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err.decode()
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit"] == "stopped: SIGINT received"
    assert summary["cycles"] > 0
    assert summary["recording"]["cycles_recorded"] == summary["cycles"]
    commands = list(_frames(out / "frames.log"))
    assert any(c["Enable"] == 1 and c["ValveVoltage"] != 0 for c in commands)
    tail = commands[-3:]
    assert all(c["ValveVoltage"] == 0 and c["Enable"] == 0 for c in tail)


REALTIME = "[realtime]\nenabled = true\npriority = 10\ncpu = 0\nlock_memory = true\n"
# A subprocess: SCHED_FIFO and mlockall must not leak into the test process.
REPORT_POLICY = ("import os, sys, json; from rig.cli import main; rc = main(sys.argv[1:]); "
                 "print(json.dumps([rc, os.sched_getscheduler(0), "
                 "sorted(os.sched_getaffinity(0))]))")


def _run_reporting_policy(tmp_path, channel, *argv: str) -> tuple[dict, int, list[int]]:
    import json

    rig = write(tmp_path / "rig.toml", RIG.format(channel=channel) + REALTIME)
    out = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-c", REPORT_POLICY, "run", "--rig", str(rig), "--duration", "0.3",
         "--no-record", "--quiet", "--out", str(out), *argv],
        capture_output=True, text=True, timeout=120)
    rc, policy_after, cpus_after = json.loads(result.stdout.strip().splitlines()[-1])
    assert rc == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    return summary["realtime"], policy_after, cpus_after


def test_realtime_setup_is_applied_or_reported_and_undone(tmp_path, channel):
    report, policy_after, cpus_after = _run_reporting_policy(tmp_path, channel)
    asked = ("SCHED_FIFO priority 10", "CPU affinity 0", "mlockall", "garbage collector")
    for item in asked:
        assert any(line.startswith(item) or item in line
                   for line in report["applied"] + report["refused"]), item
    for line in report["refused"]:
        assert ":" in line  # each refusal says why
    assert policy_after == os.SCHED_OTHER
    assert len(cpus_after) == os.cpu_count()


def test_lockstep_runs_leave_the_realtime_setup_alone(tmp_path, channel):
    # A lockstep run never sleeps: at SCHED_FIFO it would hold a core until the kernel
    # throttled it. The profile asks for it; the run says it was skipped and why.
    report, policy_after, _ = _run_reporting_policy(tmp_path, channel, "--lockstep")
    assert report == {"applied": [], "refused": [], "enabled": True, "skipped": "lockstep"}
    assert policy_after == os.SCHED_OTHER
