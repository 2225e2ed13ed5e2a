"""The one interface the scheduler sees for every position controller, and the model terms they
share.

Every controller takes the estimated state [x1, x2, x3] = [y, ẏ, ÿ], the reference with its first
three derivatives and the measured load pressure PL, and returns the valve voltage already
saturated at ±u_max: saturation is the last stage inside the controller so that its anti-windup
(frozen adaptation, conditional integration) knows about it.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

from rig.control import valve


@runtime_checkable
class Controller(Protocol):
    """A position controller stepped once per control period with plain floats."""

    name: str
    #: Diagnostics of the last step: the unsaturated voltage [V], whether it was clipped, the
    #: sliding variable σ [m/s²] (0 for PID) and the uncertainty estimate F̂ [m/s³] (ABSMC only).
    u_raw: float
    saturated: bool
    sigma: float
    F_hat: float

    def reset(self) -> None:
        """Forget all history (integrators, F̂); called whenever the loop is enabled."""
        ...

    def step(self, x1: float, x2: float, x3: float, xd: float, xd1: float, xd2: float,
             xd3: float, PL: float, dt: float) -> float:
        """One period: state [m, m/s, m/s²], reference and derivatives, PL [Pa], dt [s] -> V."""
        ...


# The reference velocity band over which the friction feedforward builds the pressure that
# reverses Coulomb friction: a sign over the reference would ask the valve for a step of
# 2·Fc/A in load pressure in one cycle. Crossed in ~4 ms at the 5 m/s² of the stochastic record.
FRICTION_ZONE = 0.010  # m/s


class ModelTerms:
    """a1, a2, the b0 law of the corrected model (ERRATA eq 5), the model's Coulomb friction
    and its valve's bandwidth and damping, precomputed for the hot path.

    b0(PL, sgn u) = kb·sqrt(max(Ps − sgn(u)·PL, floor·Ps)); kb is taken from the plant model's
    own b0 so controller and plant share one definition.
    """

    __slots__ = ("Ps", "a1", "a2", "floor_pa", "friction_rate", "kb", "u_max", "valve_bw_hz",
                 "valve_zeta")  # fmt: skip

    def __init__(self, plant_model: object, b0_floor: float) -> None:
        self.a1 = float(plant_model.a1())
        self.a2 = float(plant_model.a2())
        self.Ps = float(plant_model.Ps)
        self.kb = float(plant_model.b0(0.0, 1.0, b0_floor)) / math.sqrt(self.Ps)
        self.floor_pa = b0_floor * self.Ps
        self.u_max = float(plant_model.u_max)
        # (Fc/m)/zone: the friction's jerk per unit of reference acceleration inside the zone
        self.friction_rate = (float(getattr(plant_model, "coulomb", 0.0))
                              / float(plant_model.m) / FRICTION_ZONE)
        # the model's spool dynamics (0: an ideal valve), which the laws' output inverts
        self.valve_bw_hz = float(getattr(plant_model, "valve_bw_hz", 0.0))
        self.valve_zeta = float(getattr(plant_model, "valve_zeta", 0.7))

    def friction_jerk(self, xd1: float, xd2: float) -> float:
        """d/dt of the model's friction acceleration Fc/m·s(ẋd) along the reference [m/s³].

        The law's model terms cancel stiffness and damping but not friction, whose sign flips
        at each reversal: x3 then steps by 2·Fc/m until the loop's feedback has rebuilt the
        pressure, which was most of the Fig. 16 σ_e on a plant with 200 N of friction. Taken on
        the reference, not the estimated velocity, it is zero at rest and cannot hunt there.
        """
        if -FRICTION_ZONE < xd1 < FRICTION_ZONE:
            return self.friction_rate * xd2
        return 0.0

    def b0(self, PL: float, sgn_u: float) -> float:
        """Input gain [m/(s³·V)] at load pressure PL for input sign sgn_u (the plant's law)."""
        drop = self.Ps - sgn_u * PL
        if drop < self.floor_pa:
            drop = self.floor_pa
        return self.kb * math.sqrt(drop)


def sliding_surface(
    c1: float, c2: float, k1: float, k2: float, z1: float, dz1: float, ddz1: float
) -> tuple[float, float, float, float]:
    """The corrected back-stepping errors (ERRATA eqs 7–16) and the sliding variable.

    From z1 = x1 − xd and its first two derivatives: z2 = ż1 + c1·z1, ż2 = z̈1 + c1·ż1,
    z3 = ż2 + z1 + c2·z2 and σ = k1·z1 + k2·z2 + z3. ABSMC and the SMC baseline share them
    (ERRATA: the SMC uses the ABSMC's z1, z3, σ), so they are written once. Returns
    (z2, ż2, z3, σ).
    """
    z2 = dz1 + c1 * z1
    dz2 = ddz1 + c1 * dz1
    z3 = dz2 + z1 + c2 * z2
    return z2, dz2, z3, k1 * z1 + k2 * z2 + z3


def boundary_layer(sigma: float, phi: float) -> float:
    """sat(σ/φ): the switching term of both sliding-mode laws, linear inside the layer."""
    s = sigma / phi
    return 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)


class SlidingModeLaw:
    """What ABSMC and the SMC baseline share (ERRATA: the SMC uses the ABSMC's z1, z3 and σ):
    the back-stepping gains c1, c2, k1, k2, the boundary layer φ, the model terms, and the last
    stage of both laws, u = num / b0(PL, sgn u), through the model valve's inverse when the
    gains ask for it (`rig.control.valve`), saturated at ±u_max, with its diagnostics."""

    __slots__ = ("F_hat", "c1", "c2", "k1", "k2", "model", "name", "phi", "saturated", "sigma",
                 "u_raw", "valve")  # fmt: skip

    def __init__(self, name: str, model: ModelTerms, gains: dict[str, float]) -> None:
        self.name = name
        self.model = model
        self.c1 = gains["c1"]
        self.c2 = gains["c2"]
        self.k1 = gains["k1"]
        self.k2 = gains["k2"]
        self.phi = gains["phi"]
        self.F_hat = 0.0
        self.valve = valve.for_law(model, gains)
        self.reset()

    def reset(self) -> None:
        if self.valve is not None:
            self.valve.reset()
        self.u_raw = 0.0
        self.saturated = False
        self.sigma = 0.0

    def _output(self, num: float, PL: float, sigma: float, dt: float) -> float:
        """The valve voltage for the law's numerator num [m/s³] and sliding variable σ.

        b0 > 0, so sgn u = sgn num and the law stays explicit in u. Records u_raw (after the
        valve's inverse), σ and whether the output was clipped (the ABSMC freezes its
        adaptation on it).
        """
        m = self.model
        u = num / m.b0(PL, 1.0 if num >= 0.0 else -1.0)
        if self.valve is not None:
            u = self.valve.shape(u, dt)
        u_max = m.u_max
        self.u_raw = u
        self.sigma = sigma
        if u > u_max:
            self.saturated = True
            return u_max
        if u < -u_max:
            self.saturated = True
            return -u_max
        self.saturated = False
        return u
