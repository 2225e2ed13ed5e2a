"""Rig profiles and experiments: what the operator edits, read strictly into typed settings.

A rig profile (hil/rigs/*.toml) says which bus, which conditioner, what the cycle's budgets and
the safety limits are, and — for a simulated rig — how to emulate the plant. An experiment
(hil/experiments/*.toml) says which controller tracks which reference for how long. Both are
validated completely before anything is sent to the bus.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from rig.checks import check_bus_options, check_rig
from rig.errors import ConfigError
from rig.host.oscillation import RANGES as OSCILLATION_RANGES
from rig.host.oscillation import OscillationParams
from rig.plant.loader import plant_reference
from rig.schema import (
    NAME_MAX,
    count,
    flag,
    integer,
    limit,
    name,
    number,
    path,
    positive,
    register,
    section,
    text,
)
from rig.tomlschema import Table, file_relative, read_toml

U_MAX = 24.0
POLICIES = ("skip", "catch-up", "stop")
ACTIONS = ("indicate", "stop")


@dataclass(frozen=True)
class BusSettings:
    interface: str = "virtual"
    channel: str = "rig-sim"
    bitrate: int = 1_000_000
    options: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        return f"{self.interface}:{self.channel}"


@dataclass(frozen=True)
class CycleSettings:
    period_s: float = 1e-3
    feedback_deadline_s: float = 4e-4
    command_deadline_s: float = 6e-4
    policy: str = "skip"
    max_consecutive_misses: int = 20
    max_misses_per_s: int = 100
    spin_s: float = 2e-4
    lockstep_timeout_s: float = 2.0
    preroll_s: float = 0.3


@dataclass(frozen=True)
class RealtimeSettings:
    enabled: bool = False
    priority: int = 80
    cpu: int = -1
    lock_memory: bool = False
    freeze_gc: bool = True


@dataclass(frozen=True)
class Limit:
    value: float
    action: str


@dataclass(frozen=True)
class OscillationLimit(Limit):
    """[limits] oscillation: `value` is the detector's threshold [m rms] (rig.host.oscillation)."""

    highpass_hz: float = OscillationParams.highpass_hz
    window_s: float = OscillationParams.window_s
    allowance: float = OscillationParams.allowance
    hold_s: float = OscillationParams.hold_s
    slow_highpass_hz: float = OscillationParams.slow_highpass_hz

    def params(self) -> OscillationParams:
        return OscillationParams(self.value, self.highpass_hz, self.window_s, self.allowance,
                                 self.hold_s, self.slow_highpass_hz)


@dataclass(frozen=True)
class LimitSettings:
    position_min_m: Limit = Limit(-0.12, "stop")
    position_max_m: Limit = Limit(0.12, "stop")
    pressure_max_pa: Limit = Limit(2.5e7, "stop")
    tracking_error_max_m: Limit = Limit(0.03, "stop")
    feedback_missing_max: Limit = Limit(20, "stop")
    saturation_max_s: Limit = Limit(1.0, "stop")
    # The valve slammed from one rail to the other more often than this (per second, counted
    # over rig.host.safety.CHATTER_WINDOW_S): a chatter too fast for the piston to follow.
    chatter_max_hz: Limit = Limit(50.0, "stop")
    supply_min_pa: Limit = Limit(0.0, "indicate")
    # A live 16-bit channel with sensor noise never repeats its code this long while enabled;
    # a piston held perfectly still on a very clean A/D might, hence "indicate" by default.
    sensor_frozen_s: Limit = Limit(0.25, "indicate")
    # A sustained limit cycle: the piston oscillating beyond what the reference asks for.
    oscillation: OscillationLimit = OscillationLimit(OscillationParams.threshold_m, "stop")
    u_max_v: float = U_MAX


@dataclass(frozen=True)
class ConditionerSettings:
    # None: the version of the host's DBC (its ProtocolVersion attribute); a number here must
    # equal it (Run refuses the profile otherwise).
    protocol_version: int | None = None
    firmware_min: tuple[int, int] = (1, 0)
    heartbeat_timeout_s: float = 0.35


@dataclass(frozen=True)
class RigProfile:
    name: str
    source: Path | None
    bus: BusSettings
    cycle: CycleSettings
    realtime: RealtimeSettings
    limits: LimitSettings
    conditioner: ConditionerSettings
    model_plant: str = "paper"
    calibration_file: Path | None = None
    emulator: dict[str, Any] | None = None
    # [protocol] dbc: the host's frame contract (None: the DBC shipped with rig).
    dbc_file: Path | None = None
    # [record] blf: the recorder also writes the raw frames as Vector BLF (compressed).
    record_blf: bool = False

    @property
    def emulated(self) -> bool:
        """The emulator runs inside `rig run`: only on python-can's in-process virtual bus.

        On any other bus the [emulator] table configures `rig emulate`, a separate node.
        """
        return self.emulator is not None and self.bus.interface == "virtual"


_RIG = register("rig", section(
    name("name", "the rig's name (part of run folder names)", default=None),
))
_BUS = register("rig.bus", section(
    text("interface", "python-can interface", default=BusSettings.interface),
    text("channel", "python-can channel", default=BusSettings.channel),
    integer("bitrate", 10_000, 1_000_000, "bit/s", default=BusSettings.bitrate),
))
_CYCLE = register("rig.cycle", section(
    number("period_s", "s", 1e-4, 0.1, "the host's cycle period", default=1e-3),
    positive("feedback_deadline_s", "s", 0.1, "FEEDBACK later than this is missing",
             default=CycleSettings.feedback_deadline_s),
    positive("command_deadline_s", "s", 0.1, "COMMAND later than this is late",
             default=CycleSettings.command_deadline_s),
    text("policy", "overrun policy", default="skip", choices=POLICIES),
    integer("max_consecutive_misses", 1, 100_000, "misses in a row before a stop", default=20),
    integer("max_misses_per_s", 1, 100_000, "misses in one second before a stop", default=100),
    number("spin_s", "s", 0.0, 0.05, "busy-wait before each tick", default=2e-4),
    positive("lockstep_timeout_s", "s", 60.0, "lockstep wait per SYNC over a bus", default=2.0),
    number("preroll_s", "s", 0.0, 10.0, "disabled cycles before enabling", default=0.3),
))
_REALTIME = register("rig.realtime", section(
    flag("enabled", "SCHED_FIFO and the rest in real time", default=False),
    integer("priority", 1, 99, "SCHED_FIFO priority", default=80),
    integer("cpu", -1, 1023, "CPU to pin to (-1: none)", default=-1),
    flag("lock_memory", "mlockall", default=False),
    flag("freeze_gc", "gc.freeze before the cycles", default=True),
))
_LIMITS = register("rig.limits", section(
    limit("position_min_m", "m", -1.0, 1.0, "lower soft limit (inside the plant's stroke)"),
    limit("position_max_m", "m", -1.0, 1.0, "upper soft limit (inside the plant's stroke)"),
    limit("pressure_max_pa", "Pa", 0.0, 1e8, "chamber pressure (within the sensor's range)",
          above=True),
    limit("tracking_error_max_m", "m", 0.0, 1.0, "|xd − y| (within the stroke)", above=True),
    count("feedback_missing_max", "periods", 1, 100_000, "periods in a row without FEEDBACK"),
    limit("saturation_max_s", "s", 0.0, 100.0, "valve held at ±u_max this long", above=True),
    limit("chatter_max_hz", "1/s", 0.0, 1000.0, "valve reversals from one rail to the other",
          above=True),
    limit("supply_min_pa", "Pa", 0.0, 1e8, "supply pressure (within the sensor and Ps)"),
    limit("sensor_frozen_s", "s", 0.0, 60.0, "a channel repeating its exact code", above=True),
    positive("u_max_v", "V", U_MAX, "valve voltage limit", default=U_MAX),
))
_OSC_DOC = {
    "highpass_hz": ("Hz", "the detector's high-pass: the band above the reference's"),
    "window_s": ("s", "time constant of the power estimates"),
    "allowance": ("", "how much of the reference's own high-band motion is allowed"),
    "hold_s": ("s", "how long the statistic must stay above the threshold"),
    "slow_highpass_hz": ("Hz", "the slow band's high-pass (below highpass_hz): slow limit cycles"),
}
_OSCILLATION = register("rig.limits.oscillation", section(
    number("value", "m", *OSCILLATION_RANGES["threshold_m"],
           "threshold: the piston's motion beyond the reference's, rms",
           default=OscillationParams.threshold_m),
    text("action", "what a trip does", default="stop", choices=ACTIONS),
    *(number(key, unit, *OSCILLATION_RANGES[key], doc, default=getattr(OscillationParams, key))
      for key, (unit, doc) in _OSC_DOC.items()),
))
_CONDITIONER = register("rig.conditioner", section(
    integer("protocol_version", 0, 255, "must equal the host DBC's ProtocolVersion",
            default=None),
    text("firmware_min", "oldest firmware accepted, MAJOR.MINOR", default="1.0"),
    positive("heartbeat_timeout_s", "s", 10.0, "STATUS older than this is a stop "
             "(STATUS comes every 100 ms)", default=0.35),
))
_MODEL = register("rig.model", section(
    text("plant", "the host's plant model: 'paper', 'bench' or a TOML path", default="paper"),
))
_PROTOCOL = register("rig.protocol", section(
    path("dbc", "the host's frame contract, a DBC (default: the one shipped with rig)"),
))
_RECORD = register("rig.record", section(
    flag("blf", "also record the raw frames as Vector BLF (compressed), beside frames.log",
         default=False),
))
_CALIBRATION = register("rig.calibration", section(
    path("file", "sensor zero offsets written by `rig calibrate`"),
))
# STATUS comes every 100 ms: a heartbeat timeout must wait for more than one of them.
STATUS_PERIOD_S = 0.1
# A frozen-sensor limit shorter than this many cycles trips on a still piston's A/D code.
FROZEN_MIN_CYCLES = 10
_LIMIT_KEYS = ("position_min_m", "position_max_m", "pressure_max_pa", "tracking_error_max_m",
               "feedback_missing_max", "saturation_max_s", "chatter_max_hz", "supply_min_pa",
               "sensor_frozen_s")


def _limit(t: Table, key: str, default: Limit) -> Limit:
    if not t.has(key):
        t.raw(key)
        return default
    value, action = t.field(_LIMITS[key])
    return Limit(float(value), action or default.action)


def _oscillation(t: Table) -> OscillationLimit:
    """`oscillation = 0.0035` (the threshold, m rms) or a table of value, action and the
    detector's parameters, each read through its schema field."""
    key = "oscillation"
    default = LimitSettings.oscillation
    if not t.has(key):
        t.raw(key)
        return default
    raw = t.raw(key)
    if not isinstance(raw, dict):
        return OscillationLimit(_OSCILLATION["value"].check(raw, t.where(key)), default.action)
    sub = Table(raw, t.source, f"{t.prefix}.{key}")
    values = sub.fields(_OSCILLATION)
    sub.done()
    limit = OscillationLimit(**values)
    if limit.slow_highpass_hz >= limit.highpass_hz:
        if sub.has("slow_highpass_hz"):
            raise sub.error("slow_highpass_hz", f"{limit.slow_highpass_hz:g} Hz must be below "
                            f"highpass_hz ({limit.highpass_hz:g} Hz)")
        raise sub.error("highpass_hz", f"{limit.highpass_hz:g} Hz must be above the slow "
                        f"band's slow_highpass_hz ({limit.slow_highpass_hz:g} Hz by default)")
    return limit


def _bus(top: Table) -> BusSettings:
    b = top.table("bus")
    if b is None:
        return BusSettings()
    values = b.fields(_BUS)
    options = b.raw("options", {})
    if not isinstance(options, dict):
        raise b.error("options", "expected a table of python-can keyword arguments")
    check_bus_options(values["interface"], options, b)
    b.done()
    return BusSettings(options=dict(options), **values)


def _cycle(top: Table) -> CycleSettings:
    c = top.table("cycle")
    if c is None:
        return CycleSettings()
    cycle = CycleSettings(**c.fields(_CYCLE))
    period = cycle.period_s
    for key in ("feedback_deadline_s", "command_deadline_s"):
        if getattr(cycle, key) > period:
            raise c.error(key, f"{getattr(cycle, key):g} s is beyond period_s ({period:g} s)")
    if cycle.feedback_deadline_s > cycle.command_deadline_s:
        raise c.error("feedback_deadline_s", "must not be after command_deadline_s")
    if cycle.spin_s > period / 2:
        raise c.error("spin_s", f"{cycle.spin_s:g} s is more than half of period_s")
    c.done()
    return cycle


def _limits(top: Table, period: float) -> LimitSettings:
    lt = top.table("limits")
    if lt is None:
        return LimitSettings()
    defaults = LimitSettings()
    limits = LimitSettings(
        **{key: _limit(lt, key, getattr(defaults, key)) for key in _LIMIT_KEYS},
        oscillation=_oscillation(lt),
        u_max_v=lt.field(_LIMITS["u_max_v"]),
    )
    if limits.position_min_m.value >= limits.position_max_m.value:
        raise lt.error("position_min_m", "must be below position_max_m")
    if limits.saturation_max_s.value < period:
        raise lt.error("saturation_max_s", f"{limits.saturation_max_s.value:g} s is shorter "
                       f"than one period ({period:g} s)")
    if limits.chatter_max_hz.value * period >= 1.0:
        raise lt.error("chatter_max_hz", f"{limits.chatter_max_hz.value:g}/s is not below one "
                       f"reversal per period ({1.0 / period:g}/s): it could never trip")
    frozen_min = FROZEN_MIN_CYCLES * period
    if limits.sensor_frozen_s.value < frozen_min:
        raise lt.error("sensor_frozen_s", f"{limits.sensor_frozen_s.value:g} s is shorter than "
                       f"{FROZEN_MIN_CYCLES} periods ({frozen_min:g} s)")
    lt.done()
    return limits


def _conditioner(top: Table) -> ConditionerSettings:
    cd = top.table("conditioner")
    if cd is None:
        return ConditionerSettings()
    values = cd.fields(_CONDITIONER)
    fw = values.pop("firmware_min")
    try:
        major, minor = (int(x) for x in fw.split("."))
    except ValueError:
        raise cd.error("firmware_min", f"expected MAJOR.MINOR, got {fw!r}") from None
    if not (0 <= major <= 15 and 0 <= minor <= 15):
        raise cd.error("firmware_min", f"{fw!r}: MAJOR and MINOR are 0..15 (4 bits in STATUS)")
    if values["heartbeat_timeout_s"] <= STATUS_PERIOD_S:
        raise cd.error("heartbeat_timeout_s", f"{values['heartbeat_timeout_s']:g} s is not "
                       f"longer than the STATUS period ({STATUS_PERIOD_S:g} s)")
    cd.done()
    return ConditionerSettings(firmware_min=(major, minor), **values)


def parse_rig(data: dict[str, Any], source: str, path: Path | None = None) -> RigProfile:
    """Build a RigProfile from a parsed TOML document (single fields checked; `check_rig`
    does the cross-checks against the plant)."""
    top = Table(data, source)
    rig_name = top.field(_RIG["name"]) or _sanitised(path.stem if path else "rig")
    bus = _bus(top)
    cycle = _cycle(top)
    realtime = RealtimeSettings()
    if (r := top.table("realtime")) is not None:
        realtime = RealtimeSettings(**r.fields(_REALTIME))
        r.done()
    limits = _limits(top, cycle.period_s)
    if limits.oscillation.highpass_hz * cycle.period_s >= 0.25:  # the filter's own bound
        raise top.error("limits.oscillation.highpass_hz",
                        f"must be below {0.25 / cycle.period_s:g} Hz for a {cycle.period_s:g} s "
                        f"cycle, got {limits.oscillation.highpass_hz!r}")
    conditioner = _conditioner(top)
    model_plant = "paper"
    if (m := top.table("model")) is not None:
        model_plant = plant_reference(m.field(_MODEL["plant"]), path)
        m.done()
    record_blf = False
    if (rec := top.table("record")) is not None:
        record_blf = rec.field(_RECORD["blf"])
        rec.done()
    calibration = None
    if (cal := top.table("calibration")) is not None:
        calibration = file_relative(path, cal.field(_CALIBRATION["file"]))
        cal.done()
    dbc_file = None
    if (pr := top.table("protocol")) is not None:
        dbc_file = file_relative(path, pr.field(_PROTOCOL["dbc"]))
        if not dbc_file.exists():
            raise pr.error("dbc", f"{dbc_file}: no such file")
        pr.done()
    emulator = top.raw("emulator")
    if emulator is not None and not isinstance(emulator, dict):
        raise top.error("emulator", "expected a table")
    if emulator is not None:
        from rig.emulator.config import emulator_paths  # an emulated rig loads the emulator

        emulator = emulator_paths(emulator, path, source)
    top.done()
    return RigProfile(
        name=rig_name, source=path, bus=bus, cycle=cycle, realtime=realtime, limits=limits,
        conditioner=conditioner, model_plant=model_plant, calibration_file=calibration,
        emulator=emulator, dbc_file=dbc_file, record_blf=record_blf,
    )


def embedded_rig_path() -> Path:
    """The embedded simulated rig's profile, shipped inside the package."""
    return Path(str(resources.files("rig") / "data" / "rigs" / "sim.toml"))


def load_rig(path: str | Path | None, calibration: str | Path | None = None) -> RigProfile:
    """Load a rig profile; None is the embedded simulated rig (virtual bus, emulator in-process).

    `calibration` (the commands' --calibration) names the calibration file instead of the
    profile's [calibration] file: how `rig calibrate` is rehearsed on the simulated rig, whose
    profile lives inside the installed package, with the file in the operator's own folder.
    """
    p = Path(path) if path is not None else embedded_rig_path()
    rig = parse_rig(read_toml(p), str(p), p)
    if calibration is not None:
        rig = replace(rig, calibration_file=Path(calibration).expanduser().absolute())
    check_rig(rig)
    return rig


@dataclass(frozen=True)
class Experiment:
    name: str
    source: Path | None
    duration_s: float
    controller: str
    gain_set: str
    gains: dict[str, float]
    trajectory: dict[str, Any]
    observer: str
    observer_bandwidth_hz: float
    metrics_start_s: float
    disturbance: dict[str, Any] | None
    lockstep: bool | None


CONTROLLERS = ("absmc", "smc", "pid")
_EXPERIMENT = register("experiment", section(
    name("name", "the experiment's name (part of run folder names)", default=None),
    positive("duration_s", "s", 86400.0, "enabled time", default=10.0),
    flag("lockstep", "plant time advanced per cycle", default=None),
))
_CONTROLLER = register("experiment.controller", section(
    text("name", "controller", default="absmc", choices=CONTROLLERS),
    text("gain_set", "shipped gain set ('paper', 'bench') or a TOML path (from this file's "
         "folder)", default="bench"),
))
_OBSERVER = register("experiment.observer", section(
    text("kind", "state estimator", default="observer", choices=("observer", "ideal")),
    positive("bandwidth_hz", "Hz", 500.0, "observer bandwidth", default=40.0),
))
_METRICS = register("experiment.metrics", section(
    number("start_s", "s", 0.0, 86400.0, "start of the scoring window", default=0.0),
))
# What an experiment file must say at least: which reference to follow.
EXPERIMENT_MINIMUM = "an experiment names at least its reference: [trajectory] kind = \"sine\""


def _sanitised(text_: str) -> str:
    """A default name from a file name: only the characters a folder name may have."""
    clean = re.sub(r"[^A-Za-z0-9._-]+", "-", text_).lstrip(".-") or "run"
    return clean[:NAME_MAX]


def _controller(top: Table, source: str) -> tuple[str, str, dict[str, Any]]:
    c = top.table("controller")
    if c is None:
        return "absmc", "bench", {}
    values = c.fields(_CONTROLLER)
    gain_set = values["gain_set"]
    raw_gains = c.raw("gains", {})
    g = Table(raw_gains, source, "controller.gains")
    gains = {key: g.raw(key) for key in raw_gains}  # checked by the gain schema (gains.py)
    g.done()
    c.done()
    return values["name"], gain_set, gains


def parse_experiment(data: dict[str, Any], source: str, path: Path | None = None) -> Experiment:
    if "identify" in data:  # rig identify reads that table and hands the rest here
        raise ConfigError(f"{source}: identify: an identification experiment: run it with "
                          f"`rig identify {source}`")
    top = Table(data, source)
    values = top.fields(_EXPERIMENT)
    exp_name = values["name"] or _sanitised(path.stem if path else "sine")
    duration = values["duration_s"]
    from rig.control.gains import is_gain_file

    controller, gain_set, gains = _controller(top, source)
    if is_gain_file(gain_set):  # a path in a file is the file's, as a rig profile's are
        gain_set = str(file_relative(path, gain_set))
    trajectory: dict[str, Any] = {"kind": "sine", "amplitude_m": 0.06, "frequency_hz": 1.0}
    if (t := top.table("trajectory")) is not None:
        trajectory = dict(t.data)
        t.str("kind")
        for key in trajectory:
            t.raw(key)  # checked by the reference schema (trajectory/factory.py)
        t.done()
    observer, bandwidth = "observer", 40.0
    if (o := top.table("observer")) is not None:
        observer, bandwidth = o.fields(_OBSERVER).values()
        o.done()
    metrics_start = 0.0
    if (m := top.table("metrics")) is not None:
        metrics_start = m.field(_METRICS["start_s"])
        m.done()
    if metrics_start >= duration:
        raise top.error("metrics.start_s", f"{metrics_start} s is not before duration_s")
    disturbance = top.raw("disturbance")
    if disturbance is not None and not isinstance(disturbance, dict):
        raise top.error("disturbance", "expected a table of load-force parameters")
    top.done()
    if path is not None and "trajectory" not in data:
        raise top.error("trajectory", f"missing table ({EXPERIMENT_MINIMUM})")
    return Experiment(
        name=exp_name, source=path, duration_s=duration, controller=controller,
        gain_set=gain_set, gains=gains, trajectory=trajectory, observer=observer,
        observer_bandwidth_hz=bandwidth, metrics_start_s=metrics_start,
        disturbance=disturbance, lockstep=values["lockstep"],
    )


def load_experiment(path: str | Path | None) -> Experiment:
    """Load an experiment; None is the paper's sine (60 mm, 1 Hz) with ABSMC for 10 s."""
    if path is None:
        return parse_experiment({"name": "sine"}, "<default experiment>")
    p = Path(path)
    return parse_experiment(read_toml(p), str(p), p)
