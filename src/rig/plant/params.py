"""Physical parameters of the hydraulic actuator and the model constants derived from them.

The derived constants (a1, a2, b0, omega_h) follow the CORRECTED model of the paper (eqs 1-5 as
re-derived in the project's errata): the controllers and the plant must share one definition, so
they live here, next to the parameters, rather than in each controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from rig.errors import ConfigError
from rig.schema import number, positive, register, section, text


class PlantConfigError(ConfigError, ValueError):
    """A plant parameter set is malformed; the message is one line naming the source and key."""


FIELDS = register("plant", section(
    text("name", "label of the parameter set"),
    positive("m", "kg", 1e5, "moving mass"),
    positive("A", "m²", 0.1, "piston area"),
    number("B", "N·s/m", 0.0, 1e7, "viscous damping"),
    number("K", "N/m", 0.0, 1e9, "load spring"),
    number("beta_e", "Pa", 1e6, 1e10, "effective bulk modulus"),
    positive("Vt", "m³", 0.1, "total trapped volume"),
    number("Ct", "m³/(s·Pa)", 0.0, 1e-6, "total leakage coefficient"),
    positive("Cd", "", 1.0, "discharge coefficient"),
    positive("w", "m", 1.0, "valve area gradient"),
    positive("ksv", "m/V", 1e-2, "spool position per volt"),
    number("rho", "kg/m³", 100.0, 2000.0, "oil density"),
    positive("Ps", "Pa", 2e8, "supply pressure"),
    positive("stroke", "m", 2.0, "total stroke, centred on y = 0"),
    number("coulomb", "N", 0.0, 1e6, "Coulomb friction", default=0.0),
    number("valve_bw_hz", "Hz", 0.0, 5000.0, "spool bandwidth (0: ideal valve)", default=0.0),
    positive("valve_zeta", "", 10.0, "spool damping", default=0.7),
    number("delay_s", "s", 0.0, 0.1, "transport delay of the valve input", default=0.0),
    positive("u_max", "V", 100.0, "valve input limit", default=24.0),
))


def check_values(values: dict[str, object], source: str) -> None:
    """Raise PlantConfigError if a value is of the wrong type, not finite or outside its
    physical range (rig.schema's FIELDS above).

    Shared by the TOML loader (source = the file) and PlantParams itself (source = its name), so a
    parameter set built in code is held to the same rules as one read from a file.
    """
    try:
        for key, f in FIELDS.items():
            f.check(values[key], f"{source}: {key}")
    except ConfigError as exc:
        raise PlantConfigError(str(exc)) from None


@dataclass(frozen=True)
class PlantParams:
    """One actuator + valve + load, in SI units.

    name: label of the set; m [kg] moving mass; A [m²] piston area; B [N·s/m] viscous damping;
    K [N/m] load spring; beta_e [Pa] effective bulk modulus; Vt [m³] total trapped volume;
    Ct [m³/(s·Pa)] total leakage coefficient; Cd [-] discharge coefficient; w [m] valve area
    gradient; ksv [m/V] spool position per volt; rho [kg/m³] oil density; Ps [Pa] supply
    pressure (return at 0 Pa); stroke [m] total stroke, centred on y = 0; coulomb [N] Coulomb
    (= static) friction; valve_bw_hz [Hz] natural frequency of the second-order spool dynamics
    (= its −3 dB bandwidth at ζ ≈ 0.7; 0 = ideal valve, xv = ksv·u); valve_zeta [-] its
    damping; delay_s [s] transport delay of the valve input; u_max [V] valve input limit (also
    limits the spool to ksv·u_max).
    """

    name: str
    m: float
    A: float
    B: float
    K: float
    beta_e: float
    Vt: float
    Ct: float
    Cd: float
    w: float
    ksv: float
    rho: float
    Ps: float
    stroke: float
    coulomb: float = 0.0
    valve_bw_hz: float = 0.0
    valve_zeta: float = 0.7
    delay_s: float = 0.0
    u_max: float = 24.0

    def __post_init__(self) -> None:
        check_values({f.name: getattr(self, f.name) for f in fields(self)}, f"plant {self.name!r}")

    @property
    def y_min(self) -> float:
        """Lower end stop [m] (y = 0 is mid-stroke)."""
        return -0.5 * self.stroke

    @property
    def y_max(self) -> float:
        """Upper end stop [m]."""
        return 0.5 * self.stroke

    @property
    def flow_gain(self) -> float:
        """Cd·w·ksv/√ρ [m³/(s·V·√Pa)]: the valve's flow per volt per √(pressure drop), all
        that Cd, w, ksv and ρ do in the model (rig.identify fits it as w)."""
        return self.Cd * self.w * self.ksv / math.sqrt(self.rho)

    def a1(self) -> float:
        """Stiffness term of x3' = −a1·x2 − a2·x3 + b0·u + F [1/s²] (positive, corrected sign)."""
        return self.K / self.m + 4.0 * self.A**2 * self.beta_e / (self.m * self.Vt)

    def a2(self) -> float:
        """Damping term of the same equation [1/s] (positive, corrected sign)."""
        return self.B / self.m

    def b0(self, PL: float, sgn_u: float, floor: float = 0.05) -> float:
        """Input gain [m/(s³·V)] at load pressure PL [Pa] for a valve input of sign sgn_u.

        Ps − sgn(u)·PL is floored at floor·Ps so that b0 never reaches 0 (a controller divides
        by it) when the measured load pressure approaches the supply.
        """
        drop = max(self.Ps - sgn_u * PL, floor * self.Ps)
        return 4.0 * self.A * self.beta_e * self.flow_gain * math.sqrt(drop) / (self.m * self.Vt)

    def omega_h(self) -> float:
        """Hydraulic natural frequency sqrt(4·βe·A²/(Vt·m)) [rad/s]."""
        return math.sqrt(4.0 * self.beta_e * self.A**2 / (self.Vt * self.m))
