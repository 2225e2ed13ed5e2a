"""The contract fingerprint: stable under what changes nothing on the wire, changed by anything
that does, reproducible from the command line, and reported by the emulator from its own DBC.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest

from rig.emulator import Emulator, EmulatorConfig
from rig.protocol import load_protocol
from rig.protocol.fingerprint import (
    as_config_value,
    fingerprint,
    from_config_value,
    layout_text,
)

REPO_DBC = Path(__file__).resolve().parents[1] / "dbc" / "conditioner.dbc"
TEXT = REPO_DBC.read_text()


def _db(text: str):
    """A database straight from cantools: the fingerprint is defined for any DBC, even one the
    contract check would refuse (a big-endian signal, say)."""
    return cantools.database.load_string(text, database_format="dbc", strict=True)


def _edit(old: str, new: str) -> str:
    assert TEXT.count(old) == 1, f"fixture edit no longer applies: {old!r}"
    return TEXT.replace(old, new)


BASE = fingerprint(_db(TEXT))

# One layout attribute each, every one of those the normalised text names.
LAYOUT_EDITS = {
    "identifier": ("BO_ 256 AUX:", "BO_ 257 AUX:"),
    "message name": ("BO_ 273 DIAG:", "BO_ 273 DIAGS:"),
    "DLC": ("BO_ 16 SYNC: 2 HOST", "BO_ 16 SYNC: 3 HOST"),
    "signal name": (" SG_ EStop :", " SG_ EStop2 :"),
    "start bit": (" SG_ FaultClear : 17|1@1+", " SG_ FaultClear : 18|1@1+"),
    "length": (" SG_ Status : 0|4@1+", " SG_ Status : 0|5@1+"),
    "byte order": (" SG_ LoadForce : 16|16@1-", " SG_ LoadForce : 23|16@0-"),
    "signedness": (" SG_ State : 0|4@1+", " SG_ State : 0|4@1-"),
    "scale (position halved)": ("(4E-006,-0.131072) [-0.131072|0.131068]",
                                "(2E-006,-0.065536) [-0.065536|0.065534]"),
    "scale (valve voltage x2)": ("(0.00075,0) [-24|24]", "(0.0015,0) [-24|24]"),
    "offset": ("(1,-40) [-40|150]", "(1,-41) [-40|150]"),
    "minimum": ("(0.00075,0) [-24|24]", "(0.00075,0) [-23|24]"),
    "maximum": ("(0.00075,0) [-24|24]", "(0.00075,0) [-24|23]"),
    "value-table code": ('VAL_ 272 State 3 "FAULT" 2 "ENABLED"',
                         'VAL_ 272 State 2 "FAULT" 3 "ENABLED"'),
}


@pytest.mark.parametrize("case", list(LAYOUT_EDITS), ids=list(LAYOUT_EDITS))
def test_any_layout_attribute_changes_the_fingerprint(case) -> None:
    edited = fingerprint(_db(_edit(*LAYOUT_EDITS[case])))
    assert edited != BASE
    assert 0 <= edited < 1 << 32


# What changes nothing on the wire.
NEUTRAL_EDITS = {
    "comment": ('"Oil temperature at the manifold."', '"Oil temperature, somewhere."'),
    "unit": ('[-40|150] "degC"', '[-40|150] "C"'),
    "cycle time": ('BA_ "GenMsgCycleTime" BO_ 256 10;', 'BA_ "GenMsgCycleTime" BO_ 256 20;'),
    "receiver node": (' SG_ OilTemperature : 32|8@1+ (1,-40) [-40|150] "degC" HOST',
                      ' SG_ OilTemperature : 32|8@1+ (1,-40) [-40|150] "degC" COND'),
    "number spelling": ("(4E-006,-0.131072)", "(0.000004,-0.1310720)"),
}


@pytest.mark.parametrize("case", list(NEUTRAL_EDITS), ids=list(NEUTRAL_EDITS))
def test_what_changes_nothing_on_the_wire_keeps_it(case) -> None:
    assert fingerprint(_db(_edit(*NEUTRAL_EDITS[case]))) == BASE


def test_order_of_messages_and_signals_in_the_file_does_not_matter() -> None:
    blocks = re.split(r"\n(?=BO_ )", TEXT)
    head, messages = blocks[0], blocks[1:]
    last = messages[-1]
    tail_at = last.index("\n\n\n")
    messages[-1], tail = last[:tail_at], last[tail_at:]
    shuffled = [messages[-1], *messages[1:-1], messages[0]]
    # and the signals of FEEDBACK in reverse file order
    shuffled = [_reverse_signals(b) if b.startswith("BO_ 17 ") else b for b in shuffled]
    text = head + "\n" + "\n".join(m.rstrip("\n") + "\n" for m in shuffled) + tail
    assert text != TEXT
    assert fingerprint(_db(text)) == BASE


def _reverse_signals(block: str) -> str:
    lines = block.rstrip("\n").split("\n")
    return "\n".join([lines[0], *reversed(lines[1:])]) + "\n"


def test_normalised_text_follows_the_documented_rules() -> None:
    text = layout_text(_db(TEXT))
    assert text.endswith("\n") and "\r" not in text
    lines = text.splitlines()
    assert lines[:3] == ["BO_ 16 SYNC 2", "SG_ Counter 0|4@1+ (1,0) [0|15]",
                         "SG_ CRC 8|8@1+ (1,0) [0|255]"]
    assert ("SG_ ValveVoltage 0|16@1- (0.00075000000000000002,0) [-24|24]") in lines
    assert ('SG_ State 0|4@1+ (1,0) [0|3] 0 "BOOT" 1 "DISABLED" 2 "ENABLED" 3 "FAULT"'
            in lines)
    ids = [int(line.split()[1]) for line in lines if line.startswith("BO_ ")]
    assert ids == sorted(ids) and len(ids) == 8


def test_the_protocol_carries_its_dbc_fingerprint() -> None:
    assert load_protocol(REPO_DBC).fingerprint == BASE


@pytest.mark.parametrize("fp", [0, 1, 0x7FFFFFFF, 0x80000000, 0xCBF43926, 0xFFFFFFFF, BASE])
def test_config_value_is_the_same_32_bits_as_int32(fp) -> None:
    value = as_config_value(fp)
    assert -(1 << 31) <= value < 1 << 31
    assert from_config_value(value) == fp
    assert (value < 0) == (fp >= 1 << 31)


def _module(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.protocol.fingerprint", *args],
                          capture_output=True, text=True, timeout=60, check=False)


def test_command_line_prints_the_fingerprint_and_the_text(tmp_path) -> None:
    shipped = _module()
    assert shipped.returncode == 0 and shipped.stdout == f"0x{BASE:08X}\n"
    half = tmp_path / "half.dbc"
    half.write_text(_edit(*LAYOUT_EDITS["scale (position halved)"]))
    out = _module(str(half))
    assert out.returncode == 0 and out.stdout == f"0x{fingerprint(_db(half.read_text())):08X}\n"
    assert out.stdout != shipped.stdout
    text = _module("--text", str(REPO_DBC))
    assert text.returncode == 0 and text.stdout == layout_text(_db(TEXT))


def test_command_line_refuses_a_bad_dbc_in_one_line(tmp_path) -> None:
    bad = tmp_path / "bad.dbc"
    bad.write_text(_edit(" SG_ Counter : 20|4@1+", ' SG_ Spare : 18|2@1+ (1,0) [0|3] "" COND\n'
                         " SG_ Counter : 20|4@1+"))
    out = _module(str(bad))
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.startswith(f"rig: error: {bad}: COMMAND.Spare: ")
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr


def test_emulator_reports_the_fingerprint_of_its_own_dbc(tmp_path) -> None:
    """The emulated conditioner answers CONTRACT_FINGERPRINT from [emulator] dbc, not from the
    host's DBC: that is what lets a firmware mismatch be staged on the sim rig."""
    host_protocol = load_protocol()
    half = tmp_path / "half.dbc"
    half.write_text(_edit(*LAYOUT_EDITS["scale (position halved)"]))
    channel = f"fingerprint-{os.getpid()}"
    host = can.Bus(interface="virtual", channel=channel)
    node = can.Bus(interface="virtual", channel=channel)
    emulator = Emulator(node, EmulatorConfig(mode="lockstep", dbc=str(half)))
    try:
        assert emulator.protocol.path == half
        req, reply = host_protocol.config_req, host_protocol.config_reply
        param = {v: k for k, v in req.signals["Param"].choices.items()}["CONTRACT_FINGERPRINT"]
        host.send(can.Message(arbitration_id=req.frame_id, is_extended_id=False,
                              data=req.encode(0, param, 0, 0)))
        emulator.serve_pending()
        answers = []
        while (msg := host.recv(0.0)) is not None:
            if msg.arbitration_id == reply.frame_id:
                answers.append(reply.decode_dict(msg.data))
        assert len(answers) == 1
        status, value = answers[0]["Status"], answers[0]["Value"]
        assert reply.choice("Status", status) == "OK"
        assert from_config_value(value) == fingerprint(_db(half.read_text()))
        assert from_config_value(value) != host_protocol.fingerprint
    finally:
        emulator.stop()
        host.shutdown()
        node.shutdown()
