"""The plant's time and its sensors: what the conditioner integrates and what its A/D reads.

Why a unit of its own: the pacing of the plant is what makes lockstep runs reproducible bit for
bit (`rig compare`), and it is the emulator's hot path on the embedded rig.

- Lockstep: the plant is at exactly k·T when SYNC k arrives (k counted from the first SYNC);
  the cycle's COMMAND advances it by dead_time_s with the old D/A value, the new value is
  applied and the plant advances to (k+1)·T; a cycle without a command is completed with the
  held value by the next SYNC.
- Real time: the plant follows time.monotonic (or the `clock` given) across every bus event
  and receive timeout.
- Either way an integration stops at the instants where something happens (the watchdog
  deadline, a fault's start or end, a load step), so they take effect at their exact time.
- `Sensors`: position and both chamber pressures with seeded Gaussian noise, quantised to the
  DBC's 16-bit grid (`Quantiser`).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from rig.emulator.config import EmulatorConfig
from rig.emulator.faults import load_force_at
from rig.emulator.machine import StateMachine
from rig.plant import Plant
from rig.protocol import Protocol

if TYPE_CHECKING:
    from rig.emulator.injection import Injector

_EPS = 1e-9  # s: instants closer than this are the same instant (float sums of periods)
_MAX_LOAD_SEGMENT_S = 1e-3  # a time-varying load force is held at most this long


class Quantiser:
    """A 16-bit A/D channel on the DBC's grid: physical value -> nearest code -> physical value."""

    __slots__ = ("hi", "lo", "max_code", "scale")

    def __init__(self, spec: Any) -> None:
        self.lo = spec.minimum
        self.hi = spec.maximum
        self.scale = spec.scale
        self.max_code = round((spec.maximum - spec.minimum) / spec.scale)

    def __call__(self, x: float) -> float:
        code = round((x - self.lo) / self.scale)
        if code <= 0:
            return self.lo
        if code >= self.max_code:
            return self.hi
        v = self.lo + code * self.scale
        return v if v < self.hi else self.hi


class Sensors:
    """The A/D: position, pA, pB of the plant with noise, on the DBC grid (faults apart)."""

    __slots__ = ("gauss", "p_noise", "plant", "pos_noise", "q_pa", "q_pb", "q_pos", "q_supply")

    def __init__(self, protocol: Protocol, config: EmulatorConfig, plant: Plant) -> None:
        fb = protocol.feedback.signals
        self.q_pos = Quantiser(fb["Position"])
        self.q_pa = Quantiser(fb["PressureA"])
        self.q_pb = Quantiser(fb["PressureB"])
        self.q_supply = Quantiser(protocol.aux.signals["SupplyPressure"])
        self.pos_noise = config.position_noise_m
        self.p_noise = config.pressure_noise_Pa
        self.gauss = random.Random(config.seed).gauss
        self.plant = plant

    def sample(self) -> tuple[float, float, float]:
        plant = self.plant
        y, pa, pb = plant.y, plant.pA, plant.pB
        if self.pos_noise:
            y += self.gauss(0.0, self.pos_noise)
        if self.p_noise:
            gauss = self.gauss
            pa += gauss(0.0, self.p_noise)
            pb += gauss(0.0, self.p_noise)
        return self.q_pos(y), self.q_pa(pa), self.q_pb(pb)

    def rails(self, value: float | None) -> tuple[float, float, float]:
        """The readings of a broken sensor: `value` on the grid, or each channel's upper rail."""
        if value is None:
            return self.q_pos.hi, self.q_pa.hi, self.q_pb.hi
        return self.q_pos(value), self.q_pa(value), self.q_pb(value)


class PlantStepper:
    """Advances the plant with the D/A held: per SYNC and COMMAND in lockstep, to the clock in
    real time (see the module docstring)."""

    __slots__ = ("clock", "cmd_in_cycle", "cycle", "cycle_end", "dead_time", "first_sync",
                 "injector", "lockstep", "machine", "period", "plant", "sync_time", "t0")

    def __init__(self, config: EmulatorConfig, plant: Plant, machine: StateMachine,
                 injector: Injector, clock: Callable[[], float]) -> None:
        self.plant = plant
        self.machine = machine
        self.injector = injector
        self.lockstep = config.mode == "lockstep"
        self.clock = clock
        self.t0 = clock()
        self.period = config.period_s
        self.dead_time = config.dead_time_s
        self.first_sync: float | None = None
        self.cycle = -1
        self.sync_time = 0.0  # plant time of the last SYNC
        self.cycle_end = 0.0  # lockstep: plant time the cycle of the last SYNC ends at
        self.cmd_in_cycle = True  # the last SYNC's cycle has had its COMMAND

    def now(self) -> float:
        """Real time: the emulator's elapsed time by its clock."""
        return self.clock() - self.t0

    def at_sync(self) -> None:
        """A SYNC: lockstep, complete the previous cycle (held D/A) and start the next one."""
        plant = self.plant
        if self.lockstep:
            if self.first_sync is None:
                self.first_sync = plant.time
            else:
                self.advance_to(self.cycle_end)  # a cycle without a command: hold the D/A
            self.cycle += 1
            self.cycle_end = self.first_sync + (self.cycle + 1) * self.period
        self.sync_time = plant.time
        self.cmd_in_cycle = False

    def catch_up(self, whole_steps: bool) -> None:
        """Real time: integrate the plant to now, or to its last whole integration step
        before now (it then lags the clock by less than one step, dt)."""
        plant = self.plant
        target = self.clock() - self.t0
        if whole_steps:
            steps = math.floor((target - plant.time) / plant.dt)
            if steps <= 0:
                return
            target = plant.time + steps * plant.dt
        self.advance_to(target)

    def advance_to(self, target: float) -> None:
        """Integrate the plant to `target` with the D/A held, stopping at the instants where
        something happens (watchdog deadline, fault start/end, load step)."""
        plant, machine, injector = self.plant, self.machine, self.injector
        active = injector.active
        while target - plant.time > _EPS:
            t = plant.time
            end = target
            watching = machine.armed and "disable_watchdog" not in active
            if watching:
                deadline = machine.last_cmd_time + machine.watchdog_s
                if deadline < end:
                    end = deadline
            if injector.next_time < end:
                end = injector.next_time
            load = active.get("load_force")
            if load is not None:
                if (load.params["profile"] in ("sine", "combined")
                        and end - t > _MAX_LOAD_SEGMENT_S):
                    end = t + _MAX_LOAD_SEGMENT_S
                injector.load_force = load_force_at(load.params, load.start, 0.5 * (t + end))
            if end - t > _EPS:
                plant.advance(machine.valve_voltage, end - t, injector.load_force)
            now = plant.time if end - t > _EPS else t
            if watching and now >= machine.last_cmd_time + machine.watchdog_s - _EPS:
                machine.trip_watchdog()
            if injector.next_time <= now + _EPS:
                injector.update(now)
