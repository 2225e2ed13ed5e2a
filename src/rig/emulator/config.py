"""The emulator's settings and the parser of a rig profile's `[emulator]` table.

Keys of the table are exactly the EmulatorConfig field names (SI units), plus `faults`, a list
of fault event tables (`[[emulator.faults]]`). The parser is strict for the same reason as the
plant loader: a misspelt key would silently give a different emulator than the one described.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.emulator.faults import EmulatorConfigError, FaultEvent, fault_event
from rig.errors import ConfigError
from rig.plant.loader import plant_reference
from rig.schema import integer, number, path, positive, register, section, text
from rig.tomlschema import file_relative

if TYPE_CHECKING:
    from rig.plant import PlantParams

MODES = ("lockstep", "realtime")
# 2π·f·dt of the fastest plant mode: RK4 is stable up to 2.8 on the imaginary axis; below 1.0
# it is also accurate.
RK4_STEP_MAX = 1.0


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


FIELDS = register("emulator", section(
    text("plant", "emulated plant: 'paper', 'bench' or a TOML path", default="bench"),
    text("mode", "lockstep or realtime", default="realtime", choices=MODES),
    integer("seed", 0, 2**63 - 1, "sensor-noise seed", default=0),
    positive("period_s", "s", 0.1, "the host's cycle (must equal cycle.period_s)", default=0.001),
    number("dead_time_s", "s", 0.0, 0.1, "sample-to-actuation delay (lockstep)", default=3e-4),
    positive("watchdog_s", "s", 60.0, "command watchdog (long ones for slow test hosts)",
             default=0.020),
    number("position_noise_m", "m", 0.0, 1e-3, "sensor noise (std)", default=4e-6),
    number("pressure_noise_Pa", "Pa", 0.0, 1e6, "sensor noise (std)", default=400.0),
    integer("error_limit", 1, 100_000, "CRC/counter errors in 1 s that latch", default=10),
    positive("plant_dt", "s", 0.01, "RK4 step (at most the cycle)", default=1e-4),
    number("y0", "m", -1.0, 1.0, "initial position (inside the plant's stroke)", default=0.0),
    number("oil_temperature_C", "°C", -40.0, 150.0, "reported oil temperature", default=40.0),
    number("position_min_m", "m", -1.0, 1.0, "plausibility limit", default=-0.130),
    number("position_max_m", "m", -1.0, 1.0, "plausibility limit", default=0.130),
    number("pressure_max_Pa", "Pa", 0.0, 1e8, "plausibility limit", default=25.0e6),
    number("supply_min_Pa", "Pa", 0.0, 1e8, "SUPPLY_LOW below this", default=5.0e6),
    path("dbc", "the conditioner's own frame contract, relative to the profile "
         "(default: the DBC shipped with rig)", default=None),
))


def check_config(config: EmulatorConfig, source: str) -> None:
    """Raise EmulatorConfigError for a value no conditioner could have."""
    try:
        for key, f in FIELDS.items():
            value = getattr(config, key)
            if not (value is None and f.default is None):  # an optional key left unset
                f.check(value, f"{source}: {key}")
    except ConfigError as exc:
        raise EmulatorConfigError(str(exc)) from None
    if config.dead_time_s >= config.period_s:
        raise EmulatorConfigError(
            f"{source}: dead_time_s: must be shorter than period_s ({config.period_s})")
    if not config.position_min_m < config.position_max_m:
        raise EmulatorConfigError(f"{source}: position_min_m: must be below position_max_m")


def emulator_paths(table: dict[str, Any], profile: Path | None, source: str) -> dict[str, Any]:
    """A rig profile's [emulator] table with the files it names, its plant (unless a shipped
    set's name) and its dbc, taken from the profile's folder (`rig.tomlschema.file_relative`).

    Each is checked by its field first, so that a value the schema refuses (an empty dbc, a
    number) is refused as written, naming the profile's key, not as the folder it would name.
    """
    out = dict(table)
    resolve = {"plant": plant_reference, "dbc": lambda v, p: str(file_relative(p, v))}
    for key, to_path in resolve.items():
        if key in out:
            try:
                value = FIELDS[key].check(out[key], f"{source}: emulator.{key}")
            except ConfigError as exc:
                raise EmulatorConfigError(str(exc)) from None
            out[key] = to_path(value, profile)
    return out


def emulator_config_from_table(table: dict[str, Any], source: str) -> EmulatorConfig:
    """Parse an `[emulator]` table (already read by tomllib) into an EmulatorConfig.

    source names the file for messages, e.g. "hil/bench.toml"; every error is an
    EmulatorConfigError "source: emulator.key: reason".
    """
    where = f"{source}: emulator"
    if not isinstance(table, dict):
        raise EmulatorConfigError(f"{where}: must be a table")
    values: dict[str, Any] = {}
    for key, value in table.items():
        if key == "faults":
            if not isinstance(value, list):
                raise EmulatorConfigError(f"{where}.faults: must be an array of tables")
            values[key] = tuple(
                fault_event(item, f"{source}: emulator.faults[{i}]")
                for i, item in enumerate(value))
        elif key in FIELDS:
            try:
                values[key] = FIELDS[key].check(value, f"{where}.{key}")
            except ConfigError as exc:
                raise EmulatorConfigError(str(exc)) from None
        else:
            raise EmulatorConfigError(
                f"{where}.{key}: unknown key (expected one of: {', '.join(FIELDS)}, faults)")
    try:
        return EmulatorConfig(**values)
    except EmulatorConfigError as exc:
        raise EmulatorConfigError(str(exc).replace("EmulatorConfig:", f"{where}.", 1)
                                  .replace(f"{where}. ", f"{where}.")) from None


def check_against_plant(config: EmulatorConfig, plant: PlantParams, where: str) -> None:
    """The settings that depend on the plant the emulator runs: a step short enough for its
    fastest mode, a start inside its stroke. `rig run` and `rig emulate` both check them before
    a bus is opened (EmulatorConfigError `where.key: reason`, where is e.g. "rig.toml: emulator").
    """
    # The hydraulic resonance, the spool, and the leakage's pressure decay 4·βe·Ct/Vt.
    fastest = max(plant.omega_h(), 2 * math.pi * plant.valve_bw_hz,
                  4.0 * plant.beta_e * plant.Ct / plant.Vt)
    if fastest * config.plant_dt > RK4_STEP_MAX:
        raise EmulatorConfigError(
            f"{where}.plant_dt: {config.plant_dt:g} s is too long a step for the plant's "
            f"fastest mode ({fastest / (2 * math.pi):.0f} Hz): keep 2π·f·plant_dt below "
            f"{RK4_STEP_MAX:g}")
    if not plant.y_min <= config.y0 <= plant.y_max:
        raise EmulatorConfigError(
            f"{where}.y0: {config.y0:g} m is outside the emulated plant's stroke "
            f"[{plant.y_min:g}, {plant.y_max:g}] m ({plant.name})")
