"""How near a recorded run came to each of the host's interlocks: `rig report`'s headroom table.

A run that completed says only that no interlock tripped. An operator running gains on a bench
they were not made for, or a plant that has changed, needs to see how close it came: an
oscillation statistic at 3.2 of the 3.5 mm that stop the loop, a tracking error at 28 of 30 mm,
a chatter rate at 45 of 50 reversals/s. Each row replays the interlock's own measure
(rig.host.safety.Interlocks) over cycles.npy, with the limits the run was made with (its
config.json), on the cycles the interlock saw: the measured ones only where the feedback came.

A limit the run's config.json does not hold (a run of an older rig, before that interlock or
before a parameter of it) is not replayed with today's default: the row is left out and named.
Not in the table at all: the supply pressure and the heartbeat (AUX and STATUS are not in
cycles.npy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from rig.config import OscillationLimit
from rig.host.oscillation import peak_with_index
from rig.host.safety import chatter_intervals
from rig.record.layout import CycleFlag

NOT_IN_TABLE = "supply pressure and heartbeat (AUX and STATUS are not in cycles.npy)"


@dataclass(frozen=True)
class Approach:
    """The worst value of one interlock's measure in a run, against its limit (SI units)."""

    interlock: str
    unit: str
    scale: float  # SI → the unit shown
    worst: float  # nan: the run gave the measure nothing to see
    at_s: float  # t of the worst value; nan where it has none
    limit: float
    action: str
    below: bool = False  # a lower limit (the position's minimum)
    from_zero: bool = True  # the measure starts at 0, so worst/limit is the share used

    @property
    def left(self) -> float:
        """How far the worst value stayed from the limit (negative: beyond it), SI."""
        return self.worst - self.limit if self.below else self.limit - self.worst

    @property
    def used(self) -> float | None:
        """worst / limit for a measure that starts at 0 (None for the position)."""
        return self.worst / self.limit if self.from_zero else None


@dataclass(frozen=True)
class Headroom:
    rows: list[Approach]
    absent: list[str]  # interlocks whose limit the run's config.json does not hold


def approaches(cycles: np.ndarray, limits: dict[str, Any], period: float) -> Headroom:
    """One Approach per interlock whose measure cycles.npy holds, in the order of the checks."""
    seen = (cycles["flags"] & int(CycleFlag.FEEDBACK_MISSING)) == 0
    measured = cycles[seen]
    t = measured["t"]
    frozen = [_longest_repeat(measured[name], t, period) for name in ("y", "pA", "pB")]
    pressure = np.maximum(measured["pA"], measured["pB"])
    measures = [
        ("feedback missing", "feedback_missing_max", "periods", 1.0,
         lambda: _longest_run(~seen, cycles["t"], 1.0), {}),
        ("saturation held", "saturation_max_s", "s", 1.0,
         lambda: _longest_run(cycles["sat"] != 0, cycles["t"], period), {}),
        ("valve chatter", "chatter_max_hz", "reversals/s", 1.0,
         lambda: _chatter(cycles, float(limits["chatter_max_hz"]["value"]), period), {}),
        ("sensor frozen", "sensor_frozen_s", "s", 1.0, lambda: max(frozen), {}),
        ("position, lower soft limit", "position_min_m", "mm", 1e3,
         lambda: _extreme(measured["y"], t, np.nanargmin), {"below": True, "from_zero": False}),
        ("position, upper soft limit", "position_max_m", "mm", 1e3,
         lambda: _extreme(measured["y"], t, np.nanargmax), {"from_zero": False}),
        ("chamber pressure", "pressure_max_pa", "MPa", 1e-6,
         lambda: _extreme(pressure, t, np.nanargmax), {}),
        ("tracking error", "tracking_error_max_m", "mm", 1e3,
         lambda: _extreme(np.abs(measured["xd"] - measured["y"]), t, np.nanargmax), {}),
        ("oscillation", "oscillation", "mm rms", 1e3,
         lambda: _oscillation(measured, limits["oscillation"], period), {}),
    ]
    rows, absent = [], []
    for name, key, unit, scale, measure, kind in measures:
        if not _complete(limits, key):
            absent.append(name)
            continue
        rows.append(Approach(name, unit, scale, *measure(), float(limits[key]["value"]),
                             limits[key]["action"], **kind))
    return Headroom(rows, absent)


def _complete(limits: dict[str, Any], key: str) -> bool:
    """The run's config.json holds this limit whole (the oscillation's every parameter)."""
    needed = ([f.name for f in fields(OscillationLimit)] if key == "oscillation"
              else ["value", "action"])
    entry = limits.get(key)
    return isinstance(entry, dict) and all(name in entry for name in needed)


def _extreme(values: np.ndarray, t: np.ndarray, pick) -> tuple[float, float]:
    """The largest or smallest finite value and its t (nan, nan when there is none)."""
    if not np.isfinite(values).any():
        return math.nan, math.nan
    i = int(pick(np.where(np.isfinite(values), values, np.nan)))
    return float(values[i]), float(t[i])


def _longest_run(mask: np.ndarray, t: np.ndarray, scale: float) -> tuple[float, float]:
    """The longest run of True in `mask` (× scale) and the t of its last cycle."""
    if not mask.any():
        return 0.0, math.nan
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    starts, ends = edges[::2], edges[1::2]
    longest = int(np.argmax(ends - starts))
    return float(ends[longest] - starts[longest]) * scale, float(t[ends[longest] - 1])


def _longest_repeat(values: np.ndarray, t: np.ndarray, period: float) -> tuple[float, float]:
    """The frozen-sensor measure: the longest run of samples equal to the one before."""
    if len(values) == 0:
        return math.nan, math.nan
    repeats = np.concatenate(([False], values[1:] == values[:-1]))
    return _longest_run(repeats, t, period)


def _chatter(cycles: np.ndarray, limit_hz: float, period: float) -> tuple[float, float]:
    """The highest rail-to-rail reversal rate over the interlock's ring of intervals: a
    reversal is a saturated cycle at the rail opposite to the one last saturated at."""
    saturated = cycles[cycles["sat"] != 0]
    rails = np.sign(saturated["u_raw"])  # the stopping cycle records u = 0 V, not its rail
    reversed_ = np.concatenate(([False], rails[1:] != rails[:-1]))[:len(rails)]
    at = saturated["seq"][reversed_].astype(np.int64)
    intervals = chatter_intervals(limit_hz)
    if len(at) <= intervals:
        return 0.0, math.nan
    rates = intervals / ((at[intervals:] - at[:-intervals]) * period)
    i = int(np.argmax(rates))
    return float(rates[i]), float(saturated["t"][reversed_][intervals + i])


def _oscillation(measured: np.ndarray, limit: dict[str, Any],
                 period: float) -> tuple[float, float]:
    """The oscillation detector's largest statistic and its time, replayed with the run's
    parameters."""
    if len(measured) == 0:
        return math.nan, math.nan
    xd = measured["xd"].tolist()
    worst, at = peak_with_index([r - y for r, y in zip(xd, measured["y"].tolist(),
                                                       strict=True)],
                                xd, period, OscillationLimit(**limit).params())
    return worst, (math.nan if at is None else float(measured["t"][at]))


def headroom_lines(headroom: Headroom) -> list[str]:
    """report.md's table: worst value, when, limit, what was left and the share used."""
    lines = ["## Headroom to the interlocks", "",
             "The worst value of each interlock's measure in this run, replayed from "
             "cycles.npy with the run's limits (config.json). Not in the table: "
             f"{NOT_IN_TABLE}.", "",
             "| Interlock | Worst | at t (s) | Limit | Left | Used | Action |",
             "|---|---|---|---|---|---|---|"]
    for r in headroom.rows:
        used = "—" if r.used is None or not math.isfinite(r.used) else f"{r.used * 100:.0f} %"
        at = "—" if not math.isfinite(r.at_s) else f"{r.at_s:.3f}"
        lines.append(f"| {r.interlock} ({r.unit}) | {_shown(r.worst * r.scale)} | {at} "
                     f"| {r.limit * r.scale:.4g} | {_shown(r.left * r.scale)} | {used} "
                     f"| {r.action} |")
    if headroom.absent:
        lines += ["", f"Not replayed: {', '.join(headroom.absent)} (its limit is not in this "
                  "run's config.json: a run of an older rig)."]
    return [*lines, ""]


def _shown(value: float) -> str:
    return f"{value:.4g}" if math.isfinite(value) else "—"
