"""Read a plant parameter set from TOML: a shipped name ('paper', 'bench') or a user's file.

The file is a flat table whose keys are exactly the PlantParams field names, values in SI
units. The loader is strict (unknown key, missing key, wrong type, non-physical value are all
errors naming the file and the key) because a typo in a bench description would otherwise
silently fall back to a default and the emulated plant would differ from the bench.
"""

from __future__ import annotations

from dataclasses import MISSING, fields
from importlib import resources
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from rig.plant.params import PlantConfigError, PlantParams, check_values

_FIELDS = {f.name: f for f in fields(PlantParams)}
_REQUIRED = tuple(name for name, f in _FIELDS.items() if f.default is MISSING)


def shipped_plants() -> list[str]:
    """Names of the parameter sets shipped as package data (src/rig/data/plants/*.toml)."""
    folder = resources.files("rig") / "data" / "plants"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_plant(name_or_path: str) -> PlantParams:
    """Return the parameter set named 'paper' / 'bench' (package data) or read from a TOML path.

    A bare word without a '.toml' suffix or a path separator is taken as a shipped name.
    """
    text = str(name_or_path)
    if "/" not in text and "\\" not in text and not text.endswith(".toml"):
        names = shipped_plants()
        if text not in names:
            raise PlantConfigError(
                f"{text}: no shipped plant of that name (known: {', '.join(names)}); "
                "give a path to a .toml file for your own bench")
        resource = resources.files("rig") / "data" / "plants" / f"{text}.toml"
        return _parse(resource.read_text(encoding="utf-8"), f"{text}.toml (shipped)")
    path = Path(text)
    try:
        source = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PlantConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return _parse(source, str(path))


def _parse(source: str, where: str) -> PlantParams:
    try:
        table = tomllib.loads(source)
    except tomllib.TOMLDecodeError as exc:
        raise PlantConfigError(f"{where}: invalid TOML: {exc}".replace("\n", " ")) from None
    for key in table:
        if key not in _FIELDS:
            raise PlantConfigError(
                f"{where}: {key}: unknown key (expected one of: {', '.join(_FIELDS)})")
    for key in _REQUIRED:
        if key not in table:
            raise PlantConfigError(f"{where}: {key}: missing key")
    values: dict[str, object] = {}
    for name, f in _FIELDS.items():
        if name not in table:
            values[name] = f.default
            continue
        value = table[name]
        if name == "name":
            if not isinstance(value, str) or not value:
                raise PlantConfigError(f"{where}: name: must be a non-empty string")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise PlantConfigError(
                f"{where}: {name}: must be a number (SI units), got {type(value).__name__}")
        else:
            value = float(value)
        values[name] = value
    check_values(values, where)
    return PlantParams(**values)
