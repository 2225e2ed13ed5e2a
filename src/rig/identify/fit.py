"""Output-error least squares of the plant parameters on a recording.

The model (rig.identify.simulate: the project's Plant, driven by the recorded commands as the
conditioner drives it) is simulated over the fit window and its position and both chamber
pressures are compared with the measured ones, each channel divided by its measured standard
deviation so that metres and pascals weigh alike. The window is cut into segments, each started
from the measured state (position, its smoothed derivative, the measured load pressure): an
integrating plant simulated open loop for seconds drifts away with the smallest flow-gain
error, which would make the cost a narrow valley; short segments keep it well conditioned and
still span many periods of every mode. scipy.optimize.least_squares (trust region reflective,
bounds keep every value physical) minimises it with a forward-difference Jacobian whose step
is DIFF_STEP of the value or of the parameter's floor, whichever is larger: least_squares' own
step (diff_step) is relative to the value alone and shrinks to nothing as a value nears 0, so
a spring, leakage or friction at ~0 (the prior's, or where the fit took it) got a zero column:
the fit could not move it again, and its standard error came out ~1e12 (beyond what a plant
file accepts) or, with the cut-off of the SVD, ~0.

Uncertainty: the residuals are coloured (friction switches, model error, what is left of a
segment's error in its start state after the burn-in), so cov = s²·(JᵀJ)⁻¹, which takes them
as white, is too small by up to 23× on the emulated plants of tools/identify_sweep.py, and once
reported a delay 62 % off at 9 % relative error. The covariance is the sandwich
(JᵀJ)⁻¹ Ω (JᵀJ)⁻¹ instead, Ω the long-run covariance of the scores Jᵀr (Newey–West: Bartlett
weights within each segment, the width from Andrews' AR(1) rule), all through the SVD of J with
its columns scaled to unit norm, so a near-singular direction gives a huge, not a failed,
standard error, whatever the units of θ. A parameter whose relative standard error exceeds
REL_SE_MAX, or that ends on a bound, is reported as not identifiable from this data.

The valve's low-frequency lag 2ζ/ω and the transport delay trade along a ridge of the cost,
narrow across (a fraction of a percent of the friction or the damping) and nearly flat along:
the search stops near where it meets it, and the Jacobian's standard errors, local, do not
show how far along it the truth may be. Where both are fitted the search also runs from two
neighbours of its start on that ridge (the delay RIDGE_STEP_S less and more at the same total
lag) and the lowest end is kept; a parameter on which an end that fits the recording about as
well (its cost within TIE) lies more than SPREAD_MAX away is not identified from this data.
Nor are the valve and the delay when the perturbation stopped below BAND_SEES_VALVE of the
valve's bandwidth: there the two are one dead time to the data, and the ends and their
standard errors can look as good as anywhere.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from rig.identify.simulate import FIT_PLANT_DT, chamber_pressures, simulate
from rig.plant import PlantParams

if TYPE_CHECKING:  # scipy is the [identify] extra: rig.identify.command says so if it is absent
    from scipy.optimize import OptimizeResult

REL_SE_MAX = 0.10  # relative standard error above which a parameter is not identified
# NRMSE on the fitted window (any channel) above which the fit did not reproduce the data, and
# no estimate is called identified. The emulator's own model reproduces its recordings to
# <= 0.3 % on every channel, and every fit that found the truth on the emulated plants of
# tools/identify_tune.py and tools/identify_sweep.py did to <= 0.74 %. Fits that stopped in a
# local optimum far from it (friction switches make the cost a staircase; the valve's damping
# trades against the delay) were at 2.1-14 %, with standard errors as small as a good fit's:
# 2.1 % had the valve's damping 170 % off. On a real bench, whose dynamics the model does not
# all have, a fit above it is a best fit of an imperfect model, not an identification.
NRMSE_FIT_MAX = 0.015
DIFF_STEP = 1e-3  # relative step of the finite-difference Jacobian (friction is not smooth)
MAX_NFEV = 60  # residual evaluations of least_squares (Jacobian columns not counted)
RIDGE_STEP_S = 2e-4  # the delay moved each way on the lag/delay ridge for the other starts
# Ends whose costs differ by less than this fraction of the lowest fit the recording alike: on
# the 33 random plants of tools/identify_sweep.py (seeds 15-19) ends within 1.4-8.3 % of each
# other lay 15-25 % apart on the delay or the valve's bandwidth (the README's figures).
TIE = 0.10
SPREAD_MAX = 0.10  # relative distance between tied ends above which a value is not identified
# Excited only below this fraction of the valve's bandwidth, its second-order lag is a dead
# time to within 3° of phase and 2.5 % of gain (ζ 0.7 at half the bandwidth; 0.4° at a
# quarter): the data cannot split it from the transport delay, whatever the costs say.
BAND_SEES_VALVE = 0.5
CHANNELS = ("position", "pA", "pB")
# Fitted together, the valve's lag and the delay trade along a ridge of the cost (above).
RIDGE = frozenset({"delay_s", "valve_bw_hz"})
Start = Literal["first guess", "prior"]


@dataclass(frozen=True)
class Param:
    """One fitted parameter: PlantParams field, meaning, unit, starting value when the prior has
    none (0), bounds, and the floor under |value| for its relative standard error."""

    name: str
    label: str
    unit: str
    default: float
    lower: float
    upper: float
    floor: float


PARAMS = (
    Param("beta_e", "bulk modulus", "Pa", 7e8, 1e7, 1e10, 1e7),
    Param("B", "viscous damping", "N·s/m", 1e3, 0.0, 1e6, 50.0),
    Param("Ct", "leakage", "m³/(s·Pa)", 1e-12, 0.0, 1e-9, 1e-13),
    Param("K", "spring rate", "N/m", 1e3, 0.0, 1e7, 100.0),
    Param("coulomb", "Coulomb friction", "N", 50.0, 0.0, 1e5, 10.0),
    Param("w", "valve flow gain (area gradient)", "m", 0.05, 1e-5, 10.0, 1e-4),
    Param("valve_bw_hz", "valve bandwidth", "Hz", 200.0, 5.0, 2000.0, 5.0),
    Param("valve_zeta", "valve damping", "-", 0.7, 0.1, 3.0, 0.05),
    Param("delay_s", "transport delay", "s", 2e-4, 0.0, 5e-3, 5e-5),
    Param("m", "moving mass", "kg", 100.0, 0.1, 1e6, 1.0),
)
BY_NAME = {p.name: p for p in PARAMS}


@dataclass
class Recording:
    """The samples the fit uses, SI: u[k] commanded after sample k, y/pa/pb measured."""

    u: np.ndarray
    y: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    v: np.ndarray  # velocity smoothed from y, for segment starts
    period: float
    actuation_s: float  # sample-to-D/A time of each command

    @property
    def pl(self) -> np.ndarray:
        return self.pa - self.pb


@dataclass
class Estimate:
    name: str
    value: float
    se: float
    start: float
    identified: bool
    reason: str = ""

    @property
    def rel_se(self) -> float:
        return self.se / max(abs(self.value), BY_NAME[self.name].floor)


@dataclass(frozen=True)
class RidgeEnd:
    """Where one search started and ended on the valve-lag/delay ridge, and its cost."""

    start_delay_s: float
    delay_s: float
    valve_bw_hz: float
    cost: float  # Σ r² of the residuals, each channel divided by its measured std
    kept: bool


@dataclass(frozen=True)
class Uncertainty:
    """θ's standard errors, J's condition number, its weakest direction written as a combination
    of the parameters, and the kernel width (samples) over which the residuals were correlated."""

    se: np.ndarray
    condition: float
    weakest: str
    width: float


@dataclass
class FitResult:
    plant: PlantParams
    estimates: list[Estimate]
    nrmse_fit: dict[str, float]
    nrmse_validation: dict[str, float]
    iterations: int
    evaluations: int
    status: str
    condition: float
    weakest: str
    #: The width of the Bartlett kernel of the standard errors (the residuals' correlation),
    #: and whether it is the cap, a segment (the correlation then lasts longer still).
    correlation_s: float
    correlation_capped: bool
    #: Why no estimate is identified when the fit as a whole failed (else None).
    failure: str | None = None
    #: False when least_squares ran out of evaluations (MAX_NFEV) before a stopping test held.
    converged: bool = True
    #: Where the search started: the equation-error first guess (rig.identify.initial) or
    #: the prior's values.
    started_from: Start = "prior"
    #: Every search's start and end (one, unless the delay and the valve were both fitted).
    ends: list[RidgeEnd] = field(default_factory=list)
    #: Per window ('fit', 'validation'): sample indices, simulated and measured channels.
    traces: dict[str, tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]] = field(
        default_factory=dict)


def segments(start: int, stop: int, length: int) -> list[tuple[int, int]]:
    """[i0, i1) pieces of the sample range, each at least half a segment long."""
    cuts = [*range(start, stop, length), stop]
    if len(cuts) > 2 and cuts[-1] - cuts[-2] < length // 2:
        del cuts[-2]
    return list(itertools.pairwise(cuts))


def simulate_segment(params: PlantParams, rec: Recording, i0: int, i1: int,
                     dt: float = FIT_PLANT_DT,
                     burn: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Model y, pA, pB at samples i0+1 .. i1, simulated from the measured state at sample
    i0 − burn (the burn-in lets the error of that state decay: its smoothed velocity misses
    the perturbation's fast content and the spool's state is not measured)."""
    start = max(0, i0 - burn)
    u_before = float(rec.u[start - 1]) if start > 0 else 0.0
    y, pl = simulate(params, rec.u[start:i1].tolist(), float(rec.y[start]),
                     float(rec.v[start]), float(rec.pl[start]), u_before, rec.period,
                     rec.actuation_s, dt)
    skip = i0 - start
    pa, pb = chamber_pressures(params, pl[skip:])
    return y[skip:], pa, pb


class Problem:
    """The residual vector of a parameter vector θ (values divided by the prior's, or by the
    parameter's default where the prior's is 0)."""

    def __init__(self, rec: Recording, base: PlantParams, names: list[str],
                 pieces: list[tuple[int, int]], burn: int, dt: float = FIT_PLANT_DT) -> None:
        self.rec = rec
        self.burn = burn
        self.base = base
        self.names = names
        self.pieces = pieces
        self.dt = dt
        self.scale = np.array([_start(base, n) for n in names])
        self.index = idx = np.concatenate([np.arange(i0 + 1, i1 + 1) for i0, i1 in pieces])
        self.measured = [rec.y[idx], rec.pa[idx], rec.pb[idx]]
        self.sigma = [max(float(np.std(m)), 1e-12) for m in self.measured]
        self.floor = np.array([BY_NAME[n].floor for n in names]) / self.scale
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # θ and its residual

    def theta(self, params: PlantParams) -> np.ndarray:
        """θ of the fitted values of `params` (the inverse of params())."""
        return np.array([float(getattr(params, n)) for n in self.names]) / self.scale

    def cost(self, theta: np.ndarray) -> float:
        r = self.residual(theta)
        return float(r @ r) if np.all(np.isfinite(r)) else math.inf

    def params(self, theta: np.ndarray) -> PlantParams:
        values = {n: float(s * t) for n, s, t in zip(self.names, self.scale, theta, strict=True)}
        return dataclasses.replace(self.base, **values)

    def simulated(self, theta: np.ndarray) -> list[np.ndarray]:
        params = self.params(theta)
        parts = [simulate_segment(params, self.rec, i0, i1, self.dt, self.burn)
                 for i0, i1 in self.pieces]
        return [np.concatenate([p[c] for p in parts]) for c in range(3)]

    def residual(self, theta: np.ndarray) -> np.ndarray:
        sim = self.simulated(theta)
        r = np.concatenate([(s - m) / sg for s, m, sg in
                            zip(sim, self.measured, self.sigma, strict=True)])
        self._last = (theta.copy(), r)
        return r

    def jacobian(self, theta: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """d residual / dθ by forward differences with steps of DIFF_STEP of the value or of
        its floor, whichever is larger, so that a value at or near 0 still gets a step that
        moves the model; backwards where forwards would cross the upper bound. least_squares
        asks for J at the θ whose residual it has just had, which is reused."""
        last = self._last
        same = last is not None and np.array_equal(last[0], theta)
        r0 = last[1] if same else self.residual(theta)
        h = DIFF_STEP * np.maximum(np.abs(theta), self.floor)
        h = np.where(theta + h > upper, -h, h)
        columns = []
        for i, step in enumerate(h):
            moved = theta.copy()
            moved[i] += step
            columns.append((self.residual(moved) - r0) / step)
        return np.column_stack(columns)


def _start(base: PlantParams, name: str) -> float:
    value = float(getattr(base, name))
    return value if value > 0.0 else BY_NAME[name].default


def nrmse(sim: list[np.ndarray], measured: list[np.ndarray]) -> dict[str, float]:
    """Per channel: rms(simulated − measured) / std(measured) (0 = perfect, 1 = the mean)."""
    return {c: float(np.sqrt(np.mean((s - m) ** 2)) / max(float(np.std(m)), 1e-12))
            for c, s, m in zip(CHANNELS, sim, measured, strict=True)}


def fit(rec: Recording, base: PlantParams, names: list[str], fit_range: tuple[int, int],
        validate_range: tuple[int, int], segment_n: int, burn: int,
        dt: float = FIT_PLANT_DT, nrmse_max: float = NRMSE_FIT_MAX,
        guesses: Sequence[PlantParams] = (), f_max_hz: float = math.inf) -> FitResult:
    """Fit `names` of `base` on the samples of fit_range; validate on validate_range. Each
    simulated piece starts `burn` samples before the samples it is scored on. The search
    starts from `base` or from one of `guesses` (rig.identify.initial), whichever's model is
    closest to the recording: the search is local, and the prior of an unknown bench can be
    far. f_max_hz: the highest frequency the recording's perturbation excited."""
    problem = Problem(rec, base, names, segments(*fit_range, segment_n), burn, dt)
    lower = np.array([BY_NAME[n].lower for n in names]) / problem.scale
    upper = np.array([BY_NAME[n].upper for n in names]) / problem.scale
    theta0, started_from = _starting_point(problem, guesses, lower, upper)
    starts = [theta0, *_ridge_starts(problem, theta0, lower, upper)]
    runs = [_search(problem, start, lower, upper) for start in starts]
    kept = min(range(len(runs)), key=lambda i: runs[i].cost)
    res = runs[kept]
    plant = problem.params(res.x)
    estimates, uncertainty = _estimates(problem, theta0, res)
    _mark_spread(estimates, res.cost, [(r.x * problem.scale, r.cost) for r in runs
                                       if r is not res])
    _mark_band(estimates, f_max_hz)
    fit_sim = problem.simulated(res.x)
    fit_nrmse = nrmse(fit_sim, problem.measured)
    failure = _failure(fit_nrmse, nrmse_max)
    for est in estimates if failure else ():
        est.identified = False  # its own reason, if any, stays: the failure is the fit's
    v_sim = simulate_segment(plant, rec, *validate_range, dt, burn)
    i0, i1 = validate_range
    v_meas = [rec.y[i0 + 1:i1 + 1], rec.pa[i0 + 1:i1 + 1], rec.pb[i0 + 1:i1 + 1]]
    return FitResult(
        plant=plant, estimates=estimates, nrmse_fit=fit_nrmse,
        nrmse_validation=nrmse(list(v_sim), v_meas),
        iterations=sum(int(r.njev or 0) for r in runs),
        evaluations=sum(int(r.nfev) for r in runs), status=str(res.message),
        condition=uncertainty.condition, weakest=uncertainty.weakest,
        correlation_s=uncertainty.width * rec.period,
        correlation_capped=uncertainty.width >= min(i1 - i0 for i0, i1 in problem.pieces),
        failure=failure, converged=res.status != 0,
        started_from=started_from,
        ends=[_end(problem, start, r, r is res) for start, r in zip(starts, runs, strict=True)],
        traces={"fit": (problem.index, fit_sim, problem.measured),
                "validation": (np.arange(i0 + 1, i1 + 1), list(v_sim), v_meas)})


def _estimates(problem: Problem, start: np.ndarray,
               res: OptimizeResult) -> tuple[list[Estimate], Uncertainty]:
    """Each fitted value with its standard error, the start of the search (the prior or the
    first guess, whichever end was kept: the ends' own starts are in FitResult.ends) and its
    classification; and the uncertainty they come from."""
    uncertainty = _uncertainty(res.jac, res.fun, problem.names,
                               [i1 - i0 for i0, i1 in problem.pieces])
    estimates = []
    for i, name in enumerate(problem.names):
        est = Estimate(name, float(res.x[i] * problem.scale[i]),
                       float(uncertainty.se[i] * problem.scale[i]),
                       float(start[i] * problem.scale[i]), True)
        _classify(est, int(res.active_mask[i]))
        estimates.append(est)
    return estimates, uncertainty


def _search(problem: Problem, theta0: np.ndarray, lower: np.ndarray,
            upper: np.ndarray) -> OptimizeResult:
    """least_squares from θ0 within the bounds (trust region reflective, MAX_NFEV)."""
    from scipy.optimize import least_squares

    return least_squares(problem.residual, theta0, jac=lambda t: problem.jacobian(t, upper),
                         bounds=(lower, upper), method="trf", x_scale="jac",
                         max_nfev=MAX_NFEV)


def _ridge_starts(problem: Problem, theta: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray) -> list[np.ndarray]:
    """θ with the delay RIDGE_STEP_S less and more and the valve's bandwidth set to keep the
    total lag τ + 2ζ/ω, those within the bounds (clipped, a point is off the ridge) and with a
    finite cost; none unless the delay and the bandwidth are both fitted (else there is no
    ridge to move along)."""
    if not RIDGE.issubset(problem.names):
        return []
    p = problem.params(theta)
    lag = p.delay_s + p.valve_zeta / (math.pi * p.valve_bw_hz)
    starts = []
    for delay in (p.delay_s - RIDGE_STEP_S, p.delay_s + RIDGE_STEP_S):
        if not 0.0 <= delay < lag:
            continue
        moved = problem.theta(dataclasses.replace(
            p, delay_s=delay, valve_bw_hz=p.valve_zeta / (math.pi * (lag - delay))))
        theta = np.clip(moved, lower + 1e-9, upper - 1e-9)  # off a bound, as every start
        if np.all((moved >= lower) & (moved <= upper)) and math.isfinite(problem.cost(theta)):
            starts.append(theta)
    return starts


def _mark_spread(estimates: list[Estimate], best_cost: float,
                 others: list[tuple[np.ndarray, float]]) -> None:
    """Not identified: a value that another end (its values and cost), fitting the recording
    about as well (its cost within TIE of the best's), puts more than SPREAD_MAX away. Both
    are optima the data cannot choose between, so a standard error at one says nothing of it.
    Two values below the parameter's floor are both none (a delay of 9 µs and one of 15 µs)."""
    for values, cost in others:
        gap = 0.0 if cost <= best_cost else cost / best_cost - 1.0
        if not gap <= TIE:
            continue
        for est, other in zip(estimates, values, strict=True):
            floor = BY_NAME[est.name].floor
            apart = abs(other - est.value) / max(abs(est.value), floor)
            nil = max(abs(other), abs(est.value)) < floor  # both 0 to the parameter's floor
            if est.identified and apart > SPREAD_MAX and not nil:
                est.identified = False
                est.reason = (f"a search from another start on the valve-lag/delay ridge "
                              f"ended at {other:.4g} {BY_NAME[est.name].unit} ({pct(apart, 2)} "
                              f"away) with a cost only {pct(gap, 2)} higher")


def _mark_band(estimates: list[Estimate], f_max_hz: float) -> None:
    """Not identified: the valve's bandwidth and damping and the delay, when both the valve and
    the delay are fitted and the excitation stopped below BAND_SEES_VALVE of the valve's
    bandwidth (there the data see only their total lag)."""
    found = {e.name: e for e in estimates}
    if not RIDGE.issubset(found):
        return
    seen = BAND_SEES_VALVE * found["valve_bw_hz"].value
    if f_max_hz >= seen:
        return
    why = (f"the excitation stops at {f_max_hz:g} Hz, below {BAND_SEES_VALVE:g} of the fitted "
           f"valve bandwidth of {found['valve_bw_hz'].value:.3g} Hz: the data see the "
           f"valve's lag and the delay as one (excite to at least {seen:.2g} Hz: f_max_hz)")
    for name in ("valve_bw_hz", "valve_zeta", "delay_s"):
        if (est := found.get(name)) is not None:
            est.reason = why if est.identified or not est.reason else f"{est.reason}; {why}"
            est.identified = False


def _end(problem: Problem, start: np.ndarray, run: OptimizeResult, kept: bool) -> RidgeEnd:
    """One search's start and end on the ridge, for identify.md and identify.json."""
    begin, end = problem.params(start), problem.params(run.x)
    return RidgeEnd(begin.delay_s, end.delay_s, end.valve_bw_hz, 2.0 * float(run.cost), kept)


def _starting_point(problem: Problem, guesses: Sequence[PlantParams], lower: np.ndarray,
                    upper: np.ndarray) -> tuple[np.ndarray, Start]:
    """θ of the prior (all ones) or of a guess, whichever has the lowest cost, and which."""
    prior = np.clip(np.ones(len(problem.names)), lower + 1e-9, upper - 1e-9)
    best, cost, started = prior, problem.cost(prior), "prior"
    for guess in guesses:
        theta = np.clip(problem.theta(guess), lower + 1e-9, upper - 1e-9)
        if (c := problem.cost(theta)) < cost:
            best, cost, started = theta, c, "first guess"
    return best, started


def _classify(est: Estimate, active: int) -> None:
    """Mark an estimate not identified (with the reason) if the data did not determine it.

    A lower bound of 0 reached with a standard error at most REL_SE_MAX of the parameter's floor
    is a finding (no load spring, no friction), not a failure; any other bound means the data
    could not place the value.
    """
    spec = BY_NAME[est.name]
    if active < 0 and spec.lower == 0.0:
        if est.se <= REL_SE_MAX * spec.floor:
            est.reason = "at its lower bound 0: none in the data"
        else:
            est.identified, est.reason = False, (
                f"at its lower bound 0, but ± {est.se:.2g} {spec.unit} is more than "
                f"{pct(REL_SE_MAX, 2)} of {spec.floor:g} {spec.unit}: the data do not say it "
                "is none")
    elif active != 0:
        bound = spec.lower if active < 0 else spec.upper
        est.identified, est.reason = False, f"ended on its bound ({bound:g} {spec.unit})"
    elif not est.rel_se <= REL_SE_MAX:
        est.identified = False
        est.reason = f"relative standard error {pct(est.rel_se)} > {pct(REL_SE_MAX)}"


def budget_note(result: FitResult) -> str | None:
    """What to tell the operator about a fit that ran out of evaluations (None if it did
    not): where the cost is flat the estimates are where it stopped, which their standard
    errors show; where it is not, the NRMSE test (`failure`) has judged the point."""
    if result.converged:
        return None
    return (f"the fit stopped at its budget of {MAX_NFEV} evaluations before converging: "
            "along the directions the data hardly determine (the largest relative standard "
            "errors) the estimates were still moving")


def _failure(fit_nrmse: dict[str, float], nrmse_max: float) -> str | None:
    """Why no estimate is identified, if the fitted model does not reproduce the fitted data
    (its NRMSE is above nrmse_max): its standard errors then describe a point that is not
    the optimum."""
    # a diverged simulation's NaN is the worst, and fails (NaN > limit would not)
    channel = min(fit_nrmse, key=lambda c: -math.inf if math.isnan(fit_nrmse[c])
                  else -fit_nrmse[c])
    worst = fit_nrmse[channel]
    if not worst <= nrmse_max:
        return (f"the fit does not reproduce the recording ({channel} NRMSE {pct(worst)} > "
                f"{pct(nrmse_max)} on the fitted window)")
    return None


def _uncertainty(jac: np.ndarray, fun: np.ndarray, names: list[str],
                 lengths: Sequence[int]) -> Uncertainty:
    """Standard errors of θ from the sandwich (JᵀJ)⁻¹ Ω (JᵀJ)⁻¹. With J = U·S·Vᵀ (columns
    scaled to unit norm: θ's units differ by many orders, and a cut-off on J's own singular
    values would cap a small value's error at nothing) the sandwich is V·S⁻¹·Ω_U·S⁻¹·Vᵀ, Ω_U
    the long-run covariance of the scores Uᵀr of the residual `fun` (three channels, each the
    pieces of `lengths` one after the other): a near-zero singular value gives a huge error."""
    if len(fun) != len(CHANNELS) * sum(lengths):
        raise ValueError(f"{len(fun)} residuals are not {len(CHANNELS)} channels of "
                         f"{sum(lengths)} samples")
    norms = column_norms(jac)
    u, sv, vt = np.linalg.svd(jac / norms, full_matrices=False)
    inverse = np.where(sv > sv[0] * 1e-12, 1.0 / np.maximum(sv, 1e-300), 1e12)
    scores = (u.reshape(len(CHANNELS), -1, len(names))
              * fun.reshape(len(CHANNELS), -1, 1)).sum(axis=0)
    dof = max(1, len(fun) - len(names))
    width = bandwidth(scores, lengths)
    omega = long_run(scores, lengths, width) * len(fun) / dof
    root = vt.T * inverse
    se = np.sqrt(np.maximum(np.diag(root @ omega @ root.T), 0.0)) / norms
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    weak = vt[-1]
    order = np.argsort(-np.abs(weak))[:3]
    weakest = " ".join(f"{weak[i]:+.2f}·{names[i]}" for i in order if abs(weak[i]) > 0.1)
    return Uncertainty(se, condition, weakest, width)


def long_run(scores: np.ndarray, lengths: Sequence[int], width: float) -> np.ndarray:
    """Σ_t h_t·h_tᵀ plus the Bartlett-weighted (1 − l/width) lagged products h_t·h_{t−l}ᵀ for
    l < width (Newey–West), within each piece of `lengths` only: each segment is a simulation
    of its own, from its own measured start. (Dropping the lags across two costs little: on
    AR(1) noise running on across 500-sample pieces, 10 % of the standard error at ρ 0.9, as
    much as the kernel's own downward bias.)"""
    total = np.zeros((scores.shape[1], scores.shape[1]))
    for stop, n in zip(itertools.accumulate(lengths), lengths, strict=True):
        x = scores[stop - n:stop]
        total += x.T @ x
        for lag in range(1, min(math.ceil(width), n)):
            lagged = x[lag:].T @ x[:-lag]
            total += (1.0 - lag / width) * (lagged + lagged.T)
    return total


def bandwidth(scores: np.ndarray, lengths: Sequence[int]) -> float:
    """The Bartlett kernel's width by Andrews' (1991) AR(1) plug-in rule, 1.1447·(α·T)^(1/3)
    with T all the samples, each score's AR(1) fitted within the pieces. At least 1 (no lag:
    the heteroskedasticity-robust form), at most the shortest piece: the rule grows without
    bound as the residuals near a random walk, and no lag spans two pieces."""
    ends = list(itertools.accumulate(lengths))
    now = np.concatenate([scores[e - n + 1:e] for e, n in zip(ends, lengths, strict=True)])
    before = np.concatenate([scores[e - n:e - 1] for e, n in zip(ends, lengths, strict=True)])
    if len(now) == 0:  # pieces of one sample: no lag to estimate
        return 1.0
    rho = np.clip((now * before).sum(axis=0) / np.maximum((before ** 2).sum(axis=0), 1e-300),
                  -0.99, 0.99)
    var = np.var(now - rho * before, axis=0)  # the innovations' variance, σ²
    lagged = 4.0 * rho ** 2 * var ** 2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
    level = var ** 2 / (1 - rho) ** 4
    alpha = float(np.sum(lagged)) / max(float(np.sum(level)), 1e-300)
    return float(min(max(1.1447 * (alpha * len(scores)) ** (1 / 3), 1.0), min(lengths)))


def column_norms(columns: np.ndarray) -> np.ndarray:
    """Each column's Euclidean norm, 1 for a zero column: the scale that makes a matrix's
    columns unit vectors before its SVD or a least-squares solve (a column of zeros stays
    zeros, rather than dividing by 0)."""
    norms = np.linalg.norm(columns, axis=0)
    return np.where(norms > 0.0, norms, 1.0)


def pct(x: float, digits: int = 3) -> str:
    """A fraction as a percentage to `digits` significant digits ('∞' when not finite)."""
    return f"{100 * x:.{digits}g} %" if math.isfinite(x) else "∞"
