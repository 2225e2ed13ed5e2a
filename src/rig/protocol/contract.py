"""The frame contract: load a DBC with cantools and check it is exactly what the codec compiles.

The DBC is the single source of truth for identifiers, layouts, scales and ranges; the code
that encodes and reads the frames is written against `rig.protocol.layout`. This module checks
the one against the other, exactly: the same messages, each with the same signals (no more, no
fewer), each signal of the kind the code reads it as, every frame ending in its CRC byte, and
every layout the compiled codec reproduces bit for bit (little-endian integers, ranges that fit
their bits, 11-bit identifiers, no multiplexing). A DBC that fails is refused at start-up with
one line naming the file, the message or signal and the reason (DbcError), before any bus is
opened; never mid-run, where an unforeseen layout would fail inside the cycle or the safe stop.
"""

from __future__ import annotations

import logging
import math
from importlib import resources
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

from rig.protocol.errors import DbcError
from rig.protocol.files import NotARegularFile, read_regular
from rig.protocol.layout import CODE, COUNTER, FLAG, INTEGER, LAYOUT, PHYSICAL, Field

# Every message and signal of the contract (the CRC included), for tests and tools.
REQUIRED: dict[str, tuple[str, ...]] = {
    name: (*(f.name for f in fields), "CRC") for name, fields in LAYOUT.items()
}
# The contract's DBC is a few kB; a file far larger is not it (and cantools would parse it all).
MAX_DBC_BYTES = 4 * 1024 * 1024


def default_dbc_path() -> Path:
    """The DBC shipped inside the package (a link to dbc/conditioner.dbc in the source tree)."""
    return Path(str(resources.files("rig") / "data" / "conditioner.dbc"))


class _Collect(logging.Handler):
    """Keeps cantools' warnings (e.g. two messages with one identifier) for the one-line error
    instead of letting logging print them as extra lines."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def _read(path: Path) -> str:
    try:
        data = read_regular(path, MAX_DBC_BYTES)
    except FileNotFoundError:
        raise DbcError(path, "no such file") from None
    except IsADirectoryError:
        raise DbcError(path, "is a directory, not a DBC file") from None
    except NotARegularFile as exc:  # a FIFO would block for good, /dev/zero never end
        raise DbcError(path, f"{exc}, not a DBC file") from None
    except (OSError, ValueError) as exc:
        raise DbcError(path, f"cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if len(data) > MAX_DBC_BYTES:
        raise DbcError(path, f"larger than {MAX_DBC_BYTES // 1024} kB: not this contract's DBC")
    # cantools' own encoding for DBC files: every byte decodes, so a binary file is a syntax
    # error below rather than a UnicodeDecodeError here.
    text = data.decode("cp1252", errors="replace")
    if not text.strip():
        raise DbcError(path, "empty file, not a DBC")
    return text


def read_dbc(path: str | Path | None = None) -> tuple[Path, str]:
    """The DBC's path (the packaged one by default) and its text; DbcError if unreadable."""
    dbc_path = Path(path) if path is not None else default_dbc_path()
    return dbc_path, _read(dbc_path)


def load_database(path: str | Path | None = None) -> tuple[Database, Path]:
    """Load and check the DBC (the packaged one by default); every failure is a DbcError."""
    dbc_path, text = read_dbc(path)
    return parse_database(dbc_path, text), dbc_path


def parse_database(dbc_path: Path, text: str) -> Database:
    """Parse a DBC's text and check it is exactly the contract (DbcError naming dbc_path)."""
    logger = logging.getLogger("cantools")
    collect = _Collect()
    logger.addHandler(collect)
    propagate, logger.propagate = logger.propagate, False
    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises several unrelated types for a bad file
        reason = " ".join(str(exc).split()) or type(exc).__name__
        if reason.startswith('DBC: "') and reason.endswith('"'):
            reason = reason[6:-1]  # cantools' wrapping of its parser's message
        raise DbcError(dbc_path, f"not a valid DBC: {reason}") from None
    finally:
        logger.removeHandler(collect)
        logger.propagate = propagate
    if collect.messages:
        raise DbcError(dbc_path, f"not a valid DBC: {' '.join(collect.messages[0].split())}")
    check_contract(db, dbc_path)
    return db


def check_contract(db: Database, path: Path) -> None:
    """Raise DbcError unless `db` is exactly the contract of rig.protocol.layout."""
    names = [m.name for m in db.messages]
    for name in LAYOUT:
        if name not in names:
            raise DbcError(path, "message missing (the contract has "
                           f"{', '.join(LAYOUT)})", name)
    for name in names:
        if name not in LAYOUT:
            raise DbcError(path, f"message not in the contract ({', '.join(LAYOUT)}); "
                           "the codec would not know it", name)
    # (two messages with one name or identifier: cantools' warning, refused in load_database)
    for message in db.messages:
        _check_message(path, message, LAYOUT[message.name])
    version = _attribute(db, "ProtocolVersion")
    if version is None or not 0 <= version <= 255:
        raise DbcError(path, 'needs the attribute ProtocolVersion (0 to 255): '
                       'BA_DEF_ "ProtocolVersion" INT 0 255; BA_ "ProtocolVersion" <n>;')


def _check_message(path: Path, message: Message, fields: tuple[Field, ...]) -> None:
    name = message.name
    if message.is_extended_frame or message.frame_id > 0x7FF:
        raise DbcError(path, "must use an 11-bit identifier", name)
    if message.is_fd or not 1 <= message.length <= 8:
        raise DbcError(path, f"DLC {message.length}: must be a classic CAN frame of 1 to 8 "
                       "bytes", name)
    if message.is_multiplexed():
        raise DbcError(path, "must not be multiplexed", name)
    present = [s.name for s in message.signals]
    wanted = [f.name for f in fields] + ["CRC"]
    for signal in wanted:
        if signal not in present:
            raise DbcError(path, f"signal missing ({name} has {', '.join(wanted)})",
                           f"{name}.{signal}")
    for signal in present:
        if signal not in wanted:
            raise DbcError(path, f"signal not in the contract ({name} has "
                           f"{', '.join(wanted)}); the codec would not encode it",
                           f"{name}.{signal}")
    crc = message.get_signal_by_name("CRC")
    if (crc.length != 8 or crc.start != 8 * (message.length - 1) or crc.is_signed
            or crc.scale != 1 or crc.offset != 0):
        raise DbcError(path, "must be the last byte of the frame, unsigned, scale 1, offset 0",
                       f"{name}.CRC")
    for signal in message.signals:
        _check_signal(path, name, signal)
    for field in fields:
        _check_kind(path, name, message.get_signal_by_name(field.name), field)


def _check_signal(path: Path, message: str, signal: Signal) -> None:
    """What the compiled codec needs of every signal to match cantools bit for bit."""
    item = f"{message}.{signal.name}"
    if signal.byte_order != "little_endian":
        raise DbcError(path, "must be little-endian (Intel, @1)", item)
    if signal.is_float:
        raise DbcError(path, "must be an integer signal, not IEEE float", item)
    if not (math.isfinite(signal.scale) and signal.scale != 0 and math.isfinite(signal.offset)):
        raise DbcError(path, f"scale {signal.scale} / offset {signal.offset}: must be finite, "
                       "scale non-zero", item)
    if signal.minimum is None or signal.maximum is None:
        raise DbcError(path, "needs a [min|max] range", item)
    if not signal.minimum <= signal.maximum:
        raise DbcError(path, f"range [{signal.minimum}|{signal.maximum}]: min above max", item)
    raw_lo, raw_hi = (
        (-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1)
        if signal.is_signed else (0, (1 << signal.length) - 1)
    )
    for bound in (signal.minimum, signal.maximum):
        raw = round((bound - signal.offset) / signal.scale)
        if not raw_lo <= raw <= raw_hi:
            raise DbcError(path, f"range bound {bound} does not fit {signal.length} bits", item)


def _check_kind(path: Path, message: str, signal: Signal, field: Field) -> None:
    """What the code that reads the decoded value assumes of it (rig.protocol.layout)."""
    item = f"{message}.{signal.name}"
    plain = signal.scale == 1 and signal.offset == 0
    if field.kind != PHYSICAL and not plain:
        raise DbcError(path, f"must be a plain integer (scale 1, offset 0), is "
                       f"({signal.scale},{signal.offset})", item)
    if field.kind in (COUNTER, FLAG, CODE) and signal.is_signed:
        raise DbcError(path, "must be unsigned", item)
    if field.kind == COUNTER and (signal.length, signal.minimum, signal.maximum) != (4, 0, 15):
        raise DbcError(path, "must be a 4-bit unsigned counter [0|15]", item)
    if field.kind == FLAG and (signal.length, signal.minimum, signal.maximum) != (1, 0, 1):
        raise DbcError(path, "must be a 1-bit flag [0|1]", item)
    if field.kind == CODE:
        table = {int(k): str(v) for k, v in (signal.choices or {}).items()}
        want = dict(enumerate(field.names))
        if table != want:
            expected = " ".join(f'{k} "{v}"' for k, v in want.items())
            raise DbcError(path, f"value table must be exactly {expected}", item)
        if signal.minimum != 0 or signal.maximum != len(field.names) - 1:
            raise DbcError(path, f"range must be [0|{len(field.names) - 1}] (its value table)",
                           item)
    if field.kind in (INTEGER, PHYSICAL) and (signal.unit or "") != field.unit:
        raise DbcError(path, f"unit {signal.unit or ''!r}: the code reads it in "
                       f"{field.unit or 'no unit'!r}", item)


def _attribute(db: Database, name: str) -> int | None:
    """A database attribute's value (BA_), else its default (BA_DEF_DEF_), else None."""
    attribute = db.dbc.attributes.get(name) if db.dbc else None
    definition = db.dbc.attribute_definitions.get(name) if db.dbc else None
    value = attribute.value if attribute is not None else (
        definition.default_value if definition is not None else None)
    try:
        return None if value is None else int(value)
    except (TypeError, ValueError):  # e.g. a STRING attribute
        return None


def bus_bitrate(db: Database) -> int:
    """The bitrate the contract asks for (DBC attribute Baudrate), in bit/s."""
    bitrate = _attribute(db, "Baudrate")
    return 1_000_000 if bitrate is None else bitrate


def protocol_version(db: Database) -> int:
    """The contract version (DBC attribute ProtocolVersion) that the conditioner must report
    in STATUS.ProtocolVersion; check_contract has made sure there is one."""
    version = _attribute(db, "ProtocolVersion")
    return 0 if version is None else version
