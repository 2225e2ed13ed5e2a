"""What every reference is: analytic xd and its first three derivatives, plus the ramp-in.

The ABSMC feeds forward x⃛d and builds its error states from ẋd and ẍd, so a reference must
supply all four in closed form (differentiating a sampled command on the 1 ms path would add the
lag and noise the corrected law is meant to avoid).  A trajectory that starts with ẋd ≠ 0 is
multiplied by a C3 envelope so that xd … x⃛d all start from rest (ERRATA, bench point 3).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from rig.errors import ConfigError

Sample = tuple[float, float, float, float]


class TrajectoryConfigError(ConfigError, ValueError):
    """A reference was asked for with a bad or unknown parameter; the message names the key."""


@runtime_checkable
class Reference(Protocol):
    """A position reference in metres, sampled with its derivatives up to the third."""

    kind: str
    #: "position" for displacement references, "acceleration" for shaking-table ones whose
    #: indices are computed on acceleration (paper Figs 14–16).
    quantity: str
    #: Length of the meaningful part in seconds, or None for a reference that runs forever.
    duration_s: float | None

    def sample(self, t: float) -> Sample:
        """Return (xd, ẋd, ẍd, x⃛d) at time t [s] in m, m/s, m/s², m/s³."""
        ...


def smoothstep7(t: float, t_ramp: float) -> Sample:
    """C3 envelope rising from 0 at t = 0 to 1 at t = t_ramp, with derivatives.

    S(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷ has S', S'', S''' = 0 at both ends, so a signal multiplied by
    it starts (and joins its unramped self) with continuous jerk.
    """
    if t <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if t >= t_ramp:
        return 1.0, 0.0, 0.0, 0.0
    tau = t / t_ramp
    q = tau * (1.0 - tau)
    s0 = tau**4 * (35.0 - 84.0 * tau + 70.0 * tau * tau - 20.0 * tau**3)
    s1 = 140.0 * q**3 / t_ramp
    s2 = 420.0 * q * q * (1.0 - 2.0 * tau) / (t_ramp * t_ramp)
    s3 = 840.0 * q * (1.0 - 5.0 * tau + 5.0 * tau * tau) / t_ramp**3
    return s0, s1, s2, s3


def product(e: Sample, s: Sample) -> Sample:
    """Derivatives up to the third of the product of two signals (Leibniz rule)."""
    e0, e1, e2, e3 = e
    s0, s1, s2, s3 = s
    return (
        e0 * s0,
        e1 * s0 + e0 * s1,
        e2 * s0 + 2.0 * e1 * s1 + e0 * s2,
        e3 * s0 + 3.0 * e2 * s1 + 3.0 * e1 * s2 + e0 * s3,
    )
