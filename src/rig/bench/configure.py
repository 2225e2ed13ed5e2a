"""`rig config`: read and write the conditioner's parameters over CONFIG_REQ / CONFIG_REPLY.

Every write is proven, not assumed: the reply must carry the request's counter and parameter,
say OK, and the value read back must be the value written. Parameters are volatile on the
conditioner (every boot starts from the defaults, dbc/README.md section 7), so a bench that
needs other limits sets them after each power-up, before `rig check`.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.bench.session import READ, WRITE, BenchSession
from rig.errors import RigError
from rig.protocol.fingerprint import describe, from_config_value

#: Parameter name -> (unit in the frame, unit shown, factor frame unit -> shown unit).
DISPLAY = {
    "WATCHDOG_TIMEOUT_US": ("µs", "ms", 1e-3),
    "POSITION_MIN_UM": ("µm", "mm", 1e-3),
    "POSITION_MAX_UM": ("µm", "mm", 1e-3),
    "PRESSURE_MAX_PA": ("Pa", "bar", 1e-5),
    "SUPPLY_MIN_PA": ("Pa", "bar", 1e-5),
    "ERROR_LIMIT": ("count", "count", 1.0),
    "PROTOCOL_VERSION": ("–", "–", 1.0),
    "FIRMWARE_VERSION": ("–", "–", 1.0),
    "CONTRACT_FINGERPRINT": ("–", "–", 1.0),
}


class ConfigRequestError(RigError):
    """A CONFIG_REQ went unanswered, was refused, or the value read back is not the one written."""


@dataclass(frozen=True)
class ParamValue:
    name: str
    code: int
    value: int  # in the frame's unit (µs, µm, Pa, count)

    @property
    def shown(self) -> str:
        """The value in the operator's unit (ms, mm, bar), or MAJOR.MINOR for the firmware."""
        if self.name == "FIRMWARE_VERSION":
            return f"{self.value >> 8}.{self.value & 0xFF}"
        if self.name == "CONTRACT_FINGERPRINT":
            return describe(from_config_value(self.value))
        _, unit, factor = DISPLAY.get(self.name, ("", "", 1.0))
        if factor == 1.0:
            return str(self.value)
        return f"{self.value * factor:g} {unit}"


def param_codes(session: BenchSession) -> dict[str, int]:
    """Parameter name -> code, from the DBC's value table (NONE excluded)."""
    choices = session.protocol.config_req.signals["Param"].choices
    return {name: code for code, name in choices.items() if name != "NONE"}


def _status_names(session: BenchSession) -> dict[int, str]:
    return session.protocol.config_reply.signals["Status"].choices


def request(session: BenchSession, op: int, name: str, value: int = 0) -> ParamValue:
    """One checked CONFIG_REQ; raises ConfigRequestError (one line) for anything but OK."""
    code = param_codes(session)[name]
    verb = "write" if op == WRITE else "read"
    counter, reply = session.config(op, code, value)
    if reply is None:
        raise ConfigRequestError(
            f"config {verb} {name}: no CONFIG_REPLY within the timeout (is the conditioner on "
            f"{session.rig.bus.describe()}?)")
    status, param, got, reply_counter = reply
    if reply_counter != counter:
        raise ConfigRequestError(
            f"config {verb} {name}: CONFIG_REPLY counter {reply_counter}, request carried "
            f"{counter} (a stale or foreign reply)")
    if param != code:
        raise ConfigRequestError(
            f"config {verb} {name}: CONFIG_REPLY is about parameter {param}, not {code}")
    if status != 0:
        status_name = _status_names(session).get(status, str(status))
        raise ConfigRequestError(
            f"config {verb} {name}={value}: refused with {status_name} (value stays {got})")
    if op == WRITE and got != value:
        raise ConfigRequestError(
            f"config write {name}: wrote {value}, the conditioner reads back {got}")
    return ParamValue(name, code, got)


def read_all(session: BenchSession) -> list[ParamValue]:
    """Every parameter of the DBC's table, in code order."""
    codes = param_codes(session)
    return [request(session, READ, name) for name in sorted(codes, key=codes.get)]


def write_params(session: BenchSession, values: dict[str, int]) -> list[tuple[ParamValue,
                                                                               ParamValue]]:
    """Write `values` (frame units) and return (old, new) per parameter, each read back.

    The position range is written in the order that keeps min < max at every step: moving the
    whole range above the current maximum writes the maximum first.
    """
    names = list(values)
    if "POSITION_MIN_UM" in values and "POSITION_MAX_UM" in values:
        current_max = request(session, READ, "POSITION_MAX_UM").value
        first, second = (("POSITION_MAX_UM", "POSITION_MIN_UM")
                         if values["POSITION_MIN_UM"] >= current_max
                         else ("POSITION_MIN_UM", "POSITION_MAX_UM"))
        names = [n for n in names if not n.startswith("POSITION_")] + [first, second]
    changes = []
    for name in names:
        old = request(session, READ, name)
        request(session, WRITE, name, values[name])
        changes.append((old, request(session, READ, name)))
    return changes
