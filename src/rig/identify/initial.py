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
regressor biases its coefficient toward 0 (a 35 % light mass at an 80 Hz cut-off), noise in the
regressand only scatters it. Samples at rest are left out of the force balance: there friction
is whatever holds the piston, not Fc·sgn(y').

That optimum is not always the plant's: the valve's lag and the delay trade along a ridge of
this cost (a heavy plant shows little above 100 Hz), so the guess offers the best points of a
few bandwidths apart. It is a start, never an estimate: rig.identify.fit starts from the one
of them, or the prior, that the model reproduces the recording best from, and its own fit
decides.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import numpy as np

from rig.identify.fit import BY_NAME, Recording, column_norms
from rig.plant import PlantParams

LOWPASS_FRACTION = 0.1  # the zero-phase low-pass's corner, as a fraction of the sample rate
MOVING_FRACTION = 0.2  # |y'| above this many of its std: the samples the force balance uses
SUBSTEPS = 20  # command grid steps per sample: the delay's resolution is period/SUBSTEPS
COARSE_DELAY_S = 1e-4  # s between the delays of the first, coarse pass
REFINEMENTS = 2  # zooms of the valve grid around each start
RIDGE_STARTS = 3  # valve/delay splits offered to the fit
RIDGE_APART = 2.0  # the least ratio between their bandwidths
PAD_S = 0.2  # s filtered on each side of the fit window (the filter's edge transient)
# The valve grid, spanning the fit's bounds (rig.identify.fit.PARAMS)
VALVE_HZ = tuple(float(f) for f in np.geomspace(5.0, 2000.0, 34))
VALVE_ZETA = (0.15, 0.25, 0.35, 0.5, 0.65, 0.8, 1.0, 1.25, 1.6, 2.0, 2.5, 3.0)


@dataclasses.dataclass(frozen=True)
class Signals:
    """The fit window's samples with PAD_S on each side, low-passed, with their derivatives
    (SI); `window` selects the fit window's own."""

    y: np.ndarray
    v: np.ndarray
    acc: np.ndarray
    pl: np.ndarray
    dpl: np.ndarray
    pl_raw: np.ndarray  # unfiltered: the orifice law is applied before filtering
    u: np.ndarray  # the commands of the padded window
    window: slice  # the fit window's samples within the padded ones


@dataclasses.dataclass(frozen=True)
class FirstGuess:
    """The starts it offers the fit, and the force balance's own mass (free, even when the fit
    holds the mass: a held mass the recording disagrees with is the commonest failure)."""

    plants: tuple[PlantParams, ...]  # one per valve/delay split, the continuity's best first
    mass: float  # kg
    mass_rel_se: float  # its relative standard error (noise only: a lower bound)


def first_guess(rec: Recording, base: PlantParams, fit_range: tuple[int, int],
                fit_mass: bool) -> FirstGuess:
    """`base` with every parameter both equations determine replaced by its equation-error
    estimate (the geometry, Ps and the prior's Cd, ksv, ρ kept; the mass too unless
    fit_mass), once per valve/delay split the continuity cannot tell apart. Raises
    ValueError when the recording cannot determine them."""
    sig = _signals(rec, fit_range)
    if not np.ptp(sig.u[sig.window]) > 0.0:
        raise ValueError("the command did not change: nothing excited the plant")
    try:
        mass, mass_rel_se, mechanical = _force_balance(sig, base.A)
        if not fit_mass:
            mechanical = _force_balance_at(sig, base.A, base.m)
        splits = _continuity(sig, rec, base)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"the regressions are degenerate ({exc})") from None
    return FirstGuess(tuple(_bounded(base, {**mechanical, **split}) for split in splits),
                      mass, mass_rel_se)


def _bounded(base: PlantParams, values: dict[str, float]) -> PlantParams:
    """base with the values, each inside the fit's bounds (ValueError if one is not finite)."""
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
    if not all(np.all(np.isfinite(x[lo:hi])) for x in (rec.u, rec.y, rec.pa, rec.pb)):
        raise ValueError("the fit window holds samples that are not finite numbers")
    pl_raw = rec.pl[lo:hi]  # pA − pB, computed once
    y, pl = _smooth(rec.y[lo:hi]), _smooth(pl_raw)
    v = _derivative(y, rec.period)
    return Signals(y=y, v=v, acc=_derivative(v, rec.period), pl=pl,
                   dpl=_derivative(pl, rec.period), pl_raw=pl_raw, u=rec.u[lo:hi],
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


def _force_balance(sig: Signals, area: float) -> tuple[float, float, dict[str, float]]:
    """m (and its relative standard error), B, K, Fc from y'' regressed on A·PL, −y', −y,
    −sgn(y') and a constant (a load's preload or a sensor offset, which the model does not
    have), each coefficient ≥ 0. The sign is the low-passed velocity's, not a low-passed
    sign: they differ only near a reversal, and the samples near one (slow) are not used."""
    columns, target = _moving(sig, [area * sig.pl[sig.window]], sig.acc[sig.window])
    coef, se = _bounded_fit(columns, target, 4)
    if not coef[0] > 0.0:
        raise ValueError("no force balance in the recording (y'' does not follow PL)")
    m = 1.0 / coef[0]
    return m, se[0] / coef[0], {"m": m, "B": coef[1] * m, "K": coef[2] * m,
                                "coulomb": coef[3] * m}


def _force_balance_at(sig: Signals, area: float, mass: float) -> dict[str, float]:
    """B, K, Fc from the force balance with the mass held: y'' − A·PL/m on −y', −y, −sgn(y')
    and a constant (the friction and damping of the mass the fit holds, not of another)."""
    w = sig.window
    columns, target = _moving(sig, [], sig.acc[w] - area * sig.pl[w] / mass)
    coef, _ = _bounded_fit(columns, target, 3)
    return {"B": coef[0] * mass, "K": coef[1] * mass, "coulomb": coef[2] * mass}


def _moving(sig: Signals, first: list[np.ndarray],
            target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The force balance's columns (first, −y', −y, −sgn(y'), 1) and target, on the samples
    where the piston moves."""
    w = sig.window
    v = sig.v[w]
    moving = np.abs(v) > MOVING_FRACTION * np.std(v)
    if moving.sum() < 20:
        raise ValueError("the piston hardly moved")
    columns = np.column_stack([*first, -v, -sig.y[w], -np.sign(v), np.ones_like(v)])
    return columns[moving], target[moving]


def _bounded_fit(columns: np.ndarray, target: np.ndarray,
                 nonnegative: int) -> tuple[np.ndarray, np.ndarray]:
    """Least squares with the first `nonnegative` coefficients ≥ 0; the coefficients and
    their standard errors (unconstrained, s²·(XᵀX)⁻¹)."""
    from scipy.optimize import lsq_linear

    norms = column_norms(columns)
    scaled = columns / norms
    n = columns.shape[1]
    bounds = ([0.0] * nonnegative + [-np.inf] * (n - nonnegative), [np.inf] * n)
    coef = lsq_linear(scaled, target, bounds=bounds).x
    residual = target - scaled @ coef
    s2 = float(residual @ residual) / max(1, len(target) - n)
    cov = np.linalg.pinv(scaled.T @ scaled) * s2
    return coef / norms, np.sqrt(np.maximum(np.diag(cov), 0.0)) / norms


def _continuity(sig: Signals, rec: Recording, base: PlantParams) -> list[dict[str, float]]:
    """βe, Ct, w and the valve (ωv, ζv, τ): for each valve of a grid, PL' regressed on −A·y',
    −PL, a constant (a sensor offset, a valve's null bias) and the orifice flow of its spool
    for every delay. The valve's lag and the delay trade along a ridge of this cost (a heavy
    plant's response shows little above 100 Hz), on which a fast valve with more delay can
    fit as well as the true split: the best point of each of RIDGE_STARTS bandwidths that
    lie apart, each refined twice around itself, ordered by their cost. The output-error
    search hardly moves along the ridge, so it is given them all (rig.identify.fit)."""
    search = _ValveSearch(sig, rec, base)
    last = round(BY_NAME["delay_s"].upper / search.h)
    coarse = np.arange(0, last + 1, max(1, round(COARSE_DELAY_S / search.h)))
    ridge = sorted(search.best([hz], VALVE_ZETA, coarse) for hz in VALVE_HZ)
    starts: list[_Valve] = []
    for valve in ridge:
        if all(abs(math.log(valve.hz / s.hz)) >= math.log(RIDGE_APART) for s in starts):
            starts.append(valve)
        if len(starts) == RIDGE_STARTS:
            break
    return [_split(_refined(search, valve, last), base, search.h) for valve in starts]


def _refined(search: _ValveSearch, best: _Valve, last: int) -> _Valve:
    """The best valve and delay near `best`: each zoom spans the coarse neighbours (the
    widest steps of VALVE_HZ and VALVE_ZETA), then a quarter of that, within the bounds."""
    hz_ratio, zeta_ratio, span = VALVE_HZ[1] / VALVE_HZ[0], 5.0 / 3.0, 10
    for _ in range(REFINEMENTS):
        hz = _zoom(best.hz, hz_ratio, "valve_bw_hz")
        zeta = _zoom(best.zeta, zeta_ratio, "valve_zeta")
        steps = np.arange(max(0, best.delay - span), min(last, best.delay + span) + 1)
        best = min(best, search.best(hz, zeta, steps))
        hz_ratio, zeta_ratio, span = hz_ratio**0.25, zeta_ratio**0.25, max(2, span // 3)
    return best


def _split(valve: _Valve, base: PlantParams, h: float) -> dict[str, float]:
    kp, kp_ct, _, kp_w = valve.coef
    if not kp > 0.0:
        raise ValueError("no continuity in the recording (PL' does not follow the flow)")
    return {"beta_e": kp * base.Vt / 4.0, "Ct": kp_ct / kp, "w": kp_w / kp,
            "valve_bw_hz": valve.hz, "valve_zeta": valve.zeta, "delay_s": valve.delay * h}


def _zoom(centre: float, ratio: float, name: str) -> np.ndarray:
    """Nine values from centre/ratio to centre·ratio (log-spaced), inside the fit's bounds."""
    spec = BY_NAME[name]
    return np.unique(np.clip(centre * ratio ** np.linspace(-1.0, 1.0, 9), spec.lower,
                             spec.upper))


@dataclasses.dataclass(frozen=True, order=True)
class _Valve:
    cost: float
    hz: float = dataclasses.field(compare=False)
    zeta: float = dataclasses.field(compare=False)
    delay: int = dataclasses.field(compare=False)  # in command-grid steps
    coef: np.ndarray = dataclasses.field(compare=False)  # kp, kp·Ct, offset, kp·w


class _ValveSearch:
    """The continuity's regression for valves and delays on the command grid."""

    def __init__(self, sig: Signals, rec: Recording, base: PlantParams) -> None:
        self.sig, self.base = sig, base
        self.h = rec.period / SUBSTEPS
        self.fine = _command_grid(sig.u, rec.actuation_s, rec.period, base.u_max) * base.ksv
        self.starts = np.arange(len(sig.u)) * SUBSTEPS  # the grid step each sample starts
        w = sig.window
        self.regression = _Regression(
            np.column_stack([-base.A * sig.v[w], -sig.pl[w], np.ones(w.stop - w.start)]),
            sig.dpl[w])

    def best(self, hz_values: Iterable[float], zeta_values: Iterable[float],
             delays: np.ndarray) -> _Valve:
        """The best of every valve of hz_values × zeta_values with every delay (grid steps)."""
        from scipy.signal import cont2discrete, lfilter

        taps = np.maximum(self.starts[None, :] - delays[:, None], 0)
        zeta_values = list(zeta_values)
        best = _Valve(math.inf, 0.0, 0.0, 0, np.zeros(4))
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
    """Cd/√ρ·xv·√|Ps − sgn(xv)·PL|·sgn(Ps − sgn(xv)·PL): the model's flow without w
    (rig.plant.model._flow, on arrays)."""
    dp = np.where(xv >= 0.0, base.Ps - pl, base.Ps + pl)
    return base.Cd / math.sqrt(base.rho) * xv * np.sqrt(np.abs(dp)) * np.sign(dp)


class _Regression:
    """target ≈ [fixed | candidate]·c, solved for many candidate columns at once through the
    normal equations of the norm-scaled columns (one candidate per row). A tiny ridge keeps a
    degenerate candidate (a flow that is all 0) from failing the whole batch."""

    RIDGE = 1e-12  # on the unit diagonal of the scaled normal equations

    def __init__(self, fixed: np.ndarray, target: np.ndarray) -> None:
        self.norms = column_norms(fixed)
        self.fixed = fixed / self.norms
        self.target = target
        self.gram = self.fixed.T @ self.fixed
        self.fixed_target = self.fixed.T @ target
        self.target_sq = float(target @ target)

    def solve(self, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual sums of squares and coefficients (fixed ones first), one per row."""
        scale = column_norms(candidates.T)[:, None]
        c = candidates / scale
        n, k = len(c), self.fixed.shape[1]
        normal = np.empty((n, k + 1, k + 1))
        normal[:, :k, :k] = self.gram
        normal[:, :k, k] = normal[:, k, :k] = c @ self.fixed
        normal[:, k, k] = np.einsum("ij,ij->i", c, c)
        normal += self.RIDGE * np.eye(k + 1)
        rhs = np.empty((n, k + 1))
        rhs[:, :k] = self.fixed_target
        rhs[:, k] = c @ self.target
        coef = np.linalg.solve(normal, rhs[:, :, None])[:, :, 0]
        costs = self.target_sq - np.einsum("ij,ij->i", coef, rhs)
        return costs, coef / np.column_stack([np.tile(self.norms, (n, 1)), scale])


def _command_grid(u: np.ndarray, actuation_s: float, period: float, u_max: float) -> np.ndarray:
    """The valve's input on a grid of period/SUBSTEPS: u[k−1] until actuation_s after sample
    k, then u[k] (the timing rig.identify.simulate.simulate steps), clipped to ±u_max as the
    plant clips it."""
    u = np.clip(u, -u_max, u_max)
    fine = np.repeat(u, SUBSTEPS)
    before = np.concatenate([u[:1], u[:-1]])
    for j in range(min(SUBSTEPS, round(actuation_s / period * SUBSTEPS))):
        fine[j::SUBSTEPS] = before
    return fine
