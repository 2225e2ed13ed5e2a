"""The fit's first guess: the plant's two equations regressed on the measured signals.

Output-error least squares (rig.identify.fit) is local: started from a prior far from the
plant (a load three times the prior's mass, a valve three times slower), friction's staircase
and the valve/delay trade-off stop it in an optimum that reproduces the recording to 2-15 %
with every value off. But a recording of position and both chamber pressures measures each of
the model's equations on its own, and each is linear in most of its parameters:

    y''  = (A/m)·PL − (B/m)·y' − (K/m)·y − (Fc/m)·sgn(y')              (force balance)
    PL'  = kp·(−A·y' − Ct·PL + w·Cd/√ρ·xv·√(Ps − sgn(xv)·PL)),  kp = 4βe/Vt   (continuity)

with xv the spool's answer (ωv, ζv) to the command, delayed by τ. The force balance is one
linear least squares; the continuity is linear for each (ωv, ζv, τ), so a grid over those three
with the linear solve inside finds its global optimum (variable projection). This is the
classical equation-error estimate that starts a prediction-error fit. Both sides are low-passed
by one zero-phase filter (a linear filter keeps a linear equation true) to tame the
differentiated noise, and the differentiated signal (y'', PL') is the regressand: noise in a
regressor biases its coefficient toward 0 (a 35 % light mass at a 80 Hz cut-off), noise in the
regressand only scatters it. Samples at rest are left out of the force balance: there friction
is whatever holds the piston, not Fc·sgn(y').

The guess is a start, never an estimate: rig.identify.fit starts from it or from the prior,
whichever the model reproduces the recording better from, and its own fit decides.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from rig.identify.fit import BY_NAME, Recording
from rig.plant import PlantParams

LOWPASS_FRACTION = 0.1  # the zero-phase low-pass's corner, as a fraction of the sample rate
MOVING_FRACTION = 0.2  # |y'| above this many of its std: the samples the force balance uses
SUBSTEPS = 20  # command grid steps per sample: the delay's resolution is period/SUBSTEPS
REFINEMENTS = 2  # zooms of the valve grid around its best point
PAD_S = 0.2  # s filtered on each side of the fit window (the filter's edge transient)
# The valve grid, spanning the fit's bounds (rig.identify.fit.PARAMS)
VALVE_HZ = tuple(float(f) for f in np.geomspace(5.0, 2000.0, 34))
VALVE_ZETA = (0.15, 0.25, 0.35, 0.5, 0.65, 0.8, 1.0, 1.25, 1.6, 2.0, 2.5, 3.0)


@dataclasses.dataclass(frozen=True)
class Signals:
    """The fit window's samples, low-passed, with their derivatives (SI)."""

    y: np.ndarray
    v: np.ndarray
    acc: np.ndarray
    pl: np.ndarray
    dpl: np.ndarray
    pl_raw: np.ndarray  # unfiltered: the orifice law is applied before filtering
    u: np.ndarray  # the commands of the padded window
    window: slice  # the fit window's samples within the padded ones


def first_guess(rec: Recording, base: PlantParams, fit_range: tuple[int, int]) -> PlantParams:
    """`base` with every parameter both equations determine replaced by its equation-error
    estimate (the geometry, Ps and the prior's Cd, ksv, ρ kept). Raises ValueError when the
    recording cannot determine them (no motion, a degenerate regression)."""
    sig = _signals(rec, fit_range)
    if not np.ptp(sig.u[sig.window]) > 0.0:
        raise ValueError("the command did not change: nothing excited the plant")
    try:
        mechanical = _force_balance(sig, base.A)
        hydraulic = _continuity(sig, rec, base)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"the regressions are degenerate ({exc})") from None
    values = {**mechanical, **hydraulic}
    for name, value in values.items():
        spec = BY_NAME[name]
        if not math.isfinite(value):
            raise ValueError(f"{name}: the regression gave {value}")
        values[name] = min(spec.upper, max(spec.lower, value))
    return dataclasses.replace(base, **values)


def _signals(rec: Recording, fit_range: tuple[int, int]) -> Signals:
    i0, i1 = fit_range
    if i1 - i0 < 50:
        raise ValueError("too few samples")
    pad = round(PAD_S / rec.period)
    lo, hi = max(0, i0 - pad), min(len(rec.u), i1 + pad)
    y, pl = _smooth(rec.y[lo:hi]), _smooth(rec.pl[lo:hi])
    v = _derivative(y, rec.period)
    return Signals(y=y, v=v, acc=_derivative(v, rec.period), pl=pl,
                   dpl=_derivative(pl, rec.period), pl_raw=rec.pl[lo:hi], u=rec.u[lo:hi],
                   window=slice(i0 - lo, i1 - lo))


def _smooth(x: np.ndarray) -> np.ndarray:
    """x (samples along the last axis) low-passed without lag."""
    from scipy.signal import butter, sosfiltfilt

    return sosfiltfilt(butter(4, 2.0 * LOWPASS_FRACTION, output="sos"), x, axis=-1)


def _derivative(x: np.ndarray, period: float) -> np.ndarray:
    """Fourth-order central difference (0.5 % low at 0.1 of the sample rate, where the
    two-point one is 6.5 % low and would bias βe by as much); the ends repeat."""
    d = np.empty_like(x)
    d[2:-2] = (x[:-4] - 8.0 * x[1:-3] + 8.0 * x[3:-1] - x[4:]) / (12.0 * period)
    d[:2], d[-2:] = d[2], d[-3]
    return d


def _force_balance(sig: Signals, area: float) -> dict[str, float]:
    """m, B, K, Fc from y'' regressed on A·PL, −y', −y, −sgn(y') and a constant (a load's
    preload or a sensor offset, which the model does not have), each coefficient ≥ 0. The
    sign is the low-passed velocity's, not a low-passed sign: they differ only near a
    reversal, and the samples near one (slow) are not used."""
    from scipy.optimize import lsq_linear

    w = sig.window
    v = sig.v[w]
    moving = np.abs(v) > MOVING_FRACTION * np.std(v)
    if moving.sum() < 20:
        raise ValueError("the piston hardly moved")
    columns = np.column_stack([area * sig.pl[w], -v, -sig.y[w], -np.sign(v),
                               np.ones_like(v)])[moving]
    norms = _norms(columns)
    bounds = ([0.0] * 4 + [-np.inf], [np.inf] * 5)
    coef = lsq_linear(columns / norms, sig.acc[w][moving], bounds=bounds).x / norms
    if not coef[0] > 0.0:
        raise ValueError("no force balance in the recording (y'' does not follow PL)")
    m = 1.0 / coef[0]
    return {"m": m, "B": coef[1] * m, "K": coef[2] * m, "coulomb": coef[3] * m}


def _continuity(sig: Signals, rec: Recording, base: PlantParams) -> dict[str, float]:
    """βe, Ct, w and the valve (ωv, ζv, τ): for each valve of a grid, PL' regressed on −A·y',
    −PL and the orifice flow of its spool for every delay; the best fit wins, and the grid is
    refined around it twice (the output-error search hardly moves the valve and the delay
    along the ridge on which they trade, so the guess's accuracy there is the fit's)."""
    search = _ValveSearch(sig, rec, base)
    coarse = np.arange(0, round(BY_NAME["delay_s"].upper / search.h) + 1, SUBSTEPS // 10)
    best = search.best(VALVE_HZ, VALVE_ZETA, coarse)
    ratio, dz, span = VALVE_HZ[1] / VALVE_HZ[0], 0.25, 10
    for _ in range(REFINEMENTS):
        steps = np.arange(max(0, best.delay - span), best.delay + span + 1)
        hz = best.hz * ratio ** np.linspace(-1.0, 1.0, 9)
        zeta = np.clip(best.zeta + dz * np.linspace(-1.0, 1.0, 9), VALVE_ZETA[0], VALVE_ZETA[-1])
        best = min(best, search.best(hz, zeta, steps))
        ratio, dz, span = ratio ** 0.25, dz / 4.0, max(2, span // 3)
    kp, kp_ct, kp_w = best.coef
    if not kp > 0.0:
        raise ValueError("no continuity in the recording (PL' does not follow the flow)")
    return {"beta_e": kp * base.Vt / 4.0, "Ct": kp_ct / kp, "w": kp_w / kp,
            "valve_bw_hz": best.hz, "valve_zeta": best.zeta, "delay_s": best.delay * search.h}


@dataclasses.dataclass(frozen=True, order=True)
class _Valve:
    cost: float
    hz: float = dataclasses.field(compare=False)
    zeta: float = dataclasses.field(compare=False)
    delay: int = dataclasses.field(compare=False)  # in command-grid steps
    coef: np.ndarray = dataclasses.field(compare=False)  # kp, kp·Ct, kp·w


class _ValveSearch:
    """The continuity's regression for valves and delays on the command grid."""

    def __init__(self, sig: Signals, rec: Recording, base: PlantParams) -> None:
        self.sig, self.base = sig, base
        self.h = rec.period / SUBSTEPS
        self.fine = _command_grid(sig.u, rec.actuation_s, rec.period, base.u_max) * base.ksv
        self.starts = np.arange(len(sig.u)) * SUBSTEPS  # the grid step each sample starts
        w = sig.window
        self.regression = _Regression(np.column_stack([-base.A * sig.v[w], -sig.pl[w]]),
                                      sig.dpl[w])

    def best(self, hz_values, zeta_values, delays: np.ndarray) -> _Valve:
        from scipy.signal import cont2discrete, lfilter

        taps = np.maximum(self.starts[None, :] - delays[:, None], 0)
        best = _Valve(math.inf, 0.0, 0.0, 0, np.zeros(3))
        for hz in hz_values:
            omega = 2.0 * math.pi * float(hz)
            for zeta in zeta_values:
                num, den, _ = cont2discrete(([omega**2], [1.0, 2.0 * zeta * omega, omega**2]),
                                            self.h, method="zoh")
                spool = lfilter(np.ravel(num), den, self.fine)  # at each grid step's start
                flow = _orifice_flow(spool[taps], self.sig.pl_raw, self.base)
                costs, coefs = self.regression.solve(_smooth(flow)[:, self.sig.window])
                k = int(np.argmin(costs))
                best = min(best, _Valve(float(costs[k]), float(hz), float(zeta),
                                        int(delays[k]), coefs[k]))
        return best


def _orifice_flow(xv: np.ndarray, pl: np.ndarray, base: PlantParams) -> np.ndarray:
    """Cd/√ρ·xv·√|Ps − sgn(xv)·PL|·sgn(Ps − sgn(xv)·PL): the model's flow without w."""
    dp = np.where(xv >= 0.0, base.Ps - pl, base.Ps + pl)
    return base.Cd / math.sqrt(base.rho) * xv * np.sqrt(np.abs(dp)) * np.sign(dp)


class _Regression:
    """target ≈ [fixed | candidate]·c, solved for many candidate columns at once through the
    normal equations of the norm-scaled columns (two fixed columns, one candidate per row)."""

    def __init__(self, fixed: np.ndarray, target: np.ndarray) -> None:
        self.norms = _norms(fixed)
        self.fixed = fixed / self.norms
        self.target = target
        self.gram = self.fixed.T @ self.fixed
        self.fixed_target = self.fixed.T @ target
        self.target_sq = float(target @ target)

    def solve(self, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual sums of squares and coefficients (fixed ones first), one per row."""
        scale = _norms(candidates.T)[:, None]
        c = candidates / scale
        n = len(c)
        normal = np.empty((n, 3, 3))
        normal[:, :2, :2] = self.gram
        normal[:, :2, 2] = normal[:, 2, :2] = c @ self.fixed
        normal[:, 2, 2] = np.einsum("ij,ij->i", c, c)
        rhs = np.empty((n, 3))
        rhs[:, :2] = self.fixed_target
        rhs[:, 2] = c @ self.target
        coef = np.linalg.solve(normal, rhs[:, :, None])[:, :, 0]
        costs = self.target_sq - np.einsum("ij,ij->i", coef, rhs)
        return costs, coef / np.column_stack([np.tile(self.norms, (n, 1)), scale])


def _command_grid(u: np.ndarray, actuation_s: float, period: float, u_max: float) -> np.ndarray:
    """The valve's input on a grid of period/SUBSTEPS: u[k−1] until actuation_s after sample
    k, then u[k] (rig.identify.simulate's timing), clipped to ±u_max as the plant clips it."""
    u = np.clip(u, -u_max, u_max)
    fine = np.repeat(u, SUBSTEPS)
    before = np.concatenate([u[:1], u[:-1]])
    for j in range(min(SUBSTEPS, round(actuation_s / period * SUBSTEPS))):
        fine[j::SUBSTEPS] = before
    return fine


def _norms(columns: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(columns, axis=0)
    return np.where(norms > 0.0, norms, 1.0)
