"""The frame contract end to end, through the command line.

- A bad DBC named by `[protocol] dbc` (the host's) or `[emulator] dbc` (the emulated
  conditioner's) is one line and exit 2, and python-can never constructs a bus.
- Host and emulator DBCs that differ by one factor (the contract mismatch of issue 14: the host
  sees ±62 mm while the piston swings ±124 mm) are refused before enabling: no COMMAND with
  Enable set ever reaches the bus, and the reason names both fingerprints and both files.
- The same non-shipped layout on both sides runs: the keys choose the DBC, the codec follows it.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from rig.cli import main
from rig.emulator import main as emulate_main
from rig.protocol import default_dbc_path, load_protocol
from rig.protocol.fingerprint import describe
from test_protocol_contract import BROKEN

SHIPPED = default_dbc_path().read_text()

RIG = """
name = "contract-test"
[bus]
interface = "virtual"
channel = "{channel}"
{protocol}
[emulator]
plant = "bench"
mode = "lockstep"
{emulator}
{limits}
"""


def _edit(old: str, new: str) -> str:
    assert SHIPPED.count(old) == 1, f"fixture edit no longer applies: {old!r}"
    return SHIPPED.replace(old, new)


POSITION_HALVED = _edit("(4E-006,-0.131072) [-0.131072|0.131068]",
                        "(2E-006,-0.065536) [-0.065536|0.065534]")
VALVE_X2 = _edit("(0.00075,0) [-24|24]", "(0.0015,0) [-24|24]")
VALVE_HALVED = _edit("(0.00075,0) [-24|24]", "(0.000375,0) [-12|12]")
# Limits the halved ranges above can carry (a soft limit beyond the position signal's range,
# or a u_max_v beyond the valve voltage's, is refused before the run).
HALVED_LIMITS = ("[limits]\nposition_min_m = -0.065\nposition_max_m = 0.065\n"
                 "u_max_v = 12.0\n")


@pytest.fixture
def bus_constructions(monkeypatch) -> list[str]:
    """Every python-can bus constructed, whatever the interface: each one's BusABC.__init__."""
    made: list[str] = []
    original = can.BusABC.__init__

    def counting(self, *args, **kwargs):
        made.append(type(self).__name__)
        original(self, *args, **kwargs)

    monkeypatch.setattr(can.BusABC, "__init__", counting)
    return made


def _profile(tmp_path: Path, channel: str, host: str | None = None,
             emulator: str | None = None, limits: str = "") -> Path:
    def key(table: str, text: str | None) -> str:
        if text is None:
            return ""
        name = f"{table}.dbc"
        (tmp_path / name).write_text(text)
        return f'dbc = "{name}"'

    protocol = key("host", host)
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG.format(channel=channel,
                              protocol=f"[protocol]\n{protocol}" if protocol else "",
                              emulator=key("emulator", emulator), limits=limits))
    return rig


def _one_line_exit_2(code: int, err: str, dbc: Path, needle: str) -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"rig: error: {dbc}: "), err
    assert needle in err, err


FILE_PROBLEMS = {
    "empty file": ("", "empty file, not a DBC"),
    "syntax error": ("BO_ 16 SYNC: 2 HOST (((\n", "not a valid DBC: "),
}


@pytest.mark.parametrize("case", [*BROKEN, *FILE_PROBLEMS])
def test_every_host_dbc_problem_is_one_line_and_no_bus(tmp_path, capsys, channel,
                                                       bus_constructions, case) -> None:
    text, needle = BROKEN[case] if case in BROKEN else FILE_PROBLEMS[case]
    rig = _profile(tmp_path, channel, host=text)
    code = main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--no-record",
                 "--out", str(tmp_path / "run")])
    _one_line_exit_2(code, capsys.readouterr().err, tmp_path / "host.dbc", needle)
    assert bus_constructions == []
    assert not (tmp_path / "run").exists()


def test_missing_and_unreadable_host_dbc(tmp_path, capsys, channel, bus_constructions) -> None:
    rig = tmp_path / "rig.toml"
    # A missing file is the profile's error (its key named), a directory the DBC loader's.
    for name, named, needle in (("nowhere.dbc", f"{rig}: protocol.dbc", "no such file"),
                                ("folder", tmp_path / "folder", "is a directory")):
        (tmp_path / "folder").mkdir(exist_ok=True)
        rig.write_text(RIG.format(channel=channel, protocol=f'[protocol]\ndbc = "{name}"',
                                  emulator="", limits=""))
        code = main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--no-record"])
        _one_line_exit_2(code, capsys.readouterr().err, named, needle)
    assert bus_constructions == []


@pytest.mark.parametrize("case", ["extra signal", "missing message", "changed DLC"])
def test_emulator_dbc_problem_is_one_line_and_no_bus(tmp_path, capsys, channel,
                                                     bus_constructions, case) -> None:
    text, needle = BROKEN[case]
    rig = _profile(tmp_path, channel, emulator=text)
    code = main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--no-record"])
    _one_line_exit_2(code, capsys.readouterr().err, tmp_path / "emulator.dbc", needle)
    assert bus_constructions == []


def test_rig_emulate_honours_its_dbc_key(tmp_path, capsys, channel, bus_constructions) -> None:
    text, needle = BROKEN["extra signal"]
    rig = _profile(tmp_path, channel, emulator=text)
    code = emulate_main(["--rig", str(rig), "--interface", "virtual", "--duration", "0.1"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"rig emulate: error: {tmp_path / 'emulator.dbc'}: "), err
    assert needle in err
    assert bus_constructions == []


def test_rig_emulate_reports_the_contract_it_speaks(tmp_path, capsys, channel) -> None:
    rig = _profile(tmp_path, channel, emulator=VALVE_X2)
    code = emulate_main(["--rig", str(rig), "--interface", "virtual", "--channel", channel,
                         "--duration", "0.1"])
    out = capsys.readouterr().out
    mine = load_protocol(tmp_path / "emulator.dbc")
    assert code == 0
    assert f"contract {describe(mine.fingerprint)} ({tmp_path / 'emulator.dbc'}" in out
    assert mine.fingerprint != load_protocol().fingerprint


def test_a_profile_protocol_version_other_than_the_dbc_is_refused(tmp_path, capsys, channel,
                                                                  bus_constructions) -> None:
    rig = _profile(tmp_path, channel)
    rig.write_text(rig.read_text() + "[conditioner]\nprotocol_version = 1\n")
    code = main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--no-record"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "conditioner.protocol_version: 1, but the DBC" in err and "is protocol 2" in err
    assert bus_constructions == []


def _commands(listener: can.BusABC) -> list[int]:
    """The Enable bit of every COMMAND that reached the bus (decoded with the shipped layout:
    the cases below change a scale or move FaultClear, never the Enable bit)."""
    command = load_protocol().command
    enable = command.signal_names.index("Enable")
    seen = []
    while (msg := listener.recv(0.0)) is not None:
        if msg.arbitration_id == command.frame_id:
            seen.append(command.decode(msg.data)[enable])
    return seen


MISMATCHES = {
    "host position factor halved": (POSITION_HALVED, None),
    "emulator valve voltage x2": (None, VALVE_X2),
    "host valve voltage halved": (VALVE_HALVED, None),
}


@pytest.mark.parametrize("case", list(MISMATCHES), ids=list(MISMATCHES))
def test_contract_mismatch_is_refused_before_enabling(tmp_path, capsys, channel, case) -> None:
    host, emulator = MISMATCHES[case]
    rig = _profile(tmp_path, channel, host=host, emulator=emulator, limits=HALVED_LIMITS)
    host_dbc = tmp_path / "host.dbc" if host else default_dbc_path()
    emulator_dbc = tmp_path / "emulator.dbc" if emulator else default_dbc_path()
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        code = main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--no-record",
                     "--quiet", "--out", str(tmp_path / "run")])
        enables = _commands(listener)
    finally:
        listener.shutdown()
    assert code == 1  # the documented exit of a run that stopped
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    reason = summary["safety"]["stop_reason"]
    host_fp = load_protocol(host_dbc).fingerprint
    emulator_fp = load_protocol(emulator_dbc).fingerprint
    assert host_fp != emulator_fp
    assert reason == (f"frame contract mismatch: host DBC {host_dbc} has fingerprint "
                      f"{describe(host_fp)}, the conditioner reports {describe(emulator_fp)} "
                      f"(its DBC {emulator_dbc}): refused before enabling")
    assert summary["cycles"] == 0
    assert enables and set(enables) == {0}  # pre-roll commands went out, none enabled


def test_the_same_moved_layout_on_both_sides_runs(tmp_path, capsys, channel,
                                                  bus_constructions) -> None:
    """A layout that is not the shipped one but is the same on both sides (FaultClear moved
    into the reserved bits) is compiled exactly by both codecs and the run completes."""
    moved = _edit(" SG_ FaultClear : 17|1@1+", " SG_ FaultClear : 19|1@1+")
    rig = _profile(tmp_path, channel, host=moved, emulator=moved)
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        code = main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--no-record",
                     "--quiet", "--duration", "0.3", "--out", str(tmp_path / "run")])
        enables = _commands(listener)
    finally:
        listener.shutdown()
    assert code == 0, capsys.readouterr().err
    assert 1 in enables  # it enabled: the contracts were found equal
    assert len(bus_constructions) == 3  # listener, host, emulator: the fixture sees them
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    fp = describe(load_protocol(tmp_path / "host.dbc").fingerprint)
    assert summary["contract"]["fingerprint"] == fp
    assert summary["conditioner"]["contract_fingerprint"] == fp


def test_the_protocol_version_wanted_is_the_host_dbcs(tmp_path, capsys, channel) -> None:
    """The same layout, but the host's DBC says protocol 3: the version, not the profile's
    default, is what the conditioner's STATUS is compared with (the fingerprint is equal)."""
    v3 = _edit('BA_ "ProtocolVersion" 2;', 'BA_ "ProtocolVersion" 3;')
    rig = _profile(tmp_path, channel, host=v3)
    assert load_protocol(tmp_path / "host.dbc").fingerprint == load_protocol().fingerprint
    code = main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--no-record",
                 "--quiet", "--out", str(tmp_path / "run")])
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert code == 1 and summary["cycles"] == 0
    assert summary["safety"]["stop_reason"] == (
        f"conditioner speaks protocol 2, rig needs 3 (host DBC {tmp_path / 'host.dbc'})")


@pytest.mark.parametrize("command", [["monitor", "--once"], ["check"], ["config"], ["center"],
                                     ["goto", "0.01"]], ids=lambda c: c[0])
def test_every_command_that_talks_to_the_bus_refuses_a_bad_dbc(tmp_path, capsys, channel,
                                                               bus_constructions, command):
    text, needle = BROKEN["extra signal"]
    rig = _profile(tmp_path, channel, host=text)
    code = main([*command, "--rig", str(rig)])
    _one_line_exit_2(code, capsys.readouterr().err, tmp_path / "host.dbc", needle)
    assert bus_constructions == []
