"""Can this cylinder follow this reference at all?  Checked against the plant's hard limits.

The paper's 10 Hz quasi-sine needs ~22 kN from a 4 kN cylinder; no controller fixes that, so a run
should be refused or at least warned about before the valve is enabled.  The check inverts the
model (eqs 1–4) along the reference: force m·ẍ + B·ẋ + K·x (+ Coulomb), load pressure
PL = force / A, load flow QL = A·ẋ + Ct·PL + (Vt/4βe)·ṖL, and the valve voltage that flow needs at
that PL, against stroke, stall force A·Ps, no-load velocity Kq·u_max/A and u_max.
"""

from __future__ import annotations

import numpy as np

from rig.trajectory.base import Reference


def _limit(params: object, name: str) -> float:
    value = getattr(params, name)
    return float(value() if callable(value) else value)


def check_feasibility(
    ref: Reference, plant_params: object, duration: float, dt: float = 1e-4
) -> list[str]:
    """Warnings (empty list = feasible) for `ref` over [0, duration] on `plant_params`."""
    p = plant_params
    t = np.arange(0.0, duration + 0.5 * dt, dt)
    samples = np.array([ref.sample(float(ti)) for ti in t])
    x, v, a, j = samples.T
    m, area, damp, spring = p.m, p.A, p.B, p.K
    friction = getattr(p, "coulomb", 0.0) or 0.0
    force = m * a + damp * v + spring * x + friction * np.sign(v)
    pl = force / area
    pl_dot = (m * j + damp * a + spring * v) / area
    flow = area * v + p.Ct * pl + p.Vt / (4.0 * p.beta_e) * pl_dot
    warnings: list[str] = []

    y_min, y_max = _limit(p, "y_min"), _limit(p, "y_max")
    if x.min() < y_min or x.max() > y_max:
        warnings.append(
            f"stroke: xd spans [{x.min() * 1e3:.1f}, {x.max() * 1e3:.1f}] mm, "
            f"outside the stroke [{y_min * 1e3:.1f}, {y_max * 1e3:.1f}] mm"
        )
    stall = area * p.Ps
    f_peak = float(np.max(np.abs(force)))
    if f_peak > stall:
        warnings.append(
            f"force: peak m·ẍ+B·ẋ+K·x = {f_peak / 1e3:.1f} kN exceeds the stall force "
            f"A·Ps = {stall / 1e3:.2f} kN (load pressure {f_peak / area / 1e5:.0f} bar > Ps)"
        )
    kq_per_volt = p.Cd * p.w * p.ksv / np.sqrt(p.rho)
    v_max = kq_per_volt * p.u_max * np.sqrt(p.Ps) / area
    v_peak = float(np.max(np.abs(v)))
    if v_peak > v_max:
        warnings.append(
            f"velocity: peak |ẋd| = {v_peak:.2f} m/s exceeds the no-load valve limit "
            f"Kq·u_max/A = {v_max:.2f} m/s"
        )
    drop = p.Ps - np.sign(flow) * pl
    if np.any((drop <= 0.0) & (flow != 0.0)):
        warnings.append(
            "voltage: the valve cannot deliver the required flow where Ps − sgn(QL)·PL <= 0 "
            "(the load pressure opposes the supply)"
        )
    else:
        u_req = flow / (kq_per_volt * np.sqrt(np.maximum(drop, 1e-9)))
        u_peak = float(np.max(np.abs(u_req)))
        if u_peak > p.u_max:
            warnings.append(
                f"voltage: the reference needs {u_peak:.1f} V on the valve, beyond u_max = "
                f"{p.u_max:.0f} V"
            )
    return warnings
