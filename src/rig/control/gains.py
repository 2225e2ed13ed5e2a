"""Gain sets as data: src/rig/data/gains/<set>.toml, one table per controller, plus overrides.

Each gain has a unit and a sign rule here, so a gain file or an experiment's override with a
typo, a missing entry or a negative gain fails with one line naming the file and the key instead
of running a controller with a silently wrong gain.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from rig.errors import ConfigError
from rig.schema import REQUIRED, Field, integer, number, positive, register, section
from rig.tomlschema import parse_toml, read_toml


class ControlConfigError(ConfigError, ValueError):
    """A controller name, gain set or gain is bad; the message is one line naming it."""


# controller -> gain -> Field: unit and range. The upper bounds are ~100x the largest shipped
# value (src/rig/data/gains/*.toml): a gain beyond them is a typo or a unit slip, not a tuning.
_SURFACE = section(
    positive("c1", "1/s", 1e4, "z2 = ż1 + c1·z1"),
    positive("c2", "1/s", 1e4, "z3 = ż2 + z1 + c2·z2"),
    positive("k1", "1/s²", 1e4, "σ weight of z1"),
    positive("k2", "1/s", 1e4, "σ weight of z2"),
)
_PHI = positive("phi", "m/s²", 100.0, "boundary layer of sat(σ/φ)")
_FLOOR = positive("b0_floor", "fraction of Ps", 1.0, "floor on Ps − sgn(u)·PL in b0")
# Off unless a gain set asks for it: tuned on the model whose valve it inverts (rig tune
# --model sets it), since on a bench whose valve the model gets wrong it lifts the noise.
_VALVE = integer("valve_inverse", 0, 1, "1: the output through the inverse of the model's "
                 "valve (rig.control.valve)", default=0)
GAIN_SPECS: dict[str, dict[str, Field]] = {
    "absmc": register("gains.absmc", {**_SURFACE, **section(
        positive("h", "1/s", 1e5, "σ pole of the reaching law"),
        number("beta", "m/s²", 0.0, 100.0, "switching amplitude"),
        _PHI,
        number("gamma", "1/s²", 0.0, 1e8, "adaptation gain"),
        number("F_max", "m/s³", 0.0, 1e7, "projection bound on F̂"),
        _FLOOR,
        _VALVE,
    )}),
    "smc": register("gains.smc", {**_SURFACE, **section(
        number("k_z1", "1/s³", 0.0, 1e6, "weight of z1"),
        positive("k_z3", "1/s", 1e5, "weight of z3"),
        number("k_sw", "m/s³", 0.0, 1e6, "switching gain"),
        _PHI,
        _FLOOR,
        _VALVE,
    )}),
    "pid": register("gains.pid", section(
        positive("kp", "V/m", 1e5, "proportional gain"),
        number("ki", "V/(m·s)", 0.0, 1e6, "integral gain"),
        number("kd", "V·s/m", 0.0, 1e3, "derivative gain"),
    )),
}
CONTROLLERS = tuple(GAIN_SPECS)


def _check(source: str, section_: str, key: str, value: Any) -> float:
    spec = GAIN_SPECS[section_]
    if key not in spec:
        raise ControlConfigError(
            f"{source}: {section_}.{key}: unknown gain (known: {', '.join(spec)})"
        )
    try:
        return spec[key].check(value, f"{source}: {section_}.{key}")
    except ConfigError as exc:
        raise ControlConfigError(str(exc)) from None


def is_gain_file(gain_set: str) -> bool:
    """Whether a gain set is named by its file's path (else by a shipped set's name): the one
    rule for load_gain_set and for an experiment's gain_set, which is resolved from the
    experiment's folder."""
    return gain_set.endswith(".toml")


def load_gain_set(gain_set: str) -> dict[str, dict[str, float]]:
    """Read a gain set: a shipped name ('paper', 'bench') or a path to a TOML file of that form."""
    path = Path(gain_set)
    try:
        if is_gain_file(gain_set):
            source = str(path)
            data = read_toml(path)
        else:
            source = f"gain set {gain_set!r}"
            res = resources.files("rig").joinpath("data", "gains", f"{gain_set}.toml")
            if "/" in gain_set or not res.is_file():
                raise ControlConfigError(
                    f"{source}: no such shipped gain set (try 'paper', 'bench' or a .toml path)")
            data = parse_toml(res.read_text("utf-8"), source)
    except ControlConfigError:
        raise
    except ConfigError as exc:
        raise ControlConfigError(str(exc)) from None
    out: dict[str, dict[str, float]] = {}
    for ctrl, table in data.items():
        if ctrl not in GAIN_SPECS or not isinstance(table, dict):
            raise ControlConfigError(
                f"{source}: {ctrl}: unknown controller (known: {', '.join(CONTROLLERS)})"
            )
        out[ctrl] = {k: _check(source, ctrl, k, v) for k, v in table.items()}
        for key, spec in GAIN_SPECS[ctrl].items():
            if key in out[ctrl]:
                continue
            if spec.default is REQUIRED:
                raise ControlConfigError(f"{source}: {ctrl}.{key}: missing gain")
            out[ctrl][key] = spec.default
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
