"""The paper's performance indices (eq 34) and step-response indices, on recorded arrays.

Eq 34 on a window of N samples of the error e: M_e = max|e|, μ_e = mean|e|, σ_e = std of |e|
(population, 1/N: the paper's formula; ERRATA: it is the deviation of |e|, not of e).  Position
indices are reported in millimetres as in the paper's tables; acceleration indices (stochastic and
El Centro tests, paper Fig 16) in m/s².  Batch numpy, never on the 1 ms path.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike


class MetricsError(ValueError):
    """Arrays that cannot be scored: mismatched lengths or an empty window."""


def _window(
    t: ArrayLike, *series: ArrayLike, window: tuple[float, float] | None
) -> tuple[np.ndarray, list[np.ndarray], tuple[float, float]]:
    t = np.asarray(t, dtype=float)
    arrays = [np.asarray(s, dtype=float) for s in series]
    if any(a.shape != t.shape for a in arrays):
        raise MetricsError("metrics: time and signal arrays differ in length")
    lo, hi = (-np.inf, np.inf) if window is None else window
    mask = (t >= lo) & (t <= hi)
    if not mask.any():
        raise MetricsError(f"metrics: no samples in the window {window}")
    tw = t[mask]
    return tw, [a[mask] for a in arrays], (float(tw[0]), float(tw[-1]))


def _indices(e: np.ndarray) -> tuple[float, float, float]:
    ae = np.abs(e)
    return float(ae.max()), float(ae.mean()), float(ae.std())


def tracking_indices(
    t: ArrayLike,
    reference: ArrayLike,
    measured: ArrayLike,
    window: tuple[float, float] | None = None,
) -> dict[str, object]:
    """Eq 34 on position e = reference − measured [m], over t in `window` (all samples if None).

    Returns M_e_mm, mu_e_mm, sigma_e_mm and window_s = (first, last) sample time scored [s].
    """
    _, (r, y), span = _window(t, reference, measured, window=window)
    me, mu, sd = _indices(r - y)
    return {"M_e_mm": me * 1e3, "mu_e_mm": mu * 1e3, "sigma_e_mm": sd * 1e3, "window_s": span}


def acceleration_indices(
    t: ArrayLike,
    reference: ArrayLike,
    measured: ArrayLike,
    window: tuple[float, float] | None = None,
) -> dict[str, object]:
    """Eq 34 on acceleration [m/s²]: M_e_m_s2, mu_e_m_s2, sigma_e_m_s2, window_s."""
    _, (r, a), span = _window(t, reference, measured, window=window)
    me, mu, sd = _indices(r - a)
    return {"M_e_m_s2": me, "mu_e_m_s2": mu, "sigma_e_m_s2": sd, "window_s": span}


def step_metrics(
    t: ArrayLike,
    measured: ArrayLike,
    *,
    y_initial: float,
    y_final: float,
    t_step: float = 0.0,
    band: float = 0.02,
    steady_state_s: float = 0.5,
) -> dict[str, object]:
    """Settling time, overshoot and steady-state error of a step from y_initial to y_final [m].

    - settling_time_s: from t_step to the last time |y − y_final| exceeds band·|step| (2 %);
      inf if the response is still outside the band at the end of the record.
    - overshoot_pct: the furthest excursion beyond y_final, in the direction of the step, as a
      percentage of |step| (0 if the response never passes y_final).
    - steady_state_error_mm: mean |y_final − y| over the last `steady_state_s` of the record.
    """
    tw, (y,), span = _window(t, measured, window=(t_step, np.inf))
    step = y_final - y_initial
    if step == 0.0:
        raise MetricsError("step_metrics: y_final equals y_initial, the step has no size")
    outside = np.abs(y - y_final) > band * abs(step)
    if not outside.any():
        settling = 0.0
    elif outside[-1]:
        settling = float("inf")
    else:
        last = int(np.flatnonzero(outside)[-1])
        settling = float(tw[last + 1] - t_step)
    beyond = (y - y_final) * np.sign(step)
    overshoot = max(0.0, float(beyond.max())) / abs(step) * 100.0
    tail = tw >= tw[-1] - steady_state_s
    sse = float(np.mean(np.abs(y_final - y[tail])))
    return {
        "settling_time_s": settling,
        "overshoot_pct": overshoot,
        "steady_state_error_mm": sse * 1e3,
        "window_s": span,
    }


# --- the same indices on a record fed in chunks (a run of any length, in fixed memory) --------


class RunningIndices:
    """Eq 34 on |e| fed chunk by chunk: M_e, μ_e and σ_e of the whole record.

    Each chunk's max, mean and population variance come from `_indices`; the mean and the sum
    of squared deviations are combined by the pairwise update of Chan, Golub and LeVeque, so
    the result is the batch one to rounding, whatever the chunking.
    """

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.peak = 0.0
        self.span = (math.nan, math.nan)

    def add(self, t: np.ndarray, e: np.ndarray) -> None:
        """Samples `e` at times `t` (already inside the scoring window)."""
        k = len(e)
        if k == 0:
            return
        peak, mean, sd = _indices(e)
        n = self.n
        total = n + k
        delta = mean - self.mean
        self.mean = mean if n == 0 else self.mean + delta * k / total
        self.m2 += sd * sd * k + (delta * delta * n * k / total if n else 0.0)
        self.peak = max(self.peak, peak)
        self.span = (float(t[0]) if n == 0 else self.span[0], float(t[-1]))
        self.n = total

    def indices(self) -> tuple[float, float, float, tuple[float, float]]:
        """(M_e, μ_e, σ_e, (first, last) time scored); MetricsError if nothing was added."""
        if self.n == 0:
            raise MetricsError("metrics: no samples in the window")
        return self.peak, self.mean, math.sqrt(self.m2 / self.n), self.span


class RunningStep:
    """`step_metrics` on a record fed chunk by chunk, y_initial and y_final read from the
    reference as the batch caller does (the first sample at t_step, the last sample).

    y_final is only known at the end, so each chunk is scored against the reference's latest
    value; that is the batch result as long as the reference no longer moves (a settled step)
    by more than MOVED_FRACTION of the step between chunks (a prefiltered step still creeps by
    a few ulps for seconds; 1e-6 of 50 mm is 50 nm, against a 1 mm band and a 4 µm A/D code).
    If it did move more (a step less than ~1.5 s before the end of a block of the run's trace,
    with the 2 Hz prefilter), `result()` raises MetricsError rather than return a guess.
    """

    MOVED_FRACTION = 1e-6

    def __init__(self, t_step: float, band: float = 0.02, steady_state_s: float = 0.5) -> None:
        self.t_step = t_step
        self.band = band
        self.steady_state_s = steady_state_s
        self.y_initial: float | None = None
        self.y_final: float | None = None
        self.moved = False
        self.settled_at: float | None = None  # time after the last sample outside the band
        self.y_max = -math.inf
        self.y_min = math.inf
        self.first = math.nan
        self.tail_t = np.zeros(0)
        self.tail_y = np.zeros(0)

    def add(self, t: np.ndarray, xd: np.ndarray, y: np.ndarray) -> None:
        after = t >= self.t_step
        if not after.any():
            return
        t, xd, y = t[after], xd[after], y[after]
        if self.y_initial is None:
            self.y_initial, self.first = float(xd[0]), float(t[0])
        y_final = float(xd[-1])
        if self.y_final is not None:
            moved = abs(y_final - self.y_final)
            self.moved |= moved > self.MOVED_FRACTION * abs(y_final - self.y_initial)
        self.y_final = y_final
        outside = np.abs(y - y_final) > self.band * abs(y_final - self.y_initial)
        if outside.any():
            last = int(np.flatnonzero(outside)[-1])
            self.settled_at = math.inf if last == len(t) - 1 else float(t[last + 1])
        elif self.settled_at == math.inf:
            self.settled_at = float(t[0])
        self.y_max = max(self.y_max, float(y.max()))
        self.y_min = min(self.y_min, float(y.min()))
        tail_t = np.concatenate((self.tail_t, t))
        keep = tail_t >= tail_t[-1] - self.steady_state_s
        self.tail_t, self.tail_y = tail_t[keep], np.concatenate((self.tail_y, y))[keep]

    def result(self) -> dict[str, object]:
        if self.y_initial is None or self.y_final is None:
            raise MetricsError(f"step_metrics: no samples after t_step = {self.t_step} s")
        if self.moved:
            raise MetricsError("step_metrics: the reference still moved after a chunk was "
                               "scored, so its final value is not known in time")
        step = self.y_final - self.y_initial
        if step == 0.0:
            raise MetricsError("step_metrics: y_final equals y_initial, the step has no size")
        settling = 0.0 if self.settled_at is None else self.settled_at - self.t_step
        beyond = self.y_max - self.y_final if step > 0 else self.y_final - self.y_min
        return {
            "settling_time_s": settling,
            "overshoot_pct": max(0.0, beyond) / abs(step) * 100.0,
            "steady_state_error_mm": float(np.mean(np.abs(self.y_final - self.tail_y))) * 1e3,
            "window_s": (self.first, float(self.tail_t[-1])),
        }


class RunMetrics:
    """The summary's metrics of a run (``rig run``), fed one block of cycles at a time.

    The same indices as ``tracking_indices`` (and ``acceleration_indices`` for an acceleration
    reference, ``step_metrics`` for a step) over t >= start_s, plus the saturated fraction, in
    memory that does not grow with the run: a 24 h run is scored like a 1 min one. A run that
    ended before start_s is scored on its last sample, as the batch functions would be on the
    window (t_end, t_end).
    """

    def __init__(self, start_s: float, acceleration: bool = False,
                 t_step: float | None = None) -> None:
        self.start_s = start_s
        self.position = RunningIndices()
        self.acceleration = RunningIndices() if acceleration else None
        self.step = RunningStep(t_step) if t_step is not None else None
        self.t_step = t_step
        self.samples = 0
        self.saturated = 0
        self._last: tuple[np.ndarray, ...] | None = None

    def add(self, t: np.ndarray, xd: np.ndarray, y: np.ndarray, xd2: np.ndarray,
            x3: np.ndarray, sat: np.ndarray) -> None:
        """One block of per-cycle values, in time order after the blocks before it."""
        if not len(t):
            return
        self.samples += len(t)
        self.saturated += int(np.count_nonzero(sat))
        scored = t >= self.start_s
        self.position.add(t[scored], (xd - y)[scored])
        if self.acceleration is not None:
            self.acceleration.add(t[scored], (xd2 - x3)[scored])
        if self.step is not None:
            self.step.add(t, xd, y)
        self._last = tuple(a[-1:].copy() for a in (t, xd, y, xd2, x3))

    def result(self) -> dict[str, object]:
        """The summary's ``metrics`` (MetricsError when there is nothing to score)."""
        position, acceleration = self.position, self.acceleration
        if position.n == 0 and self._last is not None:  # stopped before the window opened
            t, xd, y, xd2, x3 = self._last
            position = RunningIndices()
            position.add(t, xd - y)
            if acceleration is not None:
                acceleration = RunningIndices()
                acceleration.add(t, xd2 - x3)
        peak, mean, sd, span = position.indices()
        metrics: dict[str, object] = {"M_e_mm": peak * 1e3, "mu_e_mm": mean * 1e3,
                                      "sigma_e_mm": sd * 1e3, "window_s": list(span)}
        if acceleration is not None:
            peak, mean, sd, span = acceleration.indices()
            metrics["acceleration"] = {"M_e_m_s2": peak, "mu_e_m_s2": mean,
                                       "sigma_e_m_s2": sd, "window_s": list(span)}
        if self.step is not None:
            ended = float(self._last[0][0]) if self._last is not None else -math.inf
            if ended <= self.t_step:  # stopped (or --duration) before the step
                metrics["step"] = None
            else:
                try:
                    step = self.step.result()
                    step["window_s"] = list(step["window_s"])
                except MetricsError as exc:  # the position indices still hold
                    step = {"error": str(exc)}
                metrics["step"] = step
        return metrics

    @property
    def saturated_fraction(self) -> float:
        return self.saturated / self.samples if self.samples else 0.0
