"""Safety interlocks: the host's own limits, checked every cycle on plain floats.

Each interlock has a limit and an action from the rig profile: "indicate" counts and reports the
trip and lets the run go on, "stop" ends the run through the safe stop. The conditioner has its
own watchdog and fault latch; these are the host's second line, and the ones that name a cause
an operator can act on (position beyond a soft limit, a tracking error, pressure, ...).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from rig.config import LimitSettings


@dataclass
class Trip:
    name: str
    cycle: int
    time_s: float
    value: float
    limit: float
    action: str

    detail: str = ""

    def describe(self) -> str:
        if self.value != self.value:  # an event, not a measured value beyond a limit
            what = f"{self.name} {self.detail}".rstrip()
            return f"{what} at t={self.time_s:.3f} s"
        return f"{self.name}: {self.value:.6g} beyond {self.limit:.6g} at t={self.time_s:.3f} s"


@dataclass
class Interlocks:
    """Per-cycle checks against the profile's limits; `check` returns a stop reason or None."""

    limits: LimitSettings
    period: float
    heartbeat_timeout_s: float
    trips: list[Trip] = field(default_factory=list)
    tripped: set[str] = field(default_factory=set)
    missing_run: int = 0
    saturated_run: int = 0
    # Consecutive cycles each channel repeated its previous value exactly (frozen sensor).
    frozen_run: list[int] = field(default_factory=lambda: [0, 0, 0])
    last_sample: list[float] = field(default_factory=lambda: [math.nan, math.nan, math.nan])

    def _trip(self, name: str, cycle: int, t: float, value: float, limit: float,
              action: str, detail: str = "") -> str | None:
        if name not in self.tripped:
            self.tripped.add(name)
            self.trips.append(Trip(name, cycle, t, value, limit, action, detail))
        return self.trips[-1].describe() if action == "stop" else None

    def check(self, cycle: int, t: float, position: float, pressure_a: float,
              pressure_b: float, error: float, feedback_ok: bool, saturated: bool,
              supply: float, heartbeat_age: float, cond_fault: bool, estop: bool,
              fault_name: Callable[[], str] = str, foreign_frames: int = 0) -> str | None:
        """All interlocks for one cycle; each indicates once per run, stops at once.

        `fault_name` names the conditioner's latched fault; it is called only on a trip.
        `foreign_frames` counts SYNC/COMMAND/CONFIG_REQ frames sent by another node.
        """
        lim = self.limits
        nan = float("nan")
        if foreign_frames:
            return self._trip("another host on the bus", cycle, t, nan, nan, "stop",
                              f"({foreign_frames} SYNC/COMMAND/CONFIG_REQ frames not ours)")
        if estop:
            return self._trip("conditioner e-stop", cycle, t, nan, nan, "stop", "open")
        if cond_fault:
            return self._trip("conditioner fault", cycle, t, nan, nan, "stop",
                              f"{fault_name()} latched")
        if heartbeat_age > self.heartbeat_timeout_s:
            return self._trip("conditioner heartbeat lost", cycle, t, heartbeat_age,
                              self.heartbeat_timeout_s, "stop")
        self.missing_run = 0 if feedback_ok else self.missing_run + 1
        if self.missing_run > lim.feedback_missing_max.value:
            reason = self._trip("feedback missing (periods)", cycle, t, self.missing_run,
                                lim.feedback_missing_max.value, lim.feedback_missing_max.action)
            if reason:
                return reason
        self.saturated_run = self.saturated_run + 1 if saturated else 0
        held = self.saturated_run * self.period
        if held > lim.saturation_max_s.value:
            reason = self._trip("saturation held (s)", cycle, t, held,
                                lim.saturation_max_s.value, lim.saturation_max_s.action)
            if reason:
                return reason
        if not feedback_ok:
            return None
        reason = self._frozen(cycle, t, position, pressure_a, pressure_b)
        if reason:
            return reason
        # The measured limits in plain comparisons; the table of them is built only when one
        # is exceeded (building it every cycle was a visible part of the check's cost).
        p_max = lim.pressure_max_pa.value
        if (position < lim.position_min_m.value or position > lim.position_max_m.value
                or pressure_a > p_max or pressure_b > p_max
                or abs(error) > lim.tracking_error_max_m.value):
            reason = self._measured_trips(cycle, t, position, pressure_a, pressure_b, error)
            if reason:
                return reason
        if supply == supply and supply < lim.supply_min_pa.value:
            reason = self._trip("supply pressure low (Pa)", cycle, t, supply,
                                lim.supply_min_pa.value, lim.supply_min_pa.action)
            if reason:
                return reason
        return None

    def _measured_trips(self, cycle: int, t: float, position: float, pressure_a: float,
                        pressure_b: float, error: float) -> str | None:
        lim = self.limits
        for name, value, limit, below in (
            ("position below soft limit (m)", position, lim.position_min_m, True),
            ("position above soft limit (m)", position, lim.position_max_m, False),
            ("chamber A pressure (Pa)", pressure_a, lim.pressure_max_pa, False),
            ("chamber B pressure (Pa)", pressure_b, lim.pressure_max_pa, False),
            ("tracking error (m)", abs(error), lim.tracking_error_max_m, False),
        ):
            if (value < limit.value) if below else (value > limit.value):
                reason = self._trip(name, cycle, t, value, limit.value, limit.action)
                if reason:
                    return reason
        return None

    def _frozen(self, cycle: int, t: float, position: float, pressure_a: float,
                pressure_b: float) -> str | None:
        """A channel that repeats its exact value for `sensor_frozen_s` is frozen."""
        limit = self.limits.sensor_frozen_s
        runs, last = self.frozen_run, self.last_sample
        reason = None
        for i, value in enumerate((position, pressure_a, pressure_b)):
            runs[i] = runs[i] + 1 if value == last[i] else 0
            last[i] = value
            if runs[i] * self.period > limit.value:
                name = ("position", "chamber A pressure", "chamber B pressure")[i]
                reason = self._trip(f"{name} sensor frozen (s)", cycle, t,
                                    runs[i] * self.period, limit.value, limit.action) or reason
        return reason

    def summary(self) -> list[dict]:
        return [
            {"name": tr.name, "cycle": tr.cycle, "time_s": round(tr.time_s, 6),
             "value": tr.value, "limit": tr.limit, "action": tr.action,
             "cause": tr.describe()}
            for tr in self.trips
        ]
