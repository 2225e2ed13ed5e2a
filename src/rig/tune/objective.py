"""The tuner's objective: the paper's indices on the paper's references, through the stack.

A candidate gain set runs every reference (`REFERENCES`, the study's signals at lengths the
tuning budget allows) with `rig.host.run.run_experiment` in lockstep on the embedded rig, on each
plant of a spread around the given one (`rig.tune.draws`). On one plant its score is the mean,
over the paper's indices (Tables 2–5, Fig. 16 σ_e), of ours / the paper's published ABSMC figure,
each capped at CAP; the candidate's score is the worst over the plants. Lower is better and
1.0 means "as good as the paper's hardware ABSMC on average".
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.compare.paper import load_paper_results, paper_value
from rig.compare.study import REFERENCES as STUDY
from rig.config import RigProfile
from rig.host.run import RunRequest, run_experiment
from rig.margins.probe import lockstep_experiment, lockstep_rig

CAP = 20.0  # a normalised index above this counts as this (a diverged run is no worse)


@dataclass(frozen=True)
class TuneReference:
    key: str
    trajectory: dict[str, Any]
    duration_s: float
    start_s: float


# Short forms of the study's references: the metrics window starts after the ramp-in and
# covers at least one period of each sine; the step is moved early so its 2 % band is reached.
REFERENCES = (
    TuneReference("sine", STUDY["sine"].trajectory, 1.5, 0.5),
    TuneReference("multisine", STUDY["multisine"].trajectory, 2.5, 0.5),
    TuneReference("quasi-sine-1hz", STUDY["quasi-sine-1hz"].trajectory, 1.5, 0.5),
    TuneReference("step", {**STUDY["step"].trajectory, "t_step_s": 0.3}, 2.0, 0.0),
    TuneReference("stochastic", STUDY["stochastic"].trajectory, 2.0, 0.5),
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


@dataclass
class Evaluation:
    """One candidate on one plant: the score, each index (ours, normalised), what went wrong."""

    score: float
    indices: dict[str, float | None] = field(default_factory=dict)
    saturation: float = 0.0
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


def evaluate(rig: RigProfile, plant_path: Path, controller: str, gains: dict[str, float],
             paper: dict[str, float], channel: str = "rig-tune",
             references: tuple[TuneReference, ...] = REFERENCES) -> Evaluation:
    """Every reference on one plant; stops at the first run that is not clean."""
    ours: dict[str, float | None] = {}
    sat_cycles = cycles = 0
    run_rig = lockstep_rig(rig, plant_path, channel)
    with tempfile.TemporaryDirectory(prefix="rig-tune-") as tmp:
        for ref in references:
            exp = lockstep_experiment(f"tune-{ref.key}", controller, "bench", gains,
                                      ref.trajectory, ref.duration_s, ref.start_s)
            summary = run_experiment(RunRequest(rig=run_rig, experiment=exp, lockstep=True,
                                                record=False, quiet=True,
                                                out_dir=Path(tmp) / ref.key))
            trip = _trip(summary)
            if trip is not None:
                return Evaluation(CAP, ours, 1.0, f"{ref.key}: {trip}")
            sat_cycles += (summary.get("saturation") or {}).get("cycles", 0)
            cycles += summary.get("cycles") or 0
            for label, key, path, _ in INDICES:
                if key == ref.key:
                    ours[label] = _lookup(summary.get("metrics") or {}, path)
    normalised = [CAP if ours[label] is None else min(CAP, ours[label] / paper[label])
                  for label in ours]
    return Evaluation(sum(normalised) / len(normalised), ours,
                      sat_cycles / cycles if cycles else 0.0)
