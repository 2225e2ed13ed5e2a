"""The project's plant model driven by a recorded command sequence, as the conditioner drives it.

One cycle k of the stack: the conditioner samples y_k, pA_k, pB_k at the SYNC, the host's
command u_k reaches the D/A actuation_s later (the emulator's dead_time_s in lockstep, the
measured sample-to-command time on a bench), and the valve sees it after the plant's own
transport delay. So the model holds u_{k-1} for actuation_s, then u_k to the next sample: the
emulator's own sequence of Plant.advance calls, so with the emulator's parameters and step this
reproduces its plant exactly, and every model detail (valve dynamics, stick-slip friction, end
stops, orifice law) is the one the emulator and the controllers' model share.

Speed: the fit simulates a few seconds of data for every Jacobian column of every iteration.
Plant is plain-float RK4 (~2 µs a step); at plant_dt = 0.1 ms a recorded second costs ~50 ms,
where scipy's solve_ivp would cost seconds (the valve pole and the friction switches make it
take tiny steps). Importable on its own (rig.identify.simulate) for `rig tune` and the margins.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rig.plant import Plant, PlantParams

# s: RK4 step of the fit, the emulator's. At 0.25 ms (40 % faster) the step's own error is
# enough to move the delay/valve-phase trade-off: +27 % on delay_s for a 1.5x-mass plant.
FIT_PLANT_DT = 1e-4


def simulate(params: PlantParams, u: Sequence[float], y0: float, v0: float, PL0: float,
             u_before: float, period: float, actuation_s: float,
             dt: float = FIT_PLANT_DT) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and load pressure [Pa] at the samples after each command of `u` [V].

    The plant starts at y0, v0, PL0 at the sample of u[0], with u_before applied before it;
    element k of the result is the sample one period after u[k] was commanded.
    """
    plant = Plant(params, dt=dt)
    plant.set_state(y0, v0, PL0, u_before)
    advance = plant.advance
    rest = period - actuation_s
    ys = [0.0] * len(u)
    pls = [0.0] * len(u)
    previous = float(u_before)
    for k, uk in enumerate(u):
        if actuation_s > 0.0:
            advance(previous, actuation_s)
        advance(uk, rest)
        previous = uk
        ys[k] = plant.y
        pls[k] = plant.PL
    return np.asarray(ys), np.asarray(pls)


def chamber_pressures(params: PlantParams, PL: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pA, pB [Pa] of the model's symmetric valve (return at 0 Pa) for load pressures PL."""
    return 0.5 * (params.Ps + PL), 0.5 * (params.Ps - PL)
