"""The emulator's plant stepping and run-time fault injection as units: no bus, a real plant."""

from __future__ import annotations

from typing import Any

import pytest

from rig.emulator.config import EmulatorConfig
from rig.emulator.injection import Injector
from rig.emulator.machine import Limits, StateMachine
from rig.emulator.stepping import PlantStepper, Sensors
from rig.plant import Plant, load_plant
from rig.protocol import load_protocol

PROTOCOL = load_protocol()


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def wire(mode: str = "lockstep", **config: Any):
    cfg = EmulatorConfig(mode=mode, **config)
    params = load_plant(cfg.plant)
    plant = Plant(params, dt=cfg.plant_dt, y0=cfg.y0)
    active: dict = {}
    machine = StateMachine(PROTOCOL, cfg, Limits(cfg), plant, active)
    injector = Injector(cfg.faults, active, machine, Sensors(PROTOCOL, cfg, plant), params)
    clock = Clock()
    return cfg, plant, machine, injector, PlantStepper(cfg, plant, machine, injector, clock), clock


def test_lockstep_the_plant_is_at_k_periods_at_sync_k():
    cfg, plant, _, _, stepper, _ = wire()
    for k in range(5):
        stepper.at_sync()  # no command: the previous cycle is completed with the held value
        assert plant.time == pytest.approx(k * cfg.period_s, abs=1e-12)
        assert stepper.cycle_end == pytest.approx((k + 1) * cfg.period_s, abs=1e-12)
        assert not stepper.cmd_in_cycle


def test_lockstep_the_first_sync_starts_the_count_whatever_the_plant_time():
    cfg, plant, _, _, stepper, _ = wire()
    stepper.advance_to(0.0123)
    stepper.at_sync()
    stepper.at_sync()
    assert plant.time == pytest.approx(0.0123 + cfg.period_s, abs=1e-12)


def test_real_time_catch_up_follows_the_clock_in_whole_steps_or_exactly():
    _, plant, _, _, stepper, clock = wire(mode="realtime")
    clock.t += 2.5 * plant.dt
    stepper.catch_up(whole_steps=True)
    assert plant.time == pytest.approx(2 * plant.dt, abs=1e-12)
    stepper.catch_up(whole_steps=False)
    assert plant.time == pytest.approx(2.5 * plant.dt, abs=1e-12)


def test_an_integration_stops_at_a_fault_start_so_it_acts_on_time():
    _, plant, machine, injector, stepper, _ = wire()
    injector.inject("estop", 0.0, at_s=0.0042)
    assert injector.next_time == pytest.approx(0.0042)
    stepper.advance_to(0.01)
    assert machine.fault_history == [(pytest.approx(0.0042, abs=1e-9), "ESTOP")]
    assert plant.time == pytest.approx(0.01)


def test_a_fault_ends_after_its_duration_and_undoes_its_effect():
    _, plant, _, injector, stepper, _ = wire()
    ps = plant.params.Ps
    injector.inject("supply_loss", 0.0, duration_s=0.003)
    assert plant.params.Ps == 1.0 and "supply_loss" in injector.active
    stepper.advance_to(0.005)
    assert plant.params.Ps == ps and injector.active == {}
    assert injector.next_time == float("inf")


def test_a_counted_fault_ends_when_its_count_is_spent():
    _, _, _, injector, _, _ = wire()
    injector.inject("no_heartbeat", 0.0, count=2)
    active = injector.active["no_heartbeat"]
    injector.use(active)
    assert "no_heartbeat" in injector.active
    injector.use(active)
    assert injector.active == {}


def test_a_frozen_sensor_holds_its_first_reading_and_a_broken_one_reads_the_rail():
    _, _, _, injector, _, _ = wire()
    injector.inject("freeze_sensor", 0.0, sensor="pressure_a")
    assert injector.sample((1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    assert injector.sample((4.0, 5.0, 6.0)) == (4.0, 2.0, 6.0)
    injector.clear("freeze_sensor")
    injector.inject("sensor_out_of_range", 0.0, sensor="position")
    rail = injector.sensors.q_pos.hi
    assert injector.sample((0.0, 5.0, 6.0)) == (rail, 5.0, 6.0)
