"""Can this cylinder follow this reference at all?  Checked against the plant's hard limits.

The paper's 10 Hz quasi-sine needs ~22 kN from a 4 kN cylinder; no controller fixes that, so a run
should be refused or at least warned about before the valve is enabled.  The check inverts the
model (eqs 1–4) along the reference: force m·ẍ + B·ẋ + K·x (+ Coulomb), load pressure
PL = force / A, load flow QL = A·ẋ + Ct·PL + (Vt/4βe)·ṖL, and the valve voltage that flow needs at
that PL, against stroke, stall force A·Ps, no-load velocity Kq·u_max/A and u_max.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.trajectory.base import Reference


def _limit(params: object, name: str) -> float:
    value = getattr(params, name)
    return float(value() if callable(value) else value)


# The reference is checked over its first and its last CHECK_WINDOW_S seconds (all of it when
# it is shorter), in chunks of CHUNK samples: what the check costs is bounded whatever the run's
# duration. Every shipped kind is a ramp-in followed by a stationary or settling signal (a
# periodic sine, a quasi-sine whose envelope only rises, a settled step, a finite record that
# ends at rest), so its extremes lie in those windows.
CHECK_WINDOW_S = 30.0
CHUNK = 8192


@dataclass
class Envelope:
    """Extremes of the reference and of what following it needs (see the module docstring)."""

    x_min: float = math.inf
    x_max: float = -math.inf
    f_peak: float = 0.0
    v_peak: float = 0.0
    u_peak: float = 0.0
    opposed: bool = False  # somewhere the load pressure opposes the supply


def _windows(ref: Reference, duration: float, dt: float) -> list[tuple[float, float]]:
    """The spans checked: [0, W], [duration − W, duration] and W after a step's time (merged
    where they meet); a finite record (ref.duration_s) up to 2·W long is checked whole."""
    window = CHECK_WINDOW_S
    record = getattr(ref, "duration_s", None)
    if record is not None and record + dt < 2 * window:
        window = max(window, record + dt)
    spans = [(0.0, window), (duration - window, duration)]
    t_step = getattr(ref, "t_step_s", None)
    if t_step is not None and t_step < duration:
        spans.append((t_step, t_step + window))
    merged: list[tuple[float, float]] = []
    for lo, hi in sorted((max(0.0, lo), min(duration, hi)) for lo, hi in spans):
        if merged and lo <= merged[-1][1] + dt:
            merged[-1] = (merged[-1][0], max(merged[-1][1], hi))
        else:
            merged.append((lo, hi))
    return merged


def reference_envelope(ref: Reference, plant_params: object, duration: float,
                       dt: float = 1e-4) -> Envelope:
    """Scan `ref` over bounded windows of [0, duration] on the model `plant_params`."""
    p = plant_params
    env = Envelope()
    friction = getattr(p, "coulomb", 0.0) or 0.0
    kq_per_volt = p.flow_gain
    for start, end in _windows(ref, duration, dt):
        n_total = round((end - start) / dt) + 1
        for first in range(0, n_total, CHUNK):
            t = start + dt * np.arange(first, min(first + CHUNK, n_total))
            x, v, a, j = np.array([ref.sample(float(ti)) for ti in t]).T
            force = p.m * a + p.B * v + p.K * x + friction * np.sign(v)
            pl = force / p.A
            pl_dot = (p.m * j + p.B * a + p.K * v) / p.A
            flow = p.A * v + p.Ct * pl + p.Vt / (4.0 * p.beta_e) * pl_dot
            drop = p.Ps - np.sign(flow) * pl
            env.x_min = min(env.x_min, float(x.min()))
            env.x_max = max(env.x_max, float(x.max()))
            env.f_peak = max(env.f_peak, float(np.max(np.abs(force))))
            env.v_peak = max(env.v_peak, float(np.max(np.abs(v))))
            env.opposed = env.opposed or bool(np.any((drop <= 0.0) & (flow != 0.0)))
            u_req = flow / (kq_per_volt * np.sqrt(np.maximum(drop, 1e-9)))
            env.u_peak = max(env.u_peak, float(np.max(np.abs(u_req))))
    return env


def check_feasibility(
    ref: Reference, plant_params: object, duration: float, dt: float = 1e-4
) -> list[str]:
    """Warnings (empty list = feasible) for `ref` over [0, duration] on `plant_params`."""
    return feasibility_warnings(reference_envelope(ref, plant_params, duration, dt),
                                plant_params)


def feasibility_warnings(env: Envelope, p: object) -> list[str]:
    """What in `env` the plant `p` cannot do: stroke, stall force, velocity, valve voltage."""
    warnings: list[str] = []
    y_min, y_max = _limit(p, "y_min"), _limit(p, "y_max")
    if env.x_min < y_min or env.x_max > y_max:
        warnings.append(
            f"stroke: xd spans [{env.x_min * 1e3:.1f}, {env.x_max * 1e3:.1f}] mm, "
            f"outside the stroke [{y_min * 1e3:.1f}, {y_max * 1e3:.1f}] mm"
        )
    area = p.A
    stall = area * p.Ps
    if env.f_peak > stall:
        warnings.append(
            f"force: peak m·ẍ+B·ẋ+K·x = {env.f_peak / 1e3:.1f} kN exceeds the stall force "
            f"A·Ps = {stall / 1e3:.2f} kN (load pressure {env.f_peak / area / 1e5:.0f} bar > Ps)"
        )
    v_max = p.flow_gain * p.u_max * math.sqrt(p.Ps) / area
    if env.v_peak > v_max:
        warnings.append(
            f"velocity: peak |ẋd| = {env.v_peak:.2f} m/s exceeds the no-load valve limit "
            f"Kq·u_max/A = {v_max:.2f} m/s"
        )
    if env.opposed:
        warnings.append(
            "voltage: the valve cannot deliver the required flow where Ps − sgn(QL)·PL <= 0 "
            "(the load pressure opposes the supply)"
        )
    elif env.u_peak > p.u_max:
        warnings.append(
            f"voltage: the reference needs {env.u_peak:.1f} V on the valve, beyond u_max = "
            f"{p.u_max:.0f} V"
        )
    return warnings
