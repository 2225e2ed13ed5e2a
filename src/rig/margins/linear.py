"""The linear cross-check: the loop linearised at mid-stroke, margins from python-control.

Nothing here restates a control law or the plant equations: both halves of the loop are
linearised numerically, by central differences on the project's own code about the operating
point (piston at rest at mid-stroke, PL balancing the spring, spool centred, reference held):

- the plant: the discrete map over one period of `rig.plant.Plant.advance` on the state
  (y, ẏ, PL, spool position and rate), Coulomb friction removed (it has no small-signal gain:
  at rest it is stiction, in motion a constant force) and the transport delay taken out and
  put back exactly below;
- the dead time D (the emulator's in-cycle sample-to-actuation time + the plant's delay +
  any extra): with D = n·T + τ the input over a period is u_{k−n−1} for τ and u_{k−n} for
  T − τ, so the map gets two input matrices (from `advance` over τ and over T − τ) and n + 1
  delay states: exact for any D, no Padé approximation;
- the host: the Observer (its Coulomb term removed, as the plant's is) and the controller
  stepped as the cycle steps them, differentiated in their own states (observer x1, x2, d,
  last PL; F̂ for ABSMC, the integral for PID) and in the measured y and PL. For ABSMC and
  SMC this is the small-signal gain of the law from the error states: b0 at the operating
  PL, sat(σ/φ) = σ/φ inside the boundary layer.

The open loop broken at the valve input is L = −H·P; `control.stability_margins` gives its
gain, phase and delay margins (discrete time, the 1 ms period).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rig.control import Observer, make_controller
from rig.plant import Plant, PlantParams

# The host's states as attribute names of the objects the cycle steps.
# (attribute, finite-difference step): observer x1 [m], x2 [m/s], d [m/s²], PL [Pa]; F̂ [m/s³];
# the PID integral [m·s]. Small enough that σ stays inside the boundary layer.
OBSERVER_STATE = (("x1", 1e-6), ("x2", 1e-4), ("d", 1e-2), ("_PL", 1e3))
CONTROLLER_STATE = {"absmc": (("F_hat", 1e-1),), "smc": (), "pid": (("integral", 1e-6),)}
VALVE_INVERSE_STATE = (("u1", 1e-2), ("u2", 1e-2), ("y1", 1e-2), ("y2", 1e-2))
PLANT_STATE = ("y", "v", "PL", "xv", "_xv_rate")


def plant_states(params: PlantParams) -> tuple[str, ...]:
    """The plant's state: an ideal valve (valve_bw_hz = 0) has no spool state of its own."""
    return PLANT_STATE if params.valve_bw_hz > 0.0 else PLANT_STATE[:3]


@dataclass(frozen=True)
class LinearMargins:
    """Margins of the linearised loop; gain in dB, delay in s; inf when there is no crossing."""

    gain_db: float
    phase_deg: float
    delay_s: float
    crossover_hz: float
    closed_loop_stable: bool


def _jacobian(fn: Callable[[np.ndarray], np.ndarray], x0: np.ndarray,
              steps: np.ndarray) -> np.ndarray:
    cols = []
    for i, h in enumerate(steps):
        dx = np.zeros_like(x0)
        dx[i] = h
        cols.append((fn(x0 + dx) - fn(x0 - dx)) / (2.0 * h))
    return np.column_stack(cols) if cols else np.zeros((len(fn(x0)), 0))


def _plant_map(params: PlantParams, period: float, tau: float
               ) -> Callable[[np.ndarray], np.ndarray]:
    """(state, u_old, u_new) -> state after one period: u_old for tau, then u_new."""
    plant = Plant(dataclasses.replace(params, coulomb=0.0, delay_s=0.0))
    names = plant_states(params)
    n = len(names)

    def step(z: np.ndarray) -> np.ndarray:
        plant.reset(0.0)
        for name, value in zip(names, z[:n], strict=True):
            setattr(plant, name, float(value))
        plant.advance(float(z[n]), tau)
        plant.advance(float(z[n + 1]), period - tau)
        return np.array([getattr(plant, name) for name in names])

    return step


def plant_model(params: PlantParams, period: float, dead_time_s: float):
    """The plant with its dead time, u -> [y, PL], as a discrete control.StateSpace."""
    import control

    n = math.floor(dead_time_s / period + 1e-9)
    tau = max(0.0, dead_time_s - n * period)
    step = _plant_map(params, period, tau)
    ns = len(plant_states(params))
    scales = np.array([*(1e-4, 1e-3, 1e4, 1e-7, 1e-4)[:ns], 1e-2, 1e-2])
    jac = _jacobian(step, np.zeros(ns + 2), scales)
    phi, gam_old, gam_new = jac[:, :ns], jac[:, ns], jac[:, ns + 1]
    size = ns + n + 1  # plant states, then u_{k-1} ... u_{k-n-1}
    a = np.zeros((size, size))
    b = np.zeros((size, 1))
    a[:ns, :ns] = phi
    a[:ns, ns + n] += gam_old
    if n == 0:
        b[:ns, 0] += gam_new
    else:
        a[:ns, ns + n - 1] += gam_new
    b[ns, 0] = 1.0
    for j in range(1, n + 1):
        a[ns + j, ns + j - 1] = 1.0
    c = np.zeros((2, size))
    c[0, 0] = 1.0
    c[1, 2] = 1.0
    return control.ss(a, b, c, np.zeros((2, 1)), period)


def host_model(controller: str, model: PlantParams, gain_set: str, gains: dict | None,
               bandwidth_hz: float, period: float):
    """Observer + controller at the operating point, [y, PL] -> u, as a control.StateSpace."""
    import control

    # without its Coulomb term, as the plant is linearised without its friction: kept alone,
    # the term's slope inside its linear zone is a damping the linearised plant does not have
    # (80 Hz valve, 200 N: linear loop unstable, the stack stable at +6.6 dB)
    observer = Observer(dataclasses.replace(model, coulomb=0.0), bandwidth_hz, period)
    law = make_controller(controller, model, gains, gain_set)
    states = [(observer, *s) for s in OBSERVER_STATE]
    states += [(law, *s) for s in CONTROLLER_STATE[controller]]
    valve = getattr(law, "valve", None)  # the sliding-mode laws' valve inverse, if any
    if valve is not None:
        valve.design(period)
        states += [(valve, *s) for s in VALVE_INVERSE_STATE]
    names = [(obj, attr) for obj, attr, _ in states]
    ns = len(names)

    def step(z: np.ndarray) -> np.ndarray:
        observer.reset(0.0, 0.0)
        law.reset()
        for (obj, attr), value in zip(names, z[:ns], strict=True):
            setattr(obj, attr, float(value))
        y, pl = float(z[ns]), float(z[ns + 1])
        observer.update(y, pl)
        law.step(observer.x1, observer.x2, observer.x3, 0.0, 0.0, 0.0, 0.0, pl, period)
        return np.array([*(getattr(obj, attr) for obj, attr in names), law.u_raw])

    scales = np.array([h for _, _, h in states] + [1e-6, 1e3])  # then y [m], PL [Pa]
    jac = _jacobian(step, np.zeros(ns + 2), scales)
    return control.ss(jac[:ns, :ns], jac[:ns, ns:], jac[ns:, :ns], jac[ns:, ns:], period)


def open_loop(plant, host):
    """L = −H·P, the loop broken at the valve input (negative feedback convention)."""
    import control

    return -control.series(plant, host)


def closed_loop_stable(loop) -> bool:
    """Whether the loop L closed with unit negative feedback has every pole in the unit disc."""
    import control

    closed = control.feedback(loop, 1)
    # <= 1 within rounding: a state with no effect (the PID integral at ki = 0) stays at z = 1
    return bool(np.all(np.abs(closed.poles()) <= 1.0 + 1e-9))


def loop_margins(plant, host) -> LinearMargins:
    """Margins of L = −H·P (negative feedback convention) and whether the loop is stable."""
    import control

    loop = open_loop(plant, host)
    # On a grid of ~110 points a decade up to Nyquist: the state-space 'poly' method is
    # ill-conditioned with a dozen delay states and its fallback grid misses crossings (a
    # 3.7 dB margin read as 5.8 dB); this one costs ~1 s (python-control's frd margins).
    omega = np.geomspace(1e-2, 0.999 * math.pi / loop.dt, 600)
    gm, pm, _, _, wgc, _ = control.stability_margins(control.frd(loop, omega))
    stable = closed_loop_stable(loop)
    gain_db = 20.0 * math.log10(gm) if gm and math.isfinite(gm) else math.inf
    if math.isfinite(pm) and wgc and math.isfinite(wgc):
        delay = math.radians(pm) / wgc
        crossover = wgc / (2.0 * math.pi)
    else:
        delay, crossover = math.inf, math.nan
    return LinearMargins(gain_db, float(pm), delay, crossover, stable)


def linear_margins(plant: PlantParams, model: PlantParams, controller: str, gain_set: str,
                   dead_time_s: float, period: float, bandwidth_hz: float = 40.0,
                   gains: dict | None = None) -> LinearMargins:
    """The whole cross-check for one loop: plant (with dead time) and host, linearised."""
    return loop_margins(plant_model(plant, period, dead_time_s),
                        host_model(controller, model, gain_set, gains, bandwidth_hz, period))


def small_signal_stable(plant: PlantParams, model: PlantParams, controller: str,
                        gain_set: str, dead_time_s: float, period: float,
                        bandwidth_hz: float = 40.0, gains: dict | None = None) -> bool:
    """Whether the linearised loop is stable: its closed-loop poles alone, no margins (~40 ms).

    Why the tuner asks (rig.tune.study): the stack's probes see a limit cycle of the piston, as
    the oscillation interlock does, and a sliding-mode law whose loop is unstable inside its
    boundary layer runs one of the valve command that the piston hardly follows, bounded where
    the layer's gain k_sw/φ is cut by sat(σ/φ). The tuned SMC of tools/identify_tune.py's
    fourth plant (linear: −0.2 dB at 85 Hz) held 8.4 dB through the probes while its command
    ran a 0.10 V, 90 Hz limit cycle on a noise-free sensor, the piston 0.2 µm.
    """
    return closed_loop_stable(open_loop(
        plant_model(plant, period, dead_time_s),
        host_model(controller, model, gain_set, gains, bandwidth_hz, period)))
