"""dbc/README.md (the firmware authors' contract) agrees with the DBC and with the real codec.

The README's frame tables are rendered from the DBC by the functions below (that is also how
they were written), so a DBC change that is not carried into the README fails here; so does a
worked example whose bytes the codec no longer produces.
"""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from rig.protocol import crc, default_dbc_path, load_protocol

README = Path(__file__).resolve().parents[1] / "dbc" / "README.md"
DB = cantools.database.load_file(str(default_dbc_path()), database_format="dbc", strict=True)
PROTOCOL = load_protocol()


def number(x: float) -> str:
    """A DBC number as a firmware author would write it: integers without a decimal point."""
    return str(int(x)) if float(x).is_integer() else format(float(x), ".10g")


def period(message) -> str:
    return f"{message.cycle_time} ms" if message.cycle_time else "on request"


def overview_rows() -> list[str]:
    rows = []
    for m in sorted(DB.messages, key=lambda m: m.frame_id):
        receivers = sorted({r for s in m.signals for r in s.receivers})
        rows.append(
            f"| {m.name} | 0x{m.frame_id:03X} | {m.length} | {', '.join(m.senders)} → "
            f"{', '.join(receivers)} | {period(m)} | {m.send_type} |"
        )
    return rows


def signal_rows(message) -> list[str]:
    rows = []
    for s in sorted(message.signals, key=lambda s: s.start):
        kind = ("s" if s.is_signed else "u") + str(s.length)
        rows.append(
            f"| {s.name} | {s.start} | {kind} | {number(s.scale)} | {number(s.offset)} | "
            f"{number(s.minimum)} … {number(s.maximum)} | {s.unit or '–'} | {s.comment} |"
        )
    return rows


def frame_heading(message) -> str:
    return f"### {message.name} (0x{message.frame_id:03X}, DLC {message.length})"


def render_frame(message) -> str:
    """The README section of one frame, as committed."""
    lines = [
        frame_heading(message),
        "",
        message.comment,
        "",
        "| Signal | Start bit | Type | Scale | Offset | Range (physical) | Unit | Meaning |",
        "|---|---:|---|---:|---:|---|---|---|",
        *signal_rows(message),
    ]
    choices = [s for s in message.signals if s.choices]
    for s in choices:
        values = ", ".join(f"{int(k)} = {v}" for k, v in sorted(s.choices.items()))
        lines += ["", f"{s.name}: {values}."]
    return "\n".join(lines) + "\n"


def crc_trace(name: str, values: tuple) -> tuple[str, str, str]:
    """(frame bytes, CRC input bytes, running CRC states) of an example, in hex."""
    codec = PROTOCOL[name]
    frame = codec.encode(*values)
    data = codec.frame_id.to_bytes(2, "big") + frame[:-1]
    state, states = crc.INIT, []
    for byte in data:
        state = crc.TABLE[state ^ byte]
        states.append(f"{state:02X}")
    return frame.hex(" ").upper(), data.hex(" ").upper(), " ".join(states)


EXAMPLES = {
    "SYNC, counter 0": ("SYNC", (0,)),
    "COMMAND, +1.5 V, enabled, counter 3": ("COMMAND", (1.5, 1, 0, 3)),
    "COMMAND, -1.5 V, enabled, counter 4": ("COMMAND", (-1.5, 1, 0, 4)),
    "COMMAND, fault clear (0 V, disabled), counter 5": ("COMMAND", (0.0, 0, 1, 5)),
}


def render_examples() -> str:
    lines = [
        "| Example | CRC input (id, data) | Running CRC after each byte | Frame data |",
        "|---|---|---|---|",
    ]
    for title, (name, values) in EXAMPLES.items():
        frame, data, states = crc_trace(name, values)
        lines.append(f"| {title} | `{data}` | `{states}` | `{frame}` |")
    return "\n".join(lines) + "\n"


TEXT = README.read_text(encoding="utf-8")


def test_overview_table_matches_the_dbc() -> None:
    for row in overview_rows():
        assert row in TEXT, row


@pytest.mark.parametrize("message", DB.messages, ids=[m.name for m in DB.messages])
def test_frame_section_matches_the_dbc(message) -> None:
    assert render_frame(message) in TEXT, message.name


def test_worked_examples_are_what_the_codec_produces() -> None:
    assert render_examples() in TEXT
    # the two examples the brief asks for, spelled out
    assert PROTOCOL.sync.encode(0).hex(" ").upper() in TEXT
    assert PROTOCOL.command.encode(1.5, 1, 0, 3).hex(" ").upper() in TEXT


def test_readme_names_the_crc_parameters() -> None:
    for fact in ("CRC-8/SAE-J1850", "0x1D", "0xFF", "0x4B", "refin", "refout", "xorout"):
        assert fact in TEXT, fact


def test_fingerprint_section_matches_the_dbc() -> None:
    """Section 9 shows the shipped DBC's fingerprint, its int32 form in CONFIG_REPLY.Value and
    the first lines of its normalised text: each as the code computes it now."""
    from rig.protocol.fingerprint import as_config_value, layout_text

    fp = PROTOCOL.fingerprint
    section = TEXT[TEXT.index("## 9. Contract fingerprint"):]
    assert f"$ python -m rig.protocol.fingerprint dbc/conditioner.dbc\n0x{fp:08X}\n" in section
    assert f"0x{fp:08X} is\n{as_config_value(fp)};" in section
    head = "".join(layout_text(DB).splitlines(keepends=True)[:3])
    assert f"| head -3\n{head}```" in section
    assert "CONTRACT_FINGERPRINT" in TEXT.split("## 8.")[0]  # the parameter table, section 7
