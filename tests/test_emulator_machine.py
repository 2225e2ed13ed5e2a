"""The conditioner's state machine, watchdog and limits as a unit: no bus, a real plant."""

from __future__ import annotations

import math
from typing import Any

import pytest

from rig.emulator.config import EmulatorConfig
from rig.emulator.faults import ActiveFault, fault_event
from rig.emulator.injection import Injector
from rig.emulator.machine import ERROR_WINDOW_S, Limits, StateMachine
from rig.emulator.stepping import PlantStepper, Sensors
from rig.plant import Plant, load_plant
from rig.protocol import load_protocol

PROTOCOL = load_protocol()


class Node:
    """The state machine with the stepper that runs its watchdog, wired as the Emulator does."""

    def __init__(self, **config: Any) -> None:
        self.config = cfg = EmulatorConfig(mode="lockstep", **config)
        params = load_plant(cfg.plant)
        self.plant = Plant(params, dt=cfg.plant_dt, y0=cfg.y0)
        self.active: dict[str, Any] = {}
        self.limits = Limits(cfg)
        self.m = StateMachine(PROTOCOL, cfg, self.limits, self.plant, self.active)
        sensors = Sensors(PROTOCOL, cfg, self.plant)
        self.injector = Injector(cfg.faults, self.active, self.m, sensors, params)
        self.stepper = PlantStepper(cfg, self.plant, self.m, self.injector, lambda: 0.0)

    def name(self) -> str:
        return PROTOCOL.status.choice("State", self.m.state)

    def fault(self) -> str:
        return PROTOCOL.status.choice("FaultCode", self.m.fault_code)


@pytest.fixture
def node() -> Node:
    return Node()


def test_starts_disabled_without_fault_at_zero_volts(node):
    assert (node.name(), node.fault(), node.m.valve_voltage, node.m.armed) == (
        "DISABLED", "NONE", 0.0, False)


def test_enable_drives_the_clamped_voltage_and_disable_returns_to_zero(node):
    node.m.apply(3.5, 1, 0)
    assert (node.name(), node.m.valve_voltage, node.m.armed) == ("ENABLED", 3.5, True)
    node.m.apply(99.0, 1, 0)
    assert node.m.valve_voltage == node.m.u_hi
    node.m.apply(-99.0, 1, 0)
    assert node.m.valve_voltage == node.m.u_lo
    node.m.apply(5.0, 0, 0)
    assert (node.name(), node.m.valve_voltage, node.m.armed) == ("DISABLED", 0.0, False)


def test_a_latched_fault_holds_zero_volts_and_the_first_fault_wins(node):
    node.m.apply(2.0, 1, 0)
    node.m.latch("ESTOP")
    node.m.latch("WATCHDOG")
    assert (node.name(), node.fault(), node.m.valve_voltage) == ("FAULT", "ESTOP", 0.0)
    node.m.apply(2.0, 1, 0)
    assert (node.name(), node.m.valve_voltage) == ("FAULT", 0.0)
    assert [name for _, name in node.m.fault_history] == ["ESTOP"]


@pytest.mark.parametrize("voltage, enable", [(1.0, 0), (0.0, 1), (1.0, 1)])
def test_fault_clear_is_refused_unless_zero_volts_and_disabled(node, voltage, enable):
    node.m.latch("WATCHDOG")
    node.m.apply(voltage, enable, 1)
    assert (node.fault(), node.m.clear_refused) == ("WATCHDOG", 1)


def test_fault_clear_goes_to_disabled_never_straight_to_enabled(node):
    node.m.latch("WATCHDOG")
    node.m.apply(0.0, 0, 1)
    assert (node.name(), node.fault(), node.m.clear_refused) == ("DISABLED", "NONE", 0)
    node.m.apply(1.0, 1, 0)
    assert node.name() == "ENABLED"


def test_a_cause_still_present_relatches_on_clear(node):
    node.active["estop"] = ActiveFault(fault_event({"kind": "estop"}, "test"), 0.0)
    node.m.latch("ESTOP")
    node.m.apply(0.0, 0, 1)
    assert (node.name(), node.fault(), len(node.m.fault_history)) == ("FAULT", "ESTOP", 2)
    del node.active["estop"]
    node.m.check_sample((node.limits.position_max_m + 1e-3, 0.0, 0.0))
    assert node.fault() == "ESTOP"  # the first fault still wins
    node.m.apply(0.0, 0, 1)
    assert node.fault() == "SENSOR_RANGE"  # the last sample is still out of range


def test_a_clear_empties_the_error_windows_and_resynchronises_the_counters(node):
    node.limits.crc_error(0.0)
    node.limits.sync_check.check(5)
    node.m.latch("CRC_ERRORS")
    node.m.apply(0.0, 0, 1)
    assert len(node.limits.crc_window) == 0
    assert node.limits.sync_check.expected is None


def test_the_watchdog_trips_only_while_enabled(node):
    wd = node.m.watchdog_s
    node.stepper.advance_to(5 * wd)
    assert (node.name(), node.m.watchdog_trips) == ("DISABLED", 0)  # nothing to protect
    node.m.apply(1.0, 1, 0)
    t_cmd = node.plant.time
    node.stepper.advance_to(t_cmd + 0.5 * wd)
    assert node.name() == "ENABLED"
    node.stepper.advance_to(t_cmd + 3 * wd)
    assert (node.fault(), node.m.watchdog_trips, node.m.valve_voltage) == ("WATCHDOG", 1, 0.0)
    assert node.m.fault_history[0][0] == pytest.approx(t_cmd + wd, abs=1e-9)
    node.m.apply(0.0, 0, 1)
    node.stepper.advance_to(node.plant.time + 3 * wd)
    assert (node.name(), node.m.watchdog_trips) == ("DISABLED", 1)


def test_each_command_feeds_the_watchdog(node):
    wd = node.m.watchdog_s
    node.m.apply(1.0, 1, 0)
    for _ in range(10):
        node.stepper.advance_to(node.plant.time + 0.8 * wd)
        node.m.apply(1.0, 1, 0)
    assert (node.name(), node.m.watchdog_trips) == ("ENABLED", 0)


def test_a_disabled_watchdog_does_not_trip(node):
    node.active["disable_watchdog"] = ActiveFault(
        fault_event({"kind": "disable_watchdog"}, "test"), 0.0)
    node.m.apply(1.0, 1, 0)
    node.stepper.advance_to(10 * node.m.watchdog_s)
    assert (node.name(), node.m.watchdog_trips) == ("ENABLED", 0)


def test_sensor_range_latches_in_any_state(node):
    lim = node.limits
    node.m.check_sample((lim.position_min_m, 0.0, lim.pressure_max_Pa))
    assert node.fault() == "NONE"
    node.m.check_sample((0.0, lim.pressure_max_Pa + 1.0, 0.0))
    assert (node.name(), node.fault()) == ("FAULT", "SENSOR_RANGE")


def test_supply_low_latches_only_while_enabled():
    node = Node(supply_min_Pa=1e8)  # above the plant's supply
    node.m.check_supply()
    assert node.fault() == "NONE"  # the pump may be off while idle
    node.m.apply(1.0, 1, 0)
    node.m.check_supply()
    assert node.fault() == "SUPPLY_LOW"


def test_the_error_limit_counts_within_the_window_only():
    node = Node(error_limit=3)
    lim = node.limits
    assert [lim.crc_error(t) for t in (0.0, 0.5, 0.5 + ERROR_WINDOW_S + 0.1)] == [
        False, False, False]
    assert lim.crc_error(0.5 + ERROR_WINDOW_S + 0.2) is False  # 0.5 has dropped out
    assert lim.crc_error(0.5 + ERROR_WINDOW_S + 0.3) is True
    assert lim.crc_errors == 5
    lim.set_error_limit(1)
    assert lim.counter_error(0.0) is True and lim.counter_errors == 1


def test_sensors_quantise_to_the_dbc_grid():
    node = Node()
    sensors = Sensors(PROTOCOL, node.config, node.plant)
    scale = PROTOCOL.feedback.signals["Position"].scale
    y, _, _ = sensors.sample()
    assert math.isclose((y - sensors.q_pos.lo) / scale, round((y - sensors.q_pos.lo) / scale),
                        abs_tol=1e-6)
    assert sensors.q_pos(1e9) == sensors.q_pos.hi and sensors.q_pos(-1e9) == sensors.q_pos.lo
