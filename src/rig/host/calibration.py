"""Sensor calibration: zero offsets applied to every sample before anything else sees it.

The conditioner reports raw A/D values scaled by the DBC; a bench's position transducer and
pressure sensors are never mounted exactly at their nominal zero. `rig calibrate` measures the
offsets at rest and writes them to the file the rig profile names; the cycle subtracts them from
each feedback frame first, so estimator, controller, interlocks and the record all see calibrated
values.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

from rig.errors import ConfigError
from rig.schema import number, register, section, text
from rig.tomlschema import Table, read_toml


@dataclass(frozen=True)
class Calibration:
    position_offset_m: float = 0.0
    pressure_a_offset_pa: float = 0.0
    pressure_b_offset_pa: float = 0.0
    source: str | None = None

    def apply(self, position: float, pressure_a: float,
              pressure_b: float) -> tuple[float, float, float]:
        return (position - self.position_offset_m, pressure_a - self.pressure_a_offset_pa,
                pressure_b - self.pressure_b_offset_pa)

    def as_dict(self) -> dict[str, float | str | None]:
        return asdict(self)


FIELDS = ("position_offset_m", "pressure_a_offset_pa", "pressure_b_offset_pa")
# An offset is a sensor mounted a little off its nominal zero: more than this fraction of the
# channel's span is a wrong file or a transducer that has moved, not a calibration.
OFFSET_FRACTION = 0.05
SCHEMA = register("calibration", section(
    number("position_offset_m", "m", -0.1, 0.1, "position zero offset (5 % of the span)",
           default=0.0),
    number("pressure_a_offset_pa", "Pa", -5e6, 5e6, "chamber A zero offset (5 % of the span)",
           default=0.0),
    number("pressure_b_offset_pa", "Pa", -5e6, 5e6, "chamber B zero offset (5 % of the span)",
           default=0.0),
    text("written", "when `rig calibrate` wrote it", default=""),
))
_CHANNEL = {"position_offset_m": "Position", "pressure_a_offset_pa": "PressureA",
            "pressure_b_offset_pa": "PressureB"}


def load_calibration(path: Path | None, missing_ok: bool = False) -> Calibration:
    """The calibration file the profile names; none named means zero offsets.

    A file that is named but absent is an error (a bench run on zero offsets by accident is
    what a calibration file is there to prevent); only `rig calibrate`, which writes it,
    passes missing_ok.
    """
    if path is None:
        return Calibration()
    if missing_ok and not path.exists():
        return Calibration(source=f"{path} (not yet written: zero offsets)")
    try:
        data = read_toml(path)
    except ConfigError as exc:
        if str(exc).endswith(": no such file"):
            raise ConfigError(f"{path}: no such file (the rig profile's calibration.file; "
                              "write it with `rig calibrate`)") from None
        raise
    t = Table(data, str(path))
    values = t.fields(SCHEMA)
    values.pop("written")
    t.done()
    _check_spans(values, t)
    return Calibration(**values, source=str(path))


def offset_problem(key: str, value: float) -> str | None:
    """Why `value` cannot be the offset `key` (beyond OFFSET_FRACTION of the DBC channel's
    span), or None."""
    from rig.protocol import load_protocol

    spec = load_protocol().feedback.signals[_CHANNEL[key]]
    bound = OFFSET_FRACTION * (float(spec.maximum) - float(spec.minimum))
    if abs(value) > bound:
        return f"{value:g} is more than {OFFSET_FRACTION:.0%} of the sensor's span (±{bound:g})"
    return None


def _check_spans(values: dict[str, float], t: Table) -> None:
    for key in _CHANNEL:
        problem = offset_problem(key, values[key])
        if problem:
            raise t.error(key, problem)


def save_calibration(path: Path, calibration: Calibration) -> Path | None:
    """Write `calibration` to `path`, keeping the previous file as PATH.bak; returns the backup."""
    backup = None
    if path.exists():
        backup = path.with_name(path.name + ".bak")
        shutil.copy2(path, backup)
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    lines = [
        "# Sensor zero offsets, written by `rig calibrate`; subtracted from every sample.",
        f'written = "{stamp}"',
        *(f"{key} = {getattr(calibration, key)!r}" for key in FIELDS),
    ]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)
    return backup
