"""`rig calibrate`: measure the sensors' zero offsets at rest and write the calibration file.

The operator puts the piston at a known position (usually mid-stroke, the mechanical zero) and
says where it is (`--at-mm`, default 0); the position offset is then the mean raw reading minus
that position. Pressure offsets need a depressurised system — pump off, both chambers vented —
which only the operator can know, so they are measured only with `--pressures` (both chambers
must then read 0 Pa); otherwise the previous pressure offsets are kept.

Nothing is enabled: the capture is disabled cycles at 0 V. The cycle subtracts the offsets from
every sample before anything else sees them (rig.host.calibration, applied in rig.host.run), so
a new file changes what the next run, check or move sees.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rig.bench.session import BenchSession
from rig.config import RigProfile
from rig.errors import RigError
from rig.host.calibration import Calibration, load_calibration, offset_problem, save_calibration

SETTLE_S = 0.1  # disabled cycles before the capture
REST_SPREAD_M = 0.5e-3  # the piston moved during the capture if its readings spread wider
ANSWERED_MIN = 0.9
# A depressurised chamber reads its sensor's offset: a few codes, never tens of bar. More than
# this and the system is not depressurised (or the sensor is broken): no offset is taken.
PRESSURE_OFFSET_MAX_PA = 5.0e5


class CalibrationError(RigError):
    """No calibration file named, no feedback, or the piston was not at rest."""


@dataclass(frozen=True)
class CalibrationResult:
    path: Path
    old: Calibration
    new: Calibration
    means: tuple[float, float, float]  # raw position [m], pressure A, pressure B [Pa]
    samples: int
    pressures: bool


def measure(rig: RigProfile, *, seconds: float = 2.0, at_m: float = 0.0,
            pressures: bool = False, lockstep: bool = False) -> CalibrationResult:
    """Capture `seconds` of raw readings at rest and compute the new offsets (nothing written)."""
    path = rig.calibration_file
    if path is None:
        raise CalibrationError(
            f"rig {rig.name!r}: the profile names no calibration file: give one with "
            f"--calibration FILE (e.g. {rig.name}-calibration.toml in this folder), or add "
            f'[calibration] file = "..." to {rig.source or "the profile"}')
    if not seconds > 0:
        raise CalibrationError(f"--seconds: must be > 0, got {seconds}")
    old = load_calibration(path, missing_ok=True)
    with BenchSession(rig, lockstep=lockstep) as session:
        drv = session.driver
        session.idle(SETTLE_S)
        n = max(1, round(seconds / session.period))
        total_y = total_a = total_b = 0.0
        low, high = float("inf"), float("-inf")
        answered = 0
        for _ in range(n):
            if session.cycle():
                y = drv.position
                total_y += y
                total_a += drv.pressure_a
                total_b += drv.pressure_b
                low, high = min(low, y), max(high, y)
                answered += 1
    if answered < ANSWERED_MIN * n:
        raise CalibrationError(
            f"calibrate: only {answered} of {n} SYNCs answered on {rig.bus.describe()} "
            "(run `rig check`)")
    if high - low > REST_SPREAD_M:
        raise CalibrationError(
            f"calibrate: the piston moved {(high - low) * 1e3:.2f} mm during the capture "
            f"(at rest means < {REST_SPREAD_M * 1e3:g} mm): wait for it to settle")
    means = (total_y / answered, total_a / answered, total_b / answered)
    if pressures and max(means[1], means[2]) > PRESSURE_OFFSET_MAX_PA:
        raise CalibrationError(
            f"calibrate --pressures: the chambers read {means[1] * 1e-5:.1f} / "
            f"{means[2] * 1e-5:.1f} bar (a depressurised chamber reads < "
            f"{PRESSURE_OFFSET_MAX_PA * 1e-5:g} bar): switch the pump off and vent both chambers")
    problem = offset_problem("position_offset_m", means[0] - at_m)
    if problem:
        raise CalibrationError(f"calibrate: position offset {problem}: is the piston where "
                               "--at-mm says?")
    new = Calibration(
        position_offset_m=means[0] - at_m,
        pressure_a_offset_pa=means[1] if pressures else old.pressure_a_offset_pa,
        pressure_b_offset_pa=means[2] if pressures else old.pressure_b_offset_pa,
        source=str(path),
    )
    return CalibrationResult(path, old, new, means, answered, pressures)


def write(result: CalibrationResult) -> Path | None:
    """Write the new offsets; the previous file is kept as PATH.bak (returned, None if none)."""
    try:
        return save_calibration(result.path, result.new)
    except OSError as exc:
        raise CalibrationError(f"{result.path}: cannot write ({exc.strerror})") from None
