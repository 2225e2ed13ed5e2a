"""Fault injection: the kinds the emulator knows, their parameters, and when each is active.

A fault is an event {at_s, kind, duration_s, ...}: it becomes active when the emulator's clock
(plant time in lockstep, elapsed real time in real time) reaches at_s and stays active until
duration_s has passed, or until its `count` frames have been affected, or for ever when neither
is given. The same event type comes from a test (`Emulator.inject`) and from a rig profile's
`[[emulator.faults]]` tables, so both are validated here, once, with one-line messages that name
the source and the key: a misspelt fault in a TOML file must not silently inject nothing.

Kinds (every one takes at_s and duration_s; "counted" ones also take count = frames affected):
  drop_feedback (counted)        FEEDBACK not sent.
  delay_feedback (counted)       delay_s (0.5 ms): real time, sent delay_s later; lockstep,
                                 sent after the cycle's COMMAND (or before the next FEEDBACK).
  corrupt_crc (counted)          frames (["FEEDBACK"]; any of TX_FRAMES) sent with a bad CRC.
  freeze_sensor                  sensor (position | pressure_a | pressure_b) holds its reading.
  sensor_out_of_range            sensor reads value (default: the A/D's upper rail).
  load_force                     profile constant | step | sine | combined, see load_force_at.
  silent                         bus-off: nothing is sent (frames are still received).
  supply_loss                    pressure_Pa (0): the plant's supply Ps drops, restored at end.
  estop                          e-stop input open: EStop bit, 0 V, ESTOP latched.
  wrong_protocol_version         STATUS reports version (default the DBC's + 1).
  no_heartbeat (counted)         STATUS not sent.
  duplicate_feedback (counted)   each FEEDBACK sent twice.
  reorder_feedback (counted)     FEEDBACK k held back and sent after FEEDBACK k+1.
  disable_watchdog               the command watchdog does not trip (it does at the end if due).
  slow_feedback (counted)        latency_s (0.5 ms): the A/D samples latency_s after the SYNC
                                 and FEEDBACK goes out then (real time: the node sleeps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any


class EmulatorConfigError(ValueError):
    """An emulator setting or fault event is malformed; one line naming the source and key."""


# Parameter types: "number" (float, ints accepted), "int", "str", "names" (list of str).
_COMMON = {"duration_s": "number"}
_COUNTED = {"duration_s": "number", "count": "int"}
_SENSORS = ("position", "pressure_a", "pressure_b")

#: kind -> {parameter: type}; every kind also takes at_s (event time) in a schedule.
KINDS: dict[str, dict[str, str]] = {
    "drop_feedback": dict(_COUNTED),
    "delay_feedback": {**_COUNTED, "delay_s": "number"},
    "corrupt_crc": {**_COUNTED, "frames": "names"},
    "freeze_sensor": {**_COMMON, "sensor": "str"},
    "sensor_out_of_range": {**_COMMON, "sensor": "str", "value": "number"},
    "load_force": {
        **_COMMON, "profile": "str", "force_N": "number", "step_s": "number",
        "amplitude_N": "number", "frequency_hz": "number", "offset_N": "number",
    },
    "silent": dict(_COMMON),
    "supply_loss": {**_COMMON, "pressure_Pa": "number"},
    "estop": dict(_COMMON),
    "wrong_protocol_version": {**_COMMON, "version": "int"},
    "no_heartbeat": dict(_COUNTED),
    "duplicate_feedback": dict(_COUNTED),
    "reorder_feedback": dict(_COUNTED),
    "disable_watchdog": dict(_COMMON),
    "slow_feedback": {**_COUNTED, "latency_s": "number"},
}

#: Frames a corrupt_crc event may name (those the conditioner sends).
TX_FRAMES = ("FEEDBACK", "AUX", "STATUS", "DIAG", "CONFIG_REPLY")

_DEFAULTS: dict[str, dict[str, Any]] = {
    "delay_feedback": {"delay_s": 0.0005},
    "corrupt_crc": {"frames": ("FEEDBACK",)},
    "freeze_sensor": {"sensor": "position"},
    "sensor_out_of_range": {"sensor": "position"},
    "load_force": {
        "profile": "constant", "force_N": 0.0, "step_s": 0.0,
        "amplitude_N": 0.0, "frequency_hz": 0.0, "offset_N": 0.0,
    },
    "supply_loss": {"pressure_Pa": 0.0},
    "slow_feedback": {"latency_s": 0.0005},
}


@dataclass(frozen=True)
class FaultEvent:
    """One scheduled fault: kind, start time and its parameters (validated by `fault_event`)."""

    kind: str
    at_s: float = 0.0
    duration_s: float | None = None
    count: int | None = None
    params: dict[str, Any] = field(default_factory=dict)


def _typed(value: Any, kind: str, where: str) -> Any:
    if kind == "number":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise EmulatorConfigError(f"{where}: must be a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise EmulatorConfigError(f"{where}: must be finite, got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise EmulatorConfigError(f"{where}: must be an integer, got {type(value).__name__}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise EmulatorConfigError(f"{where}: must be a string, got {type(value).__name__}")
        return value
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise EmulatorConfigError(f"{where}: must be a list of frame names")
    return tuple(v.upper() for v in value)


def fault_event(table: dict[str, Any], source: str) -> FaultEvent:
    """Validate one event table ({kind, at_s, ...}) into a FaultEvent.

    source names where it came from (a file and table, or "inject") for the error message.
    """
    if not isinstance(table, dict):
        raise EmulatorConfigError(f"{source}: a fault must be a table with a kind")
    kind = table.get("kind")
    if not isinstance(kind, str) or kind not in KINDS:
        raise EmulatorConfigError(
            f"{source}: kind: unknown fault {kind!r} (known: {', '.join(KINDS)})")
    spec = KINDS[kind]
    where = f"{source}: {kind}"
    params = dict(_DEFAULTS.get(kind, {}))
    at_s, duration, count = 0.0, None, None
    for key, value in table.items():
        if key == "kind":
            continue
        if key == "at_s":
            at_s = _typed(value, "number", f"{where}: at_s")
            if at_s < 0.0:
                raise EmulatorConfigError(f"{where}: at_s: must be >= 0, got {at_s!r}")
            continue
        if key not in spec:
            raise EmulatorConfigError(
                f"{where}: {key}: unknown parameter (expected: at_s, {', '.join(spec)})")
        value = _typed(value, spec[key], f"{where}: {key}")
        if key == "duration_s":
            if value <= 0.0:
                raise EmulatorConfigError(f"{where}: duration_s: must be > 0, got {value!r}")
            duration = value
        elif key == "count":
            if value < 1:
                raise EmulatorConfigError(f"{where}: count: must be >= 1, got {value!r}")
            count = value
        else:
            params[key] = value
    _check_params(kind, params, where)
    return FaultEvent(kind, at_s, duration, count, params)


def _check_params(kind: str, params: dict[str, Any], where: str) -> None:
    sensor = params.get("sensor")
    if sensor is not None and sensor not in _SENSORS:
        raise EmulatorConfigError(
            f"{where}: sensor: unknown sensor {sensor!r} (known: {', '.join(_SENSORS)})")
    for frame in params.get("frames", ()):
        if frame not in TX_FRAMES:
            raise EmulatorConfigError(
                f"{where}: frames: {frame!r} is not sent by the conditioner "
                f"(known: {', '.join(TX_FRAMES)})")
    profile = params.get("profile")
    if profile is not None and profile not in ("constant", "step", "sine", "combined"):
        raise EmulatorConfigError(
            f"{where}: profile: unknown profile {profile!r} "
            "(known: constant, step, sine, combined)")
    for key in ("delay_s", "latency_s", "pressure_Pa", "step_s", "frequency_hz"):
        if key in params and params[key] < 0.0:
            raise EmulatorConfigError(f"{where}: {key}: must be >= 0, got {params[key]!r}")
    if "version" in params and not 0 <= params["version"] <= 255:
        raise EmulatorConfigError(f"{where}: version: must be in 0..255")


class ActiveFault:
    """A fault in effect: when it ends, how many frames it may still affect, its parameters."""

    __slots__ = ("end", "event", "params", "remaining", "start", "value")

    def __init__(self, event: FaultEvent, start: float) -> None:
        self.event = event
        self.start = start
        self.end = start + event.duration_s if event.duration_s is not None else math.inf
        self.remaining = event.count
        self.params = event.params
        self.value: tuple[float, float, float] | None = None  # readings a frozen sensor holds

    def use(self) -> None:
        """One frame was affected; a counted fault with none left ends."""
        if self.remaining is not None:
            self.remaining -= 1

    @property
    def spent(self) -> bool:
        return self.remaining is not None and self.remaining <= 0


def load_force_at(params: dict[str, Any], start: float, t: float) -> float:
    """The load force profile f(t) [N] of a load_force fault that started at `start`.

    constant: force_N + offset_N; step: offset_N before start + step_s, then offset_N + force_N;
    sine: offset_N + amplitude_N·sin(2π·frequency_hz·(t − start));
    combined: the sine plus the step (the paper's Fig. 7 disturbance).
    """
    profile = params["profile"]
    tau = t - start
    force = params["offset_N"]
    if profile in ("sine", "combined"):
        force += params["amplitude_N"] * math.sin(2.0 * math.pi * params["frequency_hz"] * tau)
        if profile == "sine":
            return force
    if profile in ("step", "combined") and tau < params["step_s"] - 1e-9:  # float sums of T
        return force
    return force + params["force_N"]
