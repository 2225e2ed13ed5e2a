"""`rig goto` / `rig center`: move the piston to a position, gently, with every interlock on.

The move is an ordinary run (rig.host.run.Run: pre-roll, interlocks, safe stop, summary, record)
with a programmatic experiment whose reference is a smooth point-to-point profile instead of a
test signal, and a conservative controller (PID with the bench gains by default). Nothing here
drives the cycle: a move that hits a soft limit, loses feedback or sees the conditioner's e-stop
ends exactly like an experiment would, with the safe stop and the cause in the summary.

The profile is a trapezoid in velocity whose ramps are the C3 smoothstep: velocity v·S(t/Ta)
up, cruise, mirror down. Acceleration and jerk are continuous and zero at both ends, so the
ABSMC's jerk feed-forward sees no step either; the peak velocity is v ≤ the speed limit and the
peak acceleration max(S')·v/Ta = the acceleration limit.
"""

from __future__ import annotations

import contextlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.bench.session import BenchSession
from rig.config import RigProfile, parse_experiment
from rig.errors import RigError
from rig.host import rundir
from rig.host.calibration import load_calibration
from rig.host.run import Run, RunRequest
from rig.trajectory.base import Sample, smoothstep7

S1_MAX = 35.0 / 16.0  # peak of S'(τ) for the C3 smoothstep, at τ = 1/2
DEFAULT_SPEED = 0.020  # m/s
DEFAULT_ACCEL = 0.200  # m/s²
SPEED_MAX = 0.5  # m/s: beyond this it is an experiment, not a positioning move
SETTLE_S = 0.3  # after the profile ends, before a --release stop
LOOK_S = 0.1  # disabled cycles to read where the piston is before planning
TOLERANCE = 0.5e-3  # m: the move reached its target when the final position is this close
# The reference cruises below the speed limit: the loop lags at the start (friction, F̂ still
# adapting) and catches up ~15 % faster than the reference (ABSMC, bench plant), so the piston
# itself stays under the operator's limit.
SPEED_MARGIN = 0.8
DWELL_S = 0.2  # the reference holds the start this long: the loop settles before it moves
SPEED_WINDOW = 20  # cycles over which the measured speed is differenced (noise: 4 µm codes)
# The bench gain set is already the paper's poles × 0.3 (ERRATA point 1). Halving it again for
# moves made the Coulomb stick-slip at the start worse on the bench plant (piston peaks 40 % above
# the reference speed instead of 8 %), so moves use it as it is.
MOVE_GAINS = "bench"


class MoveRangeError(RigError):
    """The target is outside the rig's soft limits, or the speed/acceleration are not sane."""


class SmoothMove:
    """Rest-to-rest move from x0 to x1 within a speed and an acceleration limit (a Reference)."""

    kind = "move"
    quantity = "position"

    def __init__(self, x0: float, x1: float, speed: float, accel: float,
                 dwell_s: float = 0.0) -> None:
        self.x0, self.x1 = x0, x1
        self.dwell_s = dwell_s
        self.sign = 1.0 if x1 >= x0 else -1.0
        self.distance = d = abs(x1 - x0)
        # Without room to cruise the speed is lowered until the two ramps meet.
        self.v = v = min(speed, math.sqrt(d * accel / S1_MAX))
        self.ta = S1_MAX * v / accel if v > 0.0 else 0.0
        self.tc = d / v - self.ta if v > 0.0 else 0.0
        self.duration_s = dwell_s + 2.0 * self.ta + self.tc

    def _along(self, t: float) -> Sample:
        """Distance travelled and its derivatives (all ≥ 0 in the move's direction)."""
        v, ta, tc, d = self.v, self.ta, self.tc, self.distance
        t -= self.dwell_s
        if t <= 0.0 or d == 0.0:
            return 0.0, 0.0, 0.0, 0.0
        end = self.duration_s - self.dwell_s
        if t >= end:
            return d, 0.0, 0.0, 0.0
        if t < ta:
            s0, s1, s2, _ = smoothstep7(t, ta)
            return v * ta * _integral(t / ta), v * s0, v * s1, v * s2
        if t <= ta + tc:
            return 0.5 * v * ta + v * (t - ta), v, 0.0, 0.0
        r = end - t
        s0, s1, s2, _ = smoothstep7(r, ta)
        return d - v * ta * _integral(r / ta), v * s0, -v * s1, v * s2

    def sample(self, t: float) -> Sample:
        p, p1, p2, p3 = self._along(t)
        sg = self.sign
        return self.x0 + sg * p, sg * p1, sg * p2, sg * p3


def _integral(tau: float) -> float:
    """∫₀^τ S: 7τ⁵ − 14τ⁶ + 10τ⁷ − 2.5τ⁸ (1/2 at τ = 1)."""
    t2 = tau * tau
    return tau**5 * (7.0 - 14.0 * tau + 10.0 * t2 - 2.5 * t2 * tau)


@dataclass
class MoveResult:
    start_m: float
    target_m: float
    speed_limit_m_s: float
    accel_limit_m_s2: float
    profile_s: float
    exit: str
    stop_reason: str | None
    run_dir: str
    final_m: float | None = None
    overshoot_m: float | None = None
    peak_reference_speed_m_s: float | None = None
    peak_speed_m_s: float | None = None
    cycles: int = 0

    @property
    def error_m(self) -> float | None:
        return None if self.final_m is None else self.final_m - self.target_m

    @property
    def speed_excess(self) -> float | None:
        """How far the measured peak speed went beyond the limit, as a fraction (0: kept it;
        None: not measured). The reference cruises at SPEED_MARGIN of the limit, but a loop
        that lags (stick-slip, a stalled cycle in real time) catches up faster."""
        if self.peak_speed_m_s is None:
            return None
        return max(0.0, self.peak_speed_m_s / self.speed_limit_m_s - 1.0)

    @property
    def reached(self) -> bool:
        return (self.exit == "completed" and self.error_m is not None
                and abs(self.error_m) <= TOLERANCE)


def check_target(rig: RigProfile, target_m: float, speed: float, accel: float) -> None:
    """Refuse, before anything is sent, a target outside the soft limits or a silly profile."""
    lo, hi = rig.limits.position_min_m.value, rig.limits.position_max_m.value
    if not (math.isfinite(target_m) and lo <= target_m <= hi):
        raise MoveRangeError(
            f"goto {target_m * 1e3:g} mm: outside the soft limits of rig {rig.name!r} "
            f"({lo * 1e3:g} … {hi * 1e3:g} mm)")
    if not 0.0 < speed <= SPEED_MAX:
        raise MoveRangeError(f"--speed: must be in (0, {SPEED_MAX * 1e3:g}] mm/s, got "
                             f"{speed * 1e3:g}")
    if not (accel > 0.0 and math.isfinite(accel)):
        raise MoveRangeError(f"--accel: must be > 0 mm/s², got {accel * 1e3:g}")


def read_position(rig: RigProfile, lockstep: bool = False) -> float:
    """Where the piston is now (calibrated), from a short look with the output disabled."""
    calibrate = load_calibration(rig.calibration_file).apply
    with BenchSession(rig, lockstep=lockstep) as session:
        answered = session.idle(LOOK_S)
        drv = session.driver
        if answered == 0:
            raise RigError(f"goto: no FEEDBACK from the conditioner on {rig.bus.describe()} "
                           "(run `rig check`)")
        return calibrate(drv.position, drv.pressure_a, drv.pressure_b)[0]


def goto(rig: RigProfile, target_m: float, *, speed: float = DEFAULT_SPEED,
         accel: float = DEFAULT_ACCEL, hold_s: float = 1.0, release: bool = False,
         controller: str = "absmc", lockstep: bool | None = None, out_dir: Path | None = None,
         record: bool = True, clear_fault: bool = False, quiet: bool = True,
         overwrite: bool = False) -> MoveResult:
    """Move to `target_m` [m] and hold it `hold_s` (or stop SETTLE_S after the profile ends).

    Whatever happens the run ends with the safe stop (0 V, disabled): 'hold' means held under
    control for that long, not left energised.
    """
    check_target(rig, target_m, speed, accel)
    if out_dir is not None:
        rundir.check(out_dir, overwrite)  # before read_position opens the bus
    if lockstep is None:
        lockstep = rig.emulated and (rig.emulator or {}).get("mode", "realtime") == "lockstep"
    start = read_position(rig, lockstep=lockstep)
    move = SmoothMove(start, target_m, SPEED_MARGIN * speed, accel, DWELL_S)
    after = SETTLE_S if release else max(hold_s, SETTLE_S)
    duration = move.duration_s + after
    experiment = parse_experiment({
        "name": "goto",
        "duration_s": duration,
        "controller": {"name": controller, "gain_set": MOVE_GAINS},
        # What the run holds at the end, for config.json; the run's reference is the move.
        "trajectory": {"kind": "sine", "amplitude_m": 0.0, "offset_m": target_m},
        "metrics": {"start_s": 0.0},
    }, "<goto>")
    run = Run(RunRequest(rig=rig, experiment=experiment, lockstep=lockstep, out_dir=out_dir,
                         out_label=f"goto-{target_m * 1e3:+.1f}mm", overwrite=overwrite,
                         record=record, clear_fault=clear_fault, quiet=quiet,
                         extra_meta={"move": {"start_m": start, "target_m": target_m,
                                              "speed_m_s": speed, "accel_m_s2": accel}},
                         reference=move))
    run.execute()
    stop = run.outcome.reason
    result = MoveResult(start, target_m, speed, accel, move.duration_s, run.outcome.exit,
                        None if stop is None else stop.text, str(run.out_dir),
                        cycles=run.summary.cycles or 0)
    if record:
        _measure(result, run.folder.cycles)
    _write(run.folder.move, {**asdict(result), "error_m": result.error_m,
                                        "reached": result.reached,
                                        "speed_excess": result.speed_excess})
    return result


def center(rig: RigProfile, **kwargs: Any) -> MoveResult:
    """Move to the middle of the soft limits (mid-stroke on a symmetric profile)."""
    lim = rig.limits
    return goto(rig, 0.5 * (lim.position_min_m.value + lim.position_max_m.value), **kwargs)


def _measure(result: MoveResult, path: Path) -> None:
    """Final position, overshoot and peak speeds from the recorded cycles (None unrecorded)."""
    try:
        cycles = np.load(path)
    except (OSError, ValueError):
        return  # the recorder failed; recording.json in the run folder says why
    if len(cycles) == 0:
        return
    t, y, xd1 = cycles["t"], cycles["y"], cycles["xd1"]
    tail = y[t >= t[-1] - 0.05]
    result.final_m = float(np.mean(tail if len(tail) else y[-1:]))
    sign = 1.0 if result.target_m >= result.start_m else -1.0
    result.overshoot_m = max(0.0, float(np.max((y - result.target_m) * sign)))
    result.peak_reference_speed_m_s = float(np.max(np.abs(xd1)))
    if len(y) > SPEED_WINDOW:
        # Over the recorded times: in real time a skipped period leaves a gap in the record.
        dy = (y[SPEED_WINDOW:] - y[:-SPEED_WINDOW]) / (t[SPEED_WINDOW:] - t[:-SPEED_WINDOW])
        result.peak_speed_m_s = float(np.max(np.abs(dy)))


def _write(path: Path, doc: dict[str, Any]) -> None:
    # The summary is already there; move.json only adds the profile's figures.
    with contextlib.suppress(OSError):
        path.write_text(json.dumps(doc, indent=2) + "\n")
