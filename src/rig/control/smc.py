"""The SMC baseline in the ERRATA's sane reading of the paper's printed law.

Printed: u = a1x2 + a2x3 + ẍd − k1z1 − k2z3 − k3·sign(σ), which puts m/s³ on a volt output and
never defines z3 or σ.  Used here:

    u = [a1·x2 + a2·x3 + x⃛d + ḟd − kz1·z1 − kz3·z3 − k_sw·sat(σ/φ)] / b0(PL, sgn u)

with the ABSMC's z1, z3 and σ (its c1, c2, k1, k2).  Unsaturated, the error obeys
z1''' = −kz1·z1 − kz3·z3 − k_sw·sat(σ/φ) + F: a fixed-gain design with no estimate of F.
ḟd, the model's friction along the reference, and the valve's inverse on u are the ABSMC's
(both laws share the model terms and the output stage).
"""

from __future__ import annotations

from rig.control.base import ModelTerms, SlidingModeLaw, boundary_layer, sliding_surface


class SMC(SlidingModeLaw):
    """Sliding-mode baseline; k_z1, k_z3, k_sw are the paper's SMC k1, k2, k3."""

    __slots__ = ("k_sw", "k_z1", "k_z3")

    def __init__(self, model: ModelTerms, gains: dict[str, float]) -> None:
        super().__init__("smc", model, gains)
        self.k_z1 = gains["k_z1"]
        self.k_z3 = gains["k_z3"]
        self.k_sw = gains["k_sw"]

    def step(self, x1: float, x2: float, x3: float, xd: float, xd1: float, xd2: float,
             xd3: float, PL: float, dt: float) -> float:
        m = self.model
        z1 = x1 - xd
        _, _, z3, sigma = sliding_surface(self.c1, self.c2, self.k1, self.k2, z1, x2 - xd1,
                                          x3 - xd2)
        sat = boundary_layer(sigma, self.phi)
        num = (m.a1 * x2 + m.a2 * x3 + xd3 + m.friction_jerk(xd1, xd2) - self.k_z1 * z1
               - self.k_z3 * z3 - self.k_sw * sat)
        return self._output(num, PL, sigma, dt)
