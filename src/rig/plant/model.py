"""The hydraulic actuator as a simulated plant: paper eqs (1)-(4), corrected, plus the bench's
non-idealities (servo-valve dynamics, transport delay, Coulomb/static friction, end stops).

    QL = Cd·w·xv·sqrt(|Ps − sgn(xv)·PL| / ρ)·sgn(Ps − sgn(xv)·PL)   (reverse flow if |PL| > Ps)
    (Vt / 4βe)·PL' = −A·y' − Ct·PL + QL
    m·y'' = A·PL − B·y' − K·y − f − Ff

It is stepped from the emulator's 1 ms cycle, so the integration loop works on plain floats in
locals (no numpy, nothing allocated that outlives a call); one RK4 step costs ~2 µs.

Friction is a stick-slip (Karnopp-type) model decided at step boundaries rather than a smooth
tanh: a piston at rest stays exactly at rest while |A·PL − K·y − f| <= Fc (a real bench's
stiction, which makes controllers hunt and integrators wind up; a tanh lets it creep), and
the model adds no stiff term, so RK4 stays stable for any Fc and dt (a tanh with a small
regularisation velocity has a pole at Fc/(v_s·m) that a 0.1 ms step cannot follow). While
sliding, Ff = Fc·sgn(v) is constant within a step; a step whose velocity crosses zero ends at
v = 0, where the next step decides between sticking and breaking away. The error is confined to
stick/slip transitions, located to within one step (<= dt). The end stops use the same
mechanism: a piston at a stop is held (v = 0) while the net force pushes it into the stop or
cannot overcome the static friction away from it.

Chamber pressures for the sensors assume a symmetric critical-centre valve with the return at
0 Pa: the two chambers move by equal and opposite amounts around Ps/2, so pA = (Ps + PL)/2,
pB = (Ps − PL)/2 (then PL = pA − pB, as the controllers compute it from the two sensors).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from itertools import repeat

from rig.plant.delay import DelayLine
from rig.plant.params import PlantParams
from rig.plant.valve import spool_transition

_sqrt = math.sqrt
_PHI_CACHE_SIZE = 64  # distinct step lengths remembered (bounded: the cycle must not grow)


def _flow(ps: float, xv: float, pl: float) -> float:
    """xv·sqrt(|Ps − sgn(xv)·PL|)·sgn(Ps − sgn(xv)·PL): the orifice law without Cd·w/sqrt(ρ)."""
    dp = ps - pl if xv >= 0.0 else ps + pl
    if dp >= 0.0:
        return xv * _sqrt(dp)
    return -xv * _sqrt(-dp)


def _friction(v: float, fd: float, fc: float, at_upper: bool, at_lower: bool) -> float | None:
    """Friction force for the coming step, or None if the piston is held (stuck or at a stop).

    fd is the net force on the piston without friction and viscous damping, A·PL − K·y − f;
    v is the velocity at the start of the step.
    """
    if v > 0.0:
        return fc
    if v < 0.0:
        return -fc
    if at_upper:
        return None if fd >= -fc else -fc
    if at_lower:
        return None if fd <= fc else fc
    if -fc <= fd <= fc:
        return None if fc > 0.0 else 0.0
    return fc if fd > 0.0 else -fc


def _held_pressure(P: float, h: float, xa: float, xm: float, xb: float, ps: float, kq: float,
                   kpct: float) -> float:
    """One RK4 step of the load pressure alone, for a piston that is held (stuck or at a stop):
    with y' = 0 the chambers only see the valve flow and the leakage."""
    hh = 0.5 * h
    k1 = kq * _flow(ps, xa, P) - kpct * P
    P2 = P + hh * k1
    k2 = kq * _flow(ps, xm, P2) - kpct * P2
    P3 = P + hh * k2
    k3 = kq * _flow(ps, xm, P3) - kpct * P3
    P4 = P + h * k3
    k4 = kq * _flow(ps, xb, P4) - kpct * P4
    return P + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class Plant:
    """Hydraulic actuator state (y [m], v [m/s], PL [Pa]) integrated with fixed-step RK4.

    y, v, PL, xv (spool position [m]) and time (plant time integrated [s]) are plain float
    attributes; the caller reads them between advance() calls.
    """

    def __init__(self, params: PlantParams, dt: float = 1e-4, y0: float = 0.0) -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.params = params
        self.dt = float(dt)
        p = params
        self._kp = 4.0 * p.beta_e / p.Vt
        self._cq = p.Cd * p.w / math.sqrt(p.rho)
        self._xv_max = p.ksv * p.u_max
        self._dynamic_valve = p.valve_bw_hz > 0.0
        if self._dynamic_valve:
            self._omega_v = 2.0 * math.pi * p.valve_bw_hz
            self._phi_dt = self._transitions(self.dt)
            # Steps of span/n that are a few ulps off dt, one entry per distinct h: float
            # plant times make a handful of them recur cycle after cycle (10 in a 60 s lockstep
            # run), so computing them once saves two spool transitions per period.
            self._phi_by_h: dict[float, tuple[float, ...]] = {}
        # The constants of the equations of motion, unpacked once per integrated span.
        self._constants = (p.A, p.B, p.K, p.Ct, p.Ps, p.coulomb, 1.0 / p.m, self._kp,
                           self._kp * self._cq, p.y_min, p.y_max)
        # The spool's path over a span of n steps, one reused buffer per n (_spool_path).
        self._spool_paths: dict[int, list[float]] = {}
        self._delay = DelayLine(p.delay_s) if p.delay_s > 0.0 else None
        self._teps = 1e-6 * self.dt
        self.reset(y0)

    def _transitions(self, h: float) -> tuple[float, ...]:
        """Spool transition coefficients over h/2 and over h, concatenated (8 floats)."""
        zeta = self.params.valve_zeta
        return (spool_transition(self._omega_v, zeta, 0.5 * h)
                + spool_transition(self._omega_v, zeta, h))

    def reset(self, y0: float = 0.0) -> None:
        """Put the piston at rest at y0 with the spool centred, no input, plant time 0.

        PL starts at the value that balances the load spring, K·y0/A (clipped to ±Ps), so the
        plant starts at rest instead of with a spring transient.
        """
        p = self.params
        if not p.y_min <= y0 <= p.y_max:
            raise ValueError(f"y0 = {y0!r} m is outside the stroke [{p.y_min}, {p.y_max}] m")
        self.y = float(y0)
        self.v = 0.0
        self.PL = max(-p.Ps, min(p.Ps, p.K * self.y / p.A))
        self.xv = 0.0
        self._xv_rate = 0.0
        self._f = 0.0
        self.time = 0.0
        if self._delay is not None:
            self._delay.reset(0.0)

    def set_state(self, y: float, v: float, PL: float, u: float = 0.0) -> None:
        """Start from a measured state instead of rest: y [m], v [m/s], PL [Pa], with the
        input u [V] held for ever before (spool settled at ksv·u, delay line full of u), plant
        time 0. Used to simulate the model along a recording from any instant (rig.identify).
        """
        p = self.params
        self.reset(min(p.y_max, max(p.y_min, float(y))))
        self.v = float(v)
        self.PL = float(PL)
        u = max(-p.u_max, min(p.u_max, float(u)))
        self.xv = p.ksv * u
        if self._delay is not None:
            self._delay.reset(u)

    @property
    def pA(self) -> float:
        """Chamber A pressure [Pa] (symmetric valve, return at 0 Pa)."""
        return 0.5 * (self.params.Ps + self.PL)

    @property
    def pB(self) -> float:
        """Chamber B pressure [Pa]."""
        return 0.5 * (self.params.Ps - self.PL)

    def acc(self) -> float:
        """Current acceleration y'' [m/s²] under the last external force given to advance()."""
        p = self.params
        fd = p.A * self.PL - p.K * self.y - self._f
        ff = _friction(self.v, fd, p.coulomb, self.y >= p.y_max, self.y <= p.y_min)
        if ff is None:
            return 0.0
        return (fd - p.B * self.v - ff) / p.m

    def advance(self, u: float, duration: float, f: float = 0.0) -> None:
        """Integrate `duration` seconds with valve voltage u held and external load force f [N].

        u is clipped to ±u_max (the valve's input range) and reaches the spool through the
        transport delay; f opposes positive y (m·y'' = A·PL − ... − f).
        """
        duration = float(duration)
        if not duration >= 0.0:
            raise ValueError(f"duration must be >= 0 s, got {duration!r}")
        u_max = self.params.u_max
        u = float(u)
        u = u_max if u > u_max else (-u_max if u < -u_max else u)
        self._f = f = float(f)
        t = self.time
        t_end = t + duration
        delay = self._delay
        if delay is None:
            self._integrate(duration, u, f)
        else:
            delay.push(t, u)
            eps = self._teps
            while t_end - t > eps:  # split at the instants the delayed input changes
                u_valve = delay.at(t, eps)
                t_next = delay.next_change()
                seg_end = t_next if t_next < t_end - eps else t_end
                self._integrate(seg_end - t, u_valve, f)
                t = seg_end
        self.time = t_end

    def _integrate(self, span: float, u: float, f: float) -> None:
        """RK4 over `span` seconds in equal steps <= dt with the valve input u constant.

        The spool does not depend on the piston, so its path over the span is computed first
        (three positions per step: start, midpoint, end) and the mechanics then read it.
        """
        if span <= 0.0:
            return
        n = math.ceil(span / self.dt - 1e-6)
        n = n if n > 0 else 1
        h = span / n
        r = self.params.ksv * u
        if self._dynamic_valve:
            path = iter(self._spool_path(n, h, r))
            self._mechanics(h, f, zip(path, path, path, strict=True))
        else:
            self._mechanics(h, f, repeat((r, r, r), n))
            self.xv = r

    def _spool_path(self, n: int, h: float, r: float) -> list[float]:
        """Step the second-order spool n times towards r; the spool position at the start, the
        midpoint and the end of each step, flat, in a buffer reused for every span of n steps.

        The transition over h/2 and h is precomputed for dt and remembered for other h.
        """
        if abs(h - self.dt) <= 1e-12 * self.dt:
            phi = self._phi_dt
        else:
            phi = self._phi_by_h.get(h)
            if phi is None:
                if len(self._phi_by_h) >= _PHI_CACHE_SIZE:
                    self._phi_by_h.clear()
                phi = self._phi_by_h[h] = self._transitions(h)
        m11, m12, _, _, f11, f12, f21, f22 = phi
        xv_max = self._xv_max
        xv, xv_rate = self.xv, self._xv_rate
        path = self._spool_paths.get(n)
        if path is None:
            if len(self._spool_paths) >= _PHI_CACHE_SIZE:
                self._spool_paths.clear()
            path = self._spool_paths[n] = [0.0] * (3 * n)
        for j in range(0, 3 * n, 3):
            e = xv - r
            path[j] = xv
            xm = r + m11 * e + m12 * xv_rate
            xb = r + f11 * e + f12 * xv_rate
            xv_rate = f21 * e + f22 * xv_rate
            path[j + 1] = xv_max if xm > xv_max else (-xv_max if xm < -xv_max else xm)
            if xb > xv_max:
                xb = xv_max
                xv_rate = min(xv_rate, 0.0)
            elif xb < -xv_max:
                xb = -xv_max
                xv_rate = max(xv_rate, 0.0)
            path[j + 2] = xv = xb
        self.xv, self._xv_rate = xv, xv_rate
        return path

    def _mechanics(self, h: float, f: float, spool: Iterable[tuple[float, float, float]]) -> None:
        """RK4 steps of h seconds of piston and load pressure, with stick-slip friction and end
        stops: one step per (start, midpoint, end) spool position that `spool` yields."""
        A, B, K, ct, ps, fc, m_inv, kp, kq, y_min, y_max = self._constants
        hh = 0.5 * h
        h6 = h / 6.0
        y, v, P = self.y, self.v, self.PL
        for xa, xm, xb in spool:
            if fc > 0.0 and (v > 0.0 or v < 0.0):  # sliding: _friction's answer, without a call
                ff = fc if v > 0.0 else -fc
                fe = f + ff
            elif v == 0.0 or fc > 0.0:
                ff = _friction(v, A * P - K * y - f, fc, y >= y_max, y <= y_min)
                if ff is None:  # stuck or held at a stop: only the load pressure evolves
                    P = _held_pressure(P, h, xa, xm, xb, ps, kq, kp * ct)
                    continue
                fe = f + ff
            else:
                fe = f
            a1 = (A * P - B * v - K * y - fe) * m_inv
            p1 = kq * _flow(ps, xa, P) - kp * (A * v + ct * P)
            y2 = y + hh * v
            v2 = v + hh * a1
            P2 = P + hh * p1
            a2 = (A * P2 - B * v2 - K * y2 - fe) * m_inv
            p2 = kq * _flow(ps, xm, P2) - kp * (A * v2 + ct * P2)
            y3 = y + hh * v2
            v3 = v + hh * a2
            P3 = P + hh * p2
            a3 = (A * P3 - B * v3 - K * y3 - fe) * m_inv
            p3 = kq * _flow(ps, xm, P3) - kp * (A * v3 + ct * P3)
            y4 = y + h * v3
            v4 = v + h * a3
            P4 = P + h * p3
            a4 = (A * P4 - B * v4 - K * y4 - fe) * m_inv
            p4 = kq * _flow(ps, xb, P4) - kp * (A * v4 + ct * P4)
            y += h6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v_new = v + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            P += h6 * (p1 + 2.0 * p2 + 2.0 * p3 + p4)
            if fc > 0.0 and (v_new > 0.0) != (ff > 0.0):
                v_new = 0.0  # velocity reached zero within the step: stop, decide next step
            v = v_new
            if y > y_max:
                y = y_max
                v = min(v, 0.0)
            elif y < y_min:
                y = y_min
                v = max(v, 0.0)
        self.y, self.v, self.PL = y, v, P
