"""Findings written from the study's numbers: orderings, ratios and verdicts, never fixed claims.

Each function returns sentences built from the results it is given, so a change in the stack
(gains, observer, emulator) changes the text with the tables.
"""

from __future__ import annotations

from itertools import pairwise
from typing import Any

from rig.compare.analysis import HF_CUTOFF_HZ
from rig.compare.study import (
    CONFIGS,
    CONTROLLERS,
    PRIMARY,
    SWEEP_AMPLITUDES_M,
    SWEEP_CONFIGS,
    SWEEP_FREQUENCIES_HZ,
    Config,
    disturbance_name,
    sweep_name,
    table_name,
)
from rig.compare.tables import completed, metric, num, status, verdict
from rig.emulator import EmulatorConfig
from rig.plant import load_plant

Results = dict[str, dict[str, Any]]
NOISE_M = EmulatorConfig().position_noise_m  # the study's emulator keeps the default noise
STILL_GAIN = 0.05  # F̂ with less than this least-squares gain on F has not adapted
PAPER_ORDER = ("absmc", "smc", "pid")  # best first: the paper's claim for every test
TABLE_OF = {"sine": "Table 2", "multisine": "Table 3", "quasi-sine": "Table 4 (as printed)",
            "quasi-sine-1hz": "Table 4 (1 Hz variant)"}


def _order(results: Results, reference: str, config: Config, *path: str,
           ) -> list[tuple[str, float | None, bool]] | None:
    """Controllers best first by metric `path`; stopped runs last whatever their numbers."""
    rows = []
    for c in CONTROLLERS:
        r = results.get(table_name(reference, config, c))
        if r is None:
            return None
        rows.append((c, metric(r, *path), completed(r)))
    return sorted(rows, key=lambda x: (not x[2], float("inf") if x[1] is None else x[1]))


def _describe(order: list[tuple[str, float | None, bool]], unit: str) -> str:
    # None is the step's settling time still outside the band (inf, JSON null).
    parts = [f"{c.upper()} {num(v) + unit if v is not None else 'not settled'}"
             f"{'' if ok else ' (stopped)'}" for c, v, ok in order]
    return " < ".join(parts)


def _verdict_on_order(order: list[tuple[str, float | None, bool]]) -> str:
    got = tuple(c for c, _, _ in order)
    if got == PAPER_ORDER:
        return "the paper's order ABSMC < SMC < PID is reproduced"
    ours = " < ".join(g.upper() for g in got)
    return f"the paper's order ABSMC < SMC < PID is not reproduced ({ours})"


def ranking_findings(results: Results) -> list[str]:
    out = []
    for reference, label in TABLE_OF.items():
        for config in CONFIGS:
            order = _order(results, reference, config, "M_e_mm")
            if order is None:
                continue
            others = []
            for key, name in (("mu_e_mm", "μ_e"), ("sigma_e_mm", "σ_e")):
                o = _order(results, reference, config, key) or []
                others.append(f"{name} {' < '.join(c.upper() for c, _, _ in o)}")
            out.append(f"{label}, {config.label}: M_e {_describe(order, ' mm')}; "
                       f"{_verdict_on_order(order)}; by {', by '.join(others)}.")
    return out


def reduction_findings(results: Results, paper: dict[str, Any]) -> list[str]:
    out = []
    claimed = paper["table2"]["absmc_vs_pid_M_e_reduction_pct"]
    for config in CONFIGS:
        pid = results.get(table_name("sine", config, "pid"))
        absmc = results.get(table_name("sine", config, "absmc"))
        if pid is None or absmc is None:
            continue
        if not (completed(pid) and completed(absmc)):
            out.append(f"Sine, {config.label}: no ABSMC-vs-PID reduction (PID {status(pid)}, "
                       f"ABSMC {status(absmc)}).")
            continue
        red = 100.0 * (1.0 - metric(absmc, "M_e_mm") / metric(pid, "M_e_mm"))
        out.append(f"Sine, {config.label}: ABSMC reduces M_e by {red:.1f} % against PID "
                   f"(paper: almost {claimed:g} %).")
    for reference, table in (("sine", "table2"), ("multisine", "table3")):
        for c in CONTROLLERS:
            r = results.get(table_name(reference, PRIMARY, c))
            if r is None or not completed(r):
                continue
            ratio = metric(r, "M_e_mm") / paper[table][c]["M_e"]
            out.append(f"{TABLE_OF[reference]}, {PRIMARY.label}: {c.upper()} M_e is "
                       f"{ratio:.2g}× the paper's ({num(metric(r, 'M_e_mm'))} vs "
                       f"{paper[table][c]['M_e']:g} mm).")
    return out


def gains_findings(results: Results) -> list[str]:
    out = []
    for config in CONFIGS:
        parts = []
        for c in CONTROLLERS:
            r = results.get(table_name("sine", config, c))
            if r is None:
                continue
            v = verdict(r)
            effort = r.get("analysis", {}).get("control", {})
            detail = ""
            if v.startswith("unusable"):
                detail = f" — {status(r)}"
            elif "u_hf_rms_V" in effort:
                detail = (f" ({effort['u_hf_rms_V']:.2f} V rms above {HF_CUTOFF_HZ:g} Hz, "
                          f"saturated {100 * r['summary']['saturation']['fraction']:.1f} % of "
                          "cycles)")
            parts.append(f"{c.upper()} {v}{detail}")
        if parts:
            out.append(f"Gains, {config.label} (sine): " + "; ".join(parts) + ".")
    return out


def feasibility_findings(results: Results) -> list[str]:
    out = []
    for config in CONFIGS:
        rows = [results.get(table_name("quasi-sine", config, c)) for c in CONTROLLERS]
        if any(r is None for r in rows):
            continue
        warnings = rows[0]["summary"].get("warnings") or []
        parts = [f"{c.upper()} M_e {num(metric(r, 'M_e_mm'))} mm with "
                 f"{100 * r['summary']['saturation']['fraction']:.0f} % saturated cycles "
                 f"({status(r)})" for c, r in zip(CONTROLLERS, rows, strict=True)]
        head = (f"{len(warnings)} feasibility warning(s) before the run: " + "; ".join(warnings)
                if warnings else "no feasibility warning")
        out.append(f"Printed quasi-sine (30 mm, 10 Hz), {config.label}: {head}. "
                   + "; ".join(parts) + ".")
    return out


def step_findings(results: Results, paper: dict[str, Any]) -> list[str]:
    out = []
    for config in CONFIGS:
        for key, label, unit in (("overshoot_pct", "overshoot", " %"),
                                 ("settling_time_s", "settling time", " s")):
            order = _order(results, "step", config, "step", key)
            if order is None:
                continue
            paper_key = "overshoot" if key == "overshoot_pct" else "settling_time"
            paper_vals = ", ".join(f"{c.upper()} {paper['table5'][c][paper_key]:g}{unit}"
                                   for c in PAPER_ORDER)
            out.append(f"Step, {config.label}: {label} {_describe(order, unit)} "
                       f"(paper: {paper_vals}); {_verdict_on_order(order)}.")
    return out


def acceleration_findings(results: Results, paper: dict[str, Any]) -> list[str]:
    out = []
    for record in ("stochastic", "el-centro"):
        for config in CONFIGS:
            order = _order(results, record, config, "acceleration", "sigma_e_m_s2")
            if order is None:
                continue
            pid = results[table_name(record, config, "pid")]
            smc = results[table_name(record, config, "smc")]
            red = ""
            if completed(pid) and completed(smc):
                r = 100.0 * (1.0 - metric(smc, "acceleration", "M_e_m_s2")
                             / metric(pid, "acceleration", "M_e_m_s2"))
                where = f"{r:.1f} % below" if r >= 0.0 else f"{-r:.1f} % above"
                red = (f"; SMC's M_e is {where} PID's (paper: "
                       f"{paper['fig16'][record]['smc_vs_pid_M_e_reduction_pct']:g} % below)")
            out.append(f"Fig. 16 {record}, {config.label}: σ_e {_describe(order, ' m/s²')}"
                       f"{red}; {_verdict_on_order(order)}.")
    return out


def _monotone(values: list[float]) -> str:
    if all(b > a for a, b in pairwise(values)):
        return "increases"
    if all(b < a for a, b in pairwise(values)):
        return "decreases"
    return "is not monotonic"


def sweep_findings(results: Results) -> list[str]:
    out = []
    for config in SWEEP_CONFIGS:
        amp = [results.get(sweep_name(config, a, 1.0)) for a in SWEEP_AMPLITUDES_M]
        freq = [results.get(sweep_name(config, 0.060, f)) for f in SWEEP_FREQUENCIES_HZ]
        for runs, axis, points, unit in ((amp, "amplitude", [a * 1e3 for a in SWEEP_AMPLITUDES_M],
                                          "mm"),
                                         (freq, "frequency", list(SWEEP_FREQUENCIES_HZ), "Hz")):
            if any(r is None for r in runs):
                continue
            me = [metric(r, "M_e_mm") for r in runs]
            mu = [metric(r, "mu_e_mm") for r in runs]
            text = ", ".join(f"{p:g} {unit}: {num(v)}" for p, v in zip(points, me, strict=True))
            spread_um = (max(me) - min(me)) * 1e3
            out.append(f"Fig. 8, {config.label}: ABSMC M_e {_monotone(me)} with {axis} "
                       f"({text} mm; spread {spread_um:.1f} µm, the emulated position noise "
                       f"is {NOISE_M * 1e6:g} µm rms) and μ_e {_monotone(mu)}; the paper "
                       f"reports both growing with {axis}.")
    return out


def disturbance_findings(results: Results) -> list[str]:
    out = []
    for config in CONFIGS:
        rows = [(c, results.get(disturbance_name(config, c))) for c in CONTROLLERS]
        rows = [(c, r) for c, r in rows if r is not None]
        if len(rows) > 1:
            ranked = sorted(rows, key=lambda x: (not completed(x[1]), metric(x[1], "M_e_mm")))
            parts = []
            for c, r in ranked:
                clean = results.get(table_name("sine", config, c))
                grow = ""
                if clean is not None and completed(clean) and completed(r):
                    grow = f" ({metric(r, 'M_e_mm') / metric(clean, 'M_e_mm'):.2g}× undisturbed)"
                parts.append(f"{c.upper()} {num(metric(r, 'M_e_mm'))} mm{grow}")
            out.append(f"Disturbance, {config.label}: M_e " + " < ".join(parts) + ".")
        absmc = results.get(disturbance_name(config, "absmc"))
        d = (absmc or {}).get("analysis", {}).get("disturbance")
        if not d or "vs_load" not in d:
            continue
        load, lumped = d["vs_load"], d["vs_lumped"]
        model, plant = load_plant("paper"), load_plant(config.plant)
        if lumped["gain"] < STILL_GAIN and load["gain"] < STILL_GAIN:
            tracks = (f"neither: it hardly moves (least-squares gain below {STILL_GAIN:g}; "
                      "the adaptation rate γ is too small for a run of seconds)")
        elif abs(lumped["correlation"]) > abs(load["correlation"]):
            tracks = "the lumped model mismatch more closely than the load-force term"
        else:
            tracks = "the load-force term more closely than the lumped model mismatch"
        out.append(
            f"F̂, {config.label}: corr(F̂, F_load) = {load['correlation']:.2f} (gain "
            f"{load['gain']:.2g}, F_load rms {num(load['rms_reference'])} m/s³), corr(F̂, "
            f"F_lumped) = {lumped['correlation']:.2f} (gain {lumped['gain']:.2g}, rms "
            f"{num(lumped['rms_reference'])} m/s³), F̂ rms {num(load['rms_estimate'])} m/s³: "
            f"F̂ follows {tracks}. Of F_load, −ḟ/m has {num(d['load_rate_term_rms'])} m/s³ "
            f"rms and the leakage term {num(d['leakage_term_rms'])} m/s³; the controller's "
            f"model has a1 = {model.a1():.0f} 1/s², a2 = {model.a2():.1f} 1/s against this "
            f"plant's {plant.a1():.0f} 1/s², {plant.a2():.1f} 1/s, and F_lumped also holds "
            f"the valve lag, friction and the observer's error.")
    return out


def all_findings(results: Results, paper: dict[str, Any]) -> list[str]:
    return [
        *ranking_findings(results),
        *reduction_findings(results, paper),
        *gains_findings(results),
        *feasibility_findings(results),
        *step_findings(results, paper),
        *acceleration_findings(results, paper),
        *sweep_findings(results),
        *disturbance_findings(results),
    ]
