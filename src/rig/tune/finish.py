"""After the trials: pick the best feasible candidate and write gains.toml, tune.md, tune.png."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from rich.console import Console

from rig import __version__
from rig.tune.objective import SCORE, paper_figures
from rig.tune.report import convergence_png, gains_toml, tune_md
from rig.tune.study import OUTCOMES, feasible_best, finished, open_study


def finish(spec, wall_s: float, margins: bool = True) -> int:
    """Write the out folder; 0 when a feasible gain set was found, 1 when none was."""
    study, rig = open_study(spec, create=False)
    trials = study.get_trials(deepcopy=False, states=finished())
    best = feasible_best(trials)
    shipped = next((t for t in trials if t.user_attrs.get("shipped")), None)
    out = Path(spec.out)
    console = Console(stderr=True)
    docs: dict[str, dict] = {}
    if best is not None:
        path = out / "gains.toml"
        stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
        path.write_text(gains_toml(spec.controller, best.user_attrs["gains"], [
            f"rig tune {__version__}, {stamp}: trial {best.number} of study "
            f"{spec.study_name} ({len(trials)} trials), score {best.value:.4f}",
            f"({SCORE}). See tune.md next to this file.",
            *([f"Tuned for controllers whose model is {spec.model}: give it as the rig's "
               "[model] plant wherever these gains run."] if spec.model else [])]))
        console.print(f"wrote {path}", highlight=False)
        if margins:
            docs = _margins(rig, spec, path, shipped)
    png = convergence_png(trials, out / "tune.png")
    (out / "tune.md").write_text(tune_md(spec, best, shipped, paper_figures(), docs, png,
                                         trials, wall_s, _mean_trial_s(trials)))
    console.print(f"wrote {out / 'tune.md'}" + (f" and {png}" if png else ""), highlight=False)
    if best is None:
        console.print("rig tune: no candidate met the constraints", highlight=False)
        return 1
    return 0


def _mean_trial_s(trials: list) -> float | None:
    """Mean start-to-end time of the trials (each worker's own; several overlap in time)."""
    spans = [(t.datetime_complete - t.datetime_start).total_seconds() for t in trials
             if t.datetime_start is not None and t.datetime_complete is not None]
    return sum(spans) / len(spans) if spans else None


def _margins(rig, spec, gains_path: Path, shipped) -> dict[str, dict]:
    """Margins of the tuned set and the shipped one, measured and linear, on the model plant."""
    import dataclasses

    from rig.margins import loop_margins
    from rig.margins.measure import COARSE_STEPS, STEPS

    plant_path = Path(spec.out) / "draws" / "draw-0.toml"
    model_rig = dataclasses.replace(rig, emulator={**rig.emulator,
                                                   "plant": str(plant_path.resolve())})
    steps = COARSE_STEPS if spec.quick else STEPS
    # the tuned set passed its constraint probes on this very loop: start the searches there
    checked = (spec.min_gain_db, spec.min_delay_ms * 1e-3)
    docs = {"tuned": loop_margins(model_rig, spec.controller, str(gains_path), steps=steps,
                                  stable_at=checked)}
    if shipped is not None:
        # the same start when the shipped set passed the same probes: the rows compare alike
        outcome = shipped.user_attrs.get("outcome")
        passed = outcome is not None and outcome != OUTCOMES["margins"]  # probed first
        start = checked if passed else (0.0, 0.0)
        docs["shipped (bench)"] = loop_margins(model_rig, spec.controller, "bench", steps=steps,
                                               stable_at=start)
    return docs
