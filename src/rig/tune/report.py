"""What `rig tune` leaves in its out folder: gains.toml, tune.md and tune.png.

gains.toml is a complete gain set (every controller: the tuned one's gains, the others the
bench set's), so `rig run`'s experiments (`[controller] gain_set = "…/gains.toml"`),
`rig margins --gains` and `rig compare` take it as they take a shipped set.
"""

from __future__ import annotations

import math
import re
import textwrap
from pathlib import Path
from typing import Any

from rig.control.gains import GAIN_SPECS, load_gain_set
from rig.margins.measure import WITHIN_TEXT
from rig.tune.objective import CAP, INDICES, SCORE
from rig.tune.study import OUTCOMES


def gains_toml(controller: str, gains: dict[str, float], header: list[str]) -> str:
    base = load_gain_set("bench")
    lines = [f"# {line}" for line in header]
    for name in GAIN_SPECS:
        table = {**base[name], **gains} if name == controller else base[name]
        lines += ["", f"[{name}]"]
        lines += [f"{k} = {v!r}  # {GAIN_SPECS[name][k].unit or '-'}, "
                  + _origin(k, name == controller and k in gains) for k, v in table.items()]
    return "\n".join(lines) + "\n"


def _origin(key: str, set_by_tune: bool) -> str:
    if not set_by_tune:
        return "the bench set's"
    return "the controllers' model has a valve" if key == "valve_inverse" else "tuned"


def convergence_png(trials: list, path: Path) -> Path | None:
    """Each trial's score and the best feasible so far, against the trial number."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(8, 4.5))
    kinds = {"feasible": ("tab:green", "o"),
             "infeasible: margins, trip, saturation, linear, spread or full length":
                 ("tab:gray", "x")}
    for label, (colour, marker) in kinds.items():
        pts = [(t.number, t.value) for t in trials if t.value is not None
               and t.state.name != "PRUNED"
               and bool(t.user_attrs.get("feasible")) == (label == "feasible")]
        if pts:
            ax.scatter(*zip(*pts, strict=True), c=colour, marker=marker, s=18, label=label)
    stopped = [(t.number, t.intermediate_values[t.last_step]) for t in trials
               if t.state.name == "PRUNED" and t.last_step is not None]
    if stopped:
        ax.scatter(*zip(*stopped, strict=True), c="tab:orange", marker=".", s=14,
                   label="stopped: cannot be the best (its lower bound)")
    best, xs, ys = math.inf, [], []
    for t in sorted(trials, key=lambda t: t.number):
        if t.value is not None and t.user_attrs.get("feasible"):
            best = min(best, t.value)
        if math.isfinite(best):
            xs.append(t.number)
            ys.append(best)
    if xs:
        ax.step(xs, ys, where="post", c="tab:blue", label="best feasible so far")
    ax.axhline(1.0, c="tab:red", ls="--", lw=1, label="the paper's ABSMC (= 1)")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel(textwrap.fill(f"score: {SCORE}", 45), fontsize=8)  # fits the axis' height
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _num(value: Any, digits: int = 4) -> str:
    if value is None:
        return "–"
    if isinstance(value, float) and not math.isfinite(value):
        return "∞"
    return f"{value:.{digits}g}"


def _shipped_score(shipped) -> str:
    if shipped is None or shipped.value is None:
        return ""
    if shipped.user_attrs.get("feasible"):
        return f"; the shipped bench set (trial {shipped.number}) scores {shipped.value:.4f}"
    return (f"; the shipped bench set (trial {shipped.number}) is not feasible here: "
            f"{shipped.user_attrs.get('outcome', 'a constraint failed')}")


def _model(spec) -> str:
    if spec.model is None:
        return "the rig's `[model] plant`"
    return (f"`{spec.model}` (as the emulated plant: give it as the rig's `[model] plant` "
            "wherever these gains run)")


def tune_md(spec, best, shipped, paper: dict[str, float], margins: dict[str, dict],
            png: Path | None, trials: list, wall_s: float, trial_s: float | None = None) -> str:
    """The report: settings, gains and indices against the shipped set and the paper, margins."""
    from rig.margins import margin_cells

    n_trials = len(trials)
    n_stopped = sum(t.state.name == "PRUNED" for t in trials)
    lines = [f"# rig tune — {spec.controller.upper()}", "",
             f"{n_trials} trials in the study, {n_stopped} of them stopped early as unable to "
             f"become the best ({wall_s:.0f} s this run); plants: "
             f"{spec.draws} (the model and {spec.draws - 1} draws, ±{spec.spread:.0%} or ±2 "
             f"standard errors per parameter; OUT/draws/); the controllers' model: "
             f"{_model(spec)}; seed {spec.seed}; storage `{spec.storage}`.",
             f"Score: {SCORE} (r capped at {CAP:g}, the indices below); lower is better, 1 "
             "is every index at the paper's published ABSMC figure.",
             f"Constraints: no interlock trip, saturation <= {spec.max_saturation:.1%} of "
             f"cycles, gain margin >= {spec.min_gain_db:g} dB and delay margin >= "
             f"{spec.min_delay_ms:g} ms, and stable as it is, also without the plant's "
             "Coulomb friction (stack probes on the model, before the references); the best "
             "so far, its loop linearised on every plant stable, the same probes on every "
             f"plant and at {WITHIN_TEXT} of the margin goals, and "
             "no trip in the study's records at full length on the model.", ""]
    if best is None:
        lines += ["**No feasible candidate yet**: no gains.toml written.", ""]
    else:
        lines += [f"Best: trial {best.number}, score {best.value:.4f}"
                  + _shipped_score(shipped) + ".", "", "## Gains", "",
                  "| gain | unit | tuned | shipped (bench) |", "|---|---|---:|---:|"]
        ship = load_gain_set("bench")[spec.controller]
        for key, value in best.user_attrs["gains"].items():
            unit = GAIN_SPECS[spec.controller][key].unit
            lines.append(f"| {key} | {unit} | {_num(value)} | {_num(ship[key])} |")
        ours = best.user_attrs.get("indices") or {}
        theirs = (shipped.user_attrs.get("indices") or {}) if shipped is not None else {}
        draw = f"draw {best.user_attrs.get('worst_draw', '?')}"
        ship_draw = ("draw " + str(shipped.user_attrs.get("worst_draw", "?"))
                     if shipped is not None else "–")
        lines += ["", "## Indices, each set on its own worst plant", "",
                  f"| index | tuned ({draw}) | shipped (bench, {ship_draw}) | paper ABSMC | "
                  "tuned / paper |", "|---|---:|---:|---:|---:|"]
        for label, *_ in INDICES:
            ratio = ours.get(label)
            ratio = None if ratio is None else ratio / paper[label]
            lines.append(f"| {label} | {_num(ours.get(label))} | {_num(theirs.get(label))} | "
                         f"{_num(paper[label])} | {_num(ratio, 3)} |")
        lines.append("")
        lines.append("Units: mm for M_e, μ_e, σ_e and the steady-state error, s, %, m/s² for "
                     "the acceleration records; short forms of the references (rig.tune."
                     "objective.REFERENCES).")
    if margins:
        lines += ["", "## Margins on the model plant", "",
                  "| gains | gain, stack | gain, linear | delay, stack | delay, linear |",
                  "|---|---:|---:|---:|---:|"]
        for name, doc in margins.items():
            lines.append(f"| {name} | " + " | ".join(margin_cells(doc)) + " |")
        lines += ["", "stack: bisection over lockstep probe runs (gain on the controller's "
                  "output; extra dead time in the emulator's plant delay); linear: the loop "
                  "linearised at mid-stroke, python-control (`rig margins`)."]
    lines += outcome_lines(trials)
    lines += _goals(spec, best, paper, margins.get("tuned"), trial_s)
    if png is not None:
        lines += ["", "## Convergence", "", f"![convergence]({png.name})"]
    return "\n".join(lines) + "\n"


def outcome_lines(trials: list) -> list[str]:
    """How the trials ended, most frequent first: what kept candidates from being feasible
    (a trip's text with its numbers taken out, so that one cause is one row; the study's
    own outcomes as they are)."""
    counts: dict[str, int] = {}
    for t in trials:
        text = str(t.user_attrs.get("outcome", "(not recorded)"))
        if text not in OUTCOMES.values():
            text = re.sub(r"[-+]?\d[\d.]*(e[-+]?\d+)?", "…", text)
        counts[text] = counts.get(text, 0) + 1
    lines = ["", "## How the trials ended", "", "| trials | outcome |", "|---:|---|"]
    lines += [f"| {n} | {text.replace('|', '/')} |"
              for text, n in sorted(counts.items(), key=lambda kv: -kv[1])]
    return lines


GOAL_TRIALS, GOAL_MINUTES = 200, 10.0  # issue 15: a 200-trial tune in <= 10 min on 2 cores


def _goals(spec, best, paper: dict[str, float], margins: dict | None,
           trial_s: float | None) -> list[str]:
    """Issue 15's goals, each with the figure this study reached (nothing asserted)."""
    lines = ["", "## Goals", ""]
    if trial_s:
        minutes = GOAL_TRIALS * trial_s / 60.0
        lines.append(f"- Speed: a trial took {trial_s:.1f} s on average (start to end, "
                     f"{60.0 / trial_s:.2f} trials/min per worker), so {GOAL_TRIALS} trials "
                     f"take ~{minutes:.0f} min with one worker, ~{minutes / 2:.0f} min with two "
                     f"that scale (goal <= {GOAL_MINUTES:g} min on this machine; at its load: "
                     "tools/bench_tune.py measures 1 against 2 workers).")
    if best is not None:
        ours = best.user_attrs.get("indices") or {}
        beat = [label for label in paper if (ours.get(label) is not None
                                             and ours[label] < paper[label])]
        missed = [label for label in paper if label not in beat]
        lines.append(f"- Indices better than the paper's hardware ABSMC on the worst plant: "
                     f"{len(beat)} of {len(paper)}"
                     + (f" (not: {', '.join(missed)})" if missed else "") + ".")
    if margins is not None:
        from rig.margins import margin_cells

        gain, _, delay, _ = margin_cells(margins)
        lines.append(f"- Margins of the tuned set, stack: gain {gain} (goal >= "
                     f"{spec.min_gain_db:g} dB), delay {delay} (goal >= {spec.min_delay_ms:g} "
                     "ms).")
    return lines
