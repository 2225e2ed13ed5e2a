"""One schema for every value rig reads: its type, unit, physical range and what it is for.

Every loader (rig profile, experiment, plant, gains, calibration, emulator, faults, references,
the command line's numbers) declares its fields with the constructors here (`number`,
`positive`, `integer`, `limit`, `path`, ...), one line each, registers the section by its
dotted name (`register("rig.limits", section(...))`) and checks each value with `Field.check`
(or `Table.field` / `Table.fields`), so a value cannot reach the cycle unless it is of the
right type, finite and within a range that has a physical meaning. Cross-checks that need more
than one value (a limit against the plant's stroke, a deadline against the period) are done by
the loaders after the single fields, with the same one-line form: `<file>: <key>: <reason>`.

To add a field: one line in the table of its section, e.g. in rig.config's _LIMITS
    limit("oscillation_max", "V²", 0.0, 1e3, "high-frequency power of u", above=True)
and read it where the section is read (`t.field(_LIMITS["oscillation_max"])`; a limit also
goes in LimitSettings and _LIMIT_KEYS). A new section is `register("rig.record", section(...))`
in its module (listed in SCHEMA_MODULES). The fuzzer (tests/test_fuzz_schema.py) enumerates
every registered field and tries invalid values for it; a section in a new place needs one
line in its World.set. Cross-checks go in rig.checks (profile) or Run.__init__ (experiment).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import ConfigError

REQUIRED: Any = object()
KINDS = ("number", "int", "str", "bool", "name", "file", "limit", "count", "numbers", "names")
# A run, rig or plant name becomes part of a folder name: letters, digits, '.', '_' and '-',
# not starting with '.', at most NAME_MAX characters.
NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")
NAME_MAX = 64
ACTIONS = ("indicate", "stop")


@dataclass(frozen=True)
class Field:
    """One value: kind (see KINDS), unit, inclusive range [lo, hi] (lo excluded if above)."""

    key: str
    kind: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    doc: str = ""
    default: Any = REQUIRED
    above: bool = False
    choices: tuple[str, ...] = ()

    def describe(self) -> str:
        """The range in words, for messages and documentation."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.lo is None and self.hi is None:
            return self.kind
        lo = "(" if self.above else "["
        return f"{lo}{self.lo:g}, {self.hi:g}] {self.unit}".rstrip()

    def check(self, value: Any, where: str) -> Any:
        """The value converted (ints to floats for numbers), or a ConfigError `where: reason`."""
        try:
            return _CHECKS[self.kind](self, value)
        except _Refused as exc:
            raise ConfigError(f"{where}: {exc}") from None


class _Refused(Exception):
    """The reason a value is refused, without its location (Field.check adds it)."""


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(f: Field, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Refused(f"expected a number in {f.unit or 'SI units'}, got {_short(value)}")
    if isinstance(value, int) and abs(value) > 1e300:
        raise _Refused(f"{_short(value)} is out of range {f.describe()}")
    value = float(value)
    if not math.isfinite(value):
        raise _Refused(f"must be a finite number, got {value!r}")
    _range(f, value)
    return value


def _range(f: Field, value: float) -> None:
    low = f.lo is not None and (value <= f.lo if f.above else value < f.lo)
    if low or (f.hi is not None and value > f.hi):
        raise _Refused(f"{value:g} {f.unit} is outside {f.describe()}".replace("  ", " "))


def _int(f: Field, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _Refused(f"expected a whole number, got {_short(value)}")
    _range(f, value)
    return value


def _str(f: Field, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise _Refused(f"expected a non-empty string, got {_short(value)}")
    if f.choices and value not in f.choices:
        raise _Refused(f"{_short(value)} is not {f.describe()}")
    if len(value) > 4096 or "\x00" in value:
        raise _Refused("not a usable string (too long or a NUL character)")
    return value


def _bool(f: Field, value: Any) -> bool:
    if not isinstance(value, bool):
        raise _Refused(f"expected true or false, got {_short(value)}")
    return value


def _name(f: Field, value: Any) -> str:
    if not isinstance(value, str) or not NAME_RE.fullmatch(value) or len(value) > NAME_MAX:
        raise _Refused(f"{_short(value)} is not a name (1 to {NAME_MAX} letters, digits, "
                       "'.', '_' or '-', not starting with '.'; it names the run folder)")
    return value


def _file(f: Field, value: Any) -> str:
    text = _str(f, value)
    if len(text) > 1024 or any(len(part) > 255 for part in Path(text).parts):
        raise _Refused(f"{_short(text)} is not a usable file name (too long)")
    return text


def _limit(f: Field, value: Any) -> tuple[float, str | None]:
    """A limit: a bare number or {value, action}; the action None when not given."""
    if isinstance(value, dict):
        unknown = sorted(set(value) - {"value", "action"})
        if unknown:
            raise _Refused(f"{unknown[0]}: unknown key (a limit is {{value, action}})")
        if "value" not in value:
            raise _Refused("value: missing")
        action = value.get("action")
        if action is not None and action not in ACTIONS:
            raise _Refused(f"action: {_short(action)} is not one of {', '.join(ACTIONS)}")
        return _number(f, value["value"]), action
    return _number(f, value), None


def _count_limit(f: Field, value: Any) -> tuple[float, str | None]:
    """A limit counted in whole periods: a bare integer or {value = integer, action}."""
    raw = value.get("value") if isinstance(value, dict) else value
    if isinstance(raw, bool) or not isinstance(raw, int):
        raise _Refused(f"expected a whole number of {f.unit}, got {_short(raw)}")
    return _limit(f, value)


def _numbers(f: Field, value: Any) -> list[float]:
    if not isinstance(value, list) or not value or len(value) > 64:
        raise _Refused("expected a list of 1 to 64 numbers")
    return [_number(f, v) for v in value]


def _names(f: Field, value: Any) -> tuple[str, ...]:
    """One name or a list of them, each one of f.choices (upper-cased)."""
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items or not all(isinstance(v, str) for v in items):
        raise _Refused(f"expected a name or a list of names ({', '.join(f.choices)})")
    names = tuple(v.upper() for v in items)
    for item in names:
        if item not in f.choices:
            raise _Refused(f"{_short(item)} is not one of {', '.join(f.choices)}")
    return names


_CHECKS = {"number": _number, "int": _int, "str": _str, "bool": _bool, "name": _name,
           "file": _file, "limit": _limit, "count": _count_limit, "names": _names,
           "numbers": _numbers}


# ---------------------------------------------------------------- one-line field constructors
def number(key: str, unit: str, lo: float, hi: float, doc: str, default: Any = REQUIRED,
           above: bool = False) -> Field:
    return Field(key, "number", unit, lo, hi, doc, default, above)


def positive(key: str, unit: str, hi: float, doc: str, default: Any = REQUIRED) -> Field:
    """A number in (0, hi]."""
    return Field(key, "number", unit, 0.0, hi, doc, default, above=True)


def integer(key: str, lo: int, hi: int, doc: str, default: Any = REQUIRED) -> Field:
    return Field(key, "int", "", lo, hi, doc, default)


def text(key: str, doc: str, default: Any = REQUIRED, choices: tuple[str, ...] = ()) -> Field:
    return Field(key, "str", "", None, None, doc, default, choices=choices)


def flag(key: str, doc: str, default: Any = REQUIRED) -> Field:
    return Field(key, "bool", "", None, None, doc, default)


def name(key: str, doc: str, default: Any = REQUIRED) -> Field:
    return Field(key, "name", "", None, None, doc, default)


def path(key: str, doc: str, default: Any = REQUIRED) -> Field:
    return Field(key, "file", "", None, None, doc, default)


def limit(key: str, unit: str, lo: float, hi: float, doc: str, above: bool = False) -> Field:
    return Field(key, "limit", unit, lo, hi, doc, above=above)


def count(key: str, unit: str, lo: int, hi: int, doc: str) -> Field:
    """A limit in whole units (periods): an integer or {value = integer, action}."""
    return Field(key, "count", unit, lo, hi, doc)


def section(*fields: Field) -> dict[str, Field]:
    return {f.key: f for f in fields}


#: Every section of every document, by dotted name; filled by the modules that read them
#: (`register`), so the fuzzer and the documentation see one list.
SECTIONS: dict[str, dict[str, Field]] = {}


def register(name_: str, fields: dict[str, Field]) -> dict[str, Field]:
    SECTIONS[name_] = fields
    return fields


# The modules that declare sections (each registers its own when imported).
SCHEMA_MODULES = ("rig.config", "rig.commands", "rig.bench", "rig.host.calibration",
                  "rig.control.gains", "rig.emulator", "rig.plant", "rig.trajectory",
                  "rig.identify", "rig.identify.settings")


def all_fields() -> Iterator[tuple[str, Field]]:
    """(section, field) for every field of every section of every module that declares one."""
    import importlib

    for module in SCHEMA_MODULES:
        importlib.import_module(module)
    for section_name, fields in SECTIONS.items():
        for f in fields.values():
            yield section_name, f


def argument(f: Field) -> Callable[[str], Any]:
    """An argparse `type=` for a command-line number of the schema: parsed, then checked like
    a TOML value (argparse prints the reason on one line, exit 2)."""
    import argparse

    def parse(text_: str) -> Any:
        try:
            value = int(text_) if f.kind == "int" else float(text_)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text_!r} is not a number") from None
        try:
            return _CHECKS[f.kind](f, value)
        except _Refused as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse
