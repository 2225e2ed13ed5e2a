"""The oscillation interlock's detector: a sustained limit cycle of the position loop.

A loop the gains were not made for (twice the moving mass, say) can run a limit cycle that no
other limit sees: the valve swings rail to rail, the chambers between 0 and supply, yet no
saturated run lasts and the error stays inside its limit. What such a loop does that a healthy
one never does is move the piston at frequencies the reference does not ask for. So the detector
compares the piston's motion above the reference's slow band with the reference's own motion
there:

    e_hp, xd_hp   the tracking error e = xd − y and the reference xd through the same 4th-order
                  Butterworth high-pass at `highpass_hz`; y_hp = xd_hp − e_hp (it is linear)
    P_y, P_x      the power of y_hp and xd_hp: exponential moving averages of their squares
                  with time constant `window_s`
    excess        P_y − allowance²·P_x      [m²]
    statistic     sqrt(max(excess, 0))      [m rms]: how much the piston oscillates beyond
                  `allowance` times what the reference asks for in that band

and trips when the statistic has stayed above `threshold_m` for longer than `hold_s`.

Two bands. The statistic is computed twice, above `highpass_hz` (4 Hz) and above
`slow_highpass_hz` (1 Hz), and the detector trips when either band does. The high band sees a
limit cycle on a slow reference (a 60 mm, 1 Hz sine fills the slow band's allowance). The slow
band sees the slow limit cycles of a plant far heavier than the gains were made for: the
bench plant with 5× its mass runs the bench ABSMC into a ±20 mm, 2.5 Hz limit cycle, 55 %
saturated, on a held step (the high band, 4th order at 4 Hz, passed 15 % of it: 3.7 mm rms
for moments, no trip), and with 10× its mass the same at 1.5 Hz. On the references of the
`rig compare` study a tracking loop's motion is what the reference asks for in both bands;
their clean runs peak at 2.1 mm rms in the slow band (PID, bench gains, paper plant, its own
14.5 Hz wobble) and 1.8 mm in the high band.

Why these signals. The valve command u carries the reference's own high-frequency content
(feedforward; rail-to-rail saturation on the paper's 10 Hz quasi-sine, which the valve cannot
follow) and a healthy fast loop's small chatter: a power limit on u alone trips on clean runs.
The piston's motion beyond the reference's does not: on a reference that cannot be followed
the piston moves LESS than asked (excess < 0); a broadband reference tracked well (stochastic,
El Centro) moves it as much as asked, which the allowance covers; a limit cycle moves it at its
own frequency whatever the reference does. The 4th-order high-pass keeps the large slow part of
a reference (60 mm at 1 Hz leaks 0.2 mm at 4 Hz) out of the allowance. What it cannot see: a
limit cycle below the slow band (the tracking-error limit is for those), and a valve chattering
so fast that the piston does not follow it (the chatter and saturation interlocks of
rig.host.safety and the recorded SATURATED flags are for that).

Bound. For a limit cycle of rms a (after the high-pass) on a quiet reference, P_y reaches
threshold² after −window_s·ln(1 − threshold²/a²) (≤ 0.29·window_s for a ≥ 2·threshold), then
the hold runs, after the high-pass has settled (about half a period of the limit cycle): at the
defaults a limit cycle of amplitude ≥ 3·threshold_m at ≥ 5 Hz trips within 0.25 s of its
onset (tests/test_oscillation.py).

API (stable; `rig tune`'s margins use `first_trip` to see the limit cycle as this interlock does):

    OscillationParams(threshold_m, highpass_hz, window_s, allowance, hold_s, slow_highpass_hz)
                                                   frozen, checked
    OscillationDetector(params, period)
        .update(error, reference) -> bool   True from the cycle it trips in (latched)
        .statistic() -> float               m rms, the current value (the larger band's)
        .peak() -> float                    m rms, the largest value since the start
        .tripped, .trip_cycle               latched state, index of the tripping update
    first_trip(error, reference, period=1e-3, params=OscillationParams()) -> int | None
    peak_statistic(error, reference, period=1e-3, params=OscillationParams()) -> float
    peak_with_index(error, reference, period=1e-3, params=OscillationParams())
                                                   -> (float, int | None)

`error` and `reference` are per-cycle arrays (or any sequence of floats) in metres, e.g.
`cycles["xd"] − cycles["y"]` and `cycles["xd"]` of a recorded cycles.npy. The array functions
run the very same `update` over them, so a recorded run trips at exactly the index the live
interlock tripped at.

`update` runs on the 1 ms path: plain floats, no allocation, O(1). A non-finite input poisons
the filters for good; it is counted as above the threshold, so the detector fails safe (trips
after the hold) instead of going silent.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

# Accepted range of each parameter (inclusive); config.py reads [limits] oscillation with these.
RANGES: dict[str, tuple[float, float]] = {
    "threshold_m": (1e-5, 0.05),
    "highpass_hz": (0.5, 50.0),
    "window_s": (0.005, 0.5),
    "allowance": (0.0, 10.0),
    "hold_s": (0.0, 0.2),
    "slow_highpass_hz": (0.1, 50.0),
}


@dataclass(frozen=True)
class OscillationParams:
    """The detector's parameters, in SI units; each must be finite and inside RANGES."""

    threshold_m: float = 3.5e-3
    highpass_hz: float = 4.0
    window_s: float = 0.05
    allowance: float = 2.0
    hold_s: float = 0.05

    slow_highpass_hz: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            low, high = RANGES[f.name]
            if not (isinstance(value, (int, float)) and math.isfinite(value)
                    and low <= value <= high):
                raise ValueError(f"oscillation {f.name}: must be a finite number in "
                                 f"[{low:g}, {high:g}], got {value!r}")
        if not self.slow_highpass_hz < self.highpass_hz:
            raise ValueError(f"oscillation slow_highpass_hz: must be below highpass_hz "
                             f"({self.highpass_hz:g} Hz), got {self.slow_highpass_hz!r}")


class OscillationDetector:
    """The per-cycle detector; see the module docstring for what it computes and why.

    `update` is a closure over its state, not a method: on the 1 ms path its ~40 float
    operations per band read and write cell variables instead of instance attributes (2.0 vs
    2.5 µs for one band).
    """

    def __init__(self, params: OscillationParams, period: float) -> None:
        if not (math.isfinite(period) and period > 0.0 and params.highpass_hz * period < 0.25):
            raise ValueError(f"oscillation: high-pass {params.highpass_hz:g} Hz needs a period "
                             f"below {0.25 / params.highpass_hz:g} s, got {period!r}")
        self.params = params
        self.period = period
        rest = (min(1.0, period / params.window_s), params.allowance**2,
                params.threshold_m**2, math.floor(params.hold_s / period + 1e-9))
        self._constants = [(*_highpass(cut_hz, period), *rest)
                           for cut_hz in (params.highpass_hz, params.slow_highpass_hz)]
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first update (filters primed by the next sample)."""
        (high, self._read_high), (slow, self._read_slow) = (
            _detector(*c) for c in self._constants)

        def update(error: float, reference: float) -> bool:
            """One cycle's tracking error and reference [m]; True once either band tripped."""
            tripped = high(error, reference)
            return slow(error, reference) or tripped

        self.update = update

    def _reads(self) -> tuple[tuple, tuple]:
        return self._read_high(), self._read_slow()

    @property
    def tripped(self) -> bool:
        return any(r[2] for r in self._reads())

    @property
    def trip_cycle(self) -> int:
        """Index of the update that tripped (0 = the first, the earlier band's), −1 before."""
        cycles = [r[3] for r in self._reads() if r[2]]
        return min(cycles) if cycles else -1

    def statistic(self) -> float:
        """The piston's oscillation beyond the allowance now, the larger band's [m rms]."""
        excess = [r[0] for r in self._reads()]
        if any(x != x for x in excess):  # a NaN sample poisoned the filters
            return math.nan
        top = max(excess)
        return math.sqrt(top) if top > 0.0 else 0.0

    def peak(self) -> float:
        """The largest statistic since the start, either band's [m rms]."""
        return math.sqrt(max(r[1] for r in self._reads()))


def _detector(b: float, a1: float, a2: float, c: float, d1: float, d2: float, alpha: float,
              allow2: float, threshold2: float, hold: int
              ) -> tuple[Callable[[float, float], bool], Callable[[], tuple]]:
    """The state and the update of one detector: two biquads per signal, two EMAs, a hold."""
    primed = tripped = False
    e1 = e2 = e3 = e4 = x1 = x2 = x3 = x4 = py = px = excess = peak = 0.0
    run = n = 0
    trip_cycle = -1

    def update(error: float, reference: float) -> bool:
        """One cycle's tracking error and reference [m]; True once the detector has tripped."""
        nonlocal primed, tripped, e1, e2, e3, e4, x1, x2, x3, x4, py, px, excess, peak, run, n
        nonlocal trip_cycle
        be = b * error
        bx = b * reference
        if not primed:  # a constant input's steady state: no start-up transient
            primed = True
            e1, e2, x1, x2 = -be, be, -bx, bx
        # Transposed direct form II, two states per section and signal: e, then xd.
        v = be + e1
        e1 = e2 - 2.0 * be - a1 * v
        e2 = be - a2 * v
        cv = c * v
        eh = cv + e3
        e3 = e4 - 2.0 * cv - d1 * eh
        e4 = cv - d2 * eh
        v = bx + x1
        x1 = x2 - 2.0 * bx - a1 * v
        x2 = bx - a2 * v
        cv = c * v
        xh = cv + x3
        x3 = x4 - 2.0 * cv - d1 * xh
        x4 = cv - d2 * xh
        yh = xh - eh  # the piston's own motion in the band (the filter is linear)
        py += alpha * (yh * yh - py)
        px += alpha * (xh * xh - px)
        excess = py - allow2 * px
        if excess > peak:
            peak = excess
        if not excess <= threshold2:  # a NaN sample poisons the filters: counted as a trip
            run += 1
            if run > hold and not tripped:
                tripped = True
                trip_cycle = n
        else:
            run = 0
        n += 1
        return tripped

    def read() -> tuple[float, float, bool, int]:
        return excess, peak, tripped, trip_cycle

    return update, read


def _highpass(cut_hz: float, period: float) -> tuple[float, ...]:
    """A 4th-order Butterworth high-pass as two biquads (Q = 0.541, 1.307), bilinear transform
    with the cut-off prewarped: b = n·(1, −2, 1), a = (1, a1, a2) per section."""
    k = math.tan(math.pi * cut_hz * period)
    sections = [_section(k, 1.0 / (2.0 * math.cos(math.pi * j / 8.0))) for j in (1, 3)]
    return (*sections[0], *sections[1])


def _section(k: float, q: float) -> tuple[float, float, float]:
    """(n, a1, a2) of one high-pass biquad with prewarped k = tan(π·f·T) and quality q."""
    n = 1.0 / (1.0 + k / q + k * k)
    return n, 2.0 * (k * k - 1.0) * n, (1.0 - k / q + k * k) * n


def _run(error: Sequence[float], reference: Sequence[float], period: float,
         params: OscillationParams, until_trip: bool,
         each: Callable[[int, OscillationDetector], None] | None = None) -> OscillationDetector:
    """The interlock's detector fed the arrays sample by sample, to its first trip or to the
    end; `each(i, detector)` after each sample lets a caller watch its statistic (with
    until_trip, not after the sample that trips it)."""
    if len(error) != len(reference):
        raise ValueError(f"error and reference differ in length: {len(error)} vs "
                         f"{len(reference)}")
    detector = OscillationDetector(params, period)
    update = detector.update
    for i, (e, x) in enumerate(zip(error, reference, strict=True)):
        if update(float(e), float(x)) and until_trip:
            break
        if each is not None:
            each(i, detector)
    return detector


def first_trip(error: Sequence[float], reference: Sequence[float], period: float = 1e-3,
               params: OscillationParams = OscillationParams()) -> int | None:
    """Index of the first sample at which the interlock's detector trips, or None."""
    detector = _run(error, reference, period, params, until_trip=True)
    return detector.trip_cycle if detector.tripped else None


def peak_statistic(error: Sequence[float], reference: Sequence[float], period: float = 1e-3,
                   params: OscillationParams = OscillationParams()) -> float:
    """The largest statistic over the whole arrays [m rms]: its margin to `params.threshold_m`."""
    return _run(error, reference, period, params, until_trip=False).peak()


def peak_with_index(error: Sequence[float], reference: Sequence[float], period: float = 1e-3,
                    params: OscillationParams = OscillationParams()) -> tuple[float, int | None]:
    """The largest statistic [m rms] and the index of the sample it was reached at (None for
    empty arrays): a run's headroom to the interlock, and when it was least."""
    worst, at = 0.0, None

    def note(i: int, detector: OscillationDetector) -> None:
        nonlocal worst, at
        if (now := detector.peak()) > worst:
            worst, at = now, i

    _run(error, reference, period, params, until_trip=False, each=note)
    return worst, at
