"""The spread of plants a candidate is scored on: the given plant and seeded draws around it.

Draw 0 is the plant itself. The others perturb parameters independently and uniformly:
- when the plant file has a `[standard_error]` table (what `rig identify` knows of its
  estimates; rig.plant.loader checks it), exactly the parameters it lists, each within ±2 of
  its standard errors: what the identification did not fit (the geometry, a mass the operator
  gave) is taken as known;
- otherwise each of SPREAD_KEYS within ±spread (SPREAD, 20 %, by default) of its value.
Draws are seeded, written to OUT/draws/ and reused by every trial and every worker, so all
candidates meet the same plants.
"""

from __future__ import annotations

import dataclasses
import os
import random
from pathlib import Path

from rig.errors import ConfigError
from rig.margins.probe import plant_toml
from rig.plant import PlantConfigError, PlantParams, load_plant_file
from rig.plant.params import FIELDS
from rig.tune import SE_WIDTH

# What a bench does not know to better than a few tens of percent (what identify fits; the
# valve's flow gain is its area gradient w, as in identify, not also the spool gain ksv).
SPREAD_KEYS = ("m", "B", "K", "beta_e", "Ct", "w", "coulomb", "valve_bw_hz", "valve_zeta",
               "delay_s")


def load_model(name_or_path: str) -> tuple[PlantParams, dict[str, float]]:
    """The plant (shipped name or TOML) and its standard errors (empty when it has none)."""
    try:
        return load_plant_file(name_or_path)
    except PlantConfigError as exc:
        raise ConfigError(f"--model: {exc}") from None


def make_draws(plant: PlantParams, errors: dict[str, float], n: int, spread: float,
               seed: int) -> list[PlantParams]:
    """Draw 0 = the plant, then n − 1 seeded perturbations."""
    rng = random.Random(seed)
    halves = ({key: SE_WIDTH * se for key, se in errors.items()} if errors
              else {key: spread * getattr(plant, key) for key in SPREAD_KEYS})
    draws = [plant]
    for i in range(1, n):
        values = {}
        for key, half in halves.items():
            nominal = getattr(plant, key)
            # at least a tenth of the nominal (positive parameters stay positive), at most
            # the parameter's physical bound (a wide standard error cannot leave the schema)
            value = max(0.1 * nominal, nominal + rng.uniform(-half, half))
            values[key] = min(value, FIELDS[key].hi)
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
