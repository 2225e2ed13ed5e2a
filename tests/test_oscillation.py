"""The oscillation detector alone (rig.host.oscillation): its bound, its silence, its arrays.

Synthetic signals in metres at T = 1 ms: a reference xd, the piston y, the error e = xd − y. A
limit cycle is a sinusoid the piston makes on top of what it tracks, switched on at ONSET.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.host.oscillation import (
    RANGES,
    OscillationDetector,
    OscillationParams,
    first_trip,
    peak_statistic,
)

T = 1e-3
ONSET = 2000
N = 4000
DEFAULT = OscillationParams()
t = np.arange(N) * T


def sine_reference(amplitude: float = 0.060, frequency: float = 1.0) -> np.ndarray:
    return amplitude * np.sin(2 * np.pi * frequency * t)


def limit_cycle(amplitude: float, frequency: float, onset: int = ONSET) -> np.ndarray:
    lc = amplitude * np.sin(2 * np.pi * frequency * (t - onset * T))
    lc[:onset] = 0.0
    return lc


@pytest.mark.parametrize("frequency", [5.0, 10.0, 33.0, 60.0])
@pytest.mark.parametrize("reference", ["hold", "sine"])
def test_a_limit_cycle_trips_within_the_bound_of_its_onset(frequency, reference):
    # The module's stated bound: amplitude >= 3 x threshold at >= 5 Hz trips <= 0.25 s after
    # its onset, whether the piston holds still or tracks the paper's 60 mm, 1 Hz sine.
    xd = np.zeros(N) if reference == "hold" else sine_reference()
    y = xd + limit_cycle(3 * DEFAULT.threshold_m, frequency)
    k = first_trip(xd - y, xd)
    assert k is not None
    assert ONSET < k <= ONSET + round(0.25 / T)


def test_a_larger_limit_cycle_trips_sooner():
    xd = sine_reference()
    small = first_trip(-limit_cycle(3 * DEFAULT.threshold_m, 33.0), xd)
    large = first_trip(-limit_cycle(10 * DEFAULT.threshold_m, 33.0), xd)
    assert large < small


def test_an_oscillation_below_the_threshold_is_not_a_trip():
    xd = sine_reference()
    e = -limit_cycle(0.5 * DEFAULT.threshold_m, 33.0)
    assert first_trip(e, xd) is None
    # The statistic sees it (rms of the high-passed motion) but stays below the threshold.
    assert 0.2 * DEFAULT.threshold_m < peak_statistic(e, xd) < DEFAULT.threshold_m


def test_a_reference_that_cannot_be_followed_is_not_an_oscillation():
    # The paper's 10 Hz, 30 mm quasi-sine is beyond the valve: the piston barely moves and the
    # error is as large as the reference, at the reference's frequency. The piston moves less
    # than the reference asks for: no trip.
    xd = 0.030 * np.arctan(np.sin(2 * np.pi * 10.0 * t)) / np.arctan(1.0)
    y = 0.2 * np.roll(xd, 20)
    assert peak_statistic(xd - y, xd) == 0.0


def test_a_broadband_reference_tracked_well_is_silent():
    # White noise through a 30 Hz low-pass as xd (up to ~20 mm), followed with a 2 ms lag.
    rng = np.random.default_rng(1)
    a = math.exp(-2 * math.pi * 30.0 * T)
    xd = np.zeros(N)
    w = rng.normal(0.0, 0.002, N)
    for i in range(1, N):
        xd[i] = a * xd[i - 1] + w[i]
    y = np.roll(xd, 2)
    y[:2] = 0.0
    assert first_trip(xd - y, xd) is None


def test_a_constant_offset_at_the_start_is_no_transient():
    # The filters start primed on the first sample: enabling 50 mm off centre is not a swing.
    xd = np.full(N, 0.050)
    assert peak_statistic(np.zeros(N), xd) == 0.0


def test_the_array_function_runs_the_very_same_detector():
    xd = sine_reference()
    e = -limit_cycle(4 * DEFAULT.threshold_m, 20.0)
    det = OscillationDetector(DEFAULT, T)
    live = None
    for i, (ei, xi) in enumerate(zip(e, xd, strict=True)):
        if det.update(float(ei), float(xi)) and live is None:
            live = i
    assert live == det.trip_cycle == first_trip(e, xd)
    assert det.tripped
    assert det.peak() == pytest.approx(peak_statistic(e, xd), rel=1e-12)
    assert det.peak() >= det.statistic() > DEFAULT.threshold_m
    det.reset()
    assert not det.tripped and det.trip_cycle == -1 and det.peak() == 0.0


def test_the_hold_delays_the_trip_by_its_length():
    xd = sine_reference()
    e = -limit_cycle(4 * DEFAULT.threshold_m, 33.0)
    short = first_trip(e, xd, params=OscillationParams(hold_s=0.0))
    held = first_trip(e, xd, params=OscillationParams(hold_s=0.1))
    # 100 cycles, plus at most the half period (15 ms) in which the rising power's ripple may
    # dip below the threshold once more and restart the hold.
    assert 100 <= held - short <= 115


def test_a_non_finite_sample_fails_safe():
    # A NaN would poison the filters for good and silence every comparison: it trips instead,
    # after the hold, like a limit cycle.
    e = np.zeros(N)
    e[ONSET] = math.nan
    assert first_trip(e, np.zeros(N)) == ONSET + round(DEFAULT.hold_s / T)


def test_arrays_of_different_lengths_are_refused():
    with pytest.raises(ValueError, match="differ in length"):
        first_trip(np.zeros(10), np.zeros(11))


@pytest.mark.parametrize("key", sorted(RANGES))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "below", "above"])
def test_parameters_outside_their_range_are_refused(key, bad):
    low, high = RANGES[key]
    value = {"below": low - 1e-3 * (high - low) - 1e-9,
             "above": high * 1.001 + 1e-9}.get(bad, bad)
    with pytest.raises(ValueError, match=key):
        OscillationParams(**{key: value})


def test_a_high_pass_beyond_the_period_is_refused():
    with pytest.raises(ValueError, match="period"):
        OscillationDetector(OscillationParams(highpass_hz=50.0), 0.01)
