"""The embedded simulated rig: the emulator as a second node on the same in-process virtual bus.

The host never calls the emulator's code to learn the plant: it sends and receives frames on
its own python-can bus, and the emulator answers on another bus object attached to the same
virtual channel, exactly as over a cable. Only the pacing differs with the mode:

- lockstep: the host serves the emulator's queue right after each of its sends (`pump`), and
  the plant advances one period per cycle: one deterministic thread, as fast as the CPU allows;
- real time: served the same way, but the plant integrates over the wall time elapsed between
  frames, so it keeps moving while the host computes or stalls, and the watchdog trips at its
  exact instant (seen at the next frame). No thread: a second thread in this process meant two
  hand-overs of the interpreter per frame, each as late as the OS scheduler on a loaded machine
  (tools/bench: 10x the bare loop's deadline misses), and that latency is the machine's, not
  the conditioner's;
- real time, threaded (`rig monitor` on the embedded rig only): a thread blocked in `recv`,
  so the idle conditioner keeps sending its heartbeat to a listener that sends nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

from rig.config import Experiment, RigProfile
from rig.emulator import Emulator, EmulatorConfig, EmulatorConfigError, emulator_config_from_table
from rig.emulator.faults import fault_event
from rig.errors import ConfigError
from rig.host.bus import open_bus
from rig.plant import PlantConfigError, load_plant
from rig.protocol import Protocol, load_protocol


class EmbeddedRig:
    """Builds and starts the in-process emulator named by a rig profile's [emulator] table."""

    def __init__(self, rig: RigProfile, config: EmulatorConfig,
                 disturbance: dict[str, Any] | None, protocol: Protocol) -> None:
        self.rig = rig
        self.config = config
        self.disturbance = disturbance
        self.protocol = protocol
        self.emulator: Emulator | None = None
        self.failure: str | None = None  # why the in-process emulator stopped answering

    @classmethod
    def from_profile(cls, rig: RigProfile, experiment: Experiment, lockstep: bool) -> EmbeddedRig:
        source = str(rig.source or "<embedded sim rig>")
        table = dict(rig.emulator or {})
        table["mode"] = "lockstep" if lockstep else "realtime"
        table.setdefault("period_s", rig.cycle.period_s)
        try:
            config = emulator_config_from_table(table, source)  # paths: parse_rig
            load_plant(config.plant)
        except (EmulatorConfigError, PlantConfigError) as exc:
            raise ConfigError(f"{exc}") from None
        # The emulated conditioner's own contract ([emulator] dbc), loaded and checked before
        # any bus is opened: a bad one is a one-line DbcError like the host's.
        protocol = load_protocol(config.dbc)
        disturbance = None
        if experiment.disturbance is not None:
            disturbance = {"profile": "combined", **experiment.disturbance}
            where = f"{experiment.source or '<experiment>'}: disturbance"
            try:
                event = fault_event({"kind": "load_force", **disturbance}, where)
            except EmulatorConfigError as exc:
                raise ConfigError(str(exc)) from None
            _check_disturbance(event.params, where, rig.cycle.period_s, protocol)
        return cls(rig, config, disturbance, protocol)

    @property
    def plant_name(self) -> str:
        return load_plant(self.config.plant).name

    def start(self, stack: ExitStack, threaded: bool = False) -> Callable[[], int] | None:
        """Open the emulator's bus and start it; returns the pump the host calls after each
        send, or None when the emulator serves the bus from its own thread (`threaded`)."""
        bus = open_bus(self.rig.bus, source=self.rig.source)
        stack.callback(bus.shutdown)
        self.emulator = emulator = Emulator(bus, self.config, protocol=self.protocol,
                                            plant_params=load_plant(self.config.plant))
        if self.config.mode == "lockstep" or not threaded:
            return self._pump
        emulator.start_thread()
        stack.callback(emulator.stop)
        return None

    def _pump(self) -> int:
        """Serve the emulator; if it fails it becomes a dead node, not the host's exception.

        The emulator stands for another node on the bus: when it breaks (a plant driven to
        NaN, say), the host must meet what it would meet on a bench — no more answers, so its
        feedback interlock and safe stop do their work — and the run names the failure.
        """
        emulator = self.emulator
        if self.failure is None:
            try:
                return emulator.serve_pending()
            except Exception as exc:  # the node died; the host runs on, and will see it
                self._failed(exc)
        while emulator.bus.recv(0.0) is not None:
            pass  # a dead node reads nothing: keep its queue from growing
        return 0

    def idle(self, next_tick: float) -> None:
        """The host's idle time after a real-time cycle: the emulator takes the cycle's
        COMMAND (as a conditioner's firmware would take it from its receive queue) and
        integrates its plant up to the next tick, so that the next SYNC's FEEDBACK is not held
        up by either (the emulator's integrate_until says why that is exact)."""
        self._pump()
        if self.failure is None:
            try:
                self.emulator.integrate_until(next_tick)
            except Exception as exc:  # as in _pump: a dead node, not the host's exception
                self._failed(exc)

    def _failed(self, exc: Exception) -> None:
        self.failure = f"{type(exc).__name__}: {' '.join(str(exc).split())}"

    def on_enable(self) -> None:
        """Apply the experiment's load disturbance from the moment the loop is enabled."""
        if self.emulator is not None and self.disturbance is not None:
            self.emulator.inject("load_force", **self.disturbance)


def _check_disturbance(params: dict[str, Any], where: str, period_s: float,
                       protocol: Protocol) -> None:
    """A load the emulator can apply and the load cell can report: within the AUX LoadForce
    range, and no faster than the emulator's own sampling of it (half the cycle rate)."""
    spec = protocol.aux.signals["LoadForce"]
    bound = max(abs(spec.minimum), abs(spec.maximum))
    peak = abs(params["offset_N"]) + abs(params["amplitude_N"]) + abs(params["force_N"])
    if peak > bound:
        raise ConfigError(f"{where}: offset_N + amplitude_N + force_N: {peak:g} N is beyond "
                          f"the load cell's ±{bound:g} N")
    nyquist = 0.5 / period_s
    if params["frequency_hz"] > nyquist:
        raise ConfigError(f"{where}: frequency_hz: {params['frequency_hz']:g} Hz is beyond "
                          f"{nyquist:g} Hz (half the cycle rate)")
