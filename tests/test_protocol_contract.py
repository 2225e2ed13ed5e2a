"""The DBC itself: where it lives, what it declares, and how a broken one is refused.

Broken DBCs are made in tmp_path from the real file's text with one edit each, so every case
differs from the contract by exactly the fault under test.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from rig.errors import RigError
from rig.protocol import REQUIRED, DbcError, default_dbc_path, load_database, load_protocol

REPO_DBC = Path(__file__).resolve().parents[1] / "dbc" / "conditioner.dbc"
TEXT = REPO_DBC.read_text()


def _edit(old: str, new: str, count: int = 1) -> str:
    assert TEXT.count(old) >= 1, f"fixture edit no longer applies: {old!r}"
    return TEXT.replace(old, new, count)


BROKEN = {
    "missing message": (
        _edit("BO_ 512 CONFIG_REQ:", "BO_ 512 CONFIG_REQUEST:"),
        "CONFIG_REQ: message missing",
    ),
    "extra message": (
        _edit("BO_ 512 CONFIG_REQ:",
              'BO_ 1024 DEBUG: 1 COND\n SG_ CRC : 0|8@1+ (1,0) [0|255] "" HOST\n\n'
              "BO_ 512 CONFIG_REQ:"),
        "DEBUG: message not in the contract",
    ),
    "message twice": (
        _edit("BO_ 512 CONFIG_REQ:",
              'BO_ 1024 SYNC: 2 HOST\n SG_ Counter : 0|4@1+ (1,0) [0|15] "" COND\n'
              ' SG_ CRC : 8|8@1+ (1,0) [0|255] "" COND\n\nBO_ 512 CONFIG_REQ:'),
        "not a valid DBC: Overwriting message 'SYNC' with 'SYNC'",
    ),
    "missing signal": (
        _edit(" SG_ PressureB :", " SG_ PressureX :"),
        "FEEDBACK.PressureB: signal missing",
    ),
    "extra signal": (
        _edit(' SG_ Counter : 20|4@1+', ' SG_ Spare : 18|2@1+ (1,0) [0|3] "" COND\n'
              ' SG_ Counter : 20|4@1+'),
        "COMMAND.Spare: signal not in the contract",
    ),
    "signal twice": (
        _edit(' SG_ Counter : 20|4@1+', ' SG_ Enable : 18|1@1+ (1,0) [0|1] "" COND\n'
              ' SG_ Counter : 20|4@1+'),
        "not a valid DBC: The signals Enable and Enable are overlapping in message COMMAND",
    ),
    "missing CRC": (
        _edit(' SG_ CRC : 24|8@1+ (1,0) [0|255] "" COND\n', ""),
        "COMMAND.CRC: signal missing",
    ),
    "unparseable": (
        _edit("BO_ 18 COMMAND: 4 HOST", "BO_ 18 COMMAND 4 HOST ((("),
        "not a valid DBC: Invalid syntax at line",
    ),
    "changed DLC": (
        _edit("BO_ 18 COMMAND: 4 HOST", "BO_ 18 COMMAND: 5 HOST"),
        "COMMAND.CRC: must be the last byte of the frame",
    ),
    "changed length": (
        _edit(" SG_ ValveVoltage : 0|16@1-", " SG_ ValveVoltage : 0|15@1-"),
        "COMMAND.ValveVoltage: range bound -24 does not fit 15 bits",
    ),
    "start bit onto another signal": (
        _edit(" SG_ Enable : 16|1@1+", " SG_ Enable : 15|1@1+"),
        "not a valid DBC: The signals Enable and ValveVoltage are overlapping",
    ),
    "signedness": (
        _edit(" SG_ State : 0|4@1+", " SG_ State : 0|4@1-"),
        "STATUS.State: must be unsigned",
    ),
    "signedness beyond the range": (
        _edit(" SG_ OilTemperature : 32|8@1+", " SG_ OilTemperature : 32|8@1-"),
        "AUX.OilTemperature: range bound 150 does not fit 8 bits",
    ),
    "counter not 4 bits": (
        _edit(" SG_ Counter : 20|4@1+ (1,0) [0|15]", " SG_ Counter : 20|3@1+ (1,0) [0|7]"),
        "COMMAND.Counter: must be a 4-bit unsigned counter",
    ),
    "flag two bits wide": (
        _edit(" SG_ FaultClear : 17|1@1+", " SG_ FaultClear : 17|2@1+"),
        "COMMAND.FaultClear: must be a 1-bit flag",
    ),
    "CRC not last": (
        _edit(
            ' SG_ Counter : 0|4@1+ (1,0) [0|15] "" COND\n SG_ CRC : 8|8@1+',
            ' SG_ Counter : 8|4@1+ (1,0) [0|15] "" COND\n SG_ CRC : 0|8@1+',
        ),
        "SYNC.CRC: must be the last byte of the frame",
    ),
    "big-endian signal": (
        _edit(" SG_ LoadForce : 16|16@1-", " SG_ LoadForce : 23|16@0-"),
        "AUX.LoadForce: must be little-endian (Intel, @1)",
    ),
    "extended identifier": (
        _edit("BO_ 18 COMMAND:", "BO_ 2147483666 COMMAND:"),
        "COMMAND: must use an 11-bit identifier",
    ),
    "duplicate identifier": (
        _edit("BO_ 273 DIAG:", "BO_ 272 DIAG:"),
        "not a valid DBC: Overwriting message 'STATUS' with 'DIAG'",
    ),
    "range wider than the bits": (
        _edit("(0.00075,0) [-24|24]", "(0.00075,0) [-25|25]"),
        "COMMAND.ValveVoltage: range bound -25 does not fit 16 bits",
    ),
    "unit other than SI": (
        _edit('[-0.131072|0.131068] "m"', '[-0.131072|0.131068] "mm"'),
        "FEEDBACK.Position: unit 'mm': the code reads it in 'm'",
    ),
    "scaled integer": (
        _edit(" SG_ Uptime : 32|16@1+ (1,0)", " SG_ Uptime : 32|16@1+ (2,0)"),
        "STATUS.Uptime: must be a plain integer (scale 1, offset 0)",
    ),
    "renumbered value table": (
        _edit('VAL_ 272 State 3 "FAULT" 2 "ENABLED"', 'VAL_ 272 State 2 "FAULT" 3 "ENABLED"'),
        'STATUS.State: value table must be exactly 0 "BOOT" 1 "DISABLED" 2 "ENABLED" 3 "FAULT"',
    ),
    "no protocol version": (
        _edit('BA_ "ProtocolVersion" 2;\n', "").replace('BA_DEF_DEF_  "ProtocolVersion" 2;\n', ""),
        "needs the attribute ProtocolVersion",
    ),
}


@pytest.mark.parametrize("case", list(BROKEN), ids=list(BROKEN))
def test_broken_dbc_is_a_one_line_dbc_error_naming_file_and_item(tmp_path, case) -> None:
    text, expected = BROKEN[case]
    path = tmp_path / "broken.dbc"
    path.write_text(text)
    with pytest.raises(DbcError) as caught:
        load_protocol(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: ")
    assert expected in message
    assert "\n" not in message
    assert isinstance(caught.value, RigError)  # the CLI's one line and exit 2


def test_a_signal_moved_into_reserved_bits_is_compiled_exactly(tmp_path) -> None:
    """Bit positions are the DBC's, not the code's: the codec follows a move byte for byte,
    keeps its argument order, and the fingerprint tells the two layouts apart."""
    path = tmp_path / "moved.dbc"
    path.write_text(_edit(" SG_ FaultClear : 17|1@1+", " SG_ FaultClear : 19|1@1+"))
    protocol = load_protocol(path)
    db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    message = db.get_message_by_name("COMMAND")
    for values in ((1.5, 1, 0, 3), (-24.0, 0, 1, 15), (0.0, 1, 1, 7)):
        frame = protocol.command.encode(*values)
        expected = dict(zip(protocol.command.signal_names, values, strict=True))
        decoded = message.decode(frame)
        assert {k: decoded[k] for k in expected} == pytest.approx(expected)
        assert protocol.command.decode(frame) == pytest.approx(values)
    assert protocol.command.encode(0.0, 0, 1, 0)[2] == 0x08
    assert protocol.fingerprint != load_protocol(REPO_DBC).fingerprint


@pytest.mark.parametrize("text", ["", "  \n\t\n"], ids=["empty", "blank"])
def test_empty_file_is_refused(tmp_path, text) -> None:
    path = tmp_path / "empty.dbc"
    path.write_text(text)
    with pytest.raises(DbcError) as caught:
        load_database(path)
    assert str(caught.value) == f"{path}: empty file, not a DBC"


def test_binary_file_is_refused(tmp_path) -> None:
    path = tmp_path / "binary.dbc"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(DbcError, match="^" + re.escape(f"{path}: not a valid DBC: ")):
        load_database(path)


def test_nonexistent_path(tmp_path) -> None:
    path = tmp_path / "nowhere" / "conditioner.dbc"
    with pytest.raises(DbcError, match="no such file") as caught:
        load_protocol(path)
    assert str(caught.value) == f"{path}: no such file"


def test_unreadable_paths(tmp_path) -> None:
    with pytest.raises(DbcError) as caught:
        load_protocol(tmp_path)
    assert str(caught.value) == f"{tmp_path}: is a directory, not a DBC file"
    long = tmp_path / ("x" * 300 + ".dbc")
    with pytest.raises(DbcError) as caught:
        load_protocol(long)
    assert str(caught.value) == f"{long}: cannot read: File name too long"


def test_packaged_dbc_resolves_to_the_repository_file() -> None:
    packaged = default_dbc_path()
    assert packaged.is_file()
    assert packaged.read_bytes() == REPO_DBC.read_bytes()
    assert load_protocol().path == packaged


def test_cantools_dump_accepts_the_file() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(REPO_DBC)],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert result.returncode == 0, result.stderr
    for name in REQUIRED:
        assert name in result.stdout


def test_strict_load_and_required_content() -> None:
    db, path = load_database(REPO_DBC)
    assert path == REPO_DBC
    plain = cantools.database.load_file(str(REPO_DBC), database_format="dbc", strict=True)
    assert sorted(m.name for m in plain.messages) == sorted(m.name for m in db.messages)
    for name, signals in REQUIRED.items():
        assert {s.name for s in db.get_message_by_name(name).signals} >= set(signals)


def test_bus_bitrate_and_protocol_version() -> None:
    protocol = load_protocol(REPO_DBC)
    assert protocol.bitrate == 1_000_000
    assert protocol.version == 2  # 2: the CONTRACT_FINGERPRINT parameter


def test_every_message_and_signal_has_a_comment() -> None:
    db, _ = load_database(REPO_DBC)
    assert db.dbc is not None
    for message in db.messages:
        assert message.comment, message.name
        for signal in message.signals:
            assert signal.comment, f"{message.name}.{signal.name}"
    for node in db.nodes:
        assert node.comment, node.name


def test_crc_is_named_in_the_file_comment() -> None:
    assert "CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, no reflection, xorout 0xFF, check 0x4B" in TEXT


@pytest.mark.parametrize(
    ("name", "period_ms"),
    [("SYNC", 1), ("FEEDBACK", 1), ("COMMAND", 1), ("AUX", 10), ("STATUS", 100), ("DIAG", 100)],
)
def test_cycle_times(name: str, period_ms: int) -> None:
    protocol = load_protocol(REPO_DBC)
    assert protocol[name].cycle_time_ms == period_ms


def test_per_cycle_frames_have_the_highest_priority() -> None:
    protocol = load_protocol(REPO_DBC)
    per_cycle = [protocol.sync.frame_id, protocol.feedback.frame_id, protocol.command.frame_id]
    assert per_cycle == sorted(per_cycle)
    others = [c.frame_id for c in protocol.codecs.values() if c.frame_id not in per_cycle]
    assert max(per_cycle) < min(others)


def test_a_dbc_is_read_every_time_and_compiled_once_per_text(tmp_path) -> None:
    """A file that changes between two loads is loaded as it is now; one that does not is
    not parsed again, and a file broken after a good load is still refused."""
    path = tmp_path / "c.dbc"
    path.write_text(TEXT)
    first = load_protocol(path)
    assert load_protocol(path) is first
    path.write_text(_edit(" SG_ FaultClear : 17|1@1+", " SG_ FaultClear : 19|1@1+"))
    second = load_protocol(path)
    assert second is not first and second.fingerprint != first.fingerprint
    assert second.command.encode(0.0, 0, 1, 0)[2] == 0x08
    assert first.command.encode(0.0, 0, 1, 0)[2] == 0x02
    path.write_text(BROKEN["missing message"][0])
    with pytest.raises(DbcError, match="CONFIG_REQ: message missing"):
        load_protocol(path)
