"""One short lockstep run of the full stack with the loop pushed towards instability.

A margin is where the loop starts to limit-cycle, so each probe is `rig run --lockstep` on the
embedded rig (host cycle, observer, controller, interlocks, emulator on the virtual bus) with
one of two perturbations:

- a gain factor k on the controller's output: the controller is wrapped so its unsaturated
  voltage is multiplied by k before the ±u_max clip. The wrapper exists only in probe runs, so
  the 1 ms path of every other run is untouched;
- extra sample-to-actuation dead time, staged in the emulator's plant transport delay
  (`delay_s`). The plant's delay line shifts the valve input by any real number of seconds
  (not whole cycles), the host's timing and the emulator's in-cycle dead time stay what they
  are, and a bench's extra latency — a slower conditioner, a longer bus — is exactly that.

The probe returns the per-cycle output u, reference xd and tracking error e (the limit-cycle
detector reads e and xd), and the interlock's stop reason: a probe that trips an interlock
is unstable too.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from rig.config import RealtimeSettings, RigProfile, parse_experiment
from rig.errors import ConfigError
from rig.host.run import Run, RunRequest, raise_if_interrupted
from rig.plant import PlantConfigError, PlantParams, load_plant

PROBE_S = 1.5  # a limit cycle grows from sensor noise to ±u_max within a few hundred ms
PROBE_START_S = 0.5  # the detector ignores the reference's ramp-in
# Held at mid-stroke (the operating point the linear cross-check linearises about), with a
# 5 mm step after the ramp-in to excite the loop. A held reference has nothing above the
# detector's high-pass, so its allowance masks nothing and the detector sees the error's own
# oscillation from the sensor-noise floor up.
PROBE_TRAJECTORY = {"kind": "step", "amplitude_m": 0.005, "prefilter_hz": 5.0, "t_step_s": 0.6}


@dataclass(frozen=True)
class Loop:
    """The loop a margin is measured on: an emulated rig, its plant, a controller, gains."""

    rig: RigProfile
    plant: PlantParams
    controller: str
    gain_set: str
    gains: dict[str, float] | None = None  # overrides on top of gain_set (the tuner's candidates)
    observer_hz: float = 40.0  # the experiments' default observer bandwidth
    duration_s: float = PROBE_S


@dataclass(frozen=True)
class Probe:
    """What one probe run produced, for the detector and the report."""

    u: np.ndarray
    e: np.ndarray
    xd: np.ndarray
    period_s: float
    stop_reason: str | None
    start_index: int


class GainScaled:
    """A controller whose unsaturated output is multiplied by `gain`, then clipped at ±u_max."""

    __slots__ = ("gain", "inner", "name", "saturated", "u_max", "u_raw")

    def __init__(self, inner, gain: float, u_max: float) -> None:
        self.inner = inner
        self.gain = gain
        self.u_max = u_max
        self.name = inner.name
        self.reset()

    @property
    def sigma(self) -> float:
        return self.inner.sigma

    @property
    def F_hat(self) -> float:
        return self.inner.F_hat

    def reset(self) -> None:
        self.inner.reset()
        self.u_raw = 0.0
        self.saturated = False

    def step(self, x1: float, x2: float, x3: float, xd: float, xd1: float, xd2: float,
             xd3: float, PL: float, dt: float) -> float:
        self.inner.step(x1, x2, x3, xd, xd1, xd2, xd3, PL, dt)
        u = self.u_raw = self.gain * self.inner.u_raw
        u_max = self.u_max
        self.saturated = not -u_max <= u <= u_max
        return u_max if u > u_max else (-u_max if u < -u_max else u)


def emulator_plant(rig: RigProfile) -> PlantParams:
    """The plant the rig's emulator runs (a shipped name, or a path from the profile: parse_rig)."""
    if not rig.emulated:
        raise ConfigError(f"{rig.source or '<rig>'}: emulator: margins and tuning run on the "
                          "emulated rig (virtual bus with an [emulator] table); give one with "
                          "--rig, and the bench's plant as its emulator.plant")
    name = str(rig.emulator.get("plant", "bench"))
    try:
        return load_plant(name)
    except PlantConfigError as exc:
        raise ConfigError(f"{rig.source or '<rig>'}: emulator.plant: {exc}") from None


def plant_toml(params: PlantParams) -> str:
    """A PlantParams as the flat TOML `load_plant` reads (every field, SI units)."""
    lines = []
    for f in fields(params):
        value = getattr(params, f.name)
        lines.append(f'{f.name} = "{value}"' if isinstance(value, str)
                     else f"{f.name} = {float(value)!r}")
    return "\n".join(lines) + "\n"


def lockstep_rig(rig: RigProfile, plant_path: Path, channel: str) -> RigProfile:
    """The emulated rig in lockstep on its own virtual channel, its emulator running the plant
    in `plant_path`; real-time set-up off (lockstep never sleeps). The path, given from the
    working folder, is made absolute, as parse_rig makes a profile's (a relative one would
    not name the same file from the profile's folder: `rig tune --out DIR` with a relative
    DIR refused its own plant draws once)."""
    return dataclasses.replace(
        rig, realtime=RealtimeSettings(enabled=False),
        bus=dataclasses.replace(rig.bus, channel=channel),
        emulator={**rig.emulator, "plant": str(Path(plant_path).resolve()), "mode": "lockstep"})


def lockstep_experiment(name: str, controller: str, gain_set: str, gains: dict | None,
                        trajectory: dict, duration_s: float, start_s: float,
                        observer_hz: float = 40.0):
    """An experiment as `rig.config.parse_experiment` reads it, with gain overrides."""
    table = {"name": name, "duration_s": duration_s,
             "controller": {"name": controller, "gain_set": gain_set, "gains": dict(gains or {})},
             "trajectory": dict(trajectory), "metrics": {"start_s": start_s},
             "observer": {"kind": "observer", "bandwidth_hz": observer_hz}}
    return parse_experiment(table, f"rig {name}")


def probe(loop: Loop, gain: float = 1.0, extra_delay_s: float = 0.0,
          channel: str = "rig-margins") -> Probe:
    """Run the loop once with the controller's output × gain and extra plant delay."""
    with tempfile.TemporaryDirectory(prefix="rig-probe-") as tmp:
        plant = dataclasses.replace(loop.plant, delay_s=loop.plant.delay_s + extra_delay_s)
        path = Path(tmp) / "plant.toml"
        path.write_text(plant_toml(plant))
        rig = lockstep_rig(loop.rig, path, channel)
        experiment = lockstep_experiment("margin-probe", loop.controller, loop.gain_set,
                                         loop.gains, PROBE_TRAJECTORY, loop.duration_s,
                                         PROBE_START_S, loop.observer_hz)
        def scaled(controller, _run: Run) -> GainScaled:
            return GainScaled(controller, gain, rig.limits.u_max_v)

        run = Run(RunRequest(rig=rig, experiment=experiment, lockstep=True, record=False,
                             quiet=True, out_dir=Path(tmp) / "run",
                             controller_wrapper=scaled if gain != 1.0 else None))
        raise_if_interrupted(run.execute())
    trace = run.trace
    n = trace.n
    u = np.array(np.frombuffer(trace.u, count=n))
    xd = np.array(np.frombuffer(trace.xd, count=n))
    e = xd - np.frombuffer(trace.y, count=n)
    period = rig.cycle.period_s
    reason = None if run.outcome.completed else run.outcome.reason.text
    if run.exception is not None:
        reason = reason or f"{type(run.exception).__name__}: {run.exception}"
    return Probe(u, e, xd, period, reason, min(n, math.ceil(PROBE_START_S / period)))
