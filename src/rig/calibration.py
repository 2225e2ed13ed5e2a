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


def load_calibration(path: Path | None) -> Calibration:
    """The calibration file the profile names; none named means zero offsets."""
    if path is None:
        return Calibration()
    if not path.exists():
        return Calibration(source=f"{path} (not yet written: zero offsets)")
    t = Table(read_toml(path), str(path))
    values = {key: t.float(key, 0.0) for key in FIELDS}
    t.str("written", "")
    t.done()
    return Calibration(**values, source=str(path))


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
