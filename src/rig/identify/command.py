"""`rig identify`: the excitation run, the fit of its recording, the plant file and report.

Everything the operator gave is checked before the bus opens (profile, experiment, [identify]
table, prior plant, scipy present); the run is an ordinary one (its own summary.json,
cycles.npy, frames.log in the run folder, and the perturbation in its config.json); the fit
reads the recording back from that folder, so `--from-run` refits a recording without running
again, with the perturbation it had.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.config import load_rig
from rig.errors import ConfigError
from rig.host.rundir import RunFolder
from rig.identify.fit import PARAMS, FitResult, Recording, budget_note, fit
from rig.identify.initial import FirstGuess, first_guess
from rig.identify.render import Context, write_json, write_markdown, write_plant, write_plots
from rig.identify.runner import (
    IdentifyError,
    build_run,
    emulator_truth,
    in_prior_terms,
    load_recording,
    prior_plant,
    read_summary,
)
from rig.identify.settings import load_identify_experiment, recorded_excitation
from rig.plant import PlantParams

PLANT_FILE = "plant.toml"  # what a fit that identified something writes
BURN_S = 0.15  # s simulated before each scored piece, from the measured state
# Relative standard error of the force balance's mass below which a failure names it (the
# noise's share only, so well below the goal's 10 %).
MASS_SAID_REL_SE = 0.05


@dataclass
class Options:
    """What the command line asked for."""

    experiment: str | None = None
    rig: str | None = None
    out: Path | None = None
    lockstep: bool = False
    dashboard: bool = True
    quiet: bool = False
    unknown_mass: bool = False
    mass: float | None = None
    prior: str | None = None
    from_run: Path | None = None


def require_scipy() -> None:
    try:
        import scipy.optimize
        import scipy.signal  # noqa: F401
    except ImportError:
        raise ConfigError("identify: needs scipy: pip install 'rig[identify]'") from None


def _say(opts: Options, text: str) -> None:
    if not opts.quiet:
        print(text, file=sys.stderr, flush=True)


def identify(opts: Options) -> tuple[FitResult, Path]:
    """Run (unless --from-run), fit and write; returns the fit and the output folder."""
    require_scipy()
    rig = load_rig(opts.rig)
    experiment, settings = load_identify_experiment(opts.experiment, rig.cycle.period_s,
                                                    rig.limits.u_max_v)
    prior = prior_plant(rig, experiment, settings, opts.prior)
    if opts.mass is not None:
        prior = dataclasses.replace(prior, m=opts.mass)
    truth = emulator_truth(rig, experiment)
    if truth is not None:
        truth = (in_prior_terms(truth[0], prior), truth[1])
    if opts.from_run is not None:
        out = opts.from_run
        summary = read_summary(out)
    else:
        run = build_run(rig, experiment, settings, True if opts.lockstep else None, opts.out,
                        opts.dashboard, opts.quiet)
        for warning in run.warnings:
            _say(opts, f"rig: warning: {warning}")
        out = run.out_dir
        summary = run.execute()
    started = time.monotonic()
    if summary.get("exit") != "completed":
        _say(opts, f"rig: warning: the excitation run ended early: {summary.get('exit')}")
    rec = load_recording(out, summary, truth[1] if truth else None)
    period = rec.period
    if opts.from_run is not None:
        settings, notes = recorded_excitation(out / RunFolder.CONFIG, settings,
                                              str(experiment.source), period, rig.limits.u_max_v)
        for note in notes:
            _say(opts, f"rig: warning: {note}")
    need = round(settings.needed_s / period)
    if len(rec.u) < need:
        safety = summary.get("safety") or {}
        reason = safety.get("stop_reason") or summary.get("exit")
        # An interlock the excitation drove the rig into (a lightly damped plant answers the
        # perturbation with more motion than the oscillation limit allows): the operator's
        # next step is a smaller perturbation, which is the experiment's to say.
        hint = (f"; an interlock stopped the excitation: try a smaller [identify] "
                f"amplitude_v than {settings.amplitude_v:g} V"
                if safety.get("stop_kind") == "interlock" else "")
        raise IdentifyError(f"{out}: the run recorded {len(rec.u) * period:.2f} s, the fit "
                            f"needs {settings.needed_s:g} s ({reason}); nothing fitted{hint}")
    i0 = round(settings.excited_from_s / period)
    i1 = i0 + round(settings.fit_s / period)
    v1 = len(rec.u) - 1
    v0 = max(i1, v1 - round(settings.validate_s / period))
    ps = float(np.median(rec.pa[i0:i1] + rec.pb[i0:i1]))
    if not ps > 0.0:
        raise IdentifyError(f"{out}: pA + pB is {ps:g} Pa: no supply pressure in the recording")
    base = dataclasses.replace(prior, Ps=ps, name=f"{rig.name}-identified")
    unknown_mass = opts.unknown_mass or settings.unknown_mass
    names = [p.name for p in PARAMS if p.name != "m" or unknown_mass]
    _say(opts, f"rig identify: fitting {', '.join(names)} on {settings.fit_s:g} s of {out}")
    guess, no_guess = _first_guess(rec, base, (i0, i1), "m" in names)
    if no_guess:
        _say(opts, f"rig identify: {no_guess}: the fit starts from the prior")
    result = fit(rec, base, names, (i0, i1), (v0, v1), round(settings.segment_s / period),
                 round(BURN_S / period), nrmse_max=settings.nrmse_fit_max,
                 guesses=guess.plants if guess is not None else (), f_max_hz=settings.f_max_hz)
    if result.failure and "m" not in names:  # the commonest cause: a mass given wrong
        result.failure += (f"; the mass is held at {base.m:g} kg (from "
                           f"{'--mass' if opts.mass is not None else f'prior {prior.name!r}'})"
                           f"{_mass_said(guess)}: give the right one with --mass KG, or fit it "
                           "with --unknown-mass")
    ctx = Context(rig=rig.name, experiment=experiment.name, run_dir=out,
                  mode=str(summary.get("mode")), prior=prior.name, actuation_s=rec.actuation_s,
                  ps_measured=ps, fit_s=(i0 * period, i1 * period),
                  validate_s=(v0 * period, v1 * period), truth=truth[0] if truth else None,
                  elapsed_s=time.monotonic() - started, no_guess=no_guess)
    dest = opts.out if opts.from_run is not None and opts.out is not None else out
    _write(dest, result, ctx, period, opts)
    return result, dest


def _first_guess(rec: Recording, base: PlantParams, fit_range: tuple[int, int],
                 fit_mass: bool) -> tuple[FirstGuess | None, str | None]:
    """The equation-error estimate that may start the fit, or None and why not (the
    recording cannot give one: the fit then starts from the prior alone)."""
    try:
        return first_guess(rec, base, fit_range, fit_mass), None
    except ValueError as exc:
        return None, f"no first guess from the recording ({exc})"


def _mass_said(guess: FirstGuess | None) -> str:
    """What the recording's force balance says of the mass, if it says it clearly."""
    if guess is None or not guess.mass_rel_se <= MASS_SAID_REL_SE:
        return ""
    return (f", and the recording's force balance says {guess.mass:.3g} kg "
            f"(±{100 * guess.mass_rel_se:.2g} %)")


def _write(out: Path, result: FitResult, ctx: Context, period: float, opts: Options) -> None:
    """identify.json, identify.md, the plots, and plant.toml unless the fit failed: no plant
    was identified, and a plant.toml goes anywhere a plant set does (a rig's model, the
    emulator, `rig tune --model`) with nothing to say it is not one. A refit in place that
    fails removes the plant.toml of the fit before it: the folder describes its last fit."""
    out.mkdir(parents=True, exist_ok=True)
    plant = out / PLANT_FILE
    if result.failure:
        plant.unlink(missing_ok=True)
    else:
        write_plant(plant, result, ctx)
    write_json(out / "identify.json", result, ctx)
    plots: list[str] = []
    note = None
    try:
        plots = write_plots(out, result, period)
    except ImportError:
        note = "No plots: they need matplotlib (pip install 'rig[report]')."
        _say(opts, f"rig: warning: {note}")
    write_markdown(out / "identify.md", result, ctx, plots, note)
    if note := budget_note(result):
        _say(opts, f"rig: warning: {note}")
    for e in result.estimates if not result.failure else ():
        if not e.identified:
            _say(opts, f"rig: warning: {e.name}: not identifiable from this data ({e.reason})")
