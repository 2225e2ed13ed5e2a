"""`make_reference(kind, **params)`: the experiment TOML's [reference] table becomes a Reference.

Parameters are SI and named with their unit (amplitude_m, frequency_hz, ...).  Defaults are the
paper's signals.  A key the kind does not know, or a value of the wrong type or sign, raises
TrajectoryConfigError naming the key, so a typo in an experiment file cannot silently fall back to
a default.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from rig.errors import ConfigError
from rig.schema import Field, integer, number, positive, register, section, text
from rig.trajectory.acceleration import el_centro_reference, stochastic_reference
from rig.trajectory.analytic import PrefilteredStep, QuasiSine, SineSum
from rig.trajectory.base import Reference, TrajectoryConfigError

_AMPLITUDE = number("amplitude_m", "m", -1.0, 1.0, "amplitude (the soft limits bound it)")
_OFFSET = number("offset_m", "m", -1.0, 1.0, "offset (the soft limits bound it)", default=0.0)
_FREQUENCY = positive("frequency_hz", "Hz", 500.0, "frequency")
_RAMP = number("ramp_s", "s", 0.0, 3600.0, "C3 ramp-in", default=0.5)
_FIT = text("fit", "scale the amplitude or the time to fit", default="amplitude",
            choices=("amplitude", "time"))
_RECORD = (
    positive("highpass_hz", "Hz", 100.0, "drift high-pass"),
    positive("max_displacement_m", "m", 1.0, "peak displacement fitted", default=0.1),
    _FIT,
    positive("lead_s", "s", 60.0, "lead-in", default=1.0),
    positive("tail_s", "s", 60.0, "tail", default=2.0),
    _OFFSET,
)


def _with(f: Field, default: Any) -> Field:
    return dataclasses.replace(f, default=default)


# Each kind's parameters, with the paper's signals as defaults.
_SPECS: dict[str, dict[str, Field]] = {
    "sine": section(
        _with(_AMPLITUDE, 0.06), _with(_FREQUENCY, 1.0),
        number("phase_rad", "rad", -100.0, 100.0, "phase", default=0.0), _OFFSET, _RAMP,
    ),
    "multisine": section(
        Field("amplitudes_m", "numbers", "m", -1.0, 1.0, "amplitudes", [0.06, 0.03]),
        Field("frequencies_hz", "numbers", "Hz", 0.0, 500.0, "frequencies", [1.0, 2.5],
              above=True),
        Field("phases_rad", "numbers", "rad", -100.0, 100.0, "phases", None),
        _OFFSET, _RAMP,
    ),
    "quasi-sine": section(
        _with(_AMPLITUDE, 0.03), _with(_FREQUENCY, 10.0),
        positive("rise_rate_per_s", "1/s", 1e4, "envelope rise rate", default=6.0),
        _OFFSET, _with(_RAMP, 0.2),
    ),
    "step": section(
        _with(_AMPLITUDE, 0.05),
        positive("prefilter_hz", "Hz", 500.0, "4th-order prefilter", default=2.0),
        number("t_step_s", "s", 0.0, 86400.0, "step time", default=0.0),
        _OFFSET,
    ),
    "stochastic": section(
        positive("amplitude_m_s2", "m/s²", 1e3, "acceleration rms", default=5.0),
        positive("f_low_hz", "Hz", 500.0, "band low edge", default=1.0),
        positive("f_high_hz", "Hz", 500.0, "band high edge", default=30.0),
        positive("duration_s", "s", 600.0, "record length", default=10.0),
        integer("seed", 0, 2**32 - 1, "noise seed", default=0),
        *(_with(f, 0.5) if f.key == "highpass_hz" else f for f in _RECORD),
    ),
    "el-centro": section(
        positive("accel_scale", "", 100.0, "record scale", default=1.0),
        positive("lowpass_hz", "Hz", 500.0, "band low-pass", default=20.0),
        *(_with(f, 0.2) if f.key == "highpass_hz" else _with(f, 3.0) if f.key == "tail_s"
          else f for f in _RECORD),
    ),
}
_SPECS["quasi-sine-1hz"] = {**_SPECS["quasi-sine"], "frequency_hz": _with(_FREQUENCY, 1.0)}
for _kind, _fields in _SPECS.items():
    register(f"trajectory.{_kind}", _fields)

KINDS = tuple(_SPECS)


def _resolve(kind: str, given: dict[str, Any]) -> dict[str, Any]:
    spec = _SPECS[kind]
    for key in given:
        if key not in spec:
            raise TrajectoryConfigError(
                f"{kind}.{key}: unknown parameter (known: {', '.join(spec)})"
            )
    out = {}
    for key, f in spec.items():
        if key not in given:
            out[key] = f.default
            continue
        try:
            out[key] = f.check(given[key], f"{kind}.{key}")
        except ConfigError as exc:
            raise TrajectoryConfigError(str(exc)) from None
    return out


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
