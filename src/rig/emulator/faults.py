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

from rig.errors import ConfigError
from rig.schema import Field, integer, number, positive, register, section, text


class EmulatorConfigError(ConfigError, ValueError):
    """An emulator setting or fault event is malformed; one line naming the source and key."""


_SENSORS = ("position", "pressure_a", "pressure_b")
#: Frames a corrupt_crc event may name (those the conditioner sends).
TX_FRAMES = ("FEEDBACK", "AUX", "STATUS", "DIAG", "CONFIG_REPLY")
_DAY = 86400.0
_DURATION = positive("duration_s", "s", _DAY, "how long the fault lasts")
_COUNT = integer("count", 1, 10**6, "frames affected")
AT_S = register("fault", section(number("at_s", "s", 0.0, _DAY, "when the fault starts")))
_COMMON = section(_DURATION)
_COUNTED = section(_DURATION, _COUNT)
_FORCE = 1e6  # N: far beyond any load cell; the disturbance check holds it to the AUX range

#: kind -> {parameter: Field}; every kind also takes at_s (event time) in a schedule.
KINDS: dict[str, dict[str, Field]] = {
    "drop_feedback": dict(_COUNTED),
    "delay_feedback": {**_COUNTED, **section(
        number("delay_s", "s", 0.0, 1.0, "FEEDBACK sent this much later"))},
    "corrupt_crc": {**_COUNTED, **section(
        Field("frames", "names", doc="frames sent with a bad CRC", choices=TX_FRAMES))},
    "freeze_sensor": {**_COMMON, **section(text("sensor", "channel", choices=_SENSORS))},
    "sensor_out_of_range": {**_COMMON, **section(
        text("sensor", "channel", choices=_SENSORS),
        number("value", "SI", -1e9, 1e9, "reading forced on the channel"))},
    "load_force": {**_COMMON, **section(
        text("profile", "force profile", choices=("constant", "step", "sine", "combined")),
        number("force_N", "N", -_FORCE, _FORCE, "step or constant force"),
        number("step_s", "s", 0.0, _DAY, "step time after the start"),
        number("amplitude_N", "N", -_FORCE, _FORCE, "sine amplitude"),
        number("frequency_hz", "Hz", 0.0, 5000.0, "sine frequency"),
        number("offset_N", "N", -_FORCE, _FORCE, "constant part"))},
    "silent": dict(_COMMON),
    "supply_loss": {**_COMMON, **section(
        number("pressure_Pa", "Pa", 0.0, 1e8, "supply pressure during the loss"))},
    "estop": dict(_COMMON),
    "wrong_protocol_version": {**_COMMON, **section(
        integer("version", 0, 255, "ProtocolVersion reported"))},
    "no_heartbeat": dict(_COUNTED),
    "duplicate_feedback": dict(_COUNTED),
    "reorder_feedback": dict(_COUNTED),
    "disable_watchdog": dict(_COMMON),
    "slow_feedback": {**_COUNTED, **section(
        number("latency_s", "s", 0.0, 1.0, "A/D sampled this long after the SYNC"))},
}
for _kind, _fields in KINDS.items():
    register(f"fault.{_kind}", _fields)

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


def _typed(f: Field, value: Any, where: str) -> Any:
    try:
        return f.check(value, where)
    except ConfigError as exc:
        raise EmulatorConfigError(str(exc)) from None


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
            at_s = _typed(AT_S["at_s"], value, f"{where}: at_s")
            continue
        if key not in spec:
            raise EmulatorConfigError(
                f"{where}: {key}: unknown parameter (expected: at_s, {', '.join(spec)})")
        value = _typed(spec[key], value, f"{where}: {key}")
        if key == "duration_s":
            duration = value
        elif key == "count":
            count = value
        else:
            params[key] = value
    return FaultEvent(kind, at_s, duration, count, params)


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
