"""A recording of the model's own response, for the fit's tests (no stack run)."""

from __future__ import annotations

import numpy as np

from rig.identify.excitation import multisine
from rig.identify.fit import Recording
from rig.identify.simulate import chamber_pressures, simulate

PERIOD = 1e-3


def synthetic_recording(truth, seconds: float, seed: int, band: tuple[float, float] = (2.0, 100.0),
                        amplitude: float = 0.6) -> Recording:
    """The model's response to a multisine (peak `amplitude` V over `band` Hz) on a slow sine
    that moves the piston by ~10 mm at 0.6 V, sampled one period late as the conditioner
    samples it, with the sensors' noise."""
    rng = np.random.default_rng(seed)
    n = round(seconds / PERIOD)
    u = (multisine(n, PERIOD, *band, amplitude, 1.0)
         + amplitude / 3.0 * np.sin(np.pi * PERIOD * np.arange(n)))
    y, pl = simulate(truth, u.tolist(), 0.0, 0.0, 0.0, 0.0, PERIOD, 3e-4)
    y = np.concatenate([[0.0], y[:-1]]) + rng.normal(0.0, 4e-6, n)
    pa, pb = (p + rng.normal(0.0, 400.0, n)
              for p in chamber_pressures(truth, np.concatenate([[0.0], pl[:-1]])))
    return Recording(u=u, y=y, pa=pa, pb=pb, v=np.gradient(y, PERIOD), period=PERIOD,
                     actuation_s=3e-4)
