"""Exact propagation of the second-order servo-valve spool over one integration step.

The spool obeys xv'' = ωv²·(ksv·u − xv) − 2·ζ·ωv·xv', linear with an input that the plant holds
constant over each step, so its state after h (and after h/2, where RK4 samples the flow) follows
from a 2×2 transition matrix computed once per step length. This keeps the fast valve pole
(628 rad/s at 100 Hz) out of the RK4 error budget and lets the ideal and the dynamic valve share
one integration loop.
"""

from __future__ import annotations

import cmath
import math


def spool_transition(omega: float, zeta: float, h: float) -> tuple[float, float, float, float]:
    """Return (p11, p12, p21, p22) of exp(M·h), M = [[0, 1], [−ω², −2ζω]].

    Applied to the deviation from the target, [xv − ksv·u, xv'] -> Φ·[xv − ksv·u, xv'].
    Uses M = s·I + N with s = −ζω and N² = q²·I, q = ω·sqrt(ζ² − 1) (complex when
    under-damped), so exp(M·h) = e^{sh}·(cosh(qh)·I + sinh(qh)/q·N); valid for every ζ > 0.
    """
    s = -zeta * omega
    q = omega * cmath.sqrt(zeta * zeta - 1.0)
    qh = q * h
    ch = cmath.cosh(qh).real
    sh_q = h if abs(qh) < 1e-8 else (cmath.sinh(qh) / q).real
    es = math.exp(s * h)
    # N = M − s·I = [[−s, 1], [−ω², −2ζω − s]] = [[−s, 1], [−ω², s]]
    return (es * (ch - s * sh_q), es * sh_q, -es * omega * omega * sh_q, es * (ch + s * sh_q))
