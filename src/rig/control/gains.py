"""Gain sets as data: src/rig/data/gains/<set>.toml, one table per controller, plus overrides.

Each gain has a unit and a sign rule here, so a gain file or an experiment's override with a
typo, a missing entry or a negative gain fails with one line naming the file and the key instead
of running a controller with a silently wrong gain.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Any

from rig.errors import ConfigError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


class ControlConfigError(ConfigError, ValueError):
    """A controller name, gain set or gain is bad; the message is one line naming it."""


# controller -> gain -> (unit, rule); rule ">0" strictly positive, ">=0" non-negative.
_SURFACE = {
    "c1": ("1/s", ">0"),
    "c2": ("1/s", ">0"),
    "k1": ("1/s²", ">0"),
    "k2": ("1/s", ">0"),
}
GAIN_SPECS: dict[str, dict[str, tuple[str, str]]] = {
    "absmc": {
        **_SURFACE,
        "h": ("1/s", ">0"),
        "beta": ("m/s²", ">=0"),
        "phi": ("m/s²", ">0"),
        "gamma": ("1/s²", ">=0"),
        "F_max": ("m/s³", ">=0"),
        "b0_floor": ("fraction of Ps", ">0"),
    },
    "smc": {
        **_SURFACE,
        "k_z1": ("1/s³", ">=0"),
        "k_z3": ("1/s", ">0"),
        "k_sw": ("m/s³", ">=0"),
        "phi": ("m/s²", ">0"),
        "b0_floor": ("fraction of Ps", ">0"),
    },
    "pid": {
        "kp": ("V/m", ">0"),
        "ki": ("V/(m·s)", ">=0"),
        "kd": ("V·s/m", ">=0"),
    },
}
CONTROLLERS = tuple(GAIN_SPECS)


def _check(source: str, section: str, key: str, value: Any) -> float:
    spec = GAIN_SPECS[section]
    if key not in spec:
        raise ControlConfigError(
            f"{source}: [{section}] {key}: unknown gain (known: {', '.join(spec)})"
        )
    unit, rule = spec[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ControlConfigError(f"{source}: [{section}] {key}: expected a number in {unit}")
    if (rule == ">0" and value <= 0) or (rule == ">=0" and value < 0):
        raise ControlConfigError(f"{source}: [{section}] {key}: must be {rule[1:]} 0 ({unit})")
    return float(value)


def load_gain_set(gain_set: str) -> dict[str, dict[str, float]]:
    """Read a gain set: a shipped name ('paper', 'bench') or a path to a TOML file of that form."""
    path = Path(gain_set)
    if path.suffix == ".toml":
        source = str(path)
        try:
            text = path.read_text("utf-8")
        except OSError as exc:
            raise ControlConfigError(f"{source}: cannot read gain file ({exc.strerror})") from None
    else:
        source = f"gain set {gain_set!r}"
        res = resources.files("rig").joinpath("data", "gains", f"{gain_set}.toml")
        if not res.is_file():
            raise ControlConfigError(f"{source}: no such shipped gain set (try 'paper', 'bench')")
        text = res.read_text("utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ControlConfigError(f"{source}: invalid TOML ({exc})") from None
    out: dict[str, dict[str, float]] = {}
    for section, table in data.items():
        if section not in GAIN_SPECS or not isinstance(table, dict):
            raise ControlConfigError(
                f"{source}: [{section}]: unknown controller (known: {', '.join(CONTROLLERS)})"
            )
        out[section] = {k: _check(source, section, k, v) for k, v in table.items()}
        missing = [k for k in GAIN_SPECS[section] if k not in out[section]]
        if missing:
            raise ControlConfigError(f"{source}: [{section}] {missing[0]}: missing gain")
    return out


def resolve_gains(
    name: str, gain_set: str = "bench", overrides: dict[str, Any] | None = None
) -> dict[str, float]:
    """The gains of controller `name` from `gain_set`, with `overrides` (checked) on top."""
    if name not in GAIN_SPECS:
        raise ControlConfigError(
            f"controller {name!r}: unknown (known: {', '.join(CONTROLLERS)})"
        )
    table = load_gain_set(gain_set)
    if name not in table:
        raise ControlConfigError(f"gain set {gain_set!r}: [{name}]: missing")
    gains = dict(table[name])
    for key, value in (overrides or {}).items():
        gains[key] = _check("gain override", name, key, value)
    return gains
