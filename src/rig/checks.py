"""Cross-checks of a rig profile: values against the plant, the sensors and each other.

The schema (rig.schema) checks each value alone; these check what only makes sense together:
soft limits inside the plant's stroke, pressure limits inside the sensors' range and the supply,
an emulator that runs at the host's cycle, bus options the chosen python-can interface accepts.
All of it runs in `load_rig`, before anything opens a bus.
"""

from __future__ import annotations

import importlib
import inspect
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.errors import ConfigError

if TYPE_CHECKING:
    from rig.config import RigProfile
    from rig.tomlschema import Table

# [bus] keys an option may not repeat (python-can takes them as its own arguments).
RESERVED_BUS_KEYS = ("interface", "channel", "bitrate", "bustype", "context", "config_context")


def interface_parameters(interface: str) -> dict[str, inspect.Parameter]:
    """The keyword arguments python-can's `interface` class names in its __init__ (and
    BusABC's), without channel; None when python-can has no such interface."""
    import can

    if interface not in can.interfaces.BACKENDS:
        raise KeyError(interface)
    module_name, class_name = can.interfaces.BACKENDS[interface]
    cls = getattr(importlib.import_module(module_name), class_name)
    params: dict[str, inspect.Parameter] = {}
    for klass in (can.BusABC, cls):
        for key, p in inspect.signature(klass.__init__).parameters.items():
            if key != "self" and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
                params[key] = p
    params.pop("channel", None)
    return params


def check_bus_options(interface: str, options: dict[str, Any], bus: Table) -> None:
    """Refuse an unknown interface, an option its class does not take, one that repeats a
    [bus] key, or a value of another type than the option's default."""
    import can

    if interface not in can.interfaces.VALID_INTERFACES:
        raise bus.error("interface", f"{interface!r} is not a python-can interface (known: "
                        f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))})")
    where = "options"
    for key in options:
        if key in RESERVED_BUS_KEYS:
            raise bus.error(f"{where}.{key}", f"set [bus] {key}, not an option")
    try:
        params = interface_parameters(interface)
    except (ImportError, OSError, AttributeError) as exc:
        if options:
            raise bus.error("interface", f"cannot check options: python-can's {interface} "
                            f"interface does not load ({type(exc).__name__})") from None
        return
    for key, value in options.items():
        if key not in params:
            known = ", ".join(k for k in params if k not in RESERVED_BUS_KEYS)
            raise bus.error(f"{where}.{key}", f"not an option of python-can's {interface} "
                            f"interface (known: {known})")
        _check_option_type(bus, f"{where}.{key}", value, params[key].default)
    if interface == "virtual" and options.get("rx_queue_size", 0) != 0:
        # python-can's virtual bus then blocks a sender while the queue is full; host and
        # emulator share one thread on it: a burst larger than the queue deadlocked the rig
        # (3 did, at the first DIAG; SIGTERM did not end it, only SIGKILL).
        raise bus.error(f"{where}.rx_queue_size", "a bounded queue can deadlock the in-process "
                        "rig (the emulator's send waits for a host that cannot read): leave it "
                        "out (0, unbounded)")


def _check_option_type(bus: Table, key: str, value: Any, default: Any) -> None:
    """The value against the type of the option's default; an option with no default (None)
    takes a scalar, can_filters a list of {can_id, can_mask[, extended]}; an enumeration cannot
    be written in TOML."""
    import enum

    if key.endswith(".can_filters"):
        _check_filters(bus, key, value)
    elif isinstance(default, enum.Enum):
        raise bus.error(key, f"takes a python-can {type(default).__name__}, which a profile "
                        "cannot give: leave it out")
    elif default is None or default is inspect.Parameter.empty:
        if isinstance(value, (dict, list)) or (
                isinstance(value, float) and not math.isfinite(value)):
            raise bus.error(key, f"expected a string, true/false or a finite number, "
                            f"got {value!r}")
    elif isinstance(default, bool):
        if not isinstance(value, bool):
            raise bus.error(key, f"expected true or false, got {value!r}")
    elif isinstance(default, (int, float)) and not hasattr(default, "name"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bus.error(key, f"expected a number, got {value!r}")
        if isinstance(default, int) and not isinstance(value, int):
            raise bus.error(key, f"expected a whole number (python-can's default is {default}), "
                            f"got {value!r}")
        if not math.isfinite(value) or value < 0 or value > 1e9:
            raise bus.error(key, f"{value!r} is not a finite number in [0, 1e9]")
    elif isinstance(default, str) and not isinstance(value, str):
        raise bus.error(key, f"expected a string, got {value!r}")


def _check_filters(bus: Table, key: str, value: Any) -> None:
    if not isinstance(value, list):
        raise bus.error(key, "expected a list of { can_id, can_mask } tables")
    for i, item in enumerate(value):
        if not isinstance(item, dict) or not {"can_id", "can_mask"} <= set(item) or not (
                set(item) <= {"can_id", "can_mask", "extended"}):
            raise bus.error(f"{key}[{i}]", "expected { can_id, can_mask[, extended] }")
        for k in ("can_id", "can_mask"):
            v = item[k]
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 0x1FFFFFFF:
                raise bus.error(f"{key}[{i}].{k}", f"expected an identifier 0..0x1FFFFFFF, "
                                f"got {v!r}")
        if not isinstance(item.get("extended", False), bool):
            raise bus.error(f"{key}[{i}].extended", "expected true or false")


def check_rig(rig: RigProfile) -> None:
    """Cross-check a parsed profile against its plant model, the sensors and its emulator."""
    from rig.plant import PlantConfigError, load_plant

    source = str(rig.source or "<rig>")
    try:
        plant = load_plant(rig.model_plant)
    except PlantConfigError as exc:
        raise ConfigError(f"{source}: model.plant: {exc}") from None
    _check_limits(rig, plant, source)
    if rig.emulator is not None:
        check_emulator_table(rig, source)


def sensor_ranges(dbc: Path | None = None) -> dict[str, tuple[float, float]]:
    """(min, max) of the position, pressure and valve-voltage signals in the host's DBC (the
    profile's [protocol] dbc, else the shipped one): what the interlocks can ever see."""
    from rig.protocol import load_protocol

    protocol = load_protocol(dbc)
    out = {}
    for message, signal in ((protocol.feedback, "Position"), (protocol.feedback, "PressureA"),
                            (protocol.feedback, "PressureB"), (protocol.aux, "SupplyPressure"),
                            (protocol.command, "ValveVoltage")):
        spec = message.signals[signal]
        out[signal] = (float(spec.minimum), float(spec.maximum))
    return out


def _check_limits(rig: RigProfile, plant: Any, source: str) -> None:
    lim = rig.limits
    where = f"{source}: limits"
    stroke = f"the plant's stroke [{plant.y_min:g}, {plant.y_max:g}] m ({plant.name})"
    for key in ("position_min_m", "position_max_m"):
        value = getattr(lim, key).value
        if not plant.y_min <= value <= plant.y_max:
            raise ConfigError(f"{where}.{key}: {value:g} m is outside {stroke}")
    if lim.tracking_error_max_m.value > plant.stroke:
        raise ConfigError(f"{where}.tracking_error_max_m: {lim.tracking_error_max_m.value:g} m"
                          f" is more than {stroke}")
    _check_signal_ranges(rig, sensor_ranges(rig.dbc_file), where)
    if lim.supply_min_pa.value >= plant.Ps:
        raise ConfigError(f"{where}.supply_min_pa: {lim.supply_min_pa.value:g} Pa is not below "
                          f"the supply Ps = {plant.Ps:g} Pa")
    if lim.u_max_v > plant.u_max:
        raise ConfigError(f"{where}.u_max_v: {lim.u_max_v:g} V is beyond the plant's valve "
                          f"limit u_max = {plant.u_max:g} V")


def _check_signal_ranges(rig: RigProfile, ranges: dict[str, tuple[float, float]],
                         where: str) -> None:
    """Each limit within what its signal in the DBC can carry: a soft limit or a pressure
    limit beyond the sensor's range could never trip, and a voltage beyond COMMAND's range is
    refused by the codec (sent as 0 V, disabled) whenever the controller asks for it."""
    lim = rig.limits
    dbc = rig.dbc_file or "the shipped DBC"
    y_lo, y_hi = ranges["Position"]
    for key in ("position_min_m", "position_max_m"):
        value = getattr(lim, key).value
        if not y_lo < value < y_hi:
            raise ConfigError(f"{where}.{key}: {value:g} m is not inside FEEDBACK.Position's "
                              f"range ({y_lo:g} to {y_hi:g} m in {dbc}): it could never trip")
    p_top = min(ranges["PressureA"][1], ranges["PressureB"][1])
    if lim.pressure_max_pa.value > p_top:
        raise ConfigError(f"{where}.pressure_max_pa: {lim.pressure_max_pa.value:g} Pa is beyond "
                          f"the pressure sensors' range (0 to {p_top:g} Pa in {dbc})")
    supply_top = ranges["SupplyPressure"][1]
    if lim.supply_min_pa.value >= supply_top:
        raise ConfigError(f"{where}.supply_min_pa: {lim.supply_min_pa.value:g} Pa is not below "
                          f"the supply sensor's top {supply_top:g} Pa (in {dbc})")
    u_lo, u_hi = ranges["ValveVoltage"]
    if lim.u_max_v > min(-u_lo, u_hi):
        raise ConfigError(f"{where}.u_max_v: {lim.u_max_v:g} V is beyond COMMAND.ValveVoltage's "
                          f"range ({u_lo:g} to {u_hi:g} V in {dbc})")


def check_emulator_table(rig: RigProfile, source: str) -> None:
    """The [emulator] table read by its schema, then against the host's cycle and its plant."""
    from rig.emulator import EmulatorConfigError, emulator_config_from_table
    from rig.emulator.config import check_against_plant
    from rig.plant import PlantConfigError, load_plant

    table = dict(rig.emulator or {})
    period = rig.cycle.period_s
    given = table.get("period_s")
    try:
        config = emulator_config_from_table({"period_s": period, **table}, source)
    except EmulatorConfigError as exc:
        raise ConfigError(str(exc)) from None
    where = f"{source}: emulator"
    if given is not None and abs(config.period_s - period) > 1e-9 * period:
        raise ConfigError(f"{where}.period_s: {config.period_s:g} s differs from the host's "
                          f"cycle.period_s = {period:g} s")
    if config.watchdog_s < 2 * period:
        raise ConfigError(f"{where}.watchdog_s: {config.watchdog_s:g} s is shorter than two "
                          f"cycles ({2 * period:g} s)")
    if config.plant_dt > period:
        raise ConfigError(f"{where}.plant_dt: {config.plant_dt:g} s is longer than the cycle "
                          f"({period:g} s)")
    if config.dbc is not None and not Path(config.dbc).exists():  # paths: parse_rig
        raise ConfigError(f"{where}.dbc: {config.dbc}: no such file")
    try:
        plant = load_plant(config.plant)
    except PlantConfigError as exc:
        raise ConfigError(f"{where}.plant: {exc}") from None
    try:
        check_against_plant(config, plant, where)
    except EmulatorConfigError as exc:
        raise ConfigError(str(exc)) from None
    lim = rig.limits
    for key, value, host, outside in (
            ("position_min_m", config.position_min_m, lim.position_min_m.value, "below"),
            ("position_max_m", config.position_max_m, lim.position_max_m.value, "above")):
        if (value > host) if outside == "below" else (value < host):
            raise ConfigError(f"{where}.{key}: {value:g} m is inside the host's soft limit "
                              f"limits.{key} = {host:g} m: the conditioner's plausibility "
                              f"range must lie outside it (the host names the cause first)")
