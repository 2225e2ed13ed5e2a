"""From a plant the gains were not made for to tuned gains: identify, tune, score on the truth.

Issue 15's way for an operator with a new bench, run on emulated plants whose truth is known.
For each case (the bench plant with some parameters changed) this

1. writes the true plant and an emulated rig running it (model `paper`, as the embedded rig);
2. runs `rig identify --lockstep --unknown-mass` on it: plant.toml with standard errors;
3. runs `rig tune --model plant.toml` (the emulator runs the identified plant and draws around
   it, the controllers believe it) for each of ABSMC, SMC and PID, with the same budget: the
   paper's ordering is a claim about the laws, so each is compared at its best on the plant;
4. scores the tuned sets on the TRUE plant with the identified plant as the controllers'
   model (what the bench would run): the study's references at their full lengths (rig
   compare's), every index of Tables 2, 3, 5 and Fig. 16's σ_e against the paper's ABSMC
   figure, each set's margins through the stack (and python-control's linear ones), and
   whether it holds the margin goals by `rig tune`'s own check, made on the true plant; a
   law for which `rig tune` found no gains meeting its constraints is reported so and ranks
   last in the ordering;
5. writes OUT/identify-tune.md: per case the parameters identify got within 10 %, the
   margins, and each index with the paper's figure and whether ours is at or below it, and
   ABSMC ≤ SMC ≤ PID on the sine, multisine and step, and the step's indices once more with
   a noise-free position sensor: a law that ends at the target shows the sensor noise's peak
   as "overshoot", one that stops short does not.

Every step is the `rig` command or the stack's own code; a case's folder keeps each step's
output, and a step whose output is there is not run again (delete the folder to redo it).

    .venv/bin/python tools/identify_tune.py [--case mass-x1.5 ...] [--trials 100] [--jobs 2]
        [--out identify-tune]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

from rig.cli import main as rig
from rig.compare.study import REFERENCES as STUDY
from rig.config import load_rig
from rig.control.gains import resolve_gains
from rig.margins import loop_margins, margin_cells
from rig.margins.measure import COARSE_STEPS, holds_goals, limit_cycle_detector
from rig.margins.probe import Loop, emulator_plant, lockstep_rig, plant_toml
from rig.plant import load_plant
from rig.tune.objective import INDICES, paper_figures, run_reference, study_reference
from rig.tune.study import TuneSpec

BENCH = load_plant("bench")
CASES = {
    "mass-x1.5": {"m": 1.5 * BENCH.m},
    "beta-e-40pct": {"beta_e": 0.6 * BENCH.beta_e},
    "valve-80hz-delay-0.4ms-friction-200n": {"valve_bw_hz": 80.0, "delay_s": 4e-4,
                                             "coulomb": 200.0},
    # nine changed at once, none of them a value the other cases or the tests use
    "mixed-valve-70hz-delay-0.6ms": {
        "m": 0.8 * BENCH.m, "beta_e": 1.2 * BENCH.beta_e, "B": 2.0 * BENCH.B, "Ct": 0.0,
        "K": 2.0e4, "coulomb": 300.0, "ksv": 0.85 * BENCH.ksv, "valve_bw_hz": 70.0,
        "valve_zeta": 0.9, "delay_s": 6e-4},
}
CONTROLLERS = ("absmc", "smc", "pid")
SCORED = ("sine", "multisine", "step", "stochastic", "el-centro")
ORDERED = ("sine", "multisine", "step")  # ABSMC <= SMC <= PID on these
IDENTIFIED_WITHIN = 0.10
NO_GAINS = "no gains met the constraints"  # rig tune found none for the law on the plant
PERIOD_S = 1e-3  # the cycle of every rig here


def _rig_toml(truth: Path) -> str:
    return ("name = \"identify-tune\"\n[bus]\ninterface = \"virtual\"\n"
            "channel = \"identify-tune\"\n[model]\nplant = \"paper\"\n"
            f"[emulator]\nplant = \"{truth}\"\nmode = \"lockstep\"\nseed = 1\n"
            "[realtime]\nenabled = false\n")


def _step(name: str, argv: list[str], done: Path, required: bool = True) -> bool:
    """One `rig` command, unless its output is there already; whether the output is there
    after it (a required one missing ends the script)."""
    if done.exists():
        print(f"  {name}: {done} is there, not run again", flush=True)
        return True
    started = time.perf_counter()
    status = rig(argv)
    print(f"  {name}: exit {status} in {time.perf_counter() - started:.0f} s", flush=True)
    if not done.exists() and required:
        sys.exit(f"identify_tune: {name} wrote no {done}")
    return done.exists()


def _identified(folder: Path) -> dict[str, object]:
    doc = json.loads((folder / "identify.json").read_text())
    errors = {k: (p["value"] - p["truth"]) / p["truth"] for k, p in doc["parameters"].items()
              if p["truth"]}
    return {"within": sum(abs(e) <= IDENTIFIED_WITHIN for e in errors.values()),
            "of": len(errors), "worst": max(errors.items(), key=lambda kv: abs(kv[1])),
            "failure": doc.get("failure")}


def _score(run_rig, controller: str, gain_set: str, paper: dict[str, float]) -> dict:
    """The set's indices on the study's references at full length, and the trips."""
    gains = resolve_gains(controller, gain_set)
    indices: dict[str, float | None] = {}
    trips = []
    for key in SCORED:
        run = run_reference(run_rig, controller, gains, study_reference(key), paper)
        indices.update(run.indices)
        if run.trip:
            trips.append(run.trip)
    return {"indices": indices, "trips": trips}


def run_case(name: str, changes: dict[str, float], args, paper: dict[str, float]) -> dict:
    folder = Path(args.out) / name
    folder.mkdir(parents=True, exist_ok=True)
    truth = folder / "truth.toml"
    truth.write_text(plant_toml(dataclasses.replace(BENCH, name=name, **changes)))
    rig_path = folder / "rig.toml"
    rig_path.write_text(_rig_toml(truth.resolve()))
    print(f"{name}: {changes}", flush=True)
    _step("identify", ["identify", "--rig", str(rig_path), "--lockstep", "--unknown-mass",
                       "--no-dashboard", "--out", str(folder / "identify")],
          folder / "identify" / "identify.json")
    model = folder / "identify" / "plant.toml"
    identified = _identified(folder / "identify")
    if identified["failure"]:  # rig identify exited 1 and wrote no plant.toml
        print(f"  identify failed, nothing tuned: {identified['failure']}", flush=True)
        return {"changes": changes, "identified": identified, "scores": {}, "margins": {}}
    for controller in CONTROLLERS:
        tuned = folder / f"tune-{controller}"
        # tune.md is written either way: gains.toml only when some candidate met the constraints
        _step(f"tune {controller}", ["tune", "--rig", str(rig_path), "--model", str(model),
                                     "--controller", controller, "--trials", str(args.trials),
                                     "--jobs", str(args.jobs), "--seed", "1", "--out",
                                     str(tuned)], tuned / "tune.md")
    result = folder / "result.json"
    # the bench as it would run: the true plant, the controllers believing the identified one
    run_rig = dataclasses.replace(lockstep_rig(load_rig(str(rig_path)), truth.resolve(),
                                               f"identify-tune-{name}"),
                                  model_plant=str(model.resolve()))
    gains = {c: str(path.resolve()) for c in CONTROLLERS
             if (path := folder / f"tune-{c}" / "gains.toml").exists()}
    if result.exists():
        print(f"  score: {result} is there, not run again", flush=True)
        doc = json.loads(result.read_text())
    else:
        doc = {"changes": changes, "identified": identified,
               "scores": {c: _score(run_rig, c, gains[c], paper) for c in gains},
               "margins": {c: loop_margins(run_rig, c, gains[c], steps=COARSE_STEPS)
                           for c in gains}}
        quiet = dataclasses.replace(run_rig, emulator={**run_rig.emulator,
                                                       "position_noise_m": 0.0})
        for c in gains:
            step = run_reference(quiet, c, resolve_gains(c, gains[c]), study_reference("step"),
                                 paper)
            doc["scores"][c]["noise_free_step"] = step.indices
    if "margin_goals" not in doc:  # a step of its own: added to a result from before it
        doc["margin_goals"] = {c: _meets_margin_goals(run_rig, c, gains[c]) for c in gains}
    result.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    return doc


def _meets_margin_goals(run_rig, controller: str, gain_set: str) -> bool:
    """`rig tune`'s own check of its best set, made on the true plant (`holds_goals`): its
    bisection's bracket, from 0 in coarse steps, cannot say whether 6 dB holds when 6 dB is
    inside it."""
    return holds_goals(Loop(run_rig, emulator_plant(run_rig), controller, gain_set),
                       limit_cycle_detector(run_rig), TuneSpec.min_gain_db,
                       TuneSpec.min_delay_ms * 1e-3)


def _cell(value: float | None, paper: float) -> str:
    if value is None:
        return "—"
    return f"{value:.4g} {'✓' if value <= paper else '✗'}"


def _resolution(label: str) -> float:
    """What the measurement can tell apart in an index: one count of the 16-bit position
    sensor over the stroke (in mm, or in % of the step for the overshoot), one cycle for the
    settling time. Two laws closer than that are level, not ordered."""
    count_m = BENCH.stroke / 2**16
    if label.endswith("overshoot"):
        return count_m / STUDY["step"].trajectory["amplitude_m"] * 100.0
    if label.endswith("settling_time"):
        return PERIOD_S
    return count_m * 1e3


def _ordered(scores: dict, label: str, where: str = "indices") -> str:
    """The three figures, ABSMC / SMC / PID, and whether they are in the paper's order (to
    the measurement's resolution). A law for which no gains met the tuner's constraints
    ranks last ("none"): it cannot be run safely on the plant at all; two such laws are not
    ordered among themselves, so then there is no mark."""
    values = [scores[c][where].get(label) if c in scores else math.inf for c in CONTROLLERS]
    if any(v is None for v in values) or all(v == math.inf for v in values):
        return "—"
    shown = " / ".join("none" if v == math.inf else f"{v:.3g}" for v in values)
    if values.count(math.inf) > 1:
        return shown
    tol = _resolution(label)
    ordered = values[0] <= values[1] + tol and values[1] <= values[2] + tol
    return shown + (" ✓" if ordered else " ✗")


def markdown(results: dict[str, dict], paper: dict[str, float], args) -> str:
    names = list(results)
    lines = ["# identify → tune on plants the shipped gains were not made for", "",
             f"`tools/identify_tune.py --trials {args.trials} --jobs {args.jobs}`; each case: "
             "`rig identify --lockstep --unknown-mass` on the emulated true plant, `rig tune "
             "--model plant.toml` for each of ABSMC, SMC and PID (the same trials each), then "
             "the study's references at full length on the TRUE plant with the identified "
             "plant as the controllers' model. ✓: at or below the paper's published ABSMC "
             "figure; the order of the laws to the measurement's resolution (one count of the "
             "position sensor, 3.8 µm, or one cycle).", "",
             "| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    row = {n: results[n] for n in names}
    lines.append("| changed | " + " | ".join(
        ", ".join(f"{k} {v:g}" for k, v in row[n]["changes"].items()) for n in names) + " |")
    lines.append("| identified within 10 % | " + " | ".join(
        f"{row[n]['identified']['within']} of {row[n]['identified']['of']} (worst "
        f"{row[n]['identified']['worst'][0]} {row[n]['identified']['worst'][1]:+.1%})"
        + (" — rig identify identified nothing, nothing tuned"
           if row[n]["identified"].get("failure") else "") for n in names) + " |")
    for c in CONTROLLERS:
        lines.append(f"| tuned {c.upper()}'s margins | " + " | ".join(
            _margin_cell(row[n]["margins"][c]) if c in row[n]["margins"] else NO_GAINS
            for n in names) + " |")
    goals = f"{TuneSpec.min_gain_db:g} dB, {TuneSpec.min_delay_ms:g} ms"
    for c in CONTROLLERS:
        lines.append(f"| tuned {c.upper()} holds {goals} (the tuner's check) | " + " | ".join(
            ("✓" if row[n]["margin_goals"][c] else "✗") if c in row[n]["margins"] else NO_GAINS
            for n in names) + " |")
    for label, key, _, _ in INDICES:
        if key not in SCORED:
            continue
        lines.append(f"| ABSMC {label} (paper {paper[label]:g}) | " + " | ".join(
            _cell(row[n]["scores"]["absmc"]["indices"].get(label), paper[label])
            if "absmc" in row[n]["scores"] else NO_GAINS for n in names) + " |")
    for label, key, _, _ in INDICES:
        if key in ORDERED:
            lines.append(f"| ABSMC ≤ SMC ≤ PID, {label} (ABSMC / SMC / PID) | " + " | ".join(
                _ordered(row[n]["scores"], label) for n in names) + " |")
    for label, key, _, _ in INDICES:
        if key == "step":
            lines.append(f"| the same, noise-free position sensor, {label} | " + " | ".join(
                _ordered(row[n]["scores"], label, "noise_free_step") for n in names) + " |")
    lines.append("| trips | " + " | ".join(
        "; ".join(f"{c}: {t}" for c in row[n]["scores"]
                  for t in row[n]["scores"][c]["trips"]) or "none" for n in names) + " |")
    return "\n".join(lines) + "\n"


def _margin_cell(margins: dict) -> str:
    gain, gain_linear, delay, delay_linear = margin_cells(margins)
    return f"{gain}, {delay} (linear {gain_linear}, {delay_linear})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", action="append", choices=sorted(CASES))
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="identify-tune")
    args = ap.parse_args()
    paper = paper_figures()
    results = {name: run_case(name, CASES[name], args, paper)
               for name in (args.case or CASES)}
    path = Path(args.out) / "identify-tune.md"
    path.write_text(markdown(results, paper, args))
    print(path.read_text())


if __name__ == "__main__":
    main()
