"""The frame contract's fingerprint: a CRC-32 of the normalised layout of every message.

Host and conditioner each compute it from their own DBC; the conditioner reports its own in the
CONFIG parameter CONTRACT_FINGERPRINT, and the host refuses to enable when the two differ. Two
DBCs that would put or read any bit differently (an identifier, a length, a start bit, a width,
the byte order, the signedness, a scale, an offset, a range, a value-table code) have different
fingerprints; comments, units, cycle times and node names do not count, since they change
nothing on the wire. dbc/README.md ("Contract fingerprint") states the normalisation for
firmware authors; `python -m rig.protocol.fingerprint FILE` prints it (`--text`: the text).
"""

from __future__ import annotations

import sys
import zlib
from collections.abc import Sequence

from cantools.database.can import Database

from rig.protocol.errors import DbcError


def _number(value: float) -> str:
    """A DBC number as C's printf("%.17g") writes the double: exact and language-neutral."""
    return f"{float(value):.17g}"


def layout_text(db: Database) -> str:
    """The normalised layout: one line per message, then one per signal, each ending in LF."""
    lines = []
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        lines.append(f"BO_ {message.frame_id} {message.name} {message.length}")
        for s in sorted(message.signals, key=lambda s: s.start):
            order = "1" if s.byte_order == "little_endian" else "0"
            sign = "-" if s.is_signed else "+"
            line = (f"SG_ {s.name} {s.start}|{s.length}@{order}{sign} "
                    f"({_number(s.scale)},{_number(s.offset)}) "
                    f"[{_number(s.minimum)}|{_number(s.maximum)}]")
            for code, name in sorted((int(k), str(v)) for k, v in (s.choices or {}).items()):
                line += f' {code} "{name}"'
            lines.append(line)
    return "".join(line + "\n" for line in lines)


def fingerprint(db: Database) -> int:
    """zlib.crc32 (CRC-32/ISO-HDLC) of the UTF-8 layout text: an unsigned 32-bit integer."""
    return zlib.crc32(layout_text(db).encode("utf-8"))


def as_config_value(fp: int) -> int:
    """The fingerprint as CONFIG_REPLY.Value carries it: the same 32 bits read as int32."""
    return fp - (1 << 32) if fp >= 1 << 31 else fp


def from_config_value(value: int) -> int:
    """The unsigned fingerprint from CONFIG_REPLY.Value's int32."""
    return value & 0xFFFFFFFF


def describe(fp: int) -> str:
    """How every message writes a fingerprint."""
    return f"0x{fp:08X}"


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m rig.protocol.fingerprint [--text] [FILE]` (default: the shipped DBC)."""
    args = list(sys.argv[1:] if argv is None else argv)
    text = "--text" in args
    paths = [a for a in args if a != "--text"]
    if len(paths) > 1 or any(a.startswith("-") for a in paths):
        print("usage: python -m rig.protocol.fingerprint [--text] [FILE]", file=sys.stderr)
        return 2
    from rig.protocol.contract import load_database

    try:
        db, _ = load_database(paths[0] if paths else None)
    except DbcError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return 2
    if text:
        print(layout_text(db), end="")
    else:
        print(describe(fingerprint(db)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
