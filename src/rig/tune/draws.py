"""The spread of plants a candidate is scored on: the given plant and seeded draws around it.

Draw 0 is the plant itself. The others perturb each identifiable parameter independently:
uniformly within ±spread (20 % by default), or, when the plant TOML carries a
`[standard_error]` table (what `rig identify` knows of its estimates, same keys and units),
within ±2 standard errors of that parameter. Draws are seeded, written to OUT/draws/ and
reused by every trial and every worker, so all candidates meet the same plants.
"""

from __future__ import annotations

import dataclasses
import os
import random
from pathlib import Path

from rig.errors import ConfigError
from rig.margins.probe import plant_toml
from rig.plant import PlantConfigError, PlantParams, load_plant

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

# What a bench does not know to better than a few tens of percent (what identify fits).
SPREAD_KEYS = ("m", "B", "K", "beta_e", "Ct", "ksv", "coulomb", "valve_bw_hz", "valve_zeta",
               "delay_s")
SE_TABLE = "standard_error"
SE_WIDTH = 2.0  # draws within ±2 standard errors


def load_model(name_or_path: str) -> tuple[PlantParams, dict[str, float]]:
    """The plant (shipped name or TOML) and its standard errors (empty when it has none)."""
    path = Path(name_or_path)
    errors: dict[str, float] = {}
    if path.suffix == ".toml" and path.is_file():
        try:
            data = tomllib.loads(path.read_text("utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read ({exc})".replace("\n", " ")) from None
        table = data.pop(SE_TABLE, None)
        if table is not None:
            errors = _errors(table, path)
            return _params(data, path), errors
    try:
        return load_plant(name_or_path), errors
    except PlantConfigError as exc:
        raise ConfigError(f"--model: {exc}") from None


def _errors(table: object, path: Path) -> dict[str, float]:
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: {SE_TABLE}: expected a table of standard errors")
    out = {}
    for key, value in table.items():
        if key not in SPREAD_KEYS:
            raise ConfigError(f"{path}: {SE_TABLE}.{key}: not a parameter the tuner spreads "
                              f"(known: {', '.join(SPREAD_KEYS)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0 \
                or value == float("inf"):
            raise ConfigError(f"{path}: {SE_TABLE}.{key}: expected a finite number >= 0")
        out[key] = float(value)
    return out


def _params(data: dict, path: Path) -> PlantParams:
    """The plant part of a file that also has standard errors, checked by the plant loader."""
    from rig.plant.loader import _parse

    lines = [f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"'
             for k, v in data.items() if not isinstance(v, dict)]
    try:
        return _parse("\n".join(lines), str(path))
    except PlantConfigError as exc:
        raise ConfigError(f"--model: {exc}") from None


def make_draws(plant: PlantParams, errors: dict[str, float], n: int, spread: float,
               seed: int) -> list[PlantParams]:
    """Draw 0 = the plant, then n − 1 seeded perturbations."""
    rng = random.Random(seed)
    draws = [plant]
    for i in range(1, n):
        values = {}
        for key in SPREAD_KEYS:
            nominal = getattr(plant, key)
            half = SE_WIDTH * errors[key] if key in errors else spread * nominal
            # at least a tenth of the nominal: positive parameters stay positive
            values[key] = max(0.1 * nominal, nominal + rng.uniform(-half, half))
        draws.append(dataclasses.replace(plant, name=f"{plant.name}-draw{i}", **values))
    return draws


def write_draws(draws: list[PlantParams], folder: Path) -> list[Path]:
    """OUT/draws/draw-<i>.toml, each replaced atomically (parallel workers write the same)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {folder.parent}: cannot create ({exc.strerror})") from None
    paths = []
    for i, plant in enumerate(draws):
        path = folder / f"draw-{i}.toml"
        tmp = folder / f".draw-{i}.{os.getpid()}.tmp"
        tmp.write_text(plant_toml(plant))
        os.replace(tmp, path)
        paths.append(path)
    return paths
