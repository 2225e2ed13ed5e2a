"""Gain and delay margins measured through the stack: bisection over probe runs.

A probe is unstable when the limit-cycle detector trips on its recorded tracking error e and
reference xd (after the reference's ramp-in), or when an interlock stops it. The detector is a
parameter, `(e, xd, period_s) -> first trip index or None`, so the same bisection runs with the
oscillation interlock's detector (`rig.host.oscillation.first_trip`) on the stack and with any other
on a test's loop.

The gain margin is searched in dB on [0, GAIN_HI_DB], the delay margin on [0, DELAY_HI_S] of
extra dead time; each step halves the bracket, so `steps` probes give the margin to within
(hi − lo)/2^steps. The figure reported is the bracket's middle, with the bracket.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from rig.margins.probe import Loop, Probe, probe

Detector = Callable[[np.ndarray, np.ndarray, float], "int | None"]
GAIN_HI_DB = 30.0
DELAY_HI_S = 0.020
STEPS = 6  # 30 dB / 2^6 = 0.47 dB, 20 ms / 2^6 = 0.31 ms
COARSE_STEPS = 4  # rig compare: 1.9 dB, 1.25 ms
# Where inside [0, goal] the tuner probes the set it would keep as the best (`holds_at`).
WITHIN = (0.75,)
WITHIN_TEXT = ", ".join(f"{f:g}" for f in WITHIN)  # as the tuner's texts name them
MARGIN_THRESHOLD_M = 1.0e-5  # detector threshold [m rms] for a probe (limit_cycle_detector)


@dataclass(frozen=True)
class Bracket:
    """The boundary between the largest stable and the smallest unstable value tried.

    lo is stable; hi is unstable when `bounded`, else the search's upper end was never
    reached unstable (the margin is > lo). `unstable_at_zero`: the loop limit-cycles as it is.
    """

    lo: float
    hi: float
    bounded: bool
    unstable_at_zero: bool = False
    probes: int = 0

    @property
    def value(self) -> float:
        if self.unstable_at_zero:
            return 0.0
        return 0.5 * (self.lo + self.hi) if self.bounded else self.lo


def bisect(unstable: Callable[[float], bool], lo: float, hi: float, steps: int,
           check_lo: bool = True) -> Bracket:
    """Bracket the smallest x in [lo, hi] at which `unstable(x)` holds (monotone assumed)."""
    probes = 0
    if check_lo:
        probes += 1
        if unstable(lo):
            return Bracket(lo, lo, True, unstable_at_zero=True, probes=probes)
    bounded = False
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        probes += 1
        if unstable(mid):
            hi, bounded = mid, True
        else:
            lo = mid
    return Bracket(lo, hi, bounded, probes=probes)


def is_unstable(result: Probe, detector: Detector) -> bool:
    """An interlock stop, or the detector's trip after the ramp-in."""
    if result.stop_reason is not None:
        return True
    start = result.start_index
    return detector(result.e[start:], result.xd[start:], result.period_s) is not None


@dataclass(frozen=True)
class Margins:
    """Measured margins: gain in dB, delay in s (extra dead time), each with its bracket."""

    gain: Bracket
    delay: Bracket

    def as_dict(self) -> dict:
        def one(b: Bracket, scale: float) -> dict:
            return {"value": b.value * scale, "lo": b.lo * scale, "hi": b.hi * scale,
                    "bounded": b.bounded, "unstable_as_is": b.unstable_at_zero,
                    "probes": b.probes}

        return {"gain_db": one(self.gain, 1.0), "delay_ms": one(self.delay, 1e3)}


def measure(loop: Loop, detector: Detector, steps: int = STEPS,
            run: Callable[..., Probe] = probe,
            stable_at: tuple[float, float] = (0.0, 0.0)) -> Margins:
    """Both margins of `loop`; the nominal loop is probed once and shared by both searches.

    `stable_at` (gain dB, delay s): a point each search may start from, known stable (the
    tuner probed its candidates there), so the bracket cannot straddle a constraint the set
    was checked to meet, and its steps resolve the rest of the range more finely."""
    nominal = is_unstable(run(loop), detector)
    if nominal:
        zero = Bracket(0.0, 0.0, True, unstable_at_zero=True, probes=1)
        return Margins(zero, zero)
    gain_lo, delay_lo = stable_at
    gain = bisect(lambda db: is_unstable(run(loop, gain=10.0 ** (db / 20.0)), detector),
                  gain_lo, GAIN_HI_DB, steps, check_lo=False)
    delay = bisect(lambda d: is_unstable(run(loop, extra_delay_s=d), detector),
                   delay_lo, DELAY_HI_S, steps, check_lo=False)
    # the shared nominal probe counted in each
    return Margins(replace(gain, probes=gain.probes + 1), replace(delay, probes=delay.probes + 1))


def passes(loop: Loop, detector: Detector, gain_db: float, delay_s: float,
           run: Callable[..., Probe] = probe) -> bool:
    """Cheap constraint check for the tuner: stable as it is, as it is on the plant without
    its Coulomb friction, at +gain_db and at +delay_s (4 probes).

    The loop as it is comes first: stability need not be monotone in the gain (a friction
    term can make a loop hunt at rest that is quiet at +6 dB). Friction can also hold a loop
    still that is unstable without it: Coulomb friction takes energy ∝ amplitude out of each
    swing, against the loop's ∝ amplitude², so a small oscillation dies on a stiction-bound
    plant and grows on the same plant with warmer oil or new seals. The tuned PIDs of
    tools/identify_tune.py on three plants were all of that kind (stable at +6.6 dB through
    the stack, unstable as they are without friction, as the linear cross-check, which has
    no friction, said); a gain set that needs the bench's friction to be stable is refused.
    """
    # `or` stops at the first failed probe, so the friction probe is reached only with the
    # loop as it is stable: hence its stable_as_is=True.
    return not (is_unstable(run(loop), detector)
                or not stable_without_friction(loop, detector, True, run)
                or not holds_at(loop, detector, gain_db, delay_s, (1.0,), run))


def holds_at(loop: Loop, detector: Detector, gain_db: float, delay_s: float,
             fractions: tuple[float, ...], run: Callable[..., Probe] = probe) -> bool:
    """Stable at each fraction of the gain goal (in dB) and of the delay goal (2 probes each).

    A margin of at least the goal means stable over the whole of [0, goal], and the probes'
    verdict is not monotone near the boundary: the bench ABSMC on its own plant is stable at
    +4.5, +6 and +6.75 dB and limit-cycles at +5.25 dB (a 16 µm burst after the probe's step,
    with the friction) and from +7.5 dB on. So the tuner probes its best set at one more
    point inside the interval (`WITHIN`), not only at the goal: a sample of the interval, not
    a proof (at the 6 dB goal the point is 4.5 dB, and that hole at 5.25 dB stays unseen)."""
    return not any(is_unstable(run(loop, gain=10.0 ** (f * gain_db / 20.0)), detector)
                   or is_unstable(run(loop, extra_delay_s=f * delay_s), detector)
                   for f in fractions)


def holds_goals(loop: Loop, detector: Detector, gain_db: float, delay_s: float,
                passed: bool = False, run: Callable[..., Probe] = probe) -> bool:
    """`rig tune`'s check of the set it would keep, on one loop: `passes` at the goals
    (skipped when the caller has `passed` it already) and `holds_at` inside them (`WITHIN`).
    The tuner makes it on every plant draw; tools/identify_tune.py on the true plant."""
    return ((passed or passes(loop, detector, gain_db, delay_s, run))
            and holds_at(loop, detector, gain_db, delay_s, WITHIN, run))


def stable_without_friction(loop: Loop, detector: Detector, stable_as_is: bool,
                            run: Callable[..., Probe] = probe) -> bool:
    """The loop as it is, on its plant with the Coulomb friction taken away (`passes`).

    The controllers still believe their model, its friction included: this is the bench
    with far less friction than identified (warm oil, new seals), so a law that leans on
    its model's friction terms is tried too. On a plant without friction the answer is the
    loop as it is (`stable_as_is`, probed by the caller)."""
    if loop.plant.coulomb == 0.0:
        return stable_as_is
    return not is_unstable(run(replace(loop, plant=replace(loop.plant, coulomb=0.0))),
                           detector)


def fmt_margin(b: Bracket, unit: str, scale: float = 1.0, digits: int = 1) -> str:
    """'8.4 dB', '> 29.5 dB', 'unstable'."""
    if b.unstable_at_zero:
        return "unstable"
    if not b.bounded:
        return f"> {b.lo * scale:.{digits}f} {unit}"
    return f"{b.value * scale:.{digits}f} {unit}"


def fmt_linear(value: float, unit: str, digits: int = 1) -> str:
    return "∞" if not math.isfinite(value) else f"{value:.{digits}f} {unit}"


def limit_cycle_detector(rig) -> Detector:
    """The oscillation interlock's detector, its threshold at the onset of a limit cycle.

    Same statistic, high-pass, window, allowance and hold as the rig's interlock; only the
    threshold differs: the interlock stops a dangerous limit cycle (1 mm rms by default), a
    margin is where one starts. On the probe's held reference the statistic's noise floor is
    ~4.5 µm rms (sensor noise and quantisation); MARGIN_THRESHOLD_M is twice that.
    """
    from rig.host.oscillation import first_trip

    params = replace(rig.limits.oscillation.params(), threshold_m=MARGIN_THRESHOLD_M)

    def detect(e: np.ndarray, xd: np.ndarray, period_s: float) -> int | None:
        return first_trip(e, xd, period_s, params)

    return detect
