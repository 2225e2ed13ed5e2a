"""The designed perturbation of an identification run, added to the position loop's valve voltage.

Closed-loop identification: a conservative position loop holds the piston in its window while a
perturbation with a known, rich spectrum is added to its output, so the plant input u (the
loop's output plus the perturbation) excites every frequency of interest, including the
hydraulic resonance, the valve's roll-off and the delay's phase, which a reference change
filtered by a slow loop would not. The perturbation is computed before the run into one
array('d'); on the 1 ms path ExcitedController adds one element of it per cycle (plain floats,
O(1), nothing allocated), so neither cycle.py nor the controllers change.

- multisine: harmonics of 1/period_s, log-spaced between f_min and f_max, equal amplitudes and
  Schroeder phases (low crest factor), scaled to the operator's peak voltage;
- prbs: a maximum-length binary sequence (±amplitude) clocked at ~f_max/0.4, whose spectrum is
  flat to within 3 dB up to ~f_max and has its first line at or below f_min.

Both start after the reference's ramp-in and settle time, faded in over FADE_S by a raised
cosine, so the loop is enabled without a kick.
"""

from __future__ import annotations

import math
from array import array

import numpy as np

FADE_S = 0.5
MAX_LINES = 80  # multisine lines; more adds little and lowers each line's amplitude
PRBS_BANDWIDTH = 0.4  # flat band of a PRBS as a fraction of its clock frequency


def multisine(n: int, period: float, f_min: float, f_max: float, amplitude: float,
              period_s: float) -> np.ndarray:
    """n samples (every `period` s) of a multisine whose peak is `amplitude`."""
    f0 = 1.0 / period_s
    lo, hi = max(1, math.ceil(f_min / f0 - 1e-9)), math.floor(f_max / f0 + 1e-9)
    if hi < lo:
        raise ValueError(f"no harmonic of {f0:g} Hz between {f_min:g} and {f_max:g} Hz")
    lines = np.unique(np.round(np.geomspace(lo, hi, MAX_LINES)).astype(int))
    k = np.arange(1, len(lines) + 1)
    phases = -math.pi * k * (k - 1) / len(lines)
    t_period = np.arange(round(period_s / period)) * period
    one = np.sin(2.0 * math.pi * f0 * np.outer(t_period, lines) + phases).sum(axis=1)
    one *= amplitude / np.max(np.abs(one))
    return np.resize(one, n)


def prbs(n: int, period: float, f_min: float, f_max: float, amplitude: float) -> np.ndarray:
    """n samples of a ±amplitude maximum-length sequence, each bit held a whole number of
    periods, long enough that its fundamental is at or below f_min."""
    from scipy.signal import max_len_seq

    hold = max(1, math.floor(PRBS_BANDWIDTH / (f_max * period)))
    bits = 4
    while (2**bits - 1) * hold * period < 1.0 / f_min and bits < 20:
        bits += 1
    seq = max_len_seq(bits)[0].astype(float) * 2.0 - 1.0
    return np.resize(np.repeat(seq * amplitude, hold), n)


def excitation_buffer(signal: str, n_cycles: int, period: float, start_s: float,
                      f_min: float, f_max: float, amplitude: float,
                      period_s: float) -> array:
    """The per-cycle perturbation [V] of a whole run: zero until start_s, faded in, then the
    designed signal; array('d') so the cycle indexes plain floats."""
    start = round(start_s / period)
    body_n = max(0, n_cycles - start)
    if signal == "multisine":
        body = multisine(body_n, period, f_min, f_max, amplitude, period_s)
    else:
        body = prbs(body_n, period, f_min, f_max, amplitude)
    fade = np.ones(body_n)
    n_fade = min(body_n, round(FADE_S / period))
    fade[:n_fade] = 0.5 - 0.5 * np.cos(math.pi * np.arange(n_fade) / max(1, n_fade))
    out = np.zeros(n_cycles)
    out[start:] = body * fade
    return array("d", out.tolist())


class ExcitedController:
    """A position controller whose output gets the next sample of a precomputed perturbation.

    The sum is saturated at ±u_max like every controller's output; u_raw, saturated, sigma and
    F_hat are the attributes the cycle reads after step().
    """

    __slots__ = ("F_hat", "_buffer", "_i", "_n", "inner", "name", "saturated", "sigma",
                 "u_max", "u_raw")  # fmt: skip

    def __init__(self, inner, buffer: array, u_max: float) -> None:
        self.inner = inner
        self.name = inner.name
        self._buffer = buffer
        self._n = len(buffer)
        self.u_max = float(u_max)
        self.sigma = 0.0
        self.F_hat = 0.0
        self.reset()

    def reset(self) -> None:
        """Restart the perturbation with the loop (called when the output is enabled)."""
        self.inner.reset()
        self._i = 0
        self.u_raw = 0.0
        self.saturated = False

    def step(self, x1: float, x2: float, x3: float, xd: float, xd1: float, xd2: float,
             xd3: float, PL: float, dt: float) -> float:
        inner = self.inner
        u = inner.step(x1, x2, x3, xd, xd1, xd2, xd3, PL, dt)
        i = self._i
        d = self._buffer[i] if i < self._n else 0.0
        self._i = i + 1
        self.sigma = inner.sigma
        self.F_hat = inner.F_hat
        self.u_raw = inner.u_raw + d
        u += d
        u_max = self.u_max
        if u > u_max:
            self.saturated = True
            return u_max
        if u < -u_max:
            self.saturated = True
            return -u_max
        self.saturated = inner.saturated
        return u
