"""The conditioner's state machine, its command watchdog and its limits.

Why a unit of its own: this is the part a firmware author reads to know what protects the
valve - when the D/A may drive it, what latches a fault and what clears one - and it needs no
bus to be tested (tests/test_emulator_machine.py). Frames reach it already decoded.

- `StateMachine`: BOOT is over before the first frame (the node starts DISABLED). A valid
  COMMAND with Enable=1 and no fault -> ENABLED (arming the watchdog) and the clamped
  ValveVoltage on the D/A; Enable=0 -> DISABLED, 0 V; a latched fault -> 0 V whatever the
  command says. FaultClear=1 clears only with ValveVoltage = 0 and Enable = 0 (-> DISABLED); a
  cause still present (e-stop open, last sample out of range) re-latches at once. The first
  fault latched wins until cleared. The watchdog runs only while ENABLED and armed.
- `Limits`: the settings CONFIG_REQ may change (sensor range, supply minimum, error limit) and
  the error accounting: CRC errors and rolling-counter jumps of each host stream, error_limit
  of a kind within ERROR_WINDOW_S latching CRC_ERRORS / COUNTER_ERRORS, late commands counted
  (a slow host is the host's deadline monitor's business, not a fault).
"""

from __future__ import annotations

from collections import deque
from typing import Any

from rig.emulator.config import EmulatorConfig
from rig.plant import Plant
from rig.protocol import CounterCheck, Protocol

ERROR_WINDOW_S = 1.0


def codes(codec: Any, signal: str) -> dict[str, int]:
    """Name -> code of an enumerated signal's value table in the DBC."""
    return {name: code for code, name in codec.signals[signal].choices.items()}


class Limits:
    """Plausibility settings and the CRC / rolling-counter / late-command accounting."""

    __slots__ = ("command_check", "config_check", "counter_errors", "counter_window",
                 "crc_errors", "crc_window", "error_limit", "late_commands", "position_max_m",
                 "position_min_m", "pressure_max_Pa", "supply_min_Pa", "sync_check",
                 "sync_counter")

    def __init__(self, config: EmulatorConfig) -> None:
        self.position_min_m = config.position_min_m
        self.position_max_m = config.position_max_m
        self.pressure_max_Pa = config.pressure_max_Pa
        self.supply_min_Pa = config.supply_min_Pa
        self.error_limit = config.error_limit
        self.crc_errors = 0
        self.counter_errors = 0
        self.late_commands = 0
        self.crc_window: deque[float] = deque(maxlen=self.error_limit)
        self.counter_window: deque[float] = deque(maxlen=self.error_limit)
        self.sync_check = CounterCheck("SYNC")
        self.command_check = CounterCheck("COMMAND")
        self.config_check = CounterCheck("CONFIG_REQ")
        self.sync_counter: int | None = None  # the last SYNC's: a COMMAND with another is late

    def out_of_range(self, y: float, pa: float, pb: float) -> bool:
        return (not self.position_min_m <= y <= self.position_max_m
                or pa > self.pressure_max_Pa or pb > self.pressure_max_Pa)

    def crc_error(self, now: float) -> bool:
        """Count a discarded frame; True when the limit is reached (CRC_ERRORS is due)."""
        self.crc_errors += 1
        return _window(self.crc_window, now)

    def counter_error(self, now: float) -> bool:
        """Count a rolling-counter jump; True when the limit is reached (COUNTER_ERRORS due)."""
        self.counter_errors += 1
        return _window(self.counter_window, now)

    def set_error_limit(self, value: int) -> None:
        self.error_limit = value
        self.crc_window = deque(self.crc_window, maxlen=value)
        self.counter_window = deque(self.counter_window, maxlen=value)

    def reset(self) -> None:
        """A fault clear: fresh error windows, every stream's counter resynchronised."""
        self.crc_window.clear()
        self.counter_window.clear()
        for check in (self.sync_check, self.command_check, self.config_check):
            check.expected = None


def _window(window: deque[float], now: float) -> bool:
    """Record an error now; True when error_limit of them fell within ERROR_WINDOW_S."""
    window.append(now)
    return len(window) == window.maxlen and now - window[0] <= ERROR_WINDOW_S


class StateMachine:
    """DISABLED / ENABLED / FAULT, the D/A output, the fault latch and the watchdog.

    `active` is the fault injector's dict of faults in effect (read here for the e-stop input
    and a disabled watchdog); `plant` gives the time and the supply pressure.
    """

    __slots__ = ("DISABLED", "ENABLED", "FAULT", "NONE", "WATCHDOG", "active", "armed",
                 "clear_refused", "fault_code", "fault_codes", "fault_history", "last_cmd_time",
                 "last_sample", "limits", "plant", "state", "u_hi", "u_lo", "valve_voltage",
                 "watchdog_s", "watchdog_trips")

    def __init__(self, protocol: Protocol, config: EmulatorConfig, limits: Limits, plant: Plant,
                 active: dict[str, Any]) -> None:
        states = codes(protocol.status, "State")
        self.fault_codes = codes(protocol.status, "FaultCode")
        self.DISABLED, self.ENABLED, self.FAULT = (
            states["DISABLED"], states["ENABLED"], states["FAULT"])
        self.NONE, self.WATCHDOG = self.fault_codes["NONE"], self.fault_codes["WATCHDOG"]
        cmd = protocol.command.signals["ValveVoltage"]
        self.u_lo, self.u_hi = cmd.minimum, cmd.maximum
        self.limits = limits
        self.plant = plant
        self.active = active
        self.watchdog_s = config.watchdog_s
        self.state = self.DISABLED
        self.fault_code = self.NONE
        self.valve_voltage = 0.0  # the D/A output [V]
        self.armed = False
        self.last_cmd_time = 0.0
        self.last_sample = (0.0, 0.0, 0.0)  # (position m, pA Pa, pB Pa) of the last FEEDBACK
        self.watchdog_trips = 0
        self.clear_refused = 0
        self.fault_history: list[tuple[float, str]] = []  # (time, FaultCode name) per latch

    def apply(self, voltage: float, enable: int, fault_clear: int) -> None:
        """The D/A and the transitions on a valid command (see the module docstring)."""
        self.last_cmd_time = self.plant.time
        if fault_clear and self.fault_code != self.NONE:
            if voltage == 0.0 and not enable:
                self.clear_fault()
            else:
                self.clear_refused += 1
        if self.fault_code != self.NONE:
            self.valve_voltage = 0.0
        elif enable:
            if self.state != self.ENABLED:
                self.state = self.ENABLED
                self.armed = True
            lo, hi = self.u_lo, self.u_hi
            self.valve_voltage = lo if voltage < lo else (hi if voltage > hi else voltage)
        else:
            self.state = self.DISABLED
            self.armed = False
            self.valve_voltage = 0.0

    def clear_fault(self) -> None:
        """FAULT -> DISABLED; fresh error windows and counters; a cause still present re-latches."""
        self.fault_code = self.NONE
        self.state = self.DISABLED
        self.limits.reset()
        if "estop" in self.active:
            self.latch("ESTOP")
        elif self.limits.out_of_range(*self.last_sample):
            self.latch("SENSOR_RANGE")

    def latch(self, name: str) -> None:
        """Latch a fault (the first one wins until cleared): 0 V, FAULT, watchdog disarmed."""
        if self.fault_code != self.NONE:
            return
        self.fault_code = self.fault_codes[name]
        self.state = self.FAULT
        self.valve_voltage = 0.0
        self.armed = False
        self.fault_history.append((self.plant.time, name))

    def check_sample(self, sample: tuple[float, float, float]) -> None:
        """A new A/D sample (any state: a broken sensor should be seen before enabling)."""
        self.last_sample = sample
        y, pa, pb = sample
        if self.limits.out_of_range(y, pa, pb):
            self.latch("SENSOR_RANGE")

    def check_supply(self) -> None:
        """Supply below its minimum latches only while ENABLED (the pump may be off idle)."""
        if self.state == self.ENABLED and self.plant.params.Ps < self.limits.supply_min_Pa:
            self.latch("SUPPLY_LOW")

    def trip_watchdog(self) -> None:
        """No command for watchdog_s while ENABLED: 0 V, FAULT/WATCHDOG latched."""
        self.watchdog_trips += 1
        self.latch("WATCHDOG")
