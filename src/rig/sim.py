"""The embedded simulated rig: the emulator as a second node on the same in-process virtual bus.

The host never calls the emulator's code to learn the plant: it sends and receives frames on
its own python-can bus, and the emulator answers on another bus object attached to the same
virtual channel, exactly as over a cable. Only the pacing differs with the mode:

- real time: the emulator runs in a thread that blocks in `recv` (it never polls, so it does
  not hold the interpreter while the cycle runs) and integrates over wall time;
- lockstep: no thread at all; the host serves the emulator's queue right after each send
  (`pump`), so the run is one deterministic thread, as fast as the CPU allows.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

from rig.bus import open_bus
from rig.config import Experiment, RigProfile
from rig.emulator import Emulator, EmulatorConfig, EmulatorConfigError, emulator_config_from_table
from rig.emulator.faults import fault_event
from rig.errors import ConfigError
from rig.plant import PlantConfigError, load_plant


class EmbeddedRig:
    """Builds and starts the in-process emulator named by a rig profile's [emulator] table."""

    def __init__(self, rig: RigProfile, config: EmulatorConfig,
                 disturbance: dict[str, Any] | None) -> None:
        self.rig = rig
        self.config = config
        self.disturbance = disturbance
        self.emulator: Emulator | None = None

    @classmethod
    def from_profile(cls, rig: RigProfile, experiment: Experiment, lockstep: bool) -> EmbeddedRig:
        source = str(rig.source or "<embedded sim rig>")
        table = dict(rig.emulator or {})
        table["mode"] = "lockstep" if lockstep else "realtime"
        table.setdefault("period_s", rig.cycle.period_s)
        try:
            config = emulator_config_from_table(table, source)
            if config.plant not in ("paper", "bench") and rig.source is not None:
                path = rig.source.parent / config.plant
                config = dataclasses.replace(config, plant=str(path))
            load_plant(config.plant)
        except (EmulatorConfigError, PlantConfigError) as exc:
            raise ConfigError(f"{exc}") from None
        disturbance = None
        if experiment.disturbance is not None:
            disturbance = {"profile": "combined", **experiment.disturbance}
            try:
                fault_event({"kind": "load_force", **disturbance},
                            f"{experiment.source or '<experiment>'}: disturbance")
            except EmulatorConfigError as exc:
                raise ConfigError(str(exc)) from None
        return cls(rig, config, disturbance)

    @property
    def plant_name(self) -> str:
        return load_plant(self.config.plant).name

    def start(self, stack: ExitStack) -> Callable[[], int] | None:
        """Open the emulator's bus and start it; returns the lockstep pump (None in real time)."""
        bus = open_bus(self.rig.bus)
        stack.callback(bus.shutdown)
        self.emulator = emulator = Emulator(bus, self.config,
                                            plant_params=load_plant(self.config.plant))
        if self.config.mode == "lockstep":
            return emulator.serve_pending
        emulator.start_thread()
        stack.callback(emulator.stop)
        return None

    def on_enable(self) -> None:
        """Apply the experiment's load disturbance from the moment the loop is enabled."""
        if self.emulator is not None and self.disturbance is not None:
            self.emulator.inject("load_force", **self.disturbance)
