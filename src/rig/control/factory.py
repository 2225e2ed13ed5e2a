"""make_controller: a controller by name, built on a plant model and a gain set.

The plant model is what the controller believes (a1, a2, b0); on the bench it is the nominal
('paper') parameter set while the real actuator differs, which is what F̂ and the robust terms
are for.
"""

from __future__ import annotations

from typing import Any

from rig.control.absmc import ABSMC
from rig.control.base import Controller, ModelTerms
from rig.control.gains import resolve_gains
from rig.control.pid import PID
from rig.control.smc import SMC


def make_controller(
    name: str,
    plant_model: Any,
    gains: dict[str, Any] | None = None,
    gain_set: str = "bench",
) -> Controller:
    """'absmc', 'smc' or 'pid' with the gains of `gain_set` (a shipped name or a TOML path)
    overridden by `gains`; raises ControlConfigError naming a bad controller, set or gain."""
    g = resolve_gains(name, gain_set, gains)
    if name == "pid":
        return PID(float(plant_model.u_max), g)
    model = ModelTerms(plant_model, g["b0_floor"])
    return ABSMC(model, g) if name == "absmc" else SMC(model, g)
