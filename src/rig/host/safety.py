"""Safety interlocks: the host's own limits, checked every cycle on plain floats.

Each interlock has a limit and an action from the rig profile: "indicate" counts and reports the
trip and lets the run go on, "stop" ends the run through the safe stop. The conditioner has its
own watchdog and fault latch; these are the host's second line, and the ones that name a cause
an operator can act on (position beyond a soft limit, a tracking error, pressure, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rig.config import LimitSettings
from rig.host.oscillation import OscillationDetector
from rig.host.outcome import StopKind, StopReason

if TYPE_CHECKING:
    from rig.host.client import ConditionerClient

OSCILLATION = "oscillation (m rms)"
CHATTER = "valve chatter (rail-to-rail reversals/s)"
# The window the chatter interlock measures the reversal rate over (as many intervals between
# reversals as the limit allows in it): long enough that the paper's 10 Hz quasi-sine, which
# the valve follows rail to rail (20 reversals/s), shows 5 or 6 of them.
CHATTER_WINDOW_S = 0.25
# A loop whose oscillation statistic came above this share of its limit without tripping is
# named in the summary's near_misses: the study's clean runs peak at 59 % (PID, bench gains,
# paper plant), a plant the gains were not made for can run a limit cycle just below it.
NEAR_MISS = 0.75
# The trip of a fault the conditioner latched: the safe stop names its cause once STATUS says.
FAULT_TRIP = "conditioner fault"


def chatter_intervals(limit_hz: float) -> int:
    """How many intervals between reversals the chatter interlock measures their rate over:
    as many as the limit allows in CHATTER_WINDOW_S, at least one."""
    return max(1, math.ceil(limit_hz * CHATTER_WINDOW_S))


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


class Interlocks:
    """Per-cycle checks against the profile's limits; `check` returns a StopReason or None.

    The limits are read once into plain float attributes: `check` runs every millisecond and
    each `limits.x.value` it saves is two attribute loads.
    """

    def __init__(self, limits: LimitSettings, period: float, heartbeat_timeout_s: float) -> None:
        self.limits = limits
        self.period = period
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.trips: list[Trip] = []
        self.tripped: set[str] = set()
        self.missing_run = 0
        self.saturated_run = 0
        # The cycle of the last new STATUS (or of the pre-roll's last word from the
        # conditioner) and how many STATUS frames had come by then.
        self.heartbeat_cycle = 0
        self._heartbeats = 0
        self._missing_max = limits.feedback_missing_max.value
        self._saturated_max = limits.saturation_max_s.value
        # Rail-to-rail chatter: the rail the valve was last saturated at (+1, -1; 0 before the
        # first) and the cycles of the last reversals, a ring of as many intervals as
        # chatter_max_hz has in CHATTER_WINDOW_S (at least one).
        self._rail = 0
        self._reversals = [-math.inf] * (chatter_intervals(limits.chatter_max_hz.value) + 1)
        self._reversal_i = 0
        self._y_min = limits.position_min_m.value
        self._y_max = limits.position_max_m.value
        self._p_max = limits.pressure_max_pa.value
        self._e_max = limits.tracking_error_max_m.value
        self._supply_min = limits.supply_min_pa.value
        # Cycles a channel may repeat its previous value exactly before it counts as frozen.
        self._frozen_cycles = limits.sensor_frozen_s.value / period
        # Consecutive cycles each channel (position, pA, pB) repeated its previous value.
        self._run_y = self._run_a = self._run_b = 0
        self._last_y = self._last_a = self._last_b = math.nan
        # The limit-cycle detector (rig.host.oscillation), fed every cycle with valid feedback; one
        # per run, never reset, so its update can be held here.
        self.oscillation = OscillationDetector(limits.oscillation.params(), period)
        self._oscillating = self.oscillation.update

    def _trip(self, name: str, cycle: int, t: float, value: float, limit: float,
              action: str, detail: str = "",
              kind: StopKind = StopKind.INTERLOCK) -> StopReason | None:
        """Record the trip (once per run); the stop it asks for, if its action is "stop"."""
        if name not in self.tripped:
            self.tripped.add(name)
            self.trips.append(Trip(name, cycle, t, value, limit, action, detail))
        return StopReason(kind, self.trips[-1].describe()) if action == "stop" else None

    def heard(self, cycle: int, heartbeats: int) -> None:
        """The conditioner was heard at `cycle` (its `heartbeats`-th STATUS): the heartbeat's
        age counts from here. The pre-roll says so; `check` then sees each new STATUS itself."""
        self.heartbeat_cycle = cycle
        self._heartbeats = heartbeats

    def check(self, cycle: int, t: float, position: float, pressure_a: float, pressure_b: float,
              reference: float, feedback_ok: bool, u: float, saturated: bool,
              conditioner: ConditionerClient) -> StopReason | None:
        """All interlocks for one cycle; each indicates once per run, stops at once. What the
        conditioner reports and another host's frames are read from its client."""
        c = conditioner
        if c.heartbeats != self._heartbeats:
            self.heard(cycle, c.heartbeats)
        age = (cycle - self.heartbeat_cycle) * self.period
        if c.foreign_host_frames or c.estop or c.fault or age > self.heartbeat_timeout_s:
            return self._conditioner_trips(cycle, t, age, c)
        lim = self.limits
        if feedback_ok:
            self.missing_run = 0
        else:
            self.missing_run += 1
            if self.missing_run > self._missing_max and (stop := self._trip(
                    "feedback missing (periods)", cycle, t, self.missing_run, self._missing_max,
                    lim.feedback_missing_max.action)):
                return stop
        if not saturated:
            self.saturated_run = 0
        elif stop := self._saturated(cycle, t, u):
            return stop
        if not feedback_ok:
            return None
        # Frozen sensors: a live 16-bit channel with noise does not repeat its exact value.
        self._run_y = self._run_y + 1 if position == self._last_y else 0
        self._run_a = self._run_a + 1 if pressure_a == self._last_a else 0
        self._run_b = self._run_b + 1 if pressure_b == self._last_b else 0
        self._last_y, self._last_a, self._last_b = position, pressure_a, pressure_b
        frozen = self._frozen_cycles
        if (self._run_y > frozen or self._run_a > frozen or self._run_b > frozen) and (
                stop := self._frozen(cycle, t)):
            return stop
        # The measured limits in plain comparisons; their table is built only on a trip.
        error = reference - position
        p_max = self._p_max
        if (position < self._y_min or position > self._y_max or pressure_a > p_max
                or pressure_b > p_max or abs(error) > self._e_max) and (
                stop := self._measured_trips(cycle, t, position, pressure_a, pressure_b, error)):
            return stop
        supply = c.supply_pressure
        if supply < self._supply_min and (stop := self._trip(  # False for NaN: no AUX yet
                "supply pressure low (Pa)", cycle, t, supply, self._supply_min,
                lim.supply_min_pa.action)):
            return stop
        if self._oscillating(error, reference) and OSCILLATION not in self.tripped:
            osc = self.oscillation
            return self._trip(OSCILLATION, cycle, t, osc.statistic(), osc.params.threshold_m,
                              lim.oscillation.action)
        return None

    def _saturated(self, cycle: int, t: float, u: float) -> StopReason | None:
        """A saturated cycle: the hold interlock, and the chatter interlock when the valve
        reached the rail opposite to the one it was last saturated at."""
        self.saturated_run += 1
        held = self.saturated_run * self.period
        if held > self._saturated_max and (stop := self._trip(
                "saturation held (s)", cycle, t, held, self._saturated_max,
                self.limits.saturation_max_s.action)):
            return stop
        rail = 1 if u > 0.0 else -1
        if rail == self._rail:
            return None
        last, self._rail = self._rail, rail
        return self._reversed(cycle, t) if last else None

    def _reversed(self, cycle: int, t: float) -> StopReason | None:
        """The valve went from one rail to the other in `cycle`: a trip if the rate over the
        last ⌈chatter_max_hz · CHATTER_WINDOW_S⌉ intervals between reversals is above it.

        A loop whose valve chatters rail to rail faster than the piston can follow (a valve
        model far slower than the bench's, inverted) moves the piston too little for the
        oscillation detector, and no saturated run lasts for the hold interlock.
        """
        ring, i = self._reversals, self._reversal_i
        ring[i] = cycle
        self._reversal_i = i = (i + 1) % len(ring)
        span = cycle - ring[i]  # cycles from the oldest of the ring's reversals to this one
        intervals = len(ring) - 1
        limit = self.limits.chatter_max_hz
        if span * self.period * limit.value >= intervals:  # also for -inf: not yet filled
            return None
        return self._trip(CHATTER, cycle, t, intervals / (span * self.period), limit.value,
                          limit.action)

    def _conditioner_trips(self, cycle: int, t: float, heartbeat_age: float,
                           c: ConditionerClient) -> StopReason | None:
        """What the conditioner (or another node) reports: each of these stops the run.

        Another host's frames on the bus are the host's own interlock (INTERLOCK); the
        conditioner's e-stop, latched fault and silence are the conditioner's (CONDITIONER).
        """
        nan = math.nan
        if c.foreign_host_frames:
            return self._trip("another host on the bus", cycle, t, nan, nan, "stop",
                              f"({c.foreign_host_frames} SYNC/COMMAND/CONFIG_REQ frames not ours)")
        cond = StopKind.CONDITIONER
        if c.estop:
            return self._trip("conditioner e-stop", cycle, t, nan, nan, "stop", "open", cond)
        if c.fault:
            return self._trip(FAULT_TRIP, cycle, t, nan, nan, "stop",
                              f"{c.fault_name_now()} latched", cond)
        return self._trip("conditioner heartbeat lost", cycle, t, heartbeat_age,
                          self.heartbeat_timeout_s, "stop", "", cond)

    def _measured_trips(self, cycle: int, t: float, position: float, pressure_a: float,
                        pressure_b: float, error: float) -> StopReason | None:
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

    def _frozen(self, cycle: int, t: float) -> StopReason | None:
        """A channel that repeated its exact value for more than `sensor_frozen_s` is frozen."""
        limit = self.limits.sensor_frozen_s
        reason = None
        for name, run in (("position", self._run_y), ("chamber A pressure", self._run_a),
                          ("chamber B pressure", self._run_b)):
            if run > self._frozen_cycles:
                reason = self._trip(f"{name} sensor frozen (s)", cycle, t, run * self.period,
                                    limit.value, limit.action) or reason
        return reason

    def near_misses(self) -> list[str]:
        """The summary's line for a limit cycle that came near the oscillation interlock
        without tripping it (the run's other measures are in rig report's headroom table)."""
        osc = self.oscillation
        peak, limit = osc.peak(), osc.params.threshold_m
        if OSCILLATION in self.tripped or not peak >= NEAR_MISS * limit:
            return []
        return [f"oscillation reached {peak / limit:.0%} of its limit ({peak * 1e3:.3g} of "
                f"{limit * 1e3:.3g} mm rms) without tripping it: a loop near a limit cycle "
                f"(rig report of a recorded run shows every interlock's headroom)"]

    def summary(self) -> list[dict]:
        return [
            {"name": tr.name, "cycle": tr.cycle, "time_s": round(tr.time_s, 6),
             "value": tr.value, "limit": tr.limit, "action": tr.action,
             "cause": tr.describe()}
            for tr in self.trips
        ]
