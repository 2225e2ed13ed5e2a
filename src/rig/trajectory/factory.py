"""`make_reference(kind, **params)`: the experiment TOML's [reference] table becomes a Reference.

Parameters are SI and named with their unit (amplitude_m, frequency_hz, ...).  Defaults are the
paper's signals.  A key the kind does not know, or a value of the wrong type or sign, raises
TrajectoryConfigError naming the key, so a typo in an experiment file cannot silently fall back to
a default.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from rig.trajectory.acceleration import el_centro_reference, stochastic_reference
from rig.trajectory.analytic import PrefilteredStep, QuasiSine, SineSum
from rig.trajectory.base import Reference, TrajectoryConfigError

# Each parameter: (default, rule); rules: "any" finite number, ">0", ">=0", "int", "fit",
# "list" / "list>0" (non-empty list of numbers, each checked).
_SPECS: dict[str, dict[str, tuple[Any, str]]] = {
    "sine": {
        "amplitude_m": (0.06, "any"),
        "frequency_hz": (1.0, ">0"),
        "phase_rad": (0.0, "any"),
        "offset_m": (0.0, "any"),
        "ramp_s": (0.5, ">=0"),
    },
    "multisine": {
        "amplitudes_m": ([0.06, 0.03], "list"),
        "frequencies_hz": ([1.0, 2.5], "list>0"),
        "phases_rad": (None, "list"),
        "offset_m": (0.0, "any"),
        "ramp_s": (0.5, ">=0"),
    },
    "quasi-sine": {
        "amplitude_m": (0.03, "any"),
        "frequency_hz": (10.0, ">0"),
        "rise_rate_per_s": (6.0, ">0"),
        "offset_m": (0.0, "any"),
        "ramp_s": (0.2, ">=0"),
    },
    "step": {
        "amplitude_m": (0.05, "any"),
        "prefilter_hz": (2.0, ">0"),
        "t_step_s": (0.0, ">=0"),
        "offset_m": (0.0, "any"),
    },
    "stochastic": {
        "amplitude_m_s2": (5.0, ">0"),
        "f_low_hz": (1.0, ">0"),
        "f_high_hz": (30.0, ">0"),
        "duration_s": (10.0, ">0"),
        "seed": (0, "int"),
        "highpass_hz": (0.5, ">0"),
        "max_displacement_m": (0.1, ">0"),
        "fit": ("amplitude", "fit"),
        "lead_s": (1.0, ">0"),
        "tail_s": (2.0, ">0"),
        "offset_m": (0.0, "any"),
    },
    "el-centro": {
        "accel_scale": (1.0, ">0"),
        "highpass_hz": (0.2, ">0"),
        "lowpass_hz": (20.0, ">0"),
        "max_displacement_m": (0.1, ">0"),
        "fit": ("amplitude", "fit"),
        "lead_s": (1.0, ">0"),
        "tail_s": (3.0, ">0"),
        "offset_m": (0.0, "any"),
    },
}
_SPECS["quasi-sine-1hz"] = {**_SPECS["quasi-sine"], "frequency_hz": (1.0, ">0")}

KINDS = tuple(_SPECS)


def _number(kind: str, key: str, value: Any, rule: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TrajectoryConfigError(f"{kind}.{key}: expected a finite number, got {value!r}")
    if rule == ">0" and value <= 0:
        raise TrajectoryConfigError(f"{kind}.{key}: must be > 0, got {value!r}")
    if rule == ">=0" and value < 0:
        raise TrajectoryConfigError(f"{kind}.{key}: must be >= 0, got {value!r}")
    return float(value)


def _check(kind: str, key: str, value: Any, rule: str) -> Any:
    if rule == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise TrajectoryConfigError(f"{kind}.{key}: expected an integer, got {value!r}")
        return value
    if rule == "fit":
        if value not in ("amplitude", "time"):
            raise TrajectoryConfigError(
                f"{kind}.{key}: must be 'amplitude' or 'time', got {value!r}"
            )
        return value
    if rule.startswith("list"):
        if value is None:
            return None
        if not isinstance(value, (list, tuple)) or not value:
            raise TrajectoryConfigError(f"{kind}.{key}: expected a non-empty list of numbers")
        return [_number(kind, key, v, rule[4:] or "any") for v in value]
    return _number(kind, key, value, rule)


def _resolve(kind: str, given: dict[str, Any]) -> dict[str, Any]:
    spec = _SPECS[kind]
    for key in given:
        if key not in spec:
            raise TrajectoryConfigError(
                f"{kind}.{key}: unknown parameter (known: {', '.join(spec)})"
            )
    return {k: _check(kind, k, given.get(k, default), rule) for k, (default, rule) in spec.items()}


def _multisine(p: dict[str, Any]) -> Reference:
    amps, freqs = p["amplitudes_m"], p["frequencies_hz"]
    phases = p["phases_rad"] or [0.0] * len(amps)
    if not len(amps) == len(freqs) == len(phases):
        raise TrajectoryConfigError(
            "multisine.amplitudes_m: amplitudes_m, frequencies_hz and phases_rad differ in length"
        )
    comps = list(zip(amps, freqs, phases, strict=True))
    return SineSum("multisine", comps, offset_m=p["offset_m"], ramp_s=p["ramp_s"])


def _stochastic(p: dict[str, Any]) -> Reference:
    if p["f_high_hz"] <= p["f_low_hz"]:
        raise TrajectoryConfigError("stochastic.f_high_hz: must be above f_low_hz")
    return stochastic_reference(**p)


_BUILDERS: dict[str, Callable[[dict[str, Any]], Reference]] = {
    "sine": lambda p: SineSum(
        "sine",
        [(p["amplitude_m"], p["frequency_hz"], p["phase_rad"])],
        offset_m=p["offset_m"],
        ramp_s=p["ramp_s"],
    ),
    "multisine": _multisine,
    "quasi-sine": lambda p: QuasiSine("quasi-sine", **p),
    "quasi-sine-1hz": lambda p: QuasiSine("quasi-sine-1hz", **p),
    "step": lambda p: PrefilteredStep("step", **p),
    "stochastic": _stochastic,
    "el-centro": lambda p: el_centro_reference(**p),
}


def make_reference(kind: str, **params: Any) -> Reference:
    """Build the reference `kind` (one of KINDS) from SI parameters; defaults are the paper's."""
    if kind not in _SPECS:
        raise TrajectoryConfigError(f"kind: unknown reference {kind!r} (known: {', '.join(KINDS)})")
    return _BUILDERS[kind](_resolve(kind, params))
