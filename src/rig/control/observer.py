"""State estimation for the controllers: x2 and x3 are not measured on the bench.

ERRATA point 2: differentiating the quantised position adds lag and noise (it destabilises the
SMC), and x3 from pressure alone, (A·PL − B·x2 − K·x1)/m, is blind to the load force.  The
Observer estimates [x1, x2, d] from the measured position with the measured load pressure as a
known input,

    x1' = x2,   x2' = (A·PL − B·x2 − K·x1)/m + d,   d' = 0,

and reports x3 = (A·PL − B·x2 − K·x1)/m + d.  It is the exact zero-order-hold discretisation of
that model at the control period with a current-estimator correction (the estimate after update()
already uses this period's measurement, no extra sample of lag), its three error poles placed at
e^(−ωo·dt) with ωo = 2π·bandwidth_hz.  d absorbs load force and model error.

A model with Coulomb friction (an identified plant.toml has it) puts −Fc·s(x2) into x2' and
x3, s a sign with a linear zone: each velocity reversal steps the acceleration by 2·Fc/m,
which d (a constant to the observer) would follow only at the observer's bandwidth — half of
the x3 error on Fig. 16's stochastic record with the bench plant's 100 N. Inside the zone the
sign acts as a damping of rate (Fc/m)/zone that the plant (stuck, or sliding at ±Fc) does not
have; the zone is sized so that rate is ZONE_RATE·ωo: with a fixed ±2 mm/s (rate ≈ ωo for
the bench plant) the loop hunted at rest at 6 Hz. The friction is an input like PL (Fc·s/A
of pressure), so Φ and the gains are unchanged; a model without Coulomb friction (the
paper's) gives the same estimates as before.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

# The friction's linear zone: its damping rate (Fc/m)/zone as a fraction of the observer's
# ωo (a hard sign would chatter x3 by ±Fc/m on the noisy velocity estimate about a reversal).
# Bench plant at 40 Hz: a zone of ±7 mm/s, crossed in a few ms on the references.
ZONE_RATE = 0.25


def _sign(v: float, zone: float) -> float:
    """The friction's sign of a velocity, linear within ±zone."""
    return 1.0 if v >= zone else (-1.0 if v <= -zone else v / zone)


@runtime_checkable
class StateEstimator(Protocol):
    """Supplies [x1, x2, x3] to a controller each period."""

    x1: float
    x2: float
    x3: float

    def reset(self, y0: float, PL0: float) -> None:
        """Start at rest at position y0 [m] with load pressure PL0 [Pa]."""
        ...

    def update(self, y_meas: float, PL: float) -> None:
        """A period with feedback: measured position [m] and load pressure [Pa]."""
        ...

    def predict(self, PL: float) -> None:
        """A period whose feedback is missing: propagate the model with the last PL known."""
        ...


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices, init only)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1)))
    squarings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    x = a / 2.0**squarings
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 20):
        term = term @ x / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


class Observer:
    """Discrete observer on [x1, x2, d] driven by quantised position and measured PL."""

    __slots__ = ("_PL", "_am", "_bm", "_fa", "_fm", "_g", "_km", "_l", "_phi", "_zone",
                 "bandwidth_hz", "d", "dt", "x1", "x2", "x3")  # fmt: skip

    def __init__(self, params: object, bandwidth_hz: float, dt: float) -> None:
        if not (bandwidth_hz > 0.0 and dt > 0.0):
            raise ValueError("observer: bandwidth_hz and dt must be > 0")
        self.bandwidth_hz = bandwidth_hz
        self.dt = dt
        m = params.m
        self._am = params.A / m
        self._bm = params.B / m
        self._km = params.K / m
        coulomb = getattr(params, "coulomb", 0.0)
        self._fa = coulomb / params.A  # the friction as a load pressure [Pa]
        self._fm = coulomb / m  # the friction as an acceleration [m/s²]
        omega = 2.0 * math.pi * bandwidth_hz
        self._zone = self._fm / (ZONE_RATE * omega) if coulomb > 0.0 else 1.0  # [m/s]
        aug = np.zeros((4, 4))
        aug[0, 1] = 1.0
        aug[1, 0] = -self._km
        aug[1, 1] = -self._bm
        aug[1, 2] = 1.0
        aug[1, 3] = self._am
        e = _expm(aug * dt)
        phi, gam = e[:3, :3], e[:3, 3]
        c = np.array([1.0, 0.0, 0.0])
        # Ackermann for a current estimator: eig((I − L·C)·Φ) = the desired poles.
        pole = math.exp(-2.0 * math.pi * bandwidth_hz * dt)
        alpha = np.linalg.matrix_power(phi - pole * np.eye(3), 3)
        obs = np.vstack([c @ phi, c @ phi @ phi, c @ np.linalg.matrix_power(phi, 3)])
        gain = alpha @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))
        self._phi = tuple(float(v) for v in phi.ravel())
        self._g = tuple(float(v) for v in gam)
        self._l = tuple(float(v) for v in gain)
        self.reset(0.0, 0.0)

    def error_poles(self) -> np.ndarray:
        """Eigenvalues of the estimation-error dynamics (for checks and reports)."""
        phi = np.array(self._phi).reshape(3, 3)
        lc = np.outer(np.array(self._l), [1.0, 0.0, 0.0])
        return np.linalg.eigvals((np.eye(3) - lc) @ phi)

    def reset(self, y0: float, PL0: float) -> None:
        self.x1 = float(y0)
        self.x2 = 0.0
        self._PL = float(PL0)
        # At rest: the disturbance is whatever balances the measured pressure against the spring.
        self.d = self._km * self.x1 - self._am * self._PL
        self.x3 = 0.0

    def _propagate(self) -> None:
        p = self._phi
        g = self._g
        x1, x2, d = self.x1, self.x2, self.d
        u = self._PL - self._fa * _sign(x2, self._zone)
        self.x1 = p[0] * x1 + p[1] * x2 + p[2] * d + g[0] * u
        self.x2 = p[3] * x1 + p[4] * x2 + p[5] * d + g[1] * u
        self.d = p[6] * x1 + p[7] * x2 + p[8] * d + g[2] * u

    def _output(self, PL: float) -> None:
        self._PL = PL
        x2 = self.x2
        friction = self._fm * _sign(x2, self._zone)
        self.x3 = self._am * PL - friction - self._bm * x2 - self._km * self.x1 + self.d

    def update(self, y_meas: float, PL: float) -> None:
        self._propagate()
        r = y_meas - self.x1
        lg = self._l
        self.x1 += lg[0] * r
        self.x2 += lg[1] * r
        self.d += lg[2] * r
        self._output(PL)

    def predict(self, PL: float) -> None:
        self._propagate()
        self._output(PL)


class IdealState:
    """The plant's true state, for simulation studies that separate control from estimation."""

    __slots__ = ("plant", "x1", "x2", "x3")

    def __init__(self, plant: object) -> None:
        self.plant = plant
        self.x1 = self.x2 = self.x3 = 0.0

    def reset(self, y0: float, PL0: float) -> None:
        self.update(y0, PL0)

    def update(self, y_meas: float, PL: float) -> None:
        p = self.plant
        self.x1 = p.y
        self.x2 = p.v
        self.x3 = p.acc()

    def predict(self, PL: float) -> None:
        self.update(0.0, PL)
