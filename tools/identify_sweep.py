"""rig identify on plants drawn at random around the bench: how many parameters come back.

Issue 15's identification goal is checked on plants nobody chose. Each plant changes every
fitted parameter of the bench plant at once, within what a servo-hydraulic bench can be (mass
×0.5–3, βe ×0.5–1.5, B ×0.3–3, Ct ×0–5, K 1–40 kN/m, Coulomb 0–500 N, w ×0.6–1.5, a
40–200 Hz valve at ζ 0.5–1, 0–1.5 ms of delay), some forced to an extreme (a true 0, the
heaviest mass, the slowest valve), the mass fitted or given. For each, `rig identify
--lockstep` runs the default excitation on the emulated plant and fits it; OUT/identify-
sweep.md lists per plant how many parameters are within 10 % of the truth, the worst, and the
held-out NRMSE. A plant whose folder holds an identify.json is not run again.

    .venv/bin/python tools/identify_sweep.py [--seed 15] [--plants 8] [--out identify-sweep]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from identify_tune import BENCH, _identified, _rig_toml, _step
from rig.host.rundir import RunFileError, RunFolder
from rig.margins.probe import plant_toml

# Per plant, cycling: (leakage factor, K, Coulomb, delay, mass fitted); None: drawn.
FORCED = [(0.0, 0.0, 300.0, 1.5e-3, True), (5.0, 2.0e4, 0.0, 0.0, False),
          (None, 0.0, 500.0, None, True), (None, 6.0e3, None, 1.0e-3, False),
          (2.0, None, 50.0, None, True), (0.0, 0.0, None, 0.5e-3, True),
          (4.0, None, None, None, False), (None, 3.0e4, 0.0, 1.2e-3, True)]
OVERRIDES = {5: {"valve_bw_hz": 40.0}, 8: {"m": 3.0 * BENCH.m}}  # the slowest, the heaviest


def draw(seed: int, n: int) -> dict[str, dict]:
    """n plants (changes from the bench, and whether the mass is fitted), reproducible."""
    rng = np.random.default_rng(seed)

    def uniform(a: float, b: float) -> float:
        return float(rng.uniform(a, b))

    def log_uniform(a: float, b: float) -> float:
        return float(np.exp(rng.uniform(np.log(a), np.log(b))))

    cases = {}
    for i in range(n):
        leak, k, fc, delay, unknown = FORCED[i % len(FORCED)]
        changes = {"m": BENCH.m * log_uniform(0.5, 3.0), "beta_e": BENCH.beta_e * uniform(0.5, 1.5),
                   "B": BENCH.B * log_uniform(0.3, 3.0),
                   "Ct": BENCH.Ct * (leak if leak is not None else uniform(0.0, 5.0)),
                   "K": k if k is not None else log_uniform(1e3, 4e4),
                   "coulomb": fc if fc is not None else uniform(0.0, 500.0),
                   "w": BENCH.w * uniform(0.6, 1.5), "valve_bw_hz": uniform(40.0, 200.0),
                   "valve_zeta": uniform(0.5, 1.0),
                   "delay_s": delay if delay is not None else uniform(0.0, 1.5e-3)}
        changes = {key: float(f"{v:.4g}") for key, v in changes.items()}
        changes.update(OVERRIDES.get(i + 1, {}))
        cases[f"p{i + 1}"] = {"changes": changes, "unknown_mass": unknown}
    return cases


def run_plant(name: str, case: dict, out: Path) -> dict:
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    truth = folder / "truth.toml"
    truth.write_text(plant_toml(dataclasses.replace(BENCH, name=name, **case["changes"])))
    rig_path = folder / "rig.toml"
    rig_path.write_text(_rig_toml(truth.resolve()))
    mass = ["--unknown-mass"] if case["unknown_mass"] else ["--mass", str(case["changes"]["m"])]
    done = folder / "identify" / "identify.json"
    if not _step(f"identify {name}", ["identify", "--rig", str(rig_path), "--lockstep",
                                      "--no-dashboard", "--quiet", "--out",
                                      str(folder / "identify"), *mass], done, required=False):
        return {"stopped": _stop_reason(folder / "identify")}
    doc = json.loads(done.read_text())
    return {**_identified(folder / "identify"), "nrmse": doc.get("nrmse_validation")}


def _stop_reason(run_dir: Path) -> str:
    """Why the excitation run recorded too little to fit (an interlock, most often)."""
    try:
        summary = RunFolder(run_dir).read_json(RunFolder.SUMMARY)
    except (OSError, RunFileError):
        return "the excitation run left no summary"
    return str((summary.get("safety") or {}).get("stop_reason") or summary.get("exit"))


def markdown(cases: dict[str, dict], results: dict[str, dict], args) -> str:
    lines = ["# rig identify on plants drawn around the bench", "",
             f"`tools/identify_sweep.py --seed {args.seed} --plants {args.plants}`; lockstep, "
             "the default excitation, prior `paper`.", "",
             "| plant | changed from the bench | mass | within 10 % (of the truth, identified "
             "or not) | worst | held-out NRMSE |",
             "|---|---|---|---|---|---|"]
    for name, case in cases.items():
        r = results[name]
        changed = ", ".join(f"{k} {v:g}" for k, v in case["changes"].items())
        mass = "fitted" if case["unknown_mass"] else "given"
        if "stopped" in r:
            lines.append(f"| {name} | {changed} | {mass} | nothing fitted: the excitation "
                         f"stopped ({r['stopped']}) | – | – |")
            continue
        nrmse = ", ".join(f"{k} {100 * v:.2f} %" for k, v in (r["nrmse"] or {}).items())
        failed = " (nothing identified)" if r["failure"] else ""
        lines.append(f"| {name} | {changed} | {mass} | {r['within']} of {r['of']}{failed} | "
                     f"{r['worst'][0]} {r['worst'][1]:+.1%} | {nrmse} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--plants", type=int, default=8)
    ap.add_argument("--out", default="identify-sweep")
    args = ap.parse_args()
    out = Path(args.out)
    cases = draw(args.seed, args.plants)
    results = {name: run_plant(name, case, out) for name, case in cases.items()}
    path = out / "identify-sweep.md"
    path.write_text(markdown(cases, results, args))
    print(path.read_text())


if __name__ == "__main__":
    main()
