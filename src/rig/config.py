"""Rig profiles and experiments: what the operator edits, read strictly into typed settings.

A rig profile (hil/rigs/*.toml) says which bus, which conditioner, what the cycle's budgets and
the safety limits are, and — for a simulated rig — how to emulate the plant. An experiment
(hil/experiments/*.toml) says which controller tracks which reference for how long. Both are
validated completely before anything is sent to the bus.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from rig.oscillation import RANGES as OSCILLATION_RANGES
from rig.oscillation import OscillationParams
from rig.tomlschema import Table, read_toml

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
    """[limits] oscillation: `value` is the detector's threshold [m rms] (rig.oscillation)."""

    highpass_hz: float = OscillationParams.highpass_hz
    window_s: float = OscillationParams.window_s
    allowance: float = OscillationParams.allowance
    hold_s: float = OscillationParams.hold_s

    def params(self) -> OscillationParams:
        return OscillationParams(self.value, self.highpass_hz, self.window_s, self.allowance,
                                 self.hold_s)


@dataclass(frozen=True)
class LimitSettings:
    position_min_m: Limit = Limit(-0.12, "stop")
    position_max_m: Limit = Limit(0.12, "stop")
    pressure_max_pa: Limit = Limit(2.5e7, "stop")
    tracking_error_max_m: Limit = Limit(0.03, "stop")
    feedback_missing_max: Limit = Limit(20, "stop")
    saturation_max_s: Limit = Limit(1.0, "stop")
    supply_min_pa: Limit = Limit(0.0, "indicate")
    # A live 16-bit channel with sensor noise never repeats its code this long while enabled;
    # a piston held perfectly still on a very clean A/D might, hence "indicate" by default.
    sensor_frozen_s: Limit = Limit(0.25, "indicate")
    # A sustained limit cycle: the piston oscillating beyond what the reference asks for.
    oscillation: OscillationLimit = OscillationLimit(OscillationParams.threshold_m, "stop")
    u_max_v: float = U_MAX


@dataclass(frozen=True)
class ConditionerSettings:
    protocol_version: int = 1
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

    @property
    def emulated(self) -> bool:
        """The emulator runs inside `rig run`: only on python-can's in-process virtual bus.

        On any other bus the [emulator] table configures `rig emulate`, a separate node.
        """
        return self.emulator is not None and self.bus.interface == "virtual"


def _limit(t: Table, key: str, default: Limit) -> Limit:
    if not t.has(key):
        return default
    value = t.raw(key)
    if isinstance(value, dict):
        sub = Table(value, t.source, f"{t.prefix}.{key}")
        limit = Limit(sub.float("value"), sub.str("action", default.action, ACTIONS))
        sub.done()
        return limit
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise t.error(key, f"expected a number or {{value, action}}, got {value!r}")
    return Limit(float(value), default.action)


def _oscillation(t: Table) -> OscillationLimit:
    """`oscillation = 0.002` (the threshold, m rms) or a table of value, action and the
    detector's parameters; each finite and inside rig.oscillation.RANGES."""
    key = "oscillation"
    default = LimitSettings.oscillation
    if not t.has(key):
        return default
    low, high = OSCILLATION_RANGES["threshold_m"]
    if not isinstance(t.raw(key), dict):
        return OscillationLimit(t.float(key, minimum=low, maximum=high), default.action)
    sub = Table(t.raw(key), t.source, f"{t.prefix}.{key}")
    params = {name: sub.float(name, getattr(default, name), minimum=lo, maximum=hi)
              for name, (lo, hi) in OSCILLATION_RANGES.items() if name != "threshold_m"}
    limit = OscillationLimit(sub.float("value", default.value, minimum=low, maximum=high),
                             sub.str("action", default.action, ACTIONS), **params)
    sub.done()
    return limit


def _relative(base: Path | None, value: str) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() or base is None else (base.parent / p)


def parse_rig(data: dict[str, Any], source: str, path: Path | None = None) -> RigProfile:
    """Build a RigProfile from a parsed TOML document."""
    top = Table(data, source)
    name = top.str("name", path.stem if path else "rig")
    bus = BusSettings()
    if (b := top.table("bus")) is not None:
        options = b.raw("options", {})
        if not isinstance(options, dict):
            raise b.error("options", "expected a table of python-can keyword arguments")
        bus = BusSettings(
            interface=b.str("interface", bus.interface),
            channel=b.str("channel", bus.channel),
            bitrate=b.int("bitrate", bus.bitrate, minimum=10_000, maximum=1_000_000),
            options=dict(options),
        )
        b.done()
    cycle = CycleSettings()
    if (c := top.table("cycle")) is not None:
        period = c.float("period_s", cycle.period_s, minimum=1e-4, maximum=0.1)
        cycle = CycleSettings(
            period_s=period,
            feedback_deadline_s=c.float("feedback_deadline_s", cycle.feedback_deadline_s,
                                        positive=True, maximum=period),
            command_deadline_s=c.float("command_deadline_s", cycle.command_deadline_s,
                                       positive=True, maximum=period),
            policy=c.str("policy", cycle.policy, POLICIES),
            max_consecutive_misses=c.int("max_consecutive_misses", cycle.max_consecutive_misses,
                                         minimum=1),
            max_misses_per_s=c.int("max_misses_per_s", cycle.max_misses_per_s, minimum=1),
            spin_s=c.float("spin_s", cycle.spin_s, minimum=0.0, maximum=period / 2),
            lockstep_timeout_s=c.float("lockstep_timeout_s", cycle.lockstep_timeout_s,
                                       positive=True),
            preroll_s=c.float("preroll_s", cycle.preroll_s, minimum=0.0, maximum=10.0),
        )
        if cycle.feedback_deadline_s > cycle.command_deadline_s:
            raise c.error("feedback_deadline_s", "must not be after command_deadline_s")
        c.done()
    realtime = RealtimeSettings()
    if (r := top.table("realtime")) is not None:
        realtime = RealtimeSettings(
            enabled=r.bool("enabled", realtime.enabled),
            priority=r.int("priority", realtime.priority, minimum=1, maximum=99),
            cpu=r.int("cpu", realtime.cpu, minimum=-1),
            lock_memory=r.bool("lock_memory", realtime.lock_memory),
            freeze_gc=r.bool("freeze_gc", realtime.freeze_gc),
        )
        r.done()
    limits = LimitSettings()
    if (lt := top.table("limits")) is not None:
        u_max = lt.float("u_max_v", limits.u_max_v, positive=True)
        if u_max > U_MAX:
            raise lt.error("u_max_v", f"{u_max} V is beyond the valve's ±{U_MAX:g} V")
        limits = LimitSettings(
            **{
                key: _limit(lt, key, getattr(limits, key))
                for key in (
                    "position_min_m", "position_max_m", "pressure_max_pa",
                    "tracking_error_max_m", "feedback_missing_max", "saturation_max_s",
                    "supply_min_pa", "sensor_frozen_s",
                )
            },
            oscillation=_oscillation(lt),
            u_max_v=u_max,
        )
        if limits.position_min_m.value >= limits.position_max_m.value:
            raise lt.error("position_min_m", "must be below position_max_m")
        lt.done()
    if limits.oscillation.highpass_hz * cycle.period_s >= 0.25:  # the filter's own bound
        raise top.error("limits.oscillation.highpass_hz",
                        f"must be below {0.25 / cycle.period_s:g} Hz for a {cycle.period_s:g} s "
                        f"cycle, got {limits.oscillation.highpass_hz!r}")
    conditioner = ConditionerSettings()
    if (cd := top.table("conditioner")) is not None:
        fw = cd.str("firmware_min", "1.0")
        try:
            major, minor = (int(x) for x in fw.split("."))
        except ValueError:
            raise cd.error("firmware_min", f"expected MAJOR.MINOR, got {fw!r}") from None
        conditioner = ConditionerSettings(
            protocol_version=cd.int("protocol_version", conditioner.protocol_version, minimum=0),
            firmware_min=(major, minor),
            heartbeat_timeout_s=cd.float("heartbeat_timeout_s", conditioner.heartbeat_timeout_s,
                                         positive=True),
        )
        cd.done()
    model_plant = "paper"
    if (m := top.table("model")) is not None:
        model_plant = m.str("plant", model_plant)
        if model_plant not in ("paper", "bench"):
            model_plant = str(_relative(path, model_plant))
        m.done()
    calibration = None
    if (cal := top.table("calibration")) is not None:
        calibration = _relative(path, cal.str("file"))
        cal.done()
    emulator = top.raw("emulator")
    if emulator is not None and not isinstance(emulator, dict):
        raise top.error("emulator", "expected a table")
    top.done()
    return RigProfile(
        name=name, source=path, bus=bus, cycle=cycle, realtime=realtime, limits=limits,
        conditioner=conditioner, model_plant=model_plant, calibration_file=calibration,
        emulator=emulator,
    )


def embedded_rig_path() -> Path:
    """The embedded simulated rig's profile, shipped inside the package."""
    return Path(str(resources.files("rig") / "data" / "rigs" / "sim.toml"))


def load_rig(path: str | Path | None) -> RigProfile:
    """Load a rig profile; None is the embedded simulated rig (virtual bus, emulator in-process)."""
    p = Path(path) if path is not None else embedded_rig_path()
    return parse_rig(read_toml(p), str(p), p)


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


def parse_experiment(data: dict[str, Any], source: str, path: Path | None = None) -> Experiment:
    top = Table(data, source)
    name = top.str("name", path.stem if path else "sine")
    duration = top.float("duration_s", 10.0, positive=True, maximum=86400.0)
    lockstep = top.bool("lockstep", None)
    controller, gain_set, gains = "absmc", "bench", {}
    if (c := top.table("controller")) is not None:
        controller = c.str("name", controller, CONTROLLERS)
        gain_set = c.str("gain_set", gain_set)
        raw_gains = c.raw("gains", {})
        g = Table(raw_gains, source, "controller.gains")
        gains = {key: g.float(key) for key in raw_gains}
        g.done()
        c.done()
    trajectory: dict[str, Any] = {"kind": "sine", "amplitude_m": 0.06, "frequency_hz": 1.0}
    if (t := top.table("trajectory")) is not None:
        trajectory = dict(t.data)
        t.str("kind")
        for key in trajectory:
            t.raw(key)
        t.done()
    observer, bandwidth = "observer", 40.0
    if (o := top.table("observer")) is not None:
        observer = o.str("kind", observer, ("observer", "ideal"))
        bandwidth = o.float("bandwidth_hz", bandwidth, positive=True, maximum=500.0)
        o.done()
    metrics_start = 0.0
    if (m := top.table("metrics")) is not None:
        metrics_start = m.float("start_s", metrics_start, minimum=0.0)
        m.done()
    if metrics_start >= duration:
        raise top.error("metrics.start_s", f"{metrics_start} s is not before duration_s")
    disturbance = top.raw("disturbance")
    if disturbance is not None and not isinstance(disturbance, dict):
        raise top.error("disturbance", "expected a table of load-force parameters")
    top.done()
    return Experiment(
        name=name, source=path, duration_s=duration, controller=controller, gain_set=gain_set,
        gains=gains, trajectory=trajectory, observer=observer,
        observer_bandwidth_hz=bandwidth, metrics_start_s=metrics_start,
        disturbance=disturbance, lockstep=lockstep,
    )


def load_experiment(path: str | Path | None) -> Experiment:
    """Load an experiment; None is the paper's sine (60 mm, 1 Hz) with ABSMC for 10 s."""
    if path is None:
        return parse_experiment({"name": "sine"}, "<default experiment>")
    p = Path(path)
    return parse_experiment(read_toml(p), str(p), p)
