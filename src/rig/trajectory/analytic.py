"""References with closed-form derivatives: sines, the paper's quasi-sine, a pre-filtered step.

Every class here evaluates xd … x⃛d with plain floats so it can be sampled on the 1 ms path.
"""

from __future__ import annotations

import math

from rig.trajectory.base import Sample, product, smoothstep7


class _ClosedForm:
    """What every reference here is: a position command [m] around offset_m with no end of
    its own (the experiment's duration ends it), named by its kind."""

    quantity = "position"
    duration_s = None

    def __init__(self, kind: str, offset_m: float) -> None:
        self.kind = kind
        self.offset_m = offset_m


class SineSum(_ClosedForm):
    """offset + envelope(t) · Σ Aᵢ sin(2π fᵢ t + φᵢ): the paper's sine and multisine.

    The paper's 60 sin 2πt mm starts at 0.38 m/s; the C3 envelope over `ramp_s` makes the start
    rest-to-motion (ramp_s = 0 gives the printed signal, with its velocity step at t = 0).
    """

    def __init__(self, kind: str, components: list[tuple[float, float, float]],
                 offset_m: float = 0.0, ramp_s: float = 0.5) -> None:
        super().__init__(kind, offset_m)
        # (A, ω, φ) with ω in rad/s: one tuple per component, read-only on the hot path.
        self._comp = tuple((a, 2.0 * math.pi * f, p) for a, f, p in components)
        self.ramp_s = ramp_s

    def _base(self, t: float) -> Sample:
        s0 = s1 = s2 = s3 = 0.0
        for a, w, p in self._comp:
            sn = math.sin(w * t + p)
            cs = math.cos(w * t + p)
            s0 += a * sn
            s1 += a * w * cs
            s2 -= a * w * w * sn
            s3 -= a * w * w * w * cs
        return s0, s1, s2, s3

    def sample(self, t: float) -> Sample:
        if t < self.ramp_s:  # within the ramp (ramp_s = 0: never)
            if t <= 0.0:
                return self.offset_m, 0.0, 0.0, 0.0
            x0, x1, x2, x3 = product(smoothstep7(t, self.ramp_s), self._base(t))
        else:  # the envelope is 1 with zero derivatives from ramp_s on
            x0, x1, x2, x3 = self._base(t)
        return self.offset_m + x0, x1, x2, x3


class QuasiSine(_ClosedForm):
    """The paper's quasi-sine A·atan(sin 2πft)·(1 − e^(−r t)), optionally times a C3 ramp.

    As printed (A = 30 mm, f = 10 Hz) it needs ~22 kN on a 4 kN cylinder; `check_feasibility`
    reports that.  The printed envelope leaves a step in ẍd at t = 0 (2·r·ω·A), so by default a
    short C3 ramp is multiplied in as well; ramp_s = 0 is the printed signal verbatim.
    """

    def __init__(self, kind: str, amplitude_m: float, frequency_hz: float,
                 rise_rate_per_s: float = 6.0, offset_m: float = 0.0, ramp_s: float = 0.2) -> None:
        super().__init__(kind, offset_m)
        self.amplitude_m = amplitude_m
        self._w = 2.0 * math.pi * frequency_hz
        self._r = rise_rate_per_s
        self.ramp_s = ramp_s

    def _base(self, t: float) -> Sample:
        w = self._w
        u0 = math.sin(w * t)
        c = math.cos(w * t)
        u1, u2, u3 = w * c, -w * w * u0, -w * w * w * c
        # atan and its derivatives at u, then Faà di Bruno for atan(u(t)).
        d = 1.0 / (1.0 + u0 * u0)
        h1 = d
        h2 = -2.0 * u0 * d * d
        h3 = (6.0 * u0 * u0 - 2.0) * d * d * d
        g = (
            math.atan(u0),
            h1 * u1,
            h2 * u1 * u1 + h1 * u2,
            h3 * u1**3 + 3.0 * h2 * u1 * u2 + h1 * u3,
        )
        r = self._r
        ex = math.exp(-r * t)
        env = (1.0 - ex, r * ex, -r * r * ex, r**3 * ex)
        a = self.amplitude_m
        p0, p1, p2, p3 = product(env, g)
        return a * p0, a * p1, a * p2, a * p3

    def sample(self, t: float) -> Sample:
        if t <= 0.0:
            return self.offset_m, 0.0, 0.0, 0.0
        base = self._base(t)
        if self.ramp_s > 0.0:
            base = product(smoothstep7(t, self.ramp_s), base)
        return self.offset_m + base[0], base[1], base[2], base[3]


class PrefilteredStep(_ClosedForm):
    """A step of `amplitude_m` at `t_step_s` through a critically damped 4th-order prefilter.

    xd = offset + A·[1 − e^(−ωτ)(1 + ωτ + (ωτ)²/2 + (ωτ)³/6)], τ = t − t_step, ω = 2π·f.
    Four real poles make xd … x⃛d continuous (the jerk starts from 0); a raw step would hand the
    controller an infinite x⃛d.  The 2 % settling time of the command itself is 9.08/ω.
    """

    def __init__(self, kind: str, amplitude_m: float, prefilter_hz: float = 2.0,
                 t_step_s: float = 0.0, offset_m: float = 0.0) -> None:
        super().__init__(kind, offset_m)
        self.amplitude_m = amplitude_m
        self._w = 2.0 * math.pi * prefilter_hz
        self.t_step_s = t_step_s

    def sample(self, t: float) -> Sample:
        tau = t - self.t_step_s
        if tau <= 0.0:
            return self.offset_m, 0.0, 0.0, 0.0
        w = self._w
        x = w * tau
        ex = math.exp(-x)
        p1 = x * ex
        p2 = 0.5 * x * x * ex
        p3 = x * x * x * ex / 6.0
        a = self.amplitude_m
        return (
            self.offset_m + a * (1.0 - ex - p1 - p2 - p3),
            a * w * p3,
            a * w * w * (p2 - p3),
            a * w**3 * (p1 - 2.0 * p2 + p3),
        )
