"""The excitation run (an ordinary `rig run` with a perturbed loop) and its recording.

The run is rig.host.run.Run, unchanged: pre-roll, interlocks, recorder, dashboard, safe stop and
summary are those of every run, on the same host stack (rig.host.stack.HostStack). The request's
rig has its position interlocks narrowed to the operator's window (never widened), and the
run's controller becomes an ExcitedController around the experiment's own before it executes.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from rig.config import Experiment, Limit, RigProfile
from rig.errors import ConfigError, RigError
from rig.host.embedded import EmbeddedRig
from rig.host.run import Run, RunRequest
from rig.host.rundir import RunFolder
from rig.identify.excitation import ExcitedController, excitation_buffer
from rig.identify.fit import Recording
from rig.identify.settings import IdentifySettings
from rig.plant import PlantConfigError, PlantParams, load_plant

SMOOTH_WINDOW = 11  # samples of the Savitzky-Golay derivative that starts each segment


class IdentifyError(RigError):
    """The run did not record what the fit needs (stopped early, recorder lost)."""


def windowed(rig: RigProfile, settings: IdentifySettings, where: str) -> RigProfile:
    """The rig with its position interlocks narrowed to the identification window."""
    lim = rig.limits
    lo = Limit(max(lim.position_min_m.value, settings.position_min_m), "stop")
    hi = Limit(min(lim.position_max_m.value, settings.position_max_m), "stop")
    if lo.value >= hi.value:
        raise ConfigError(f"{where}: identify.position_min_m: the window "
                          f"[{settings.position_min_m:g}, {settings.position_max_m:g}] m is "
                          "outside the rig's soft limits")
    return dataclasses.replace(rig, limits=dataclasses.replace(
        lim, position_min_m=lo, position_max_m=hi))


def build_run(rig: RigProfile, experiment: Experiment, settings: IdentifySettings,
              lockstep: bool | None, out_dir: Path | None, dashboard: bool,
              quiet: bool) -> Run:
    """The excitation run, validated (nothing is sent until execute())."""
    def excited(controller, run: Run) -> ExcitedController:
        buffer = excitation_buffer(settings.signal, run.n_cycles + 1, rig.cycle.period_s,
                                   settings.start_s, settings.f_min_hz, settings.f_max_hz,
                                   settings.amplitude_v, settings.period_s)
        u_max = min(float(run.model.u_max), rig.limits.u_max_v)
        return ExcitedController(controller, buffer, u_max)

    return Run(RunRequest(rig=windowed(rig, settings, str(experiment.source)),
                          experiment=experiment, lockstep=lockstep,
                          out_dir=out_dir, dashboard=dashboard, quiet=quiet,
                          extra_meta={"identify": settings.signal},
                          extra_config={"identify": dataclasses.asdict(settings)},
                          controller_wrapper=excited))


def prior_plant(rig: RigProfile, experiment: Experiment, settings: IdentifySettings,
                override: str | None) -> PlantParams:
    """The plant whose geometry is known and whose values start the fit: --prior, else the
    experiment's identify.prior, else the rig's [model] plant."""
    if override:
        name, where = override, "--prior"
    elif settings.prior:
        name, where = settings.prior, f"{experiment.source}: identify.prior"
    else:
        name, where = rig.model_plant, f"{rig.source or '<rig>'}: model.plant"
    try:
        return load_plant(name)
    except PlantConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def emulator_truth(rig: RigProfile, experiment: Experiment) -> tuple[PlantParams, float] | None:
    """The emulated plant and its conditioner's dead time, or None on a physical bench."""
    if not rig.emulated:
        return None
    embedded = EmbeddedRig.from_profile(rig, experiment, True)
    return load_plant(embedded.config.plant), embedded.config.dead_time_s


def in_prior_terms(truth: PlantParams, prior: PlantParams) -> PlantParams:
    """The emulated plant in the terms the fit can tell apart, to score the estimates on.

    The valve's flow is Cd·w·ksv·u·√(Δp/ρ) (its spool limit ksv·u_max scales the same way):
    the fit takes Cd, ksv and ρ from the prior and fits w, so the w it can find is the
    truth's flow gain over the prior's Cd·ksv/√ρ. An emulator whose valve has another ksv
    (less gain per volt) behaves exactly as this plant does; scoring w against the
    truth's own w would call a right flow gain 15 % wrong.
    """
    return dataclasses.replace(truth, Cd=prior.Cd, ksv=prior.ksv, rho=prior.rho,
                               w=prior.w * truth.flow_gain / prior.flow_gain)


# The summary's values the fit reads, and their types (a summary.json from another tool or
# edited by hand must not become an internal error half-way through the fit).
_SUMMARY_KINDS = {"exit": (str,), "mode": (str,), "duration_s": (int, float), "cycles": (int,),
                  "safety": (dict,)}


def read_summary(run_dir: Path) -> dict[str, Any]:
    """The run's summary.json, each value the fit reads checked for its type."""
    path = RunFolder(run_dir).path / RunFolder.SUMMARY
    try:
        summary = RunFolder(run_dir).read_json(RunFolder.SUMMARY)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    for key, kinds in _SUMMARY_KINDS.items():
        value = summary.get(key)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, kinds) or (
                isinstance(value, float) and not math.isfinite(value)):
            raise ConfigError(f"{path}: {key}: expected {' or '.join(k.__name__ for k in kinds)},"
                              f" got {value!r:.40}")
    return summary


def load_recording(run_dir: Path, summary: dict[str, Any],
                   dead_time_s: float | None) -> Recording:
    """The run's cycles.npy as a Recording. The sample-to-D/A time is the emulator's dead
    time in lockstep and the median measured one (command sent − sync) in real time."""
    from scipy.signal import savgol_filter

    path = RunFolder(run_dir).cycles
    try:
        cycles = np.load(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    missing = [f for f in ("t", "u", "y", "pA", "pB", "cmd_offset", "lateness")
               if f not in (cycles.dtype.names or ())]
    if missing:
        raise ConfigError(f"{path}: {missing[0]}: missing column (not a rig recording?)")
    period = float(summary.get("duration_s") or 0.0) / max(1, summary.get("cycles") or 1)
    if not period > 0.0:
        period = float(np.median(np.diff(cycles["t"]))) if len(cycles) > 1 else 1e-3
    if summary.get("mode") == "lockstep" and dead_time_s is not None:
        actuation = dead_time_s
    else:
        offsets = cycles["cmd_offset"] - cycles["lateness"]
        offsets = offsets[np.isfinite(offsets)]
        actuation = (float(np.clip(np.median(offsets), 0.0, 0.9 * period)) if len(offsets)
                     else 0.0)
    y = np.asarray(cycles["y"], float)
    window = min(SMOOTH_WINDOW, len(y) - (1 - len(y) % 2))
    # A run stopped in its first cycles (a window that excludes the start) leaves one or two
    # samples: too few for a derivative, and the caller says it is too short to fit.
    v = (savgol_filter(y, window, 2, deriv=1, delta=period) if window >= 5
         else np.gradient(y, period) if len(y) >= 2 else np.zeros_like(y))
    return Recording(u=np.asarray(cycles["u"], float), y=y, pa=np.asarray(cycles["pA"], float),
                     pb=np.asarray(cycles["pB"], float), v=v, period=period,
                     actuation_s=actuation)
