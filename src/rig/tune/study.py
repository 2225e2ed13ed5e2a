"""The optuna study behind `rig tune`: storage, resumption, workers, constraints.

The study is named for the controller and lives in any optuna storage: SQLite in the out
folder by default (resumable: a second `rig tune` with a larger --trials goes on from where the
first stopped, Ctrl-C included), or a server database several machines share (`--storage
postgresql://… --worker`). Its first trial is the shipped bench set. The settings that define
the study — controller, the plants it is scored on (stored in the study itself, so a worker on
another machine scores on the very same draws), the constraints — are kept in the study's user
attributes, and a run whose settings differ is refused in one line.

Constraints (optuna's Trial.set_constraint, <= 0 is feasible): stable as it is, stable without
the plant's Coulomb friction (a set that needs it to be stable is not safe), with +6 dB of
gain and with +1 ms of dead time (`rig.margins.measure.passes`), no interlock trip or stop, the
saturated fraction of cycles below the limit, the loop linearised on every plant draw stable
(`rig.margins.linear.small_signal_stable`: a sliding-mode law unstable inside its boundary
layer runs a limit cycle of the valve command that the piston hardly follows and the probes
do not see), the margin probes on every draw and inside the goals (`spread`, `WITHIN`), and no trip
in the study's records at full length (`full_length`).

The margins are probed first, for every candidate, on draw 0 at the goals: four short runs,
against 18 for the references. The best candidates lie on the margin boundary, and checked
last the probes failed for 66 of the 71 candidates of a 200-trial ABSMC study that beat the
best so far, after all their runs (half of the study's time). A candidate that has run
everything and scores at or below the best so far is checked further before it is kept: its
linearised loops (~40 ms a plant), then its margins inside the goals (`WITHIN`: the probes'
verdict is not monotone near the boundary) and on every other draw (`spread`), and last the
study's records at full length on draw 0 (`full_length`: the tuner scores short windows, and
a trip after one is not seen). Kept on the one point of the first check, the best sets sat on
it: scored on the true plant, a tuned ABSMC held 4.7 dB (README); and a tuned PID ran the
2.5 s multisine clean and tripped the oscillation interlock at 2.6 s of the study's 5 s.

Determinism: one worker with a seed gives the same trials every time (the sampler is seeded
with the seed plus the number of trials already in the study, the plants are seeded and the
emulator is too). Several workers do not: which worker asks the sampler first depends on timing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import multiprocessing
import shlex
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.config import load_rig
from rig.errors import ConfigError, Interrupted, RigError
from rig.host.run import sigint_blocked_for_children, signals_noted
from rig.margins import dead_time_s
from rig.margins.linear import small_signal_stable
from rig.margins.measure import WITHIN, WITHIN_TEXT, holds_goals, limit_cycle_detector, passes
from rig.margins.probe import Loop, lockstep_rig
from rig.plant import PlantParams, load_plant
from rig.plant.loader import is_name
from rig.tune import default_storage
from rig.tune.draws import load_model, make_draws, write_draws
from rig.tune.objective import (
    INFEASIBLE,
    QUICK,
    REFERENCES,
    SCORE,
    Scoring,
    labels,
    ordered,
    paper_figures,
    run_reference,
    study_reference,
)
from rig.tune.space import fixed_gains, gains_from_params, shipped_params, suggest

TUNE_EXTRA = "rig tune needs optuna: pip install -e '.[tune]'"
QUEUE_WAIT_S = 30.0  # the longest a worker leaves the queued trial to the study's creator
# How a trial ended (its "outcome" user attribute; a trip's is the trip's own text), for the
# report's account of what kept candidates from being feasible.
OUTCOMES = {"complete": "scored to the end, every constraint met (the best-only checks when "
                         "it was the best so far)",
            "margins": "stopped first: unstable as it is, or without the plant's Coulomb "
                       "friction, or under the minimum gain or delay margin (probe runs)",
            "pruned": "stopped early: could no longer become the best",
            "linear": "scored best so far, then refused: its loop linearised on a plant draw "
                      "is unstable (a limit cycle inside the sliding-mode boundary layer, "
                      "which the probes do not see)",
            "spread": "scored best so far, then refused: unstable inside the margin goals "
                      f"(probes at {WITHIN_TEXT} of them) or on another plant draw",
            "saturation": "stopped: saturated longer than --max-saturation"}
# How the outcome of a set refused for a trip after the tuner's window ends.
FULL_LENGTH = "scored best so far, then refused: the study's record at full length"
# The constraints in the order a candidate meets them (Objective._infeasible); the interlock
# and the saturation are checked together, after each reference.
CHECKED = (("margins",), ("interlock", "saturation"), ("linear",), ("spread",),
           ("full_length",))


@dataclass(frozen=True)
class TuneSpec:
    """Everything a worker process needs (picklable)."""

    rig: str | None
    model: str | None
    controller: str
    trials: int
    draws: int
    spread: float
    seed: int
    max_saturation: float
    out: str
    storage: str
    quick: bool = False
    min_gain_db: float = 6.0
    min_delay_ms: float = 1.0

    @property
    def study_name(self) -> str:
        return f"rig-tune-{self.controller}"

    def identity(self) -> dict[str, Any]:
        """What must agree between every run and worker of one study: the controllers' model
        by its content (a resumed study must score on the controllers it was scored on)."""
        return {"controller": self.controller, "quick": self.quick,
                "max_saturation": self.max_saturation,
                "min_gain_db": self.min_gain_db, "min_delay_ms": self.min_delay_ms,
                "small_signal_stable": True, "margins_within": list(WITHIN),
                "full_length": True, "score": SCORE,
                "references": [[r.key, r.duration_s, r.start_s]
                               for r in (QUICK if self.quick else REFERENCES)],
                "model": model_identity(self.model)}


def model_identity(model: str | None) -> str | None:
    """A shipped plant's name, or a plant file's name and the SHA-256 of its bytes."""
    if model is None or is_name(model):
        return model
    try:
        digest = hashlib.sha256(Path(model).read_bytes()).hexdigest()[:16]
    except OSError:
        return model  # load_model refuses it with the reason, before any storage is opened
    return f"{Path(model).name} sha256:{digest}"


def require_optuna():
    try:
        import optuna
    except ImportError:
        raise RigError(TUNE_EXTRA) from None
    # ERROR, for the whole process: optuna warns, with a traceback, of every trial that
    # raised, and the one trial that raises here is the one a Ctrl-C or SIGTERM ends
    # (Interrupted); anything else ends the tune as rig's own error. Trials that trip are
    # scored, not raised (Objective). Its other warnings go too; none is the operator's.
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    return optuna


def finished() -> tuple:
    """The trial states that count towards --trials: scored to the end, or stopped (pruned)
    as unable to become the best."""
    state = require_optuna().trial.TrialState
    return (state.COMPLETE, state.PRUNED)


def storage_for(url: str):
    optuna = require_optuna()
    kwargs = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
    try:
        return optuna.storages.RDBStorage(url, engine_kwargs=kwargs)
    except Exception as exc:  # sqlalchemy raises many kinds for a bad URL or server
        raise ConfigError(f"--storage {url}: {type(exc).__name__}: "
                          f"{str(exc).splitlines()[0][:200]}") from None


def _plants(spec: TuneSpec, rig) -> list[PlantParams]:
    from rig.margins.probe import emulator_plant

    plant, errors = load_model(spec.model) if spec.model else (emulator_plant(rig), {})
    return make_draws(plant, errors, spec.draws, spec.spread, spec.seed)


def controllers_rig(rig, model: str | None):
    """The rig whose controllers are tuned: with --model, they believe that plant too.

    An identified plant.toml is what the bench's rig profile will give as its `[model] plant`,
    so the candidates must be scored with the controllers (feed-forward, observer) built on
    it; gains tuned for controllers that believe another plant would be run on ones they were
    not made for. Without --model the rig's own `[model] plant` stays.
    """
    if model is None:
        return rig
    name = model if is_name(model) else str(Path(model).resolve())
    return dataclasses.replace(rig, model_plant=name)


def open_study(spec: TuneSpec, create: bool):
    """Load (or, unless a worker, create) the study and check it was made with this spec."""
    optuna = require_optuna()
    rig = controllers_rig(load_rig(spec.rig), spec.model)
    plants = _plants(spec, rig) if create else None  # a bad --model: before any storage
    storage = storage_for(spec.storage)
    try:
        study = optuna.load_study(study_name=spec.study_name, storage=storage)
    except KeyError:
        if not create:
            raise ConfigError(f"--storage {spec.storage}: no study {spec.study_name!r} yet "
                              "(start it with `rig tune` without --worker first)") from None
        study = optuna.create_study(study_name=spec.study_name, storage=storage,
                                    direction="minimize", load_if_exists=True)
    attrs = study.user_attrs
    if "spec" not in attrs:
        if plants is None:
            raise ConfigError(f"--storage {spec.storage}: study {spec.study_name!r} is not "
                              "set up yet (start it with `rig tune` without --worker first)")
        study.set_user_attr("spec", spec.identity())
        study.set_user_attr("plants", [dataclasses.asdict(p) for p in plants])
        _queue_shipped(study, spec)
    else:
        made = {"model": None, **attrs["spec"]}  # a study from before the model was kept
        ours = spec.identity()
        key = next((k for k in ours if made.get(k) != ours[k]), None)
        if key is not None:
            raise ConfigError(f"--storage {spec.storage}: study {spec.study_name!r}: {key}: "
                              f"made with {made.get(key)!r}, this run asks {ours[key]!r}; "
                              f"{_afresh(spec)}")
        if create and not _shipped_scored_or_queued(study):
            _queue_shipped(study, spec)  # a Ctrl-C or a kill during it left it failed
    return study, rig


def _afresh(spec: TuneSpec) -> str:
    """How to start afresh where a study made with other settings is stored: the default
    SQLite file is the out folder's, any other storage is the user's own URL."""
    if spec.storage == default_storage(Path(spec.out)):
        return f"to start afresh use another --out or delete {Path(spec.out) / 'tune.db'}"
    from sqlalchemy.engine import make_url  # optuna's own dependency

    url = make_url(spec.storage)
    if url.get_backend_name() == "sqlite" and url.database:
        return f"to start afresh use another --storage or delete {url.database}"
    return ("to start afresh use another --storage or run optuna delete-study --study-name "
            f"{shlex.quote(spec.study_name)} --storage {shlex.quote(spec.storage)}")


def _queue_shipped(study, spec: TuneSpec) -> None:
    study.enqueue_trial(shipped_params(spec.controller), user_attrs={"shipped": True})


def _shipped_scored_or_queued(study) -> bool:
    """Whether the shipped set has a finished trial or one waiting (not one that failed, or
    was left running by a process that was killed)."""
    state = require_optuna().trial.TrialState
    keep = (*finished(), state.WAITING)
    return any(t.user_attrs.get("shipped") and t.state in keep
               for t in study.get_trials(deepcopy=False))


def feasible_best(trials: list) -> Any | None:
    ok = [t for t in trials if t.value is not None and t.user_attrs.get("feasible")]
    return min(ok, key=lambda t: t.value) if ok else None


class Objective:
    """One process's view of the study: its rig, the plants on disk, the paper's figures.

    A candidate has its margins probed first, then meets the references in `ordered` order on
    one plant after the other (the best candidate's worst plant first, `_plant_order`). It
    stops at the first sign that it is infeasible (margins, an interlock trip or stop, more
    saturated cycles than the limit allows: value INFEASIBLE) or that it cannot become the best
    (the lower bound of `Scoring` at or above the best feasible score so far: pruned, its bound
    reported as the intermediate value). One that runs everything at or below the best is
    checked last (linear, spread, full_length) and refused if one fails. With one worker this
    is deterministic: the best so far is.
    """

    def __init__(self, spec: TuneSpec, study, rig, worker: int = 0) -> None:
        self.spec, self.study, self.rig = spec, study, rig
        self.plants = [PlantParams(**p) for p in study.user_attrs["plants"]]
        folder = Path(spec.out) / "draws"
        self.rigs = [lockstep_rig(rig, path, f"rig-tune-{worker}")
                     for path in write_draws(self.plants, folder)]
        self.paper = paper_figures()
        self.references = ordered(QUICK if spec.quick else REFERENCES)
        self.model = load_plant(rig.model_plant)
        self.fixed = fixed_gains(spec.controller, self.model)
        self.dead_times = [dead_time_s(r) for r in self.rigs]
        self.planned = sum(round(r.duration_s / rig.cycle.period_s) for r in self.references)
        self.detector = limit_cycle_detector(rig)
        self.goals = (spec.min_gain_db, spec.min_delay_ms * 1e-3)  # dB, s

    def __call__(self, trial) -> float:
        optuna = require_optuna()
        gains = {**gains_from_params(self.spec.controller, suggest(trial, self.spec.controller)),
                 **self.fixed}
        trial.set_user_attr("gains", gains)
        scoring = Scoring(len(labels(self.references)), len(self.rigs), self.planned)
        if not self._margins_hold(gains):
            return self._infeasible(trial, scoring, 0, "margins")
        runs = [(ref, i) for i in self._plant_order() for ref in self.references]
        for step, (ref, i) in enumerate(runs):
            scoring.add(i, run_reference(self.rigs[i], self.spec.controller, gains, ref,
                                         self.paper))
            if scoring.trip is not None:
                return self._infeasible(trial, scoring, i, "interlock")
            if scoring.saturation_exceeds(self.spec.max_saturation):
                return self._infeasible(trial, scoring, i, "saturation")
            trial.report(scoring.bound(), step)
            bound = self._best()  # again each run: another worker may have found a better one
            if scoring.bound() >= bound and step + 1 < len(runs):
                self._record(trial, scoring, scoring.worst())
                trial.set_user_attr("complete", False)
                trial.set_user_attr("outcome", OUTCOMES["pruned"])
                raise optuna.TrialPruned(f"lower bound {scoring.bound():.4f} >= best "
                                         f"{bound:.4f} after {step + 1} of {len(runs)} runs")
        if scoring.bound() <= self._best():
            if not self._small_signal_stable(gains):
                return self._infeasible(trial, scoring, scoring.worst(), "linear")
            if not self._margins_hold_on_every_draw(gains):
                return self._infeasible(trial, scoring, scoring.worst(), "spread")
            if (trip := self._study_length_trip(gains)) is not None:
                scoring.trip = trip
                return self._infeasible(trial, scoring, scoring.worst(), "full_length")
        self._record(trial, scoring, scoring.worst())
        trial.set_user_attr("complete", True)
        trial.set_constraint("interlock", -1.0)
        trial.set_constraint("saturation", scoring.saturation() - self.spec.max_saturation)
        trial.set_constraint("margins", -1.0)
        trial.set_constraint("linear", 0.0)  # met, or not asked: it could not be the best
        trial.set_constraint("spread", 0.0)
        trial.set_constraint("full_length", 0.0)
        trial.set_user_attr("feasible", True)
        trial.set_user_attr("outcome", OUTCOMES["complete"])
        return scoring.bound()

    def _plant_order(self) -> list[int]:
        """The plants, the best candidate's worst first: a candidate runs every reference on
        one plant before the next, so after the first plant its lower bound is its whole
        score there, and a candidate no better than the best usually stops after a third of
        its runs (run reference by reference, the bound rose only at the last plants)."""
        optuna = require_optuna()
        done = self.study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        best = feasible_best(done)
        scores = best.user_attrs.get("plant_scores") if best is not None else None
        order = list(range(len(self.rigs)))
        return sorted(order, key=lambda i: -scores[i]) if scores else order

    def _best(self) -> float:
        """The best feasible score in the study so far (inf when there is none)."""
        optuna = require_optuna()
        done = self.study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        best = feasible_best(done)
        return best.value if best is not None else math.inf

    def _record(self, trial, scoring: Scoring, worst: int) -> None:
        trial.set_user_attr("worst_draw", worst)
        trial.set_user_attr("plant_scores", [total / scoring.n for total in scoring.sums])
        trial.set_user_attr("indices", scoring.indices[worst])
        trial.set_user_attr("trip", scoring.trip)
        trial.set_user_attr("saturation", scoring.saturation())

    def _infeasible(self, trial, scoring: Scoring, plant: int, failed: str) -> float:
        """Stopped at the margins probe, a trip or more saturation than allowed, or refused as
        the best for its linearised loop, its margins on the other draws and inside the goals,
        or a trip in the study's records at full length: value INFEASIBLE (at
        least every feasible score), the failed constraint 1, those checked before it −1, the
        others 0 (CHECKED: the order they are checked in)."""
        self._record(trial, scoring, plant)
        trial.set_user_attr("complete", False)
        trial.set_user_attr("feasible", False)
        failed_at = next(i for i, keys in enumerate(CHECKED) if failed in keys)
        for at, keys in enumerate(CHECKED):
            for key in keys:
                trial.set_constraint(key, 1.0 if key == failed else (-1.0 if at <= failed_at
                                                                     else 0.0))
        # a trip's outcome is the trip's own text (a full-length one says so)
        trial.set_user_attr("outcome", scoring.trip if failed in ("interlock", "full_length")
                            else OUTCOMES[failed])
        return INFEASIBLE

    def _margins_hold(self, gains: dict[str, float]) -> bool:
        """Every candidate, first: draw 0 at the goals (4 probes)."""
        return passes(self._loop(0, gains), self.detector, *self.goals)

    def _margins_hold_on_every_draw(self, gains: dict[str, float]) -> bool:
        """The set that would be the best, last: inside the goals' interval on draw 0
        (`WITHIN`), and all of the first check and that on every other draw (2 + 6 probes a
        draw). Checked on draw 0 alone at the goals, the best sets sat on that one point:
        scored on the true plant, a tuned ABSMC held 4.7 dB (README)."""
        return all(holds_goals(self._loop(i, gains), self.detector, *self.goals, passed=i == 0)
                   for i in range(len(self.plants)))

    def _study_length_trip(self, gains: dict[str, float]) -> str | None:
        """The set that would be the best, last: the study's records of the references at
        full length on draw 0 (`study_reference`), for a trip after the tuner's window (~42 s
        of runs, only for a would-be best). A tuned PID on the 80 Hz identify → tune plant
        scored its 2.5 s multisine and tripped the oscillation interlock at 2.6 s of the
        study's 5 s, on the identified plant as on the true one."""
        for ref in self.references:
            run = run_reference(self.rigs[0], self.spec.controller, gains,
                                study_reference(ref.key), self.paper)
            if run.trip is not None:
                return f"{run.trip} ({FULL_LENGTH})"
        return None

    def _loop(self, draw: int, gains: dict[str, float]):
        return Loop(self.rig, self.plants[draw], self.spec.controller, "bench", gains)

    def _small_signal_stable(self, gains: dict[str, float]) -> bool:
        """The loop linearised on every plant draw, the controllers believing their model."""
        return all(small_signal_stable(plant, self.model, self.spec.controller, "bench",
                                       dead, self.rig.cycle.period_s, gains=gains)
                   for plant, dead in zip(self.plants, self.dead_times, strict=True))


def sampler(spec: TuneSpec, study, offset: int = 0):
    optuna = require_optuna()
    return optuna.samplers.TPESampler(seed=spec.seed + len(study.trials) + offset,
                                      multivariate=True)


def _queued(study) -> int:
    """How many trials wait in the study's queue (the shipped set, until it is taken)."""
    state = require_optuna().trial.TrialState
    return len(study.get_trials(deepcopy=False, states=(state.WAITING,)))


def _await_queue(study) -> None:
    """A worker leaves the queued trial to the process that created the study.

    optuna takes a queued trial with a read and then a write, which SQLite does not lock
    between processes: two workers could both take it, and the second then fails to tell it
    (seen with --jobs 2: "Cannot tell a COMPLETE trial", one worker lost for the whole run).
    The creator takes it within seconds; after QUEUE_WAIT_S a worker goes on regardless.
    """
    waited = 0.0
    while _queued(study) and waited < QUEUE_WAIT_S:
        time.sleep(0.5)
        waited += 0.5


def optimize(spec: TuneSpec, worker: int = 0, create: bool = True,
             callback: Callable[[Any, Any], None] | None = None,
             queued_only: bool = False) -> None:
    """Run trials in this process until the study has spec.trials complete ones (with
    queued_only, just the queued ones). A process that did not create the study (a worker)
    first leaves the queued trial to the one that did."""
    optuna = require_optuna()
    study, rig = open_study(spec, create)
    if not create:
        _await_queue(study)
    study.sampler = sampler(spec, study, offset=1000 * worker)
    objective = Objective(spec, study, rig, worker)
    left = spec.trials - len(study.get_trials(deepcopy=False, states=finished()))
    if queued_only:
        left = min(left, _queued(study))
    if left <= 0:
        return
    stop = optuna.study.MaxTrialsCallback(spec.trials, states=finished())
    callbacks = [stop] + ([callback] if callback else [])
    study.optimize(objective, n_trials=left, callbacks=callbacks, catch=())


def _worker(spec: TuneSpec, worker: int) -> None:
    """A spawned worker: the parent's terminate() (SIGTERM) ends it, its run stopping safely;
    the Interrupted that follows ends the process quietly, not with multiprocessing's traceback."""
    try:
        optimize(spec, worker, create=False)
    except Interrupted as exc:
        raise SystemExit(128 + exc.signum) from None


def optimize_parallel(spec: TuneSpec, jobs: int, poll: Callable[[Any], None],
                      create: bool = True) -> None:
    """`jobs` spawned processes on the shared storage; `poll(study)` about once a second.

    The study is created (and the shipped set queued) once, here, and this process scores
    the queued trial before the workers start (`_await_queue`: they would race for it).
    """
    study, _ = open_study(spec, create=create)
    if create and _queued(study):
        optimize(spec, create=True, callback=lambda s, _t: poll(s), queued_only=True)
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_worker, args=(spec, w), daemon=True) for w in range(jobs)]
    # A Ctrl-C reaches the whole terminal group: this process takes it and terminates the
    # workers, which have SIGINT blocked from their first instruction (one still importing
    # would die of it with a traceback).
    try:
        with sigint_blocked_for_children():  # a SIGINT noted meanwhile is raised in here
            for p in procs:
                p.start()
        # polled with SIGINT and SIGTERM only noted: raised inside a query, an Interrupted
        # had SQLAlchemy log a traceback as it closed the cursor of a database it had closed
        with signals_noted() as noted:
            while not noted and any(p.is_alive() for p in procs):
                poll(study)
                time.sleep(1.0)
        if noted:
            raise Interrupted(noted[0])
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join()
    poll(study)
    failed = [p.exitcode for p in procs if p.exitcode]
    if failed:
        raise ConfigError(f"rig tune: {len(failed)} worker(s) failed (exit {failed[0]})")
