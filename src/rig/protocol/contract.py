"""The frame contract: load dbc/conditioner.dbc with cantools and check it has what rig needs.

The DBC is the single source of truth for identifiers, layouts, scales and ranges; this module
only checks that the file names every message and signal the host and the emulator rely on, and
that each frame ends in the CRC byte and carries a 4-bit counter, so that a broken or foreign DBC
is refused at start-up with one line naming the file, message and signal, never mid-run.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from rig.protocol.errors import DbcError

REQUIRED: dict[str, tuple[str, ...]] = {
    "SYNC": ("Counter", "CRC"),
    "FEEDBACK": (
        "Position", "PressureA", "PressureB", "Counter",
        "Enabled", "Fault", "WatchdogTripped", "EStop", "CRC",
    ),
    "COMMAND": ("ValveVoltage", "Enable", "FaultClear", "Counter", "CRC"),
    "AUX": ("SupplyPressure", "LoadForce", "OilTemperature", "Counter", "CRC"),
    "STATUS": (
        "State", "Counter", "FaultCode", "ProtocolVersion",
        "FirmwareMajor", "FirmwareMinor", "Uptime", "WatchdogTrips", "CRC",
    ),
    "DIAG": ("CrcErrors", "CounterErrors", "LateCommands", "Counter", "CRC"),
    "CONFIG_REQ": ("Op", "Param", "Value", "Counter", "CRC"),
    "CONFIG_REPLY": ("Status", "Param", "Value", "Counter", "CRC"),
}


def default_dbc_path() -> Path:
    """The DBC shipped inside the package (a link to dbc/conditioner.dbc in the source tree)."""
    return Path(str(resources.files("rig") / "data" / "conditioner.dbc"))


def load_database(path: str | Path | None = None) -> tuple[Database, Path]:
    """Load and check the DBC; every failure is a one-line DbcError naming the file."""
    dbc_path = Path(path) if path is not None else default_dbc_path()
    try:
        db = cantools.database.load_file(str(dbc_path), database_format="dbc", strict=True)
    except FileNotFoundError:
        raise DbcError(f"{dbc_path}: no such file") from None
    except Exception as exc:  # cantools raises several unrelated types for a bad file
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise DbcError(f"{dbc_path}: not a valid DBC: {reason}") from None
    for name, signals in REQUIRED.items():
        try:
            message = db.get_message_by_name(name)
        except KeyError:
            raise DbcError(f"{dbc_path}: message {name} is missing") from None
        present = {s.name for s in message.signals}
        for signal in signals:
            if signal not in present:
                raise DbcError(f"{dbc_path}: signal {name}.{signal} is missing")
        _check_frame_shape(dbc_path, message)
    return db, dbc_path


def _check_frame_shape(path: Path, message: Message) -> None:
    """Every frame: CRC in the last byte, a 4-bit counter, little-endian integer signals."""
    if message.is_extended_frame or message.frame_id > 0x7FF:
        raise DbcError(f"{path}: message {message.name} must use an 11-bit identifier")
    if message.is_multiplexed():
        raise DbcError(f"{path}: message {message.name} must not be multiplexed")
    crc = message.get_signal_by_name("CRC")
    last_byte = 8 * (message.length - 1)
    if crc.length != 8 or crc.start != last_byte or crc.byte_order != "little_endian":
        raise DbcError(f"{path}: signal {message.name}.CRC must be the last byte of the frame")
    counter = message.get_signal_by_name("Counter")
    if counter.length != 4 or counter.is_signed:
        raise DbcError(f"{path}: signal {message.name}.Counter must be a 4-bit unsigned counter")
    for signal in message.signals:
        where = f"{path}: signal {message.name}.{signal.name}"
        if signal.byte_order != "little_endian":
            raise DbcError(f"{where} must be little-endian (Intel)")
        if signal.is_float:
            raise DbcError(f"{where} must be an integer signal")
        if signal.minimum is None or signal.maximum is None:
            raise DbcError(f"{where} needs a [min|max] range")
        raw_lo, raw_hi = (
            (-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1)
            if signal.is_signed
            else (0, (1 << signal.length) - 1)
        )
        for bound in (signal.minimum, signal.maximum):
            raw = round((bound - signal.offset) / signal.scale)
            if not raw_lo <= raw <= raw_hi:
                raise DbcError(f"{where}: range bound {bound} does not fit {signal.length} bits")


def bus_bitrate(db: Database) -> int:
    """The bitrate the contract asks for (DBC attribute Baudrate), in bit/s."""
    attribute = db.dbc.attributes.get("Baudrate") if db.dbc else None
    if attribute is not None:
        return int(attribute.value)
    definition = db.dbc.attribute_definitions.get("Baudrate") if db.dbc else None
    if definition is not None and definition.default_value is not None:
        return int(definition.default_value)
    return 1_000_000


def protocol_version(db: Database) -> int:
    """The contract version (DBC attribute ProtocolVersion) that the conditioner must report."""
    attribute = db.dbc.attributes.get("ProtocolVersion") if db.dbc else None
    return int(attribute.value) if attribute is not None else 0
