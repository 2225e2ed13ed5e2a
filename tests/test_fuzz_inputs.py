"""A hostile user's inputs the schema fuzzers do not reach: what a file argument is, and paths.

Each case here was a hang, a wrong file or a silent acceptance on 180ffcf; now each is one line
`rig: error: ...`, exit 2, before python-can constructs a bus (`bus_spy`).
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from rig.cli import main

ROOT = Path(__file__).resolve().parent.parent
SINE = ROOT / "hil" / "experiments" / "sine.toml"
RUN = ("--lockstep", "--duration", "0.05", "--no-record", "--no-dashboard", "--quiet")


class _Hung(Exception):
    pass


@pytest.fixture
def no_hang():
    """A command that blocks (open() on a FIFO waits for a writer) fails the test after 20 s
    instead of hanging the suite; not a timing assertion."""
    def hung(_signum, _frame):
        raise _Hung("the command blocked")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


def _refused(capsys, argv: list[str]) -> str:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("rig"), (code, err)
    assert ": error: " in err[0] and "Traceback" not in err[0]
    return err[0]


@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "named.toml"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("where", ["experiment", "rig", "calibration", "dbc"])
def test_a_fifo_or_a_device_named_as_a_file_is_refused_without_reading_it(
        tmp_path, channel, capsys, bus_spy, no_hang, fifo, where):
    # open() on a FIFO with no writer blocked the command for good; /dev/null read as an empty
    # rig profile (every default, the bus of another node) and ran.
    for special, kind in ((fifo, "FIFO"), (Path("/dev/null"), "character device")):
        rig = tmp_path / "rig.toml"
        rig.write_text(f'[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
                       + (f'[protocol]\ndbc = "{special}"\n' if where == "dbc" else ""))
        argv = {"experiment": ["run", str(special), "--rig", str(rig)],
                "rig": ["run", str(SINE), "--rig", str(special)],
                "calibration": ["run", str(SINE), "--rig", str(rig), "--calibration",
                                str(special)],
                "dbc": ["run", str(SINE), "--rig", str(rig)]}[where]
        line = _refused(capsys, [*argv, *RUN, "--out", str(tmp_path / "run")])
        assert f"{special}: is a {kind}" in line, line
        assert bus_spy == []


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A short recorded lockstep run on the embedded rig."""
    out = tmp_path_factory.mktemp("recorded") / "run"
    assert main(["run", "--lockstep", "--duration", "0.2", "--no-dashboard", "--quiet",
                 "--out", str(out)]) == 0
    return out


SUMMARIES = {
    "not UTF-8": b"\xff\xfe{}",
    "a JSON list": b"[1, 2]",
    "cycles of another type": b'{"exit": "completed", "cycles": "many", "duration_s": 0.2}',
    "a FIFO": None,
}


@pytest.mark.parametrize(("command", "summary"), [
    *(("report", s) for s in SUMMARIES if s != "cycles of another type"),  # report shows it
    *(("identify", s) for s in SUMMARIES)])
def test_a_run_folders_summary_that_rig_did_not_write_is_one_line(
        recorded, tmp_path, capsys, no_hang, command, summary):
    # A run folder is input too: a FIFO named summary.json blocked `rig report` and
    # `rig identify --from-run`; invalid UTF-8 (report), a list or a wrongly typed value
    # (identify) were internal errors (exit 70).
    folder = tmp_path / "copy"
    folder.mkdir()
    for name in ("cycles.npy", "config.json"):
        (folder / name).write_bytes((recorded / name).read_bytes())
    path = folder / "summary.json"
    if SUMMARIES[summary] is None:
        os.mkfifo(path)
    else:
        path.write_bytes(SUMMARIES[summary])
    argv = {"report": ["report", str(folder)],
            "identify": ["identify", "--from-run", str(folder), "--quiet"]}[command]
    line = _refused(capsys, argv)
    assert str(path) in line, line


@pytest.mark.parametrize("argv", [
    # each of these ran as if the argument were not there (a run folder under runs/, the
    # default SQLite study, no JSON file written, the emulator on channel '')
    ["run", "sine", *RUN, "--out", ""],
    ["tune", "--quick", "--trials", "1", "--draws", "1", "--no-margins", "--storage", ""],
    ["tune", "--quick", "--trials", "1", "--model", ""],  # two lines: the bar, then '.'
    ["margins", "--steps", "1", "--json", ""],
    ["export", "RUN", "--format", "csv", "--out", ""],
    ["emulate", "--interface", "virtual", "--duration", "0.05", "--channel", ""],
])
def test_an_empty_argument_is_refused_not_taken_for_its_default(
        tmp_path, capsys, bus_spy, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    line = _refused(capsys, argv)
    assert "an empty value" in line, line
    assert bus_spy == []
    assert not any(tmp_path.iterdir())  # nothing written where the default would be


SHIPPED_DBC = (ROOT / "dbc" / "conditioner.dbc").read_text(encoding="cp1252")


@pytest.mark.parametrize(("old", "new", "key"), [
    # the codec refuses every command above 5 V: sent as 0 V, disabled, counted, no more
    ('[-24|24] "V"', '[-5|5] "V"', "limits.u_max_v: 24 V is beyond COMMAND.ValveVoltage"),
    # the position sensor ends at ±10 mm: the ±120 mm soft limits could never trip
    ("(4E-006,-0.131072) [-0.131072|0.131068]", "(4E-006,-0.131072) [-0.01|0.01]",
     "limits.position_min_m: -0.12 m is not inside FEEDBACK.Position"),
    # chamber A reads up to 10 bar: a 250 bar pressure limit could never trip
    ('(400,0) [0|26214000] "Pa" HOST\n SG_ PressureB', '(400,0) [0|1000000] "Pa" HOST\n SG_ '
     'PressureB', "limits.pressure_max_pa: 2.5e+07 Pa is beyond the pressure sensors' range"),
])
def test_a_limit_beyond_what_the_profiles_dbc_can_carry_is_refused(
        tmp_path, channel, capsys, bus_spy, old, new, key):
    # The limits were checked against the shipped DBC's ranges, whatever [protocol] dbc said,
    # and the position limits not at all: each of these ran ("completed").
    assert SHIPPED_DBC.count(old) == 1
    (tmp_path / "host.dbc").write_text(SHIPPED_DBC.replace(old, new), encoding="cp1252")
    rig = tmp_path / "rig.toml"
    rig.write_text(f'[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
                   '[protocol]\ndbc = "host.dbc"\n[emulator]\nplant = "bench"\n'
                   'mode = "lockstep"\ndbc = "host.dbc"\n')
    line = _refused(capsys, ["run", str(SINE), "--rig", str(rig), *RUN,
                             "--out", str(tmp_path / "run")])
    assert line.startswith(f"rig: error: {rig}: {key}") and "host.dbc" in line, line
    assert bus_spy == []


@pytest.mark.parametrize(("option", "reason"), [
    ("rx_queue_size = 2.5", "expected a whole number"),  # an int option took a float
    ("rx_queue_size = 3", "can deadlock"),  # the in-process rig hung, deaf to SIGTERM
])
def test_a_bus_option_that_would_hang_the_rig_is_refused(tmp_path, channel, capsys, bus_spy,
                                                         no_hang, option, reason):
    rig = tmp_path / "rig.toml"
    rig.write_text(f'[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
                   f'options = {{ {option} }}\n[emulator]\nmode = "lockstep"\n')
    line = _refused(capsys, ["run", str(SINE), "--rig", str(rig), *RUN,
                             "--out", str(tmp_path / "run")])
    assert f"{rig}: bus.options.rx_queue_size: " in line and reason in line, line
    assert bus_spy == []


def test_an_identification_stopped_in_its_first_cycle_says_so_in_one_line(tmp_path, capsys):
    # A window that excludes the piston's start ([20, 40] mm; the emulated piston starts at 0)
    # stops the run in its first cycle; the fit's set-up then took the derivative of one
    # sample: exit 70, "Shape of array too small to calculate a numerical gradient".
    text = (ROOT / "hil" / "experiments" / "identify.toml").read_text()
    for old, new in (("position_min_m = -0.04", "position_min_m = 0.02"),
                     ("amplitude_m = 0.015", "amplitude_m = 0.005\noffset_m = 0.03")):
        assert text.count(old) == 1
        text = text.replace(old, new)
    experiment = tmp_path / "window.toml"
    experiment.write_text(text)
    code = main(["identify", str(experiment), "--lockstep", "--no-dashboard", "--quiet",
                 "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1, (code, err)
    assert err[0].startswith("rig: error: ") and "nothing fitted" in err[0]
    assert "position below soft limit" in err[0]


def test_rig_runs_lists_a_summary_whose_start_has_no_utc_offset(recorded, tmp_path, capsys):
    # rig writes "started" with its offset; one without (another tool's, edited by hand)
    # could not be sorted among the others: exit 70, "can't compare offset-naive and
    # offset-aware datetimes".
    import json

    for name, started in (("aware", None), ("naive", "2026-01-02T03:04:05")):
        folder = tmp_path / "runs" / name
        folder.mkdir(parents=True)
        summary = json.loads((recorded / "summary.json").read_text())
        summary["started"] = started or summary["started"]
        (folder / "summary.json").write_text(json.dumps(summary))
    assert main(["runs", str(tmp_path / "runs")]) == 0
    out = capsys.readouterr().out
    assert "aware" in out and "naive" in out


def test_export_names_the_mf4_file_it_wrote(recorded, tmp_path, capsys):
    # asammdf writes `--out run.bin` as run.mf4; rig printed run.bin, a file that is not there.
    assert main(["export", str(recorded), "--format", "mf4", "--out",
                 str(tmp_path / "run.bin")]) == 0
    printed = Path(capsys.readouterr().out.strip())
    assert printed.is_file() and printed.suffix == ".mf4", printed
