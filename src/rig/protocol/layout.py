"""What the fast codec compiles, declared: the frame contract as the code is written against it.

The driver, the emulator and the bench tools call each message's compiled `encode` with its
signals as positional arguments and unpack `decode`'s tuple in the same order, and they read
counters, flags and value-table codes as plain integers in SI-unit physical values. A DBC that
differs from this in any of those respects (one extra signal, a missing one, a flag two bits
wide, a position in millimetres, a state table renumbered) would compile and then be read
wrongly. So this table is the contract's other half: `rig.protocol.contract` checks a DBC
against it, exactly, and `rig.protocol.codec` compiles each message's functions with the
arguments in the order given here, whatever the signals' start bits are.

Every message also ends in the CRC byte (not listed: never an argument, never returned).
"""

from __future__ import annotations

from dataclasses import dataclass

COUNTER = "counter"  # 4-bit unsigned, raw = physical (the contract's rolling counter)
FLAG = "flag"  # 1-bit unsigned, raw = physical, [0|1]
CODE = "code"  # unsigned, raw = physical, its value table exactly `names` (code = index)
INTEGER = "integer"  # raw = physical (counts, seconds, a configuration value), unit `unit`
PHYSICAL = "physical"  # any linear scaling (decoded as float unless plain), SI unit `unit`


@dataclass(frozen=True)
class Field:
    """One signal as the code uses it."""

    name: str
    kind: str
    unit: str = ""
    names: tuple[str, ...] = ()  # CODE: the value table, name of code 0, 1, 2, ...


STATES = ("BOOT", "DISABLED", "ENABLED", "FAULT")
FAULT_CODES = ("NONE", "WATCHDOG", "CRC_ERRORS", "COUNTER_ERRORS", "ESTOP", "SUPPLY_LOW",
               "SENSOR_RANGE", "OVERTEMP", "INTERNAL")
CONFIG_OPS = ("READ", "WRITE")
CONFIG_PARAMS = ("NONE", "WATCHDOG_TIMEOUT_US", "POSITION_MIN_UM", "POSITION_MAX_UM",
                 "PRESSURE_MAX_PA", "SUPPLY_MIN_PA", "ERROR_LIMIT", "PROTOCOL_VERSION",
                 "FIRMWARE_VERSION", "CONTRACT_FINGERPRINT")
CONFIG_STATUS = ("OK", "UNKNOWN_PARAM", "OUT_OF_RANGE", "READ_ONLY", "NOT_WHILE_ENABLED",
                 "BAD_REQUEST")

_COUNTER = Field("Counter", COUNTER)

LAYOUT: dict[str, tuple[Field, ...]] = {
    "SYNC": (_COUNTER,),
    "FEEDBACK": (
        Field("Position", PHYSICAL, "m"), Field("PressureA", PHYSICAL, "Pa"),
        Field("PressureB", PHYSICAL, "Pa"), _COUNTER, Field("Enabled", FLAG),
        Field("Fault", FLAG), Field("WatchdogTripped", FLAG), Field("EStop", FLAG),
    ),
    "COMMAND": (
        Field("ValveVoltage", PHYSICAL, "V"), Field("Enable", FLAG), Field("FaultClear", FLAG),
        _COUNTER,
    ),
    "AUX": (
        Field("SupplyPressure", PHYSICAL, "Pa"), Field("LoadForce", PHYSICAL, "N"),
        Field("OilTemperature", PHYSICAL, "degC"), _COUNTER,
    ),
    "STATUS": (
        Field("State", CODE, names=STATES), _COUNTER,
        Field("FaultCode", CODE, names=FAULT_CODES), Field("ProtocolVersion", INTEGER),
        Field("FirmwareMajor", INTEGER), Field("FirmwareMinor", INTEGER),
        Field("Uptime", INTEGER, "s"), Field("WatchdogTrips", INTEGER),
    ),
    "DIAG": (
        Field("CrcErrors", INTEGER), Field("CounterErrors", INTEGER),
        Field("LateCommands", INTEGER), _COUNTER,
    ),
    "CONFIG_REQ": (
        Field("Op", CODE, names=CONFIG_OPS), Field("Param", CODE, names=CONFIG_PARAMS),
        Field("Value", INTEGER), _COUNTER,
    ),
    "CONFIG_REPLY": (
        Field("Status", CODE, names=CONFIG_STATUS), Field("Param", CODE, names=CONFIG_PARAMS),
        Field("Value", INTEGER), _COUNTER,
    ),
}
