"""Physical parameters of the hydraulic actuator and the model constants derived from them.

The derived constants (a1, a2, b0, omega_h) follow the CORRECTED model of the paper (eqs 1-5 as
re-derived in the project's errata): the controllers and the plant must share one definition, so
they live here, next to the parameters, rather than in each controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


class PlantConfigError(ValueError):
    """A plant parameter set is malformed; the message is one line naming the source and key."""


# Fields that must be strictly positive (a zero or negative value has no physical meaning or makes
# the model singular) and fields that may be zero (a spring-less load, no leakage, an ideal valve,
# no friction, no delay are all meaningful).
_POSITIVE = ("m", "A", "beta_e", "Vt", "Cd", "w", "ksv", "rho", "Ps", "stroke", "valve_zeta",
             "u_max")
_NON_NEGATIVE = ("B", "K", "Ct", "coulomb", "valve_bw_hz", "delay_s")


def check_values(values: dict[str, object], source: str) -> None:
    """Raise PlantConfigError if a numeric value is not finite or outside its physical range.

    Shared by the TOML loader (source = the file) and PlantParams itself (source = its name), so a
    parameter set built in code is held to the same rules as one read from a file.
    """
    for key in _POSITIVE + _NON_NEGATIVE:
        value = values[key]
        if not math.isfinite(value):
            raise PlantConfigError(f"{source}: {key}: must be finite, got {value!r}")
        if key in _POSITIVE and value <= 0.0:
            raise PlantConfigError(f"{source}: {key}: must be > 0, got {value!r}")
        if value < 0.0:
            raise PlantConfigError(f"{source}: {key}: must be >= 0, got {value!r}")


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
        return (4.0 * self.A * self.beta_e * self.Cd * self.w * self.ksv * math.sqrt(drop)
                / (self.m * self.Vt * math.sqrt(self.rho)))

    def omega_h(self) -> float:
        """Hydraulic natural frequency sqrt(4·βe·A²/(Vt·m)) [rad/s]."""
        return math.sqrt(4.0 * self.beta_e * self.A**2 / (self.Vt * self.m))
