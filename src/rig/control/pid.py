"""The PID baseline on e = xd − y in V/m, with conditional integration as anti-windup.

The paper's Kp = 40, Ki = 1, Kd = 0.2 only make sense in V/m (in V/mm the loop is unstable on
this plant).  The derivative acts on ė = ẋd − x2 with x2 from the state estimator, not on a
differentiated measurement.  Anti-windup: the integral does not grow while the output is
saturated in the direction the error would push it further.
"""

from __future__ import annotations


class PID:
    """u = Kp·e + Ki·∫e + Kd·ė, saturated at ±u_max."""

    __slots__ = ("F_hat", "integral", "kd", "ki", "kp", "name", "saturated", "sigma", "u_max",
                 "u_raw")  # fmt: skip

    def __init__(self, u_max: float, gains: dict[str, float]) -> None:
        self.name = "pid"
        self.u_max = u_max
        self.kp = gains["kp"]
        self.ki = gains["ki"]
        self.kd = gains["kd"]
        self.sigma = 0.0
        self.F_hat = 0.0
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.u_raw = 0.0
        self.saturated = False

    def step(self, x1: float, x2: float, x3: float, xd: float, xd1: float, xd2: float,
             xd3: float, PL: float, dt: float) -> float:
        e = xd - x1
        u = self.kp * e + self.ki * self.integral + self.kd * (xd1 - x2)
        u_max = self.u_max
        self.u_raw = u
        if u > u_max:
            self.saturated = True
            if e < 0.0:
                self.integral += e * dt
            return u_max
        if u < -u_max:
            self.saturated = True
            if e > 0.0:
                self.integral += e * dt
            return -u_max
        self.saturated = False
        self.integral += e * dt
        return u
