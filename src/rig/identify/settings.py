"""An identification experiment: an ordinary experiment TOML plus an `[identify]` table.

The experiment part (controller, gains, trajectory, duration) is read by rig.config as for
`rig run`, so it means the same there; `[identify]` says what to add to the loop's output, the
position window the interlocks hold, and how to fit. Every value is checked here, before
anything touches the bus, and a bad one is one line naming the file and key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from rig.config import Experiment, parse_experiment
from rig.errors import ConfigError
from rig.host.rundir import read_json_object
from rig.identify.excitation import FADE_S
from rig.identify.fit import NRMSE_FIT_MAX
from rig.plant.loader import plant_reference
from rig.schema import flag, number, positive, register, section, text
from rig.tomlschema import Table, read_toml

SIGNALS = ("multisine", "prbs")
NYQUIST_FRACTION = 0.4  # highest excited frequency as a fraction of the sample rate


@dataclass(frozen=True)
class IdentifySettings:
    """signal: 'multisine' | 'prbs'; amplitude_v: its peak [V]; f_min_hz / f_max_hz: the band;
    period_s: multisine period (its line spacing is 1/period_s); start_s: the perturbation
    starts this long after enable (reference ramp-in and loop settling); position_min_m /
    position_max_m: the window, enforced by the position interlocks (which are only ever
    narrowed); fit_s: seconds fitted, validate_s: the held-out seconds after them; segment_s:
    length of the simulated segments of the fit, each started from the measured state;
    unknown_mass: fit the moving mass too; prior: plant whose geometry (A, Vt, Cd, ksv, rho,
    stroke, u_max) is taken as known and whose other values start the fit ('' = the rig's
    [model] plant); nrmse_fit_max: the fitted window's NRMSE (any channel) above which the fit
    does not reproduce the recording and nothing is identified (rig.identify.fit)."""

    signal: str = "multisine"
    amplitude_v: float = 0.6
    f_min_hz: float = 0.5
    f_max_hz: float = 150.0
    period_s: float = 2.0
    start_s: float = 1.0
    position_min_m: float = -0.04
    position_max_m: float = 0.04
    fit_s: float = 3.0
    validate_s: float = 1.0
    segment_s: float = 0.5
    unknown_mass: bool = False
    prior: str = ""
    nrmse_fit_max: float = NRMSE_FIT_MAX

    @property
    def excited_from_s(self) -> float:
        """First instant of the fully faded-in perturbation (run time)."""
        return self.start_s + FADE_S

    @property
    def needed_s(self) -> float:
        """Shortest run that holds the fitted and the held-out data."""
        return self.excited_from_s + self.fit_s + self.validate_s


def default_experiment_path() -> Path:
    """The shipped identification experiment (hil/experiments/identify.toml in a clone)."""
    return Path(str(resources.files("rig") / "data" / "experiments" / "identify.toml"))


def load_identify_experiment(path: str | Path | None, period_s: float,
                             u_max: float) -> tuple[Experiment, IdentifySettings]:
    """Read an identification experiment; None is the shipped one."""
    p = Path(path) if path is not None else default_experiment_path()
    data = dict(read_toml(p))
    source = str(p)
    raw = data.pop("identify", None)
    experiment = parse_experiment(data, source, p)
    settings = parse_settings(raw if raw is not None else {}, source, period_s, u_max)
    if settings.prior:
        settings = dataclasses.replace(settings, prior=plant_reference(settings.prior, p))
    if experiment.duration_s < settings.needed_s - 1e-9:
        raise ConfigError(f"{source}: duration_s: {experiment.duration_s:g} s is shorter than "
                          f"start + fade + fit + validate = {settings.needed_s:g} s")
    return experiment, settings


# What the recording holds and a refit cannot change: the perturbation, its start and the window.
# The rest of [identify] (the windows of the fit, its limit, the mass, the prior) is the fit's.
EXCITATION = ("signal", "amplitude_v", "f_min_hz", "f_max_hz", "period_s", "start_s",
              "position_min_m", "position_max_m")


def recorded_excitation(config_path: Path, given: IdentifySettings, given_source: str,
                        period_s: float, u_max: float) -> tuple[IdentifySettings, list[str]]:
    """The settings to refit a recording with: the excitation the run's config.json records
    (checked as an [identify] table is), the fit's own from `given`; and a warning for each
    excitation value that `given` has otherwise (an operator who edited f_max_hz since must
    not pass the fit's band check on data that never had that band). A run folder without
    it keeps `given`'s, with a warning that says so; a config.json that is not one rig wrote
    is a RunFileError. period_s: the recording's sampling period (its band is checked
    against it, not against the cycle of the rig given now)."""
    try:
        raw = read_json_object(config_path).get("identify")
    except FileNotFoundError:
        raw = None
    if raw is None:
        return given, [f"{config_path} records no excitation: {', '.join(EXCITATION)} are "
                       f"{given_source}'s"]
    if not isinstance(raw, dict):
        raise ConfigError(f"{config_path}: identify: expected a table of the [identify] "
                          f"settings, got {type(raw).__name__}")
    if missing := [k for k in EXCITATION if k not in raw]:
        raise ConfigError(f"{config_path}: identify.{missing[0]}: missing (a config.json that "
                          "rig identify did not write?)")
    run = parse_settings({k: raw[k] for k in EXCITATION}, str(config_path), period_s, u_max)
    warnings = [f"{given_source}: identify.{k}: {getattr(given, k)!r} is not the recording's "
                f"{getattr(run, k)!r} ({config_path}): the recording's is used"
                for k in EXCITATION if getattr(given, k) != getattr(run, k)]
    return dataclasses.replace(given, **{k: getattr(run, k) for k in EXCITATION}), warnings


FIELDS = register("identify", section(
    text("signal", "perturbation: a Schroeder multisine or a PRBS", default="multisine",
         choices=SIGNALS),
    positive("amplitude_v", "V", 12.0, "the perturbation's peak (at most half of u_max)",
             default=0.6),
    positive("f_min_hz", "Hz", 500.0, "lowest excited frequency", default=0.5),
    positive("f_max_hz", "Hz", 500.0, "highest excited frequency (0.4 of the sample rate)",
             default=150.0),
    positive("period_s", "s", 60.0, "multisine period (line spacing 1/period_s)", default=2.0),
    number("start_s", "s", 0.5, 60.0, "perturbation start after enable", default=1.0),
    number("position_min_m", "m", -1.0, 1.0, "window: the position interlocks' lower limit",
           default=-0.04),
    number("position_max_m", "m", -1.0, 1.0, "window: the position interlocks' upper limit",
           default=0.04),
    number("fit_s", "s", 0.2, 60.0, "seconds fitted", default=3.0),
    number("validate_s", "s", 0.1, 60.0, "held-out seconds after the fitted ones", default=1.0),
    number("segment_s", "s", 0.05, 60.0, "length of each simulated segment of the fit",
           default=0.5),
    flag("unknown_mass", "fit the moving mass too", default=False),
    text("prior", "plant with the known geometry and the starting values: a shipped name or a TOML "
         "path from this file's folder ('': the rig's model)", default=None),
    positive("nrmse_fit_max", "", 0.2, "fitted-window NRMSE above which nothing is identified",
             default=NRMSE_FIT_MAX),
))


def parse_settings(raw: object, source: str, period_s: float, u_max: float) -> IdentifySettings:
    """The checked [identify] table (defaults for what it leaves out), then its values against
    the cycle, the valve and each other."""
    t = Table(raw, source, "identify")
    values = t.fields(FIELDS)
    values["prior"] = values["prior"] or ""
    s = IdentifySettings(**values)
    t.done()
    nyquist = NYQUIST_FRACTION / period_s
    if s.f_max_hz > nyquist:
        raise t.error("f_max_hz", f"{s.f_max_hz:g} Hz is beyond {NYQUIST_FRACTION:g} of the "
                      f"cycle rate ({nyquist:g} Hz)")
    if s.amplitude_v > u_max / 2:
        raise t.error("amplitude_v", f"{s.amplitude_v:g} V is more than half of u_max "
                      f"({u_max:g} V)")
    if s.f_min_hz >= s.f_max_hz:
        raise t.error("f_min_hz", f"must be below f_max_hz ({s.f_max_hz:g})")
    if s.signal == "multisine" and s.period_s < 1.0 / s.f_min_hz - 1e-9:
        raise t.error("period_s", f"must be at least 1/f_min_hz = {1.0 / s.f_min_hz:g} s")
    if s.position_min_m >= s.position_max_m:
        raise t.error("position_min_m", "must be below position_max_m")
    if s.segment_s > s.fit_s:
        raise t.error("segment_s", f"must not exceed fit_s ({s.fit_s:g})")
    return s
