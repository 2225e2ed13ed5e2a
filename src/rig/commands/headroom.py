"""How near a recorded run came to each of the host's interlocks: `rig report`'s headroom table.

A run that completed says only that no interlock tripped. An operator running gains on a bench
they were not made for, or a plant that has changed, needs to see how close it came: an
oscillation statistic at 3.2 of the 3.5 mm that stop the loop, a tracking error at 28 of 30 mm,
a chatter rate at 45 of 50 reversals/s. Each row replays the interlock's own measure
(rig.host.safety.Interlocks) over cycles.npy, with the limits the run was made with (its
config.json), on the cycles the interlock saw: the measured ones only where the feedback came.

Not in the table: the supply pressure and the heartbeat (AUX and STATUS are not in cycles.npy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.config import OscillationLimit
from rig.host.oscillation import OscillationDetector
from rig.host.safety import CHATTER_WINDOW_S
from rig.record.layout import CycleFlag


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

    @property
    def left(self) -> float:
        """How far the worst value stayed from the limit (negative: beyond it), SI."""
        return self.worst - self.limit if self.below else self.limit - self.worst

    @property
    def used(self) -> float | None:
        """worst / limit for a measure that starts at 0 (None for the position)."""
        return None if self.below or self.interlock.startswith("position") else (
            self.worst / self.limit)


def approaches(cycles: np.ndarray, limits: dict[str, Any], period: float) -> list[Approach]:
    """One Approach per interlock whose measure cycles.npy holds, in the order of the checks."""
    seen = (cycles["flags"] & int(CycleFlag.FEEDBACK_MISSING)) == 0
    measured = cycles[seen]
    t = measured["t"]

    def row(name: str, key: str, unit: str, scale: float, worst: float, at_s: float,
            below: bool = False) -> Approach:
        return Approach(name, unit, scale, worst, at_s, float(limits[key]["value"]),
                        limits[key]["action"], below)

    rows = [row("feedback missing", "feedback_missing_max", "periods", 1.0,
                *_longest_run(~seen, cycles["t"], 1.0)),
            row("saturation held", "saturation_max_s", "s", 1.0,
                *_longest_run(cycles["sat"] != 0, cycles["t"], period)),
            row("valve chatter", "chatter_max_hz", "reversals/s", 1.0,
                *_chatter(cycles, float(limits["chatter_max_hz"]["value"]), period))]
    if len(measured):
        frozen = [_longest_repeat(measured[name], t, period) for name in ("y", "pA", "pB")]
        error = np.abs(measured["xd"] - measured["y"])
        pressure = np.maximum(measured["pA"], measured["pB"])
        rows += [row("sensor frozen", "sensor_frozen_s", "s", 1.0, *max(frozen)),
                 row("position, lower soft limit", "position_min_m", "mm", 1e3,
                     *_extreme(measured["y"], t, np.argmin), below=True),
                 row("position, upper soft limit", "position_max_m", "mm", 1e3,
                     *_extreme(measured["y"], t, np.argmax)),
                 row("chamber pressure", "pressure_max_pa", "MPa", 1e-6,
                     *_extreme(pressure, t, np.argmax)),
                 row("tracking error", "tracking_error_max_m", "mm", 1e3,
                     *_extreme(error, t, np.argmax)),
                 row("oscillation", "oscillation", "mm rms", 1e3,
                     *_oscillation(measured, OscillationLimit(**limits["oscillation"]), period))]
    return rows


def _extreme(values: np.ndarray, t: np.ndarray, pick) -> tuple[float, float]:
    i = int(pick(values))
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
    repeats = np.concatenate(([False], values[1:] == values[:-1]))
    return _longest_run(repeats, t, period)


def _chatter(cycles: np.ndarray, limit_hz: float, period: float) -> tuple[float, float]:
    """The highest rail-to-rail reversal rate over the interlock's ring of intervals: a
    reversal is a saturated cycle at the rail opposite to the one last saturated at."""
    saturated = cycles[cycles["sat"] != 0]
    rails = np.sign(saturated["u_raw"])  # the stopping cycle records u = 0 V, not its rail
    at = saturated["seq"][1:][rails[1:] != rails[:-1]].astype(np.int64)
    times = saturated["t"][1:][rails[1:] != rails[:-1]]
    intervals = max(1, math.ceil(limit_hz * CHATTER_WINDOW_S))
    if len(at) <= intervals:
        return 0.0, math.nan
    rates = intervals / ((at[intervals:] - at[:-intervals]) * period)
    i = int(np.argmax(rates))
    return float(rates[i]), float(times[intervals + i])


def _oscillation(measured: np.ndarray, limit: OscillationLimit,
                 period: float) -> tuple[float, float]:
    """The oscillation detector's largest statistic, replayed with the run's parameters."""
    detector = OscillationDetector(limit.params(), period)
    update, worst, at_s = detector.update, 0.0, math.nan
    for t, xd, y in zip(measured["t"].tolist(), measured["xd"].tolist(),
                        measured["y"].tolist(), strict=True):
        update(xd - y, xd)
        if detector.peak() > worst:
            worst, at_s = detector.peak(), t
    return worst, at_s


def headroom_lines(rows: list[Approach]) -> list[str]:
    """report.md's table: worst value, when, limit, what was left and the share used."""
    lines = ["## Headroom to the interlocks", "",
             "The worst value of each interlock's measure in this run, replayed from "
             "cycles.npy with the run's limits (config.json).", "",
             "| Interlock | Worst | at t (s) | Limit | Left | Used | Action |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        used = "—" if r.used is None or not math.isfinite(r.used) else f"{r.used * 100:.0f} %"
        at = "—" if not math.isfinite(r.at_s) else f"{r.at_s:.3f}"
        lines.append(f"| {r.interlock} ({r.unit}) | {r.worst * r.scale:.4g} | {at} "
                     f"| {r.limit * r.scale:.4g} | {r.left * r.scale:.4g} | {used} "
                     f"| {r.action} |")
    return [*lines, ""]
