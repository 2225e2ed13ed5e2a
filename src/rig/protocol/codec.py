"""One codec for every frame, compiled from the DBC's signal definitions at load time.

cantools costs ~6 µs to encode and ~2 µs to decode a frame, a large share of a 1 ms budget that
also holds a sync, a feedback and a command. So for each message this module generates, from the
DBC, one `encode` and one `decode` function with the message's shifts, masks, scales, ranges and
CRC seed inlined as constants, and compiles it once. Nothing about a layout is written by hand in
Python: move a signal's bits or change its scale in the DBC and the functions follow (which
signals exist, and what the code reads them as, is rig.protocol.layout's, checked against the
DBC by rig.protocol.contract). The tests check them byte for byte against cantools'.

Encode takes physical values in the order rig.protocol.layout declares (CRC excluded) and
refuses any value outside the DBC range with EncodeRangeError: the controller saturates, the
codec never clips silently. NaN is refused too, since every comparison with it is false.

Decode checks the DLC and the CRC and returns the physical values in that order (CRC excluded),
floats for scaled signals and ints for plain ones (counters, flags, enumerations). Counters are
stateful and checked by `CounterCheck`.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cantools.database.can import Database, Message, Signal

from rig.protocol import crc as _crc
from rig.protocol.contract import bus_bitrate, parse_database, protocol_version, read_dbc
from rig.protocol.errors import (
    CounterError,
    CrcError,
    DlcError,
    EncodeRangeError,
    UnknownIdError,
)
from rig.protocol.fingerprint import fingerprint
from rig.protocol.layout import LAYOUT, Field

COUNTER_MODULO = 16


def _is_plain(signal: Signal) -> bool:
    """A signal whose physical value is its raw integer (counters, flags, enumerations)."""
    return signal.scale == 1 and signal.offset == 0


def _items(length: int) -> list[int]:
    """Bit widths of the items a frame unpacks into: 16-bit words, an odd byte, the CRC byte.

    Little-endian words feed the CRC two bytes per table lookup (`crc.PAIR_TABLE`), and most
    signals of a 16-bit A/D or D/A frame are whole words, so one C-level struct call does most
    of the decoding; the CRC byte comes out on its own.
    """
    body = length - 1
    return [16] * (body // 2) + [8] * (body % 2) + [8]


def _struct_format(length: int) -> str:
    return "<" + "".join("H" if width == 16 else "B" for width in _items(length))


def _pieces(signal: Signal, items: list[int]) -> list[tuple[int, int, int, int]]:
    """(item index, bit offset in item, bit count, shift in the raw value) covering a signal."""
    bounds, bit = [], 0
    for width in items:
        bounds.append((bit, width))
        bit += width
    pieces, done = [], 0
    for index, (first, width) in enumerate(bounds):
        lo = max(signal.start, first)
        hi = min(signal.start + signal.length, first + width)
        if lo < hi:
            pieces.append((index, lo - first, hi - lo, done))
            done += hi - lo
    return pieces


def _crc_lines(items: list[int], seed: int) -> list[str]:
    """Lines computing `c`, the CRC over the body items (every item but the CRC byte)."""
    lines, state = [], str(seed)
    for i, width in enumerate(items[:-1]):
        lines.append(f"    c = {'_P' if width == 16 else '_T'}[w{i} ^ {state}]")
        state = "c"
    if state != "c":
        lines.append(f"    c = {seed}")
    lines.append(f"    c ^= {_crc.XOROUT:#x}")
    return lines


def _encode_source(message: Message, fields: list[Signal]) -> str:
    items = _items(message.length)
    args = ", ".join(s.name for s in fields)
    lines = [f"def encode({args}):"]
    contributions: list[list[str]] = [[] for _ in items]
    for s in fields:
        lo, hi = float(s.minimum), float(s.maximum)
        lines.append(f"    if not ({lo!r} <= {s.name} <= {hi!r}):")
        lines.append(
            f"        raise _RangeError({message.name!r}, {s.name!r}, {s.name}, {lo!r}, {hi!r})"
        )
        if s.offset:
            raw = f"round(({s.name} - {float(s.offset)!r}) / {float(s.scale)!r})"
        elif s.scale != 1:
            raw = f"round({s.name} / {float(s.scale)!r})"
        else:
            raw = f"round({s.name})"
        pieces = _pieces(s, items)
        whole = len(pieces) == 1 and pieces[0][1] == 0
        lines.append(f"    r_{s.name} = {raw} & {(1 << s.length) - 1:#x}")
        for index, offset, count, shift in pieces:
            part = f"r_{s.name}" if shift == 0 else f"(r_{s.name} >> {shift})"
            if shift + count < s.length:
                part = f"({part} & {(1 << count) - 1:#x})"
            contributions[index].append(part if whole or not offset else f"({part} << {offset})")
    for i, parts in enumerate(contributions[:-1]):
        lines.append(f"    w{i} = {' | '.join(parts) if parts else '0'}")
    lines.extend(_crc_lines(items, _crc.seed_for_id(message.frame_id)))
    body = ", ".join(f"w{i}" for i in range(len(items) - 1))
    lines.append(f"    return _pack({body + ', ' if body else ''}c)")
    return "\n".join(lines) + "\n"


def _decode_source(message: Message, fields: list[Signal]) -> str:
    n = message.length
    items = _items(n)
    crc_item = f"w{len(items) - 1}"
    names = ", ".join(f"w{i}" for i in range(len(items)))
    lines = [
        "def decode(data):",
        f"    if len(data) != {n}:",
        f"        raise _DlcError({message.name!r}, len(data), {n})",
        f"    {names} = _unpack(data)",
    ]
    lines.extend(_crc_lines(items, _crc.seed_for_id(message.frame_id)))
    lines.append(f"    if c != {crc_item}:")
    lines.append(f"        raise _CrcError({message.name!r}, {crc_item}, c)")
    values = []
    for i, s in enumerate(fields):
        parts = []
        for index, offset, count, shift in _pieces(s, items):
            part = f"(w{index} >> {offset})" if offset else f"w{index}"
            if offset + count < items[index]:
                part = f"({part} & {(1 << count) - 1:#x})"
            parts.append(f"({part} << {shift})" if shift else part)
        raw = " | ".join(parts)
        if s.is_signed:
            lines.append(f"    r{i} = {raw}")
            lines.append(f"    r{i} -= (r{i} & {1 << (s.length - 1):#x}) << 1")
            raw = f"r{i}"
        if _is_plain(s):
            values.append(raw)
        elif s.offset:
            values.append(f"{raw} * {float(s.scale)!r} + {float(s.offset)!r}")
        else:
            values.append(f"{raw} * {float(s.scale)!r}")
    tail = "," if len(values) == 1 else ""
    lines.append(f"    return ({', '.join(values)}{tail})")
    return "\n".join(lines) + "\n"


def _compile(source: str, name: str, length: int) -> Callable[..., Any]:
    layout = struct.Struct(_struct_format(length))
    namespace: dict[str, Any] = {
        "_T": _crc.TABLE,
        "_P": _crc.PAIR_TABLE,
        "_pack": layout.pack,
        "_unpack": layout.unpack,
        "_RangeError": EncodeRangeError,
        "_DlcError": DlcError,
        "_CrcError": CrcError,
    }
    exec(compile(source, f"<rig codec {name}>", "exec"), namespace)
    return namespace[name]


@dataclass(frozen=True)
class SignalSpec:
    """What the host needs to know about one signal, read from the DBC."""

    name: str
    minimum: float
    maximum: float
    scale: float
    unit: str
    choices: Mapping[int, str]


class MessageCodec:
    """Encode and decode one message; `encode`/`decode` are the compiled fast paths.

    Their arguments and results are the signals in the order rig.protocol.layout declares
    (which the DBC has been checked against), wherever each signal's bits are in the frame.
    """

    def __init__(self, message: Message, layout: tuple[Field, ...]) -> None:
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.cycle_time_ms: int | None = message.cycle_time
        fields = [message.get_signal_by_name(f.name) for f in layout]
        self.signal_names: tuple[str, ...] = tuple(s.name for s in fields)
        self.signals: dict[str, SignalSpec] = {
            s.name: SignalSpec(
                s.name, float(s.minimum), float(s.maximum), float(s.scale), s.unit or "",
                {int(k): str(v) for k, v in (s.choices or {}).items()},
            )
            for s in fields
        }
        self.counter_index: int = self.signal_names.index("Counter")
        self.encode_source = _encode_source(message, fields)
        self.decode_source = _decode_source(message, fields)
        self.encode: Callable[..., bytes] = _compile(self.encode_source, "encode", self.length)
        self.decode: Callable[[bytes | bytearray], tuple] = _compile(
            self.decode_source, "decode", self.length
        )

    def encode_dict(self, values: Mapping[str, float]) -> bytes:
        """Encode from a mapping (slow path for configuration and tests); missing names are 0."""
        unknown = set(values) - set(self.signal_names)
        if unknown:
            raise KeyError(f"{self.name}: no signal {sorted(unknown)[0]} in the DBC")
        return self.encode(*(values.get(name, 0) for name in self.signal_names))

    def decode_dict(self, data: bytes | bytearray) -> dict[str, float]:
        """Decode to a mapping of signal name to value (slow path)."""
        return dict(zip(self.signal_names, self.decode(data), strict=True))

    def choice(self, signal: str, value: int) -> str:
        """The value-table name of an enumerated signal's value, or the number as text."""
        return self.signals[signal].choices.get(int(value), str(int(value)))


class Protocol:
    """Every codec of the contract, by name and by identifier, and the contract's identity:
    its version (DBC attribute ProtocolVersion) and fingerprint (rig.protocol.fingerprint)."""

    def __init__(self, db: Database, path: Path) -> None:
        self.path = path
        self.bitrate: int = bus_bitrate(db)
        self.version: int = protocol_version(db)
        self.fingerprint: int = fingerprint(db)
        self.codecs: dict[str, MessageCodec] = {
            name: MessageCodec(db.get_message_by_name(name), fields)
            for name, fields in LAYOUT.items()
        }
        self.by_id: dict[int, MessageCodec] = {c.frame_id: c for c in self.codecs.values()}
        self.sync = self.codecs["SYNC"]
        self.feedback = self.codecs["FEEDBACK"]
        self.command = self.codecs["COMMAND"]
        self.aux = self.codecs["AUX"]
        self.status = self.codecs["STATUS"]
        self.diag = self.codecs["DIAG"]
        self.config_req = self.codecs["CONFIG_REQ"]
        self.config_reply = self.codecs["CONFIG_REPLY"]

    def __getitem__(self, name: str) -> MessageCodec:
        return self.codecs[name]

    def codec_for(self, arbitration_id: int) -> MessageCodec:
        """The codec of an identifier; UnknownIdError for one the DBC does not define."""
        codec = self.by_id.get(arbitration_id)
        if codec is None:
            raise UnknownIdError(arbitration_id)
        return codec

    def decode_any(self, arbitration_id: int, data: bytes | bytearray) -> tuple[str, dict]:
        """Decode any frame of the contract to (message name, values)."""
        codec = self.codec_for(arbitration_id)
        return codec.name, codec.decode_dict(data)


def load_protocol(path: str | Path | None = None) -> Protocol:
    """Load the DBC (the packaged one by default), check it is exactly the contract
    (DbcError, one line, if not) and compile its codecs.

    The file is read every time, but a text already compiled in this process is not parsed
    again: a tune or margins probe builds a run (host and emulator, each with its protocol)
    hundreds of times, and cantools' parse was a sixth of a short run. A Protocol holds no
    state that changes after it is built, so the host and the emulator can share one.
    """
    dbc_path, text = read_dbc(path)
    return _compiled(dbc_path, text)


@functools.lru_cache(maxsize=8)
def _compiled(dbc_path: Path, text: str) -> Protocol:
    return Protocol(parse_database(dbc_path, text), dbc_path)


def counter_jump(got: int, expected: int) -> int:
    """How far a 4-bit counter moved past the expected value (0 = in sequence)."""
    return (got - expected) % COUNTER_MODULO


class CounterCheck:
    """The rolling-counter rule for one stream: each frame's counter is the last one + 1 mod 16.

    The first frame seen sets the sequence. `check` returns the jump (0 when in sequence) so the
    cycle can count without raising; `check_or_raise` is for slow paths that prefer exceptions.
    After a jump the stream resynchronises on the frame received, as a receiver on a real bus must.
    """

    def __init__(self, message: str) -> None:
        self.message = message
        self.expected: int | None = None
        self.errors = 0

    def check(self, counter: int) -> int:
        jump = 0 if self.expected is None else counter_jump(counter, self.expected)
        if jump:
            self.errors += 1
        self.expected = (counter + 1) % COUNTER_MODULO
        return jump

    def check_or_raise(self, counter: int) -> None:
        expected = self.expected
        jump = self.check(counter)
        if jump:
            raise CounterError(self.message, counter, expected or 0, jump)
