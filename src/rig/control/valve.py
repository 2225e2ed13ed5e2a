"""The model's servo-valve dynamics, inverted on the sliding-mode laws' output.

The laws are derived (paper, ERRATA) on an ideal valve: the flow follows the voltage at once.
A real spool is a second-order lag (the plant's valve_bw_hz, valve_zeta): at 30 Hz, the top
of Fig. 16's records, an 80 Hz valve lags ~30°, which neither the λ-scaled loop nor F̂
removes, and the acceleration error shows it. The inverse cancels the model's valve poles
with zeros and puts two poles of its own SPAN times higher, so that the law sees a valve SPAN
times faster; the gain it adds above the valve's band is at most SPAN² (9×), which bounds
what it does to the sensors' noise for an underdamped or critically damped valve (ζ <= 1;
an overdamped one's inverse would lift mid frequencies ~6ζ×, so it is refused). It is off
unless the gain set asks for it (`valve_inverse = 1`, which `rig tune --model` sets when the
model has a valve): gains tuned with it are gains for that model's valve, and on a bench
whose real valve the model gets wrong it can lift the noise into a chatter no interlock
sees. A model with an ideal valve (valve_bw_hz = 0: the `paper` model) has none to invert.

It is discretised by matched pole-zero mapping at the cycle's period: its zeros are the
valve's poles sampled, so the cancellation is exact for the model's valve, and its gain at DC
is 1, so a held voltage is unchanged.
"""

from __future__ import annotations

import cmath
import math
from typing import Any

from rig.control.gains import ControlConfigError

SPAN = 3.0  # the inverse's poles, as a multiple of the valve's natural frequency
ZETA = 0.7  # and their damping


def sampled_pair(bw_hz: float, zeta: float, dt: float) -> tuple[float, float]:
    """(c1, c2) of z² + c1·z + c2, whose roots are a second order's poles sampled at dt."""
    wn = 2.0 * math.pi * bw_hz
    root = cmath.sqrt(zeta * zeta - 1.0)
    p1 = cmath.exp(wn * (-zeta + root) * dt)
    p2 = cmath.exp(wn * (-zeta - root) * dt)
    return -(p1 + p2).real, (p1 * p2).real


def for_law(model: Any, gains: dict[str, Any]) -> ValveInverse | None:
    """The inverse a sliding-mode law's gains ask for (None when they do not): a one-line
    ControlConfigError when the model has no valve to invert, or one it cannot invert."""
    if not gains.get("valve_inverse"):
        return None
    if not model.valve_bw_hz > 0.0:
        raise ControlConfigError("valve_inverse = 1: the model has an ideal valve "
                                 "(valve_bw_hz = 0), there is nothing to invert")
    if model.valve_zeta > 1.0:
        raise ControlConfigError(f"valve_inverse = 1: the model's valve_zeta "
                                 f"{model.valve_zeta:g} > 1: an overdamped valve's inverse "
                                 "would lift the noise too far; set valve_inverse = 0")
    return ValveInverse(model.valve_bw_hz, model.valve_zeta)


class ValveInverse:
    """A biquad on the law's voltage: the model valve's poles as zeros, SPAN× faster poles."""

    __slots__ = ("bw_hz", "d1", "d2", "dt", "gain", "n1", "n2", "u1", "u2", "y1", "y2",
                 "zeta")  # fmt: skip

    def __init__(self, bw_hz: float, zeta: float) -> None:
        if not (bw_hz > 0.0 and zeta > 0.0):
            raise ValueError("valve inverse: valve_bw_hz and valve_zeta must be > 0")
        self.bw_hz = bw_hz
        self.zeta = zeta
        self.dt = 0.0  # designed at the first period it is given
        self.n1 = self.n2 = self.d1 = self.d2 = 0.0
        self.gain = 1.0
        self.reset()

    def reset(self) -> None:
        """At rest: no voltage before this one."""
        self.u1 = self.u2 = self.y1 = self.y2 = 0.0

    def design(self, dt: float) -> None:
        """The coefficients for period dt [s]."""
        self.dt = dt
        self.n1, self.n2 = sampled_pair(self.bw_hz, self.zeta, dt)
        self.d1, self.d2 = sampled_pair(SPAN * self.bw_hz, ZETA, dt)
        self.gain = (1.0 + self.d1 + self.d2) / (1.0 + self.n1 + self.n2)

    def shape(self, u: float, dt: float) -> float:
        """The voltage [V] to send for the law's voltage u this period."""
        if dt != self.dt:
            self.design(dt)
        y = (self.gain * (u + self.n1 * self.u1 + self.n2 * self.u2)
             - self.d1 * self.y1 - self.d2 * self.y2)
        self.u2 = self.u1
        self.u1 = u
        self.y2 = self.y1
        self.y1 = y
        return y
