"""Read a plant parameter set from TOML: a shipped name ('paper', 'bench') or a user's file.

The file is a flat table whose keys are exactly the PlantParams field names, values in SI
units, and optionally a `[standard_error]` table: the uncertainty of some of those values, each
key a parameter of the plant and each value its standard error (finite, >= 0, in the
parameter's unit). `rig identify` writes it; `rig tune` draws its spread of plants from it; the
emulator and the controllers' model use the values and ignore it. The loader is strict (unknown
key, missing key, wrong type, non-physical value are all errors naming the file and the key)
because a typo in a bench description would otherwise silently fall back to a default and the
emulated plant would differ from the bench.
"""

from __future__ import annotations

from dataclasses import MISSING, fields
from importlib import resources
from pathlib import Path

from rig.errors import ConfigError
from rig.plant.params import FIELDS, PlantConfigError, PlantParams, check_values
from rig.schema import number, register, section
from rig.tomlschema import file_relative, parse_toml, read_toml

_FIELDS = {f.name: f for f in fields(PlantParams)}
_REQUIRED = tuple(name for name, f in _FIELDS.items() if f.default is MISSING)
SE_TABLE = "standard_error"
# A standard error per numeric parameter: >= 0, at most the parameter's own upper bound.
SE_FIELDS = register(f"plant.{SE_TABLE}", section(*(
    number(f.key, f.unit, 0.0, f.hi, f"standard error of {f.doc}")
    for f in FIELDS.values() if f.kind == "number")))


def shipped_plants() -> list[str]:
    """Names of the parameter sets shipped as package data (src/rig/data/plants/*.toml)."""
    folder = resources.files("rig") / "data" / "plants"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_plant(name_or_path: str) -> PlantParams:
    """Return the parameter set named 'paper' / 'bench' (package data) or read from a TOML path.

    A bare word without a '.toml' suffix or a path separator is taken as a shipped name.
    """
    return load_plant_file(name_or_path)[0]


def is_name(name_or_path: str) -> bool:
    """Whether load_plant takes this as a shipped set's name rather than a file's path."""
    text = str(name_or_path)
    return "/" not in text and "\\" not in text and not text.endswith(".toml")


def plant_reference(value: str, named_in: Path | None) -> str:
    """A plant as a file names it (a rig's [model] and [emulator] plant, an identification
    prior): a shipped set's name as it is (`is_name`), else a path from that file's folder."""
    return value if is_name(value) else str(file_relative(named_in, value))


def load_plant_file(name_or_path: str) -> tuple[PlantParams, dict[str, float]]:
    """The parameter set and its standard errors by key (empty when the file has none)."""
    text = str(name_or_path)
    if is_name(text):
        names = shipped_plants()
        if text not in names:
            raise PlantConfigError(
                f"{text}: no shipped plant of that name (known: {', '.join(names)}); "
                "give a path to a .toml file for your own bench")
        resource = resources.files("rig") / "data" / "plants" / f"{text}.toml"
        return _parse(resource.read_text(encoding="utf-8"), f"{text}.toml (shipped)")
    path = Path(text)
    try:
        table = read_toml(path)
    except ConfigError as exc:
        raise PlantConfigError(str(exc)) from None
    return _from_table(table, str(path))


def _parse(source: str, where: str) -> tuple[PlantParams, dict[str, float]]:
    try:
        table = parse_toml(source, where)
    except ConfigError as exc:
        raise PlantConfigError(str(exc)) from None
    return _from_table(table, where)


def _from_table(table: dict, where: str) -> tuple[PlantParams, dict[str, float]]:
    table = dict(table)
    errors = _standard_errors(table.pop(SE_TABLE, {}), where)
    for key in table:
        if key not in _FIELDS:
            raise PlantConfigError(
                f"{where}: {key}: unknown key (expected one of: {', '.join(_FIELDS)})")
    for key in _REQUIRED:
        if key not in table:
            raise PlantConfigError(f"{where}: {key}: missing key")
    values = {key: table.get(key, f.default) for key, f in _FIELDS.items()}
    check_values(values, where)
    values = {key: FIELDS[key].check(v, key) for key, v in values.items()}
    return PlantParams(**values), errors


def _standard_errors(table: object, where: str) -> dict[str, float]:
    if not isinstance(table, dict):
        raise PlantConfigError(f"{where}: {SE_TABLE}: expected a table of standard errors")
    errors = {}
    for key, value in table.items():
        if key not in SE_FIELDS:
            raise PlantConfigError(f"{where}: {SE_TABLE}.{key}: unknown key (expected a "
                                   f"parameter of the plant: {', '.join(SE_FIELDS)})")
        try:
            errors[key] = SE_FIELDS[key].check(value, f"{where}: {SE_TABLE}.{key}")
        except ConfigError as exc:
            raise PlantConfigError(str(exc)) from None
    return errors
