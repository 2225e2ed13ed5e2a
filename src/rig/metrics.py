"""The paper's performance indices (eq 34) and step-response indices, on recorded arrays.

Eq 34 on a window of N samples of the error e: M_e = max|e|, μ_e = mean|e|, σ_e = std of |e|
(population, 1/N: the paper's formula; ERRATA: it is the deviation of |e|, not of e).  Position
indices are reported in millimetres as in the paper's tables; acceleration indices (stochastic and
El Centro tests, paper Fig 16) in m/s².  Batch numpy, never on the 1 ms path.
"""

from __future__ import annotations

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
