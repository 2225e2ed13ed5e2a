"""What `rig identify` writes: plant.toml, identify.json, identify.md and its plots.

plant.toml has exactly the keys of the shipped plant files (rig.plant.loader reads it, so it
goes wherever a plant set does: a rig's [model] plant, the emulator's plant, `rig tune
--model`), and a [standard_error] table with the standard error of each fitted value (`rig
tune` draws its robust spread of plants from it). An estimate that is not identified gets at
least the spread `rig tune` gives a plant nobody identified (`unidentified_se`): its own
standard error may be as small as a good fit's (a fit stopped in a local optimum), and the
tuner would take a value the data did not determine as known. identify.json holds the same
figures and the fit's diagnostics for programs.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from rig.identify.fit import (
    BY_NAME,
    CHANNELS,
    RIDGE_STEP_S,
    SPREAD_MAX,
    TIE,
    Estimate,
    FitResult,
    RidgeEnd,
    budget_note,
    pct,
)
from rig.plant import PlantParams
from rig.tune import SE_WIDTH, SPREAD

GOAL = 0.10  # relative error to the emulator's truth the identification aims at
_UNITS = {"m": "kg", "A": "m²", "B": "N·s/m", "K": "N/m", "beta_e": "Pa", "Vt": "m³",
          "Ct": "m³/(s·Pa)", "Cd": "-", "w": "m", "ksv": "m/V", "rho": "kg/m³", "Ps": "Pa",
          "stroke": "m", "coulomb": "N", "valve_bw_hz": "Hz", "valve_zeta": "-", "delay_s": "s",
          "u_max": "V"}


@dataclass
class Context:
    """Where the figures came from, for the report's header."""

    rig: str
    experiment: str
    run_dir: Path
    mode: str
    prior: str
    actuation_s: float
    ps_measured: float
    fit_s: tuple[float, float]
    validate_s: tuple[float, float]
    truth: PlantParams | None
    elapsed_s: float
    no_guess: str | None = None  # why the recording gave no first guess


def _num(x: float) -> str:
    return f"{x:.6g}"


def write_plant(path: Path, result: FitResult, ctx: Context) -> None:
    """plant.toml: every PlantParams field, fitted ones commented with their SE."""
    est = {e.name: e for e in result.estimates}
    lines = [f"# Identified by `rig identify` on rig {ctx.rig!r}, run {ctx.run_dir}.",
             "# Fitted values: ± one standard error (Newey–West: the residuals' correlation "
             "counted, the model's bias not).",
             f"# Fixed (known geometry, from plant {ctx.prior!r}): the uncommented ones; Ps is "
             "the measured pA + pB."]
    for f in fields(PlantParams):
        value = getattr(result.plant, f.name)
        if f.name == "name":
            lines.append(f'name = "{value}"')
            continue
        text = f"{f.name} = {_num(value)}"
        note = _UNITS[f.name]
        if f.name in est:
            e = est[f.name]
            why = f": {e.reason}" if e.reason and not e.identified else ""
            note = f"{note}, fitted ± {e.se:.3g}" + ("" if e.identified else
                                                     f" NOT IDENTIFIED{why}; "
                                                     f"[standard_error] {_num(_se(e))}")
        elif f.name == "Ps":
            note = f"{note}, measured"
        lines.append(f"{text:<28s} # {note}")
    lines += ["", "# One standard error of each fitted value, same unit (`rig tune --model` draws",
              "# its spread of plants within ±2 of them; the other keys are taken as known).",
              "[standard_error]"]
    lines += [f"{e.name} = {_num(_se(e))}" for e in result.estimates if math.isfinite(_se(e))]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def unidentified_se(e: Estimate) -> float:
    """The standard error that gives a not-identified estimate `rig tune`'s default spread
    (±SPREAD of its value, or of its floor near 0) within its ±SE_WIDTH draws."""
    return SPREAD / SE_WIDTH * max(abs(e.value), BY_NAME[e.name].floor)


def _se(e: Estimate) -> float:
    """The standard error plant.toml gives `rig tune`: the fit's, or for an estimate that is
    not identified at least `unidentified_se` (also when the fit has none: an infinite or NaN
    one would leave the key out, and rig tune would hold the least known value fixed)."""
    if e.identified:
        return e.se
    return max(e.se, unidentified_se(e)) if math.isfinite(e.se) else unidentified_se(e)


def _correlation(result: FitResult) -> str:
    """Over how long the standard errors took the residuals as correlated, and by what rule."""
    ms = f"{1e3 * result.correlation_s:.3g} ms"
    if result.correlation_capped:
        return (f"correlated over {ms}, a segment: Andrews' rule asked for more, so they may "
                "still be low")
    return f"correlated over {ms} by Andrews' rule"


def write_json(path: Path, result: FitResult, ctx: Context) -> None:
    truth = ctx.truth
    doc: dict[str, Any] = {
        "plant": {f.name: getattr(result.plant, f.name) for f in fields(PlantParams)},
        "parameters": {e.name: {
            "value": e.value, "se": _finite(e.se), "rel_se": _finite(e.rel_se),
            # what plant.toml's [standard_error] gives rig tune: se, or the default spread's
            # for an estimate that is not identified
            "standard_error": _finite(_se(e)), "start": e.start,
            "identified": e.identified, "reason": e.reason,
            "truth": getattr(truth, e.name) if truth else None,
        } for e in result.estimates},
        "nrmse_fit": result.nrmse_fit, "nrmse_validation": result.nrmse_validation,
        "condition": _finite(result.condition), "weakest_direction": result.weakest,
        "correlation_s": result.correlation_s, "correlation_capped": result.correlation_capped,
        "evaluations": result.evaluations, "status": result.status,
        "converged": result.converged, "failure": result.failure,
        "started_from": result.started_from,
        "ends": [asdict(end) for end in result.ends],
        "actuation_s": ctx.actuation_s, "Ps_measured": ctx.ps_measured,
        "fit_window_s": list(ctx.fit_s), "validation_window_s": list(ctx.validate_s),
        "run_dir": str(ctx.run_dir), "prior": ctx.prior, "mode": ctx.mode,
    }
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def error(e_value: float, truth: float) -> float | None:
    """Relative error to the truth (None when the truth is 0)."""
    return (e_value - truth) / truth if truth else None


def _start_sentence(result: FitResult, ctx: Context) -> str:
    """Where the search started (column `start`), and why not from the first guess."""
    if result.started_from == "first guess":
        return ("the search started from the equation-error first guess (column `start`): "
                "the force balance and the continuity regressed on this recording")
    why = ctx.no_guess or "the model reproduced the recording less well from the first guess"
    return (f"the search started from the prior's values, or a parameter's default where the "
            f"prior has 0 (column `start`): {why}")


def _table(result: FitResult, truth: PlantParams | None) -> list[str]:
    head = "| parameter | estimate | ± SE | rel. SE | start |"
    rule = "|---|---:|---:|---:|---:|"
    if truth:
        head += " emulator's truth | error |"
        rule += "---:|---:|"
    rows = [head + " identified |", rule + "---|"]
    for e in result.estimates:
        p = BY_NAME[e.name]
        row = (f"| {p.label} `{e.name}` [{p.unit}] | {_num(e.value)} | {e.se:.2g} | "
               f"{pct(e.rel_se, 2)} | {_num(e.start)} |")
        if truth:
            t = getattr(truth, e.name)
            err = error(e.value, t)
            row += f" {_num(t)} | {'–' if err is None else f'{100 * err:+.2f} %'} |"
        note = f" ({e.reason})" if e.reason else ""
        why = (" (the fit failed: below)" if result.failure and not e.reason
               else f": {e.reason}")
        rows.append(row + (f" yes{note} |" if e.identified else f" **no**{why} |"))
    if truth and "w" in {e.name for e in result.estimates}:
        rows += ["", "The truth of `w` is the emulator's flow gain Cd·w·ksv/√ρ in the prior's "
                 "Cd, ksv and ρ, which the fit takes as known (rig.identify.runner."
                 "in_prior_terms): the fit can tell the product, not the split."]
    return rows


def goal_line(result: FitResult, truth: PlantParams) -> str:
    """How many identified parameters are within GOAL of the truth (a true 0 counts as met
    when the estimate is below the parameter's floor, e.g. 100 N/m of spring)."""
    head = f"Goal (every identifiable parameter within {GOAL:.0%} of the emulator's truth): "
    if result.failure:  # a fit that failed is no evidence that nothing here is identifiable
        return head + "**not met**: no estimate is identified (the fit failed: below)."
    within, missed = 0, []
    scored = [e for e in result.estimates if e.identified]
    for e in scored:
        err = error(e.value, getattr(truth, e.name))
        ok = abs(e.value) <= BY_NAME[e.name].floor if err is None else abs(err) <= GOAL
        within += ok
        if not ok:
            missed.append(f"{e.name} ({_num(e.value)})" if err is None
                          else f"{e.name} ({100 * err:+.1f} %)")
    line = head + f"{within} of {len(scored)} within"
    return line + (f"; missed: {', '.join(missed)}." if missed else ": **met**.")


def write_markdown(path: Path, result: FitResult, ctx: Context, plots: list[str],
                   plot_note: str | None) -> None:
    lines = [f"# rig identify: {ctx.rig}", "",
             f"Run `{ctx.run_dir}` ({ctx.experiment}, {ctx.mode}); prior (known geometry) "
             f"`{ctx.prior}`; {_start_sentence(result, ctx)}; "
             f"supply pressure measured as median(pA + pB) = "
             f"{ctx.ps_measured / 1e5:.2f} bar; sample-to-D/A time {ctx.actuation_s * 1e3:.3f} "
             f"ms (not part of `delay_s`). Fitted on {ctx.fit_s[0]:.2f}–{ctx.fit_s[1]:.2f} s, "
             f"validated on the held-out {ctx.validate_s[0]:.2f}–{ctx.validate_s[1]:.2f} s; "
             f"{result.evaluations} model evaluations over {len(result.ends)} searches, "
             f"{ctx.elapsed_s:.0f} s; the kept one: {result.status}",
             "", "## Estimates", "", *_table(result, ctx.truth), ""]
    if ctx.truth:
        lines += [goal_line(result, ctx.truth), ""]
    bad = [e for e in result.estimates if not e.identified]
    if result.failure:
        lines.append(f"- **warning**: no estimate is identified: {result.failure}. No "
                     "plant.toml is written; the values above (and in identify.json) are the "
                     "fit's, not a plant.")
    if note := budget_note(result):
        lines.append(f"- **warning**: {note}.")
    for e in bad if not result.failure else ():
        lines.append(f"- **warning**: `{e.name}` is not identifiable from this data: "
                     f"{e.reason}; its value in plant.toml is the fit's, not a measurement.")
    lines += ([""] if bad or not result.converged else []) + _ends_lines(result) + [
        f"Standard errors: the sandwich (JᵀJ)⁻¹·Ω·(JᵀJ)⁻¹ at the optimum, Ω the residuals' "
        f"long-run covariance (Newey–West, {_correlation(result)}); condition number of the "
        f"column-scaled Jacobian {result.condition:.3g}, weakest direction "
        f"{result.weakest or '–'}. They count the noise and its correlation, not the bias of a "
        "model that lacks some of the bench's dynamics.", "",
        "## Fit quality (NRMSE = rms(simulated − measured) / std(measured))", "",
        "| channel | fit window | held-out window |", "|---|---:|---:|"]
    for c in CHANNELS:
        lines.append(f"| {c} | {100 * result.nrmse_fit[c]:.2f} % | "
                     f"{100 * result.nrmse_validation[c]:.2f} % |")
    lines += ["", "## Plots", ""]
    lines += [f"![{p}]({p})" for p in plots] or [plot_note or ""]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _ends_lines(result: FitResult) -> list[str]:
    """Where the searches on the valve-lag/delay ridge started and ended, each end's cost
    against the kept one's (the test is relative); nothing when one search ran."""
    if len(result.ends) < 2:
        return []
    kept = next(e for e in result.ends if e.kept)

    def said(e: RidgeEnd) -> str:
        gap = e.cost / kept.cost - 1.0
        cost = ("kept" if e.kept else "the kept one's cost to 0.01 %" if gap < 1e-4
                else f"cost {pct(gap)} above the kept")
        return (f"from a delay of {e.start_delay_s * 1e3:.3f} ms to {e.delay_s * 1e3:.4f} ms "
                f"and {e.valve_bw_hz:.4g} Hz ({cost})")

    return [f"The valve's lag and the delay trade along a ridge of the cost, on which the "
            f"search hardly moves: it also ran from its start's neighbours on it that lie in "
            f"the bounds (the delay {RIDGE_STEP_S * 1e3:g} ms less and more at the same total "
            f"lag), and the lowest end is kept. The searches went "
            f"{'; '.join(said(e) for e in result.ends)}. A value another end puts more than "
            f"{pct(SPREAD_MAX, 2)} away at a cost within {pct(TIE, 2)} is not identified.", ""]


def write_plots(out: Path, result: FitResult, period: float) -> list[str]:
    """validation.png (held-out window), fit.png (the first fitted second), residuals.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    # a failed fit can look close by eye: each channel's NRMSE, and the verdict, are on it
    verdict = " — nothing identified" if result.failure else ""
    for key, title, nrmses in (("validation", "held-out window", result.nrmse_validation),
                               ("fit", "fit window (first 1 s; NRMSE: all of it)",
                                result.nrmse_fit)):
        idx, sim, meas = result.traces[key]
        keep = slice(None) if key == "validation" else slice(0, round(1.0 / period))
        t = idx[keep] * period
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(10, 7.5))
        for ax, c, s, m, scale, unit in zip(axes, CHANNELS, sim, meas, (1e3, 1e-5, 1e-5),
                                            ("mm", "bar", "bar"), strict=True):
            ax.plot(t, m[keep] * scale, lw=1.0, label="measured")
            ax.plot(t, s[keep] * scale, lw=1.0, ls="--", label="simulated (fitted model)")
            ax.set_ylabel(f"{c} [{unit}]\nNRMSE {pct(nrmses[c], 2)}")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right")
        axes[0].set_title(f"rig identify: measured vs simulated, {title}{verdict}")
        axes[-1].set_xlabel("time since enable [s]")
        fig.tight_layout()
        fig.savefig(out / f"{key}.png", dpi=110)
        plt.close(fig)
        names.append(f"{key}.png")
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(10, 7.5))
    for key in ("fit", "validation"):
        idx, sim, meas = result.traces[key]
        for ax, c, s, m, scale, unit in zip(axes, CHANNELS, sim, meas, (1e6, 1e-3, 1e-3),
                                            ("µm", "kPa", "kPa"), strict=True):
            ax.plot(idx * period, (m - s) * scale, ".", ms=1.0, label=f"{key} window")
            ax.set_ylabel(f"{c} residual [{unit}]")
            ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", markerscale=8)
    axes[0].set_title("rig identify: residuals (measured − simulated)")
    axes[-1].set_xlabel("time since enable [s]")
    fig.tight_layout()
    fig.savefig(out / "residuals.png", dpi=110)
    plt.close(fig)
    return [*names, "residuals.png"]

