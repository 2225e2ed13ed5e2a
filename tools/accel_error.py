"""Where the acceleration error of Fig. 16's records comes from, case by case, through the stack.

The index (rig.metrics, eq. 34 on xd2 − x3) is computed on the controller's acceleration: the
observer's x3. This runs one reference in lockstep with a gain set and, in each case, also
records the plant's true acceleration each cycle, then prints σ_e of the index, σ_e against
the true acceleration, the observer's x3 error, and the share of the error's power above the
reference's band. The cases take one cause away at a time: the controllers' model (the rig's
`paper` against the emulated `bench` plant), the observer (the true state instead), the
Coulomb friction, the valve and delay. Lockstep and seeded: the figures are repeatable.

    .venv/bin/python tools/accel_error.py [--controller absmc] [--gains tuned]
        [--reference stochastic] [--duration 6] [--start 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from rig.compare.study import REFERENCES
from rig.config import load_rig
from rig.host.run import Run, RunRequest
from rig.margins.probe import emulator_plant, lockstep_experiment, lockstep_rig, plant_toml
from rig.plant import load_plant


class Tap:
    """The run's controller, recording (t, xd2, observer x3, the plant's true acceleration)."""

    def __init__(self, inner, run: Run) -> None:
        self.__dict__.update(inner=inner, run=run, rows=[])

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()

    def step(self, x1, x2, x3, xd, xd1, xd2, xd3, PL, dt):
        u = self.inner.step(x1, x2, x3, xd, xd1, xd2, xd3, PL, dt)
        plant = self.run.embedded.emulator.plant
        self.rows.append((plant.time, xd2, x3, plant.acc()))
        return u


def case(args, plant=None, model: str | None = None, ideal: bool = False,
         gains: dict | None = None) -> dict[str, float]:
    rig = load_rig(None)
    plant = plant or emulator_plant(rig)
    with tempfile.TemporaryDirectory(prefix="accel-error-") as tmp:
        path = Path(tmp) / "plant.toml"
        path.write_text(plant_toml(plant))
        run_rig = lockstep_rig(rig, path, "accel-error")
        if model is not None:
            run_rig = dataclasses.replace(run_rig, model_plant=model)
        exp = lockstep_experiment("accel-error", args.controller, args.gains, gains,
                                  REFERENCES[args.reference].trajectory, args.duration,
                                  args.start)
        if ideal:
            exp = dataclasses.replace(exp, observer="ideal")
        run = Run(RunRequest(rig=run_rig, experiment=exp, lockstep=True, record=False,
                             quiet=True, out_dir=Path(tmp) / "run", controller_wrapper=Tap))
        tap = run.controller
        summary = run.execute()
    t, xd2, x3, acc = np.array(tap.rows).T
    m = t >= args.start
    err = (xd2 - acc)[m]
    power = np.abs(np.fft.rfft(err - err.mean())) ** 2
    f = np.fft.rfftfreq(err.size, t[1] - t[0])
    return {"index": summary["metrics"]["acceleration"]["sigma_e_m_s2"],
            "true": float(np.abs(err).std()), "x3_error": float((x3 - acc)[m].std()),
            "above_30_hz": float(power[f > 30.0].sum() / power.sum()),
            "exit": summary["exit"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="absmc", choices=("absmc", "smc", "pid"))
    ap.add_argument("--gains", default="tuned")
    ap.add_argument("--reference", default="stochastic", choices=("stochastic", "el-centro"))
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--start", type=float, default=1.0)
    args = ap.parse_args()
    bench = load_plant("bench")
    cases = [
        ("bench plant, model paper (the study's bench row)", {}),
        ("  the same, true state for the controller", {"ideal": True}),
        ("  the same, no Coulomb friction", {"plant": dataclasses.replace(bench, coulomb=0.0)}),
        ("  the same, ideal valve and no delay",
         {"plant": dataclasses.replace(bench, valve_bw_hz=0.0, delay_s=0.0)}),
        ("bench plant, model bench (the controller knows it)", {"model": "bench"}),
        ("  the same, true state for the controller", {"model": "bench", "ideal": True}),
        ("  the same, the valve inverted (valve_inverse = 1)",
         {"model": "bench", "gains": {"valve_inverse": 1}}),
        ("paper plant, model paper", {"plant": load_plant("paper")}),
    ]
    print(f"{args.controller} {args.gains} on {args.reference}, {args.duration:g} s scored "
          f"from {args.start:g} s; σ_e in m/s² (the paper's ABSMC: 0.206 stochastic, 0.215 "
          "El Centro)")
    print(f"{'case':52s} {'index':>6s} {'true':>6s} {'x3 err':>6s} {'>30 Hz':>6s}")
    for label, kwargs in cases:
        r = case(args, **kwargs)
        print(f"{label:52s} {r['index']:6.3f} {r['true']:6.3f} {r['x3_error']:6.3f} "
              f"{r['above_30_hz']:6.0%}" + ("" if r["exit"] == "completed" else
                                             f"  ({r['exit']})"), flush=True)


if __name__ == "__main__":
    main()
