"""The emulator's settings and the parser of a rig profile's `[emulator]` table.

Keys of the table are exactly the EmulatorConfig field names (SI units), plus `faults`, a list
of fault event tables (`[[emulator.faults]]`). The parser is strict for the same reason as the
plant loader: a misspelt key would silently give a different emulator than the one described.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from rig.emulator.faults import EmulatorConfigError, FaultEvent, fault_event

MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulated conditioner and plant behave.

    plant: shipped plant name ('paper', 'bench') or a TOML path; mode: 'lockstep' (plant time
    advanced by the frames, deterministic) or 'realtime' (plant follows time.monotonic); seed:
    sensor-noise seed; period_s: the host's cycle (lockstep: plant time per SYNC); dead_time_s:
    sample-to-actuation delay in lockstep; watchdog_s: command watchdog; position_noise_m /
    pressure_noise_Pa: standard deviation of the Gaussian sensor noise (one A/D code each by
    default); error_limit: CRC (or counter) errors within 1 s that latch CRC_ERRORS
    (COUNTER_ERRORS); plant_dt: RK4 step; y0: initial position; oil_temperature_C: reported
    oil temperature; position_min_m / position_max_m / pressure_max_Pa / supply_min_Pa: the
    plausibility limits (SENSOR_RANGE, SUPPLY_LOW faults); faults: scheduled fault events;
    dbc: the conditioner's own frame contract, a DBC path (None: the DBC shipped with rig), so
    that a firmware whose DBC differs from the host's can be staged.
    """

    plant: str = "bench"
    mode: str = "realtime"
    seed: int = 0
    period_s: float = 0.001
    dead_time_s: float = 0.0003
    watchdog_s: float = 0.020
    position_noise_m: float = 4e-6
    pressure_noise_Pa: float = 400.0
    error_limit: int = 10
    plant_dt: float = 1e-4
    y0: float = 0.0
    oil_temperature_C: float = 40.0
    position_min_m: float = -0.130
    position_max_m: float = 0.130
    pressure_max_Pa: float = 25.0e6
    supply_min_Pa: float = 5.0e6
    faults: tuple[FaultEvent, ...] = ()
    dbc: str | None = None

    def __post_init__(self) -> None:
        check_config(self, "EmulatorConfig")


_POSITIVE = ("period_s", "watchdog_s", "plant_dt")
_NON_NEGATIVE = ("dead_time_s", "position_noise_m", "pressure_noise_Pa", "pressure_max_Pa",
                 "supply_min_Pa")


def check_config(config: EmulatorConfig, source: str) -> None:
    """Raise EmulatorConfigError for a value no conditioner could have."""
    if config.mode not in MODES:
        raise EmulatorConfigError(
            f"{source}: mode: must be one of {', '.join(MODES)}, got {config.mode!r}")
    for key in _POSITIVE + _NON_NEGATIVE:
        value = getattr(config, key)
        if not math.isfinite(value) or value < 0.0 or (key in _POSITIVE and value == 0.0):
            bound = "> 0" if key in _POSITIVE else ">= 0"
            raise EmulatorConfigError(f"{source}: {key}: must be finite and {bound}, got {value!r}")
    if config.dead_time_s >= config.period_s:
        raise EmulatorConfigError(
            f"{source}: dead_time_s: must be shorter than period_s ({config.period_s})")
    if config.error_limit < 1:
        raise EmulatorConfigError(f"{source}: error_limit: must be >= 1")
    if not config.position_min_m < config.position_max_m:
        raise EmulatorConfigError(f"{source}: position_min_m: must be below position_max_m")


_FIELDS = {f.name: f for f in fields(EmulatorConfig)}
_INTS = ("seed", "error_limit")
_STRS = ("plant", "mode", "dbc")


def emulator_config_from_table(table: dict[str, Any], source: str) -> EmulatorConfig:
    """Parse an `[emulator]` table (already read by tomllib) into an EmulatorConfig.

    source names the file for messages, e.g. "hil/bench.toml"; every error is an
    EmulatorConfigError "source: [emulator] key: reason".
    """
    where = f"{source}: [emulator]"
    if not isinstance(table, dict):
        raise EmulatorConfigError(f"{where}: must be a table")
    values: dict[str, Any] = {}
    for key, value in table.items():
        if key not in _FIELDS:
            raise EmulatorConfigError(
                f"{where} {key}: unknown key (expected one of: {', '.join(_FIELDS)})")
        if key == "faults":
            if not isinstance(value, list):
                raise EmulatorConfigError(f"{where} faults: must be an array of tables")
            values[key] = tuple(
                fault_event(item, f"{source}: [[emulator.faults]] #{i + 1}")
                for i, item in enumerate(value))
        elif key in _STRS:
            if not isinstance(value, str) or not value:
                raise EmulatorConfigError(f"{where} {key}: must be a non-empty string")
            values[key] = value
        elif key in _INTS:
            if isinstance(value, bool) or not isinstance(value, int):
                raise EmulatorConfigError(
                    f"{where} {key}: must be an integer, got {type(value).__name__}")
            values[key] = value
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise EmulatorConfigError(
                    f"{where} {key}: must be a number (SI units), got {type(value).__name__}")
            values[key] = float(value)
    try:
        return EmulatorConfig(**values)
    except EmulatorConfigError as exc:
        raise EmulatorConfigError(str(exc).replace("EmulatorConfig:", where, 1)) from None
