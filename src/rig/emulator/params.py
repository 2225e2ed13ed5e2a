"""The ConfigParam table: CONFIG_REQ reads and writes of the conditioner's settings.

Why a unit of its own: it is the one place that maps the DBC's parameter names to the
settings of the state machine and its limits, with the ranges a write must respect.
FIRMWARE_VERSION reads as major·256 + minor; CONTRACT_FINGERPRINT as the fingerprint of the
emulator's own DBC (rig.protocol.fingerprint), as an int32, as firmware bakes in its build's.
"""

from __future__ import annotations

from rig.emulator.machine import Limits, StateMachine, codes
from rig.emulator.stepping import Sensors
from rig.protocol import Protocol
from rig.protocol.fingerprint import as_config_value

FIRMWARE = (1, 0)
READ_ONLY_PARAMS = ("PROTOCOL_VERSION", "FIRMWARE_VERSION", "CONTRACT_FINGERPRINT")


class ParamTable:
    """Answers a CONFIG_REQ: (status name, param, value after the request)."""

    __slots__ = ("limits", "machine", "names", "none", "protocol", "sensors", "status")

    def __init__(self, protocol: Protocol, machine: StateMachine, sensors: Sensors) -> None:
        self.protocol = protocol
        self.machine = machine
        self.limits: Limits = machine.limits
        self.sensors = sensors
        self.names = protocol.config_req.signals["Param"].choices
        self.none = next(c for c, n in self.names.items() if n == "NONE")
        self.status = codes(protocol.config_reply, "Status")  # CONFIG_REPLY.Status codes

    def request(self, op: int, param: int, value: int) -> tuple[str, int, int]:
        """Op 0 reads, any other writes; writes are refused while ENABLED."""
        name = self.names.get(param)
        if name is None:  # not encodable in CONFIG_REPLY.Param either
            return "UNKNOWN_PARAM", self.none, 0
        if name == "NONE":
            return "UNKNOWN_PARAM", param, 0
        current = self.read(name)
        if op == 0:
            return "OK", param, current
        if name in READ_ONLY_PARAMS:
            return "READ_ONLY", param, current
        if self.machine.state == self.machine.ENABLED:
            return "NOT_WHILE_ENABLED", param, current
        refusal = self.write(name, value)
        if refusal is not None:
            return refusal, param, current
        return "OK", param, self.read(name)

    def read(self, name: str) -> int:
        lim = self.limits
        if name == "WATCHDOG_TIMEOUT_US":
            return round(self.machine.watchdog_s * 1e6)
        if name == "POSITION_MIN_UM":
            return round(lim.position_min_m * 1e6)
        if name == "POSITION_MAX_UM":
            return round(lim.position_max_m * 1e6)
        if name == "PRESSURE_MAX_PA":
            return round(lim.pressure_max_Pa)
        if name == "SUPPLY_MIN_PA":
            return round(lim.supply_min_Pa)
        if name == "ERROR_LIMIT":
            return lim.error_limit
        if name == "PROTOCOL_VERSION":
            return self.protocol.version
        if name == "CONTRACT_FINGERPRINT":
            return as_config_value(self.protocol.fingerprint)
        return FIRMWARE[0] * 256 + FIRMWARE[1]

    def write(self, name: str, value: int) -> str | None:
        """Apply a write; the refusal status (nothing changed) or None when done.

        Accepted ranges: watchdog 1 ms .. 10 s; positions within the A/D range with
        min < max (else BAD_REQUEST); pressures within the A/D range; error limit 1 .. 65535.
        """
        lim = self.limits
        if name == "WATCHDOG_TIMEOUT_US":
            if not 1000 <= value <= 10_000_000:
                return "OUT_OF_RANGE"
            self.machine.watchdog_s = value * 1e-6
        elif name in ("POSITION_MIN_UM", "POSITION_MAX_UM"):
            q = self.sensors.q_pos
            if not round(q.lo * 1e6) <= value <= round(q.hi * 1e6):
                return "OUT_OF_RANGE"
            lo_um = value if name == "POSITION_MIN_UM" else round(lim.position_min_m * 1e6)
            hi_um = value if name == "POSITION_MAX_UM" else round(lim.position_max_m * 1e6)
            if lo_um >= hi_um:
                return "BAD_REQUEST"
            lim.position_min_m, lim.position_max_m = lo_um * 1e-6, hi_um * 1e-6
        elif name in ("PRESSURE_MAX_PA", "SUPPLY_MIN_PA"):
            if not 0 <= value <= round(self.sensors.q_pa.hi):
                return "OUT_OF_RANGE"
            if name == "PRESSURE_MAX_PA":
                lim.pressure_max_Pa = float(value)
            else:
                lim.supply_min_Pa = float(value)
        else:  # ERROR_LIMIT
            if not 1 <= value <= 65535:
                return "OUT_OF_RANGE"
            lim.set_error_limit(value)
        return None
