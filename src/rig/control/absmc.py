"""The adaptive back-stepping sliding-mode controller, in the corrected form of the ERRATA.

    z1 = x1 − xd,  ż1 = x2 − ẋd,  z̈1 = x3 − ẍd
    z2 = ż1 + c1·z1,  ż2 = z̈1 + c1·ż1,  z3 = z̈1 + c1·ż1 + z1 + c2·z2,  σ = k1·z1 + k2·z2 + z3
    u  = [a1·x2 + a2·x3 + x⃛d + ḟd − F̂ − k1·ż1 − (k2 + c2)·ż2 − c1·z̈1 − ż1
          − h·(σ + β·sat(σ/φ))] / b0
    dF̂/dt = +γ·σ, projected onto |F̂| <= F_max and frozen while u saturates

so that, unsaturated, σ' = F − F̂ − h·(σ + β·sat(σ/φ)).  The printed law differs in four places
(a1, a2 signs; ẋd for ẍd in z3; ẍd for x⃛d and c2·z̈2 for c2·ż2 in u; the sign of dF̂/dt), each
of which the tests show to matter.  b0 uses the measured PL and sgn(u) = sgn(numerator), since
b0 > 0, so the law stays explicit in u. ḟd is the model's Coulomb friction along the reference
(`ModelTerms.friction_jerk`), not in the paper: zero for a model without friction (`paper`);
u then passes the inverse of the model's valve before it is saturated (`rig.control.valve`).
"""

from __future__ import annotations

from rig.control.base import ModelTerms, SlidingModeLaw, boundary_layer, sliding_surface


class ABSMC(SlidingModeLaw):
    """ABSMC with boundary layer φ, projection of F̂ and adaptation frozen under saturation."""

    __slots__ = ("F_max", "beta", "gamma", "h")

    def __init__(self, model: ModelTerms, gains: dict[str, float]) -> None:
        super().__init__("absmc", model, gains)
        self.h = gains["h"]
        self.beta = gains["beta"]
        self.gamma = gains["gamma"]
        self.F_max = gains["F_max"]

    def reset(self) -> None:
        self.F_hat = 0.0
        super().reset()

    def step(self, x1: float, x2: float, x3: float, xd: float, xd1: float, xd2: float,
             xd3: float, PL: float, dt: float) -> float:
        c1, c2, k1, k2, h = self.c1, self.c2, self.k1, self.k2, self.h
        m = self.model
        z1 = x1 - xd
        dz1 = x2 - xd1
        ddz1 = x3 - xd2
        _, dz2, _, sigma = sliding_surface(c1, c2, k1, k2, z1, dz1, ddz1)
        sat = boundary_layer(sigma, self.phi)
        num = (
            m.a1 * x2
            + m.a2 * x3
            + xd3
            + m.friction_jerk(xd1, xd2)
            - self.F_hat
            - k1 * dz1
            - (k2 + c2) * dz2
            - c1 * ddz1
            - dz1
            - h * (sigma + self.beta * sat)
        )
        u = self._output(num, PL, sigma, dt)
        if not self.saturated:  # adaptation frozen while the valve saturates
            f = self.F_hat + self.gamma * sigma * dt
            f_max = self.F_max
            self.F_hat = f_max if f > f_max else (-f_max if f < -f_max else f)
        return u
