"""An identification experiment: an ordinary experiment TOML plus an `[identify]` table.

The experiment part (controller, gains, trajectory, duration) is read by rig.config as for
`rig run`, so it means the same there; `[identify]` says what to add to the loop's output, the
position window the interlocks hold, and how to fit. Every value is checked here, before
anything touches the bus, and a bad one is one line naming the file and key.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from rig.config import Experiment, parse_experiment
from rig.errors import ConfigError
from rig.identify.excitation import FADE_S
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
    [model] plant)."""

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

    @property
    def excited_from_s(self) -> float:
        """First instant of the fully faded-in perturbation (run time)."""
        return self.start_s + FADE_S

    @property
    def needed_s(self) -> float:
        """Shortest run that holds the fitted and the held-out data."""
        return self.excited_from_s + self.fit_s + self.validate_s


def default_experiment_path() -> Path:
    """The shipped identification experiment (hil/experiments/identify.toml links to it)."""
    return Path(str(resources.files("rig") / "data" / "identify.toml"))


def load_identify_experiment(path: str | Path | None, period_s: float,
                             u_max: float) -> tuple[Experiment, IdentifySettings]:
    """Read an identification experiment; None is the shipped one."""
    p = Path(path) if path is not None else default_experiment_path()
    data = dict(read_toml(p))
    source = str(p)
    raw = data.pop("identify", None)
    experiment = parse_experiment(data, source, p)
    settings = parse_settings(raw if raw is not None else {}, source, period_s, u_max)
    if experiment.duration_s < settings.needed_s - 1e-9:
        raise ConfigError(f"{source}: duration_s: {experiment.duration_s:g} s is shorter than "
                          f"start + fade + fit + validate = {settings.needed_s:g} s")
    return experiment, settings


def parse_settings(raw: object, source: str, period_s: float, u_max: float) -> IdentifySettings:
    """The checked [identify] table (defaults for what it leaves out)."""
    t = Table(raw, source, "identify")
    d = IdentifySettings()
    nyquist = NYQUIST_FRACTION / period_s
    s = IdentifySettings(
        signal=t.str("signal", d.signal, SIGNALS),
        amplitude_v=t.float("amplitude_v", d.amplitude_v, positive=True, maximum=u_max / 2),
        f_min_hz=t.float("f_min_hz", d.f_min_hz, positive=True),
        f_max_hz=t.float("f_max_hz", d.f_max_hz, positive=True, maximum=nyquist),
        period_s=t.float("period_s", d.period_s, positive=True, maximum=60.0),
        start_s=t.float("start_s", d.start_s, minimum=0.5, maximum=60.0),
        position_min_m=t.float("position_min_m", d.position_min_m, minimum=-1.0, maximum=1.0),
        position_max_m=t.float("position_max_m", d.position_max_m, minimum=-1.0, maximum=1.0),
        fit_s=t.float("fit_s", d.fit_s, minimum=0.2, maximum=60.0),
        validate_s=t.float("validate_s", d.validate_s, minimum=0.1, maximum=60.0),
        segment_s=t.float("segment_s", d.segment_s, minimum=0.05, maximum=60.0),
        unknown_mass=t.bool("unknown_mass", d.unknown_mass),
        prior=t.str("prior", d.prior),
    )
    t.done()
    if s.f_min_hz >= s.f_max_hz:
        raise t.error("f_min_hz", f"must be below f_max_hz ({s.f_max_hz:g})")
    if s.signal == "multisine" and s.period_s < 1.0 / s.f_min_hz - 1e-9:
        raise t.error("period_s", f"must be at least 1/f_min_hz = {1.0 / s.f_min_hz:g} s")
    if s.position_min_m >= s.position_max_m:
        raise t.error("position_min_m", "must be below position_max_m")
    if s.segment_s > s.fit_s:
        raise t.error("segment_s", f"must not exceed fit_s ({s.fit_s:g})")
    return s
