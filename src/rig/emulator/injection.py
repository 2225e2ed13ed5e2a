"""Fault injection at run time: which faults are in effect and what each does to the node.

Why a unit of its own: faults.py says what a fault event is (kinds, parameters, validation);
this says when the events start and end on the emulator's clock and how they act - on the
plant (load force, supply loss), on the state machine (e-stop), on the A/D (frozen or broken
sensor) and on the frames sent (dropped, delayed, corrupted, duplicated, reordered FEEDBACK; a
silent node; STATUS without heartbeat or with a wrong version). With no fault in effect the
hot path pays one test of an empty dict.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import TYPE_CHECKING, Any

from rig.emulator.faults import (
    KINDS,
    ActiveFault,
    EmulatorConfigError,
    FaultEvent,
    fault_event,
    load_force_at,
)
from rig.emulator.machine import StateMachine
from rig.emulator.stepping import Sensors
from rig.plant import Plant, PlantParams

if TYPE_CHECKING:
    from rig.emulator.frames import FrameIO

_EPS = 1e-9  # s: instants closer than this are the same instant (float sums of periods)


class Injector:
    """The scheduled and active faults, and their effects (see the module docstring)."""

    __slots__ = ("active", "base_params", "deferred", "held", "io", "load_force", "machine",
                 "next_time", "pending", "plant", "sensors")

    def __init__(self, faults: tuple[FaultEvent, ...] | list[FaultEvent], active: dict[str, Any],
                 machine: StateMachine, sensors: Sensors, base_params: PlantParams) -> None:
        self.pending: list[FaultEvent] = sorted(faults, key=lambda e: e.at_s)
        self.active: dict[str, ActiveFault] = active
        self.next_time = self.pending[0].at_s if self.pending else math.inf
        self.machine = machine
        self.sensors = sensors
        self.plant: Plant = sensors.plant
        self.base_params = base_params
        self.load_force = 0.0  # f(t) applied to the plant [N]
        self.deferred: deque[tuple[float, bytes]] = deque()  # delayed FEEDBACK (due, data)
        self.held: bytes | None = None  # FEEDBACK held back by reorder_feedback
        self.io: FrameIO | None = None  # set by attach(): the frames the faults act on

    def attach(self, io: FrameIO) -> None:
        self.io = io

    # ---- schedule --------------------------------------------------------------------------

    def inject(self, kind: str, now: float, **params: Any) -> None:
        """Inject a fault now (or at `at_s`); params as in a [[emulator.faults]] table."""
        event = fault_event({"kind": kind, **params}, "inject")
        if "at_s" not in params:
            event = dataclasses.replace(event, at_s=now)
        self.pending.append(event)
        self.pending.sort(key=lambda e: e.at_s)
        self.next_time = min(self.next_time, event.at_s)
        if event.at_s <= now + _EPS:
            self.update(now)

    def clear(self, kind: str) -> None:
        """End an injected fault now (its side effects are undone as at its natural end)."""
        if kind not in KINDS:
            raise EmulatorConfigError(f"clear_injection: kind: unknown fault {kind!r}")
        active = self.active.pop(kind, None)
        if active is not None:
            self._end(active)

    def update(self, now: float) -> None:
        """Start the events that are due and end the ones whose duration is over."""
        for kind, active in list(self.active.items()):
            if active.end <= now + _EPS:
                del self.active[kind]
                self._end(active)
        pending = self.pending
        while pending and pending[0].at_s <= now + _EPS:
            event = pending.pop(0)
            previous = self.active.pop(event.kind, None)
            if previous is not None:
                self._end(previous)
            active = ActiveFault(event, now)
            self.active[event.kind] = active
            self._start(active)
        nxt = pending[0].at_s if pending else math.inf
        for active in self.active.values():
            nxt = min(nxt, active.end)
            if (active.event.kind == "load_force"
                    and active.params["profile"] in ("step", "combined")):
                onset = active.start + active.params["step_s"]
                if onset > now + _EPS:
                    nxt = min(nxt, onset)
        self.next_time = nxt

    def use(self, active: ActiveFault) -> None:
        """A counted fault affected one more frame; it ends when its count is spent."""
        active.use()
        if active.spent and self.active.get(active.event.kind) is active:
            del self.active[active.event.kind]
            self._end(active)

    def _start(self, active: ActiveFault) -> None:
        kind = active.event.kind
        if kind == "estop":
            self.machine.latch("ESTOP")
        elif kind == "supply_loss":
            self._set_supply(active.params["pressure_Pa"])
            self.machine.check_supply()
        elif kind == "load_force":
            self.load_force = load_force_at(active.params, active.start, self.plant.time)

    def _end(self, active: ActiveFault) -> None:
        kind = active.event.kind
        if kind == "supply_loss":
            self._set_supply(self.base_params.Ps)
        elif kind == "load_force":
            self.load_force = 0.0
        elif kind == "reorder_feedback" and self.held is not None:
            self.io.send_feedback_frame(self.held, count=False)
            self.held = None

    def _set_supply(self, ps: float) -> None:
        """Change the plant's supply pressure (PlantParams needs Ps > 0: a lost supply is 1 Pa)."""
        self.plant.params = dataclasses.replace(self.plant.params, Ps=max(ps, 1.0))

    # ---- effects on the A/D and the frames --------------------------------------------------

    def sample(self, sample: tuple[float, float, float]) -> tuple[float, float, float]:
        """A frozen or broken sensor replaces its channel of the A/D sample."""
        active = self.active
        frozen = active.get("freeze_sensor")
        if frozen is not None:
            if frozen.value is None:
                frozen.value = sample
            sample = _select(frozen.params["sensor"], sample, frozen.value)
        broken = active.get("sensor_out_of_range")
        if broken is not None:
            rail = self.sensors.rails(broken.params.get("value"))
            sample = _select(broken.params["sensor"], sample, rail)
        return sample

    def aux_load_force(self) -> float:
        """The load cell reads f(now), not the last integration segment's mid-value."""
        load = self.active.get("load_force")
        if load is not None:
            self.load_force = load_force_at(load.params, load.start, self.plant.time)
        return self.load_force

    def corrupt(self, name: str, data: bytes) -> bytes:
        """corrupt_crc: the frame `name` goes out with its last byte (the CRC) inverted."""
        corrupt = self.active.get("corrupt_crc")
        if corrupt is None or name not in corrupt.params["frames"]:
            return data
        self.use(corrupt)
        return data[:-1] + bytes((data[-1] ^ 0xFF,))

    def release_held(self) -> None:
        """A SYNC after reorder_feedback ended: the FEEDBACK it still holds goes out."""
        if self.held is not None and "reorder_feedback" not in self.active:
            self.io.send_feedback_frame(self.held, count=False)
            self.held = None

    def send_feedback(self, data: bytes) -> None:
        """FEEDBACK through the feedback faults in effect (the dict is not empty)."""
        active, io = self.active, self.io
        drop = active.get("drop_feedback")
        if drop is not None:
            io.feedbacks_dropped += 1
            self.use(drop)
            return
        data = self.corrupt("FEEDBACK", data)
        reorder = active.get("reorder_feedback")
        if reorder is not None:
            if self.held is None:
                self.held = data
                return
            held, self.held = self.held, None
            io.send_feedback_frame(data)
            io.send_feedback_frame(held)
            self.use(reorder)
            return
        delay = active.get("delay_feedback")
        if delay is not None:
            self.deferred.append((self.plant.time + delay.params["delay_s"], data))
            self.use(delay)
            return
        io.send_feedback_frame(data)
        duplicate = active.get("duplicate_feedback")
        if duplicate is not None:
            io.send_feedback_frame(data)
            self.use(duplicate)

    def flush_deferred(self, everything: bool = False) -> None:
        """Send delayed FEEDBACK frames that are due (lockstep: all of them, at the command)."""
        deferred = self.deferred
        now = self.plant.time
        while deferred and (everything or deferred[0][0] <= now + _EPS):
            self.io.send_feedback_frame(deferred.popleft()[1])


def _select(sensor: str, live: tuple[float, float, float],
            other: tuple[float, float, float]) -> tuple[float, float, float]:
    """Replace one channel of (position, pA, pB) by the same channel of `other`."""
    if sensor == "position":
        return other[0], live[1], live[2]
    if sensor == "pressure_a":
        return live[0], other[1], live[2]
    return live[0], live[1], other[2]
