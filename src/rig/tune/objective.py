"""The tuner's objective: the paper's indices on the paper's references, through the stack.

A candidate gain set runs every reference (`REFERENCES`, the study's signals at lengths the
tuning budget allows) with `rig.host.run.run_experiment` in lockstep on the embedded rig, on each
plant of a spread around the given one (`rig.tune.draws`). On one plant its score is the mean,
over the paper's indices (Tables 2–5, Fig. 16 σ_e), of the charge of each ratio r = ours / the
paper's published ABSMC figure (`charge`: r itself, plus a penalty when r > 1; r capped at
CAP); the candidate's score is the worst over the plants. Lower is better, and 1.0 is every
index at the paper's. `Scoring` keeps the running sums whose lower bound lets the study stop a
candidate that can no longer become the best.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.compare.paper import load_paper_results, paper_value
from rig.compare.study import REFERENCES as STUDY
from rig.compare.study import run_duration_s
from rig.config import RigProfile
from rig.host.run import RunRequest, raise_if_interrupted, run_experiment
from rig.margins.probe import lockstep_experiment

CAP = 20.0  # a normalised index above this counts as this (a diverged run is no worse)
# The goal is every index at or below the paper's, and a plain mean trades one ratio above 1 for
# small others: on tools/identify_tune.py's fourth plant the best trial of the mean had the
# stochastic record at 1.33 and El Centro at 0.71. So each unit of a ratio above 1 costs
# OVER_WEIGHT more, the excess counted up to 1 (a ratio of 2 or a diverged run: +10).
OVER_WEIGHT = 10.0
SCORE = ("worst plant; mean over the indices of r = ours / the paper's ABSMC, "
         f"r > 1 charged r + {OVER_WEIGHT:g}·min(1, r − 1)")


def charge(ratio: float) -> float:
    """What one index's ratio to the paper adds to a plant's score (`OVER_WEIGHT`)."""
    return ratio + OVER_WEIGHT * min(1.0, ratio - 1.0) if ratio > 1.0 else ratio


# An infeasible candidate's value: above every feasible score (at most charge(CAP)).
INFEASIBLE = charge(CAP)


@dataclass(frozen=True)
class TuneReference:
    key: str
    trajectory: dict[str, Any]
    duration_s: float
    start_s: float


# Short forms of the study's references: the metrics window starts after the ramp-in and
# covers at least one period of each sine; the step is moved early so its 2 % band is reached.
# The stochastic record is scored from 1.0 s to 3.5 s, as the study scores it from 1 s: its
# acceleration and jerk there are within 4 % of the whole record's (1–12 s), where from 0.5 s
# to 2.0 s they were 24 % and 22 % lower, and the σ_e of the tuned ABSMC of the fourth
# identify→tune plant read 0.232 there against 0.290 on the whole record.
# El Centro's 1.0–2.5 s is the earthquake's onset, quieter than the whole record (its jerk 42 %
# lower; that ABSMC: 0.127 against 0.213), which is not stationary: no window as short stands
# for it (1–6 s is 80 % above), so it stays the cheap one, and the tuner's El Centro is hopeful.
REFERENCES = (
    TuneReference("sine", STUDY["sine"].trajectory, 1.5, 0.5),
    TuneReference("multisine", STUDY["multisine"].trajectory, 2.5, 0.5),
    TuneReference("quasi-sine-1hz", STUDY["quasi-sine-1hz"].trajectory, 1.5, 0.5),
    TuneReference("step", {**STUDY["step"].trajectory, "t_step_s": 0.3}, 2.0, 0.0),
    TuneReference("stochastic", STUDY["stochastic"].trajectory, 3.5, 1.0),
    TuneReference("el-centro", STUDY["el-centro"].trajectory, 2.5, 1.0),
)
# --quick (tests, smoke runs): two references, short.
QUICK = (TuneReference("sine", STUDY["sine"].trajectory, 1.0, 0.5),
         TuneReference("step", {**STUDY["step"].trajectory, "t_step_s": 0.2}, 1.2, 0.0))
# (label, reference, path in the run summary's metrics, path of the paper's ABSMC figure)
INDICES = (
    *((f"sine {k}", "sine", (m,), ("table2", "absmc", k))
      for k, m in (("M_e", "M_e_mm"), ("mu_e", "mu_e_mm"), ("sigma_e", "sigma_e_mm"))),
    *((f"multisine {k}", "multisine", (m,), ("table3", "absmc", k))
      for k, m in (("M_e", "M_e_mm"), ("mu_e", "mu_e_mm"), ("sigma_e", "sigma_e_mm"))),
    *((f"quasi-sine 1 Hz {k}", "quasi-sine-1hz", (m,), ("table4", "absmc", k))
      for k, m in (("M_e", "M_e_mm"), ("mu_e", "mu_e_mm"), ("sigma_e", "sigma_e_mm"))),
    *((f"step {k}", "step", ("step", m), ("table5", "absmc", k))
      for k, m in (("settling_time", "settling_time_s"), ("overshoot", "overshoot_pct"),
                   ("steady_state_error", "steady_state_error_mm"))),
    ("stochastic sigma_e", "stochastic", ("acceleration", "sigma_e_m_s2"),
     ("fig16", "stochastic", "sigma_e_to_absmc")),
    ("el-centro sigma_e", "el-centro", ("acceleration", "sigma_e_m_s2"),
     ("fig16", "el-centro", "sigma_e_to_absmc")),
)


def study_reference(key: str) -> TuneReference:
    """The study's record of a reference at its full length, scored from the study's start
    (`rig compare`'s runs): what the tuner's short form stands for."""
    spec = STUDY[key]
    return TuneReference(key, spec.trajectory, run_duration_s(spec, quick=False),
                         spec.metrics_start_s)


# The order a candidate meets the references in on each plant (every reference on one plant
# before the next plant): the short, most telling ones first, so that the lower bound on its
# score (`Scoring.bound`) passes the best one's soonest. The sine and the stochastic record
# separate candidates most (the sine's three indices for PID, σ_e for the sliding-mode laws).
ORDER = ("sine", "stochastic", "step", "quasi-sine-1hz", "multisine", "el-centro")


def ordered(references: tuple[TuneReference, ...]) -> tuple[TuneReference, ...]:
    return tuple(sorted(references, key=lambda r: ORDER.index(r.key)))


@dataclass
class RunScore:
    """One reference on one plant: its indices (ours, and normalised), saturation, trip."""

    indices: dict[str, float | None]
    normalised: dict[str, float]
    saturated: int = 0
    cycles: int = 0
    trip: str | None = None


def _lookup(metrics: dict[str, Any], path: tuple[str, ...]) -> float | None:
    node: Any = metrics
    for part in path:
        node = node.get(part) if isinstance(node, dict) else None
    return float(node) if isinstance(node, (int, float)) and math.isfinite(node) else None


def _trip(summary: dict[str, Any]) -> str | None:
    """Why the run is not a clean one: a stop, an interlock trip, an exception."""
    if summary.get("exit") != "completed":
        return str(summary.get("exit"))
    trips = (summary.get("safety") or {}).get("trips") or []
    if trips:
        return str(trips[0].get("cause"))
    return summary.get("exception")


def paper_figures() -> dict[str, float]:
    paper = load_paper_results()
    return {label: float(paper_value(paper, ppath)) for label, _, _, ppath in INDICES}


def labels(references: tuple[TuneReference, ...]) -> list[str]:
    """The indices the references are scored on."""
    keys = {r.key for r in references}
    return [label for label, key, _, _ in INDICES if key in keys]


def run_reference(run_rig: RigProfile, controller: str, gains: dict[str, float],
                  ref: TuneReference, paper: dict[str, float]) -> RunScore:
    """One lockstep run of the full stack; a diverged index counts as CAP."""
    exp = lockstep_experiment(f"tune-{ref.key}", controller, "bench", gains,
                              ref.trajectory, ref.duration_s, ref.start_s)
    with tempfile.TemporaryDirectory(prefix="rig-tune-") as tmp:
        summary = run_experiment(RunRequest(rig=run_rig, experiment=exp, lockstep=True,
                                            record=False, quiet=True,
                                            out_dir=Path(tmp) / ref.key))
    raise_if_interrupted(summary)
    trip = _trip(summary)
    ours = {label: _lookup(summary.get("metrics") or {}, path)
            for label, key, path, _ in INDICES if key == ref.key}
    normalised = {label: CAP if v is None else min(CAP, v / paper[label])
                  for label, v in ours.items()}
    return RunScore(ours, normalised, (summary.get("saturation") or {}).get("cycles", 0),
                    summary.get("cycles") or 0, None if trip is None else f"{ref.key}: {trip}")


@dataclass
class Scoring:
    """A candidate's scores so far on each plant.

    On one plant the score is the mean over all `n` indices of their charges, each >= 0;
    so the sum of those measured so far over n, on any plant, is a lower bound on the
    candidate's final score (the worst plant's). A candidate whose bound reaches the best
    score can stop: it cannot become the best, whatever the references left show.
    """

    n: int
    plants: int
    planned_cycles: int  # every reference on one plant
    sums: list[float] = field(default_factory=list)
    indices: list[dict[str, float | None]] = field(default_factory=list)
    saturated: list[int] = field(default_factory=list)
    cycles: list[int] = field(default_factory=list)
    trip: str | None = None

    def __post_init__(self) -> None:
        self.sums = [0.0] * self.plants
        self.indices = [{} for _ in range(self.plants)]
        self.saturated = [0] * self.plants
        self.cycles = [0] * self.plants

    def add(self, plant: int, run: RunScore) -> None:
        self.sums[plant] += sum(charge(r) for r in run.normalised.values())
        self.indices[plant].update(run.indices)
        self.saturated[plant] += run.saturated
        self.cycles[plant] += run.cycles
        self.trip = self.trip or run.trip

    def bound(self) -> float:
        """The score when every reference has run, a lower bound on it before."""
        return max(self.sums) / self.n

    def worst(self) -> int:
        return max(range(self.plants), key=lambda i: self.sums[i])

    def saturation(self) -> float:
        """The largest saturated fraction of the cycles run, over the plants."""
        return max((s / c if c else 0.0) for s, c in zip(self.saturated, self.cycles,
                                                          strict=True))

    def saturation_exceeds(self, limit: float) -> bool:
        """True once some plant has more saturated cycles than the limit allows in all."""
        return any(s > limit * self.planned_cycles for s in self.saturated)
