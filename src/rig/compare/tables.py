"""The study's results laid out like the paper's Tables 2–5 and Figs 7, 8 and 16.

Each table is a `Section` of text cells, built once and rendered twice (compare.md, the
terminal). Our value and the paper's published one sit in adjacent columns; the paper cells are
named by path into paper_results.toml (`PAPER_CELLS` lists every one a table can show).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rig.compare.paper import NOT_TABULATED, paper_value
from rig.compare.study import (
    CONFIGS,
    CONTROLLERS,
    REFERENCES,
    SWEEP_CONFIGS,
    Config,
    disturbance_name,
    sweep_name,
    sweep_points,
    table_name,
)
from rig.host.summary import RunSummary

POSITION_TABLES = (
    # (section key, paper table, reference, title)
    ("table2", "table2", "sine", "Table 2 — sinusoidal motion, y = 60 sin(2πt) mm"),
    ("table3", "table3", "multisine",
     "Table 3 — multifrequency-sinusoidal motion, y = 60 sin(2πt) + 30 sin(5πt) mm"),
    ("table4", "table4", "quasi-sine",
     "Table 4 — quasi-sinusoidal motion as printed, 30 atan(sin(20πt))(1 − e^(−6t)) mm, 10 Hz"),
    ("table4-1hz", "table4", "quasi-sine-1hz",
     "Table 4 (feasible variant) — 30 atan(sin(2πt))(1 − e^(−6t)) mm, 1 Hz"),
)
POSITION_INDICES = (("M_e", "M_e_mm"), ("mu_e", "mu_e_mm"), ("sigma_e", "sigma_e_mm"))
STEP_INDICES = (("settling_time", "settling_time_s"), ("overshoot", "overshoot_pct"),
                ("steady_state_error", "steady_state_error_mm"))
ACCEL_INDICES = (("M_e", "M_e_m_s2"), ("mu_e", "mu_e_m_s2"), ("sigma_e", "sigma_e_m_s2"))
FIG16_SIGMA = {"pid": "sigma_e_from_pid", "absmc": "sigma_e_to_absmc"}


def _fig16_paths(record: str) -> list[tuple[str, ...]]:
    paths = [("fig16", record, "smc_vs_pid_M_e_reduction_pct")]
    return paths + [("fig16", record, key) for key in FIG16_SIGMA.values()]


PAPER_CELLS: tuple[tuple[str, ...], ...] = (
    *(("table2", c, i) for c in CONTROLLERS for i, _ in POSITION_INDICES),
    *(("table3", c, i) for c in CONTROLLERS for i, _ in POSITION_INDICES),
    *(("table4", c, i) for c in CONTROLLERS for i, _ in POSITION_INDICES),
    *(("table5", c, i) for c in CONTROLLERS for i, _ in STEP_INDICES),
    ("table2", "absmc_vs_pid_M_e_reduction_pct"),
    *_fig16_paths("stochastic"),
    *_fig16_paths("el-centro"),
)


@dataclass
class Section:
    """One table: a title, notes under it, a header row and rows of text cells."""

    key: str
    title: str
    headers: list[str]
    rows: list[list[str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def num(value: Any) -> str:
    """A measured value with ~4 significant figures; 'n/a' when there is none."""
    if value is None:
        return "n/a"
    if isinstance(value, str):
        return value
    v = float(value)
    if math.isinf(v):
        return "not settled"
    if math.isnan(v):
        return "n/a"
    a = abs(v)
    digits = 1 if a >= 100 else 2 if a >= 10 else 3 if a >= 1 else 4
    return f"{v:.{digits}f}"


def printed(value: float | str) -> str:
    """A paper value as the paper prints it (all its digits), or NOT_TABULATED."""
    return value if isinstance(value, str) else f"{value:g}"


def summary_of(result: dict[str, Any]) -> RunSummary:
    """The run's summary (the part of summary.json that compare.json keeps), typed."""
    return RunSummary.from_dict(result.get("summary"))


def status(result: dict[str, Any]) -> str:
    """'ok', or why the run stopped early (its indices then cover a shortened window)."""
    s = summary_of(result)
    if s.completed:
        return "ok"
    return f"stopped: {s.stop_reason or s.exit or 'unknown'}"


def completed(result: dict[str, Any]) -> bool:
    return summary_of(result).completed


def metric(result: dict[str, Any], *path: str) -> Any:
    """An index of the run's metrics by its summary keys (None when the run has none)."""
    metrics = summary_of(result).metrics
    return metrics.at(*path) if metrics is not None else None


def sat_pct(result: dict[str, Any]) -> str:
    return num(100.0 * summary_of(result).saturation.fraction)


def present_configs(results: dict[str, dict[str, Any]], reference: str) -> list[Config]:
    return [c for c in CONFIGS if table_name(reference, c, "pid") in results]


def _mark(result: dict[str, Any], text: str) -> str:
    return text if completed(result) else f"{text} †"


STOPPED_NOTE = "† the run was stopped by an interlock: its indices cover only the cycles before."


def note_stops(sec: Section) -> None:
    """Explain the † under a table only where one of its runs was stopped (carries a †)."""
    if any(cell.endswith(" †") for row in sec.rows for cell in row):
        sec.notes.append(STOPPED_NOTE)


def position_section(key: str, paper_table: str, reference: str, title: str,
                     results: dict[str, dict[str, Any]], paper: dict[str, Any]) -> Section:
    recorded = reference == "sine"
    headers = ["plant / gains", "controller"]
    for label, _ in POSITION_INDICES:
        headers += [f"{label} [mm]", "paper"]
    headers += ["sat [%]"]
    if recorded:
        headers += ["u rms [V]", "u >20 Hz rms [V]"]
    headers += ["status"]
    sec = Section(key, title, headers)
    for config in present_configs(results, reference):
        for controller in CONTROLLERS:
            r = results[table_name(reference, config, controller)]
            row = [config.label, controller.upper()]
            for paper_key, ours in POSITION_INDICES:
                row += [_mark(r, num(metric(r, ours))),
                        printed(paper_value(paper, (paper_table, controller, paper_key)))]
            row.append(sat_pct(r))
            if recorded:
                effort = r.get("analysis", {}).get("control", {})
                row += [num(effort.get("u_rms_V")), num(effort.get("u_hf_rms_V"))]
            row.append(status(r))
            sec.rows.append(row)
    run = results[table_name(reference, present_configs(results, reference)[0], "absmc")]
    window = metric(run, "window_s") or [0.0, 0.0]
    sec.notes.append(f"{summary_of(run).requested_duration_s:g} s per run, scored over "
                     f"{window[0]:g}–{window[1]:.3g} s; paper: {paper[paper_table]['title']} "
                     f"({paper[paper_table]['unit']}).")
    warnings = summary_of(run).warnings or []
    if warnings:
        sec.notes.append("feasibility check (model plant): " + "; ".join(warnings))
    if reference == "quasi-sine-1hz":
        sec.notes.append("the paper column repeats Table 4, which is for the printed 10 Hz signal")
    note_stops(sec)
    return sec


def step_section(results: dict[str, dict[str, Any]], paper: dict[str, Any]) -> Section:
    units = paper["table5"]["units"]
    headers = ["plant / gains", "controller"]
    for label, _ in STEP_INDICES:
        headers += [f"{label.replace('_', ' ')} [{units[label]}]", "paper"]
    headers += ["sat [%]", "status"]
    sec = Section("table5", "Table 5 — step: transient and steady-state indices", headers)
    for config in present_configs(results, "step"):
        for controller in CONTROLLERS:
            r = results[table_name("step", config, controller)]
            row = [config.label, controller.upper()]
            for paper_key, ours in STEP_INDICES:
                value = metric(r, "step", ours)
                if value is None and ours == "settling_time_s" and completed(r):
                    value = "not settled"  # inf in the summary (JSON null): still outside 2 %
                row += [_mark(r, num(value)),
                        printed(paper_value(paper, ("table5", controller, paper_key)))]
            row += [sat_pct(r), status(r)]
            sec.rows.append(row)
    traj = REFERENCES["step"].trajectory
    sec.notes.append(
        f"{traj['amplitude_m'] * 1e3:g} mm step at {traj['t_step_s']:g} s through a "
        f"{traj['prefilter_hz']:g} Hz 4th-order prefilter (the paper's step size is not stated); "
        "2 % band; steady-state error = mean |xd − y| over the last 0.5 s.")
    note_stops(sec)
    return sec


def _reduction(value: Any, pid: Any) -> float | None:
    if value is None or pid is None or not pid:
        return None
    return 100.0 * (1.0 - float(value) / float(pid))


def fig16_section(results: dict[str, dict[str, Any]], paper: dict[str, Any]) -> Section:
    headers = ["record", "plant / gains", "controller", "M_e [m/s²]", "μ_e [m/s²]",
               "σ_e [m/s²]", "paper σ_e", "M_e vs PID [%]", "paper M_e vs PID [%]",
               "sat [%]", "status"]
    sec = Section("fig16", "Fig. 16 — acceleration tracking: stochastic and El Centro",
                  headers)
    for record in ("stochastic", "el-centro"):
        for config in present_configs(results, record):
            pid = results[table_name(record, config, "pid")]
            pid_me = metric(pid, "acceleration", "M_e_m_s2") if completed(pid) else None
            for controller in CONTROLLERS:
                r = results[table_name(record, config, controller)]
                acc = [metric(r, "acceleration", ours) for _, ours in ACCEL_INDICES]
                sigma_key = FIG16_SIGMA.get(controller)
                paper_sigma = paper_value(paper, ("fig16", record, sigma_key)
                                          if sigma_key else None)
                if controller == "pid":
                    ours_red, paper_red = "reference", "reference"
                else:
                    ours_red = num(_reduction(acc[0], pid_me) if completed(r) else None)
                    paper_red = printed(paper_value(
                        paper, ("fig16", record, "smc_vs_pid_M_e_reduction_pct")
                        if controller == "smc" else None))
                sec.rows.append([record, config.label, controller.upper(),
                                 *(_mark(r, num(a)) for a in acc), printed(paper_sigma), ours_red,
                                 paper_red, sat_pct(r), status(r)])
    sec.notes.append(f"paper: {paper['fig16']['note']}; unit {paper['fig16']['unit']}.")
    sec.notes.append("indices on the estimated acceleration x3 (observer) against ẍd; the "
                     "records run their natural length capped at the study's budget.")
    note_stops(sec)
    return sec


def fig8_section(results: dict[str, dict[str, Any]], paper: dict[str, Any]) -> Section:
    headers = ["plant / gains", "amplitude [mm]", "frequency [Hz]", "M_e [mm]", "μ_e [mm]",
               "σ_e [mm]", "sat [%]", "paper", "status"]
    sec = Section("fig8", "Fig. 8 — ABSMC on sines of other amplitudes and frequencies",
                  headers)
    for config in SWEEP_CONFIGS:
        for amplitude, frequency in sweep_points():
            r = results.get(sweep_name(config, amplitude, frequency))
            if r is None:
                continue
            sec.rows.append([config.label, num(amplitude * 1e3), num(frequency),
                             *(_mark(r, num(metric(r, ours))) for _, ours in POSITION_INDICES),
                             sat_pct(r), NOT_TABULATED, status(r)])
    sec.notes.append(f"paper (text only): {paper['fig8']['amplitude_trend']}; "
                     f"{paper['fig8']['frequency_trend']}.")
    note_stops(sec)
    return sec


def disturbance_sections(results: dict[str, dict[str, Any]], paper: dict[str, Any],
                         fallback_note: str | None) -> list[Section]:
    track = Section("fig7-tracking", "Fig. 7 — sine under the load disturbance: tracking",
                    ["plant / gains", "controller", "M_e [mm]", "μ_e [mm]", "σ_e [mm]",
                     "M_e undisturbed [mm]", "sat [%]", "paper", "status"])
    est = Section("fig7-estimate", "Fig. 7 — ABSMC's F̂ against the true uncertainty",
                  ["plant / gains", "load rms [N]", "F̂ rms [m/s³]", "F_load rms [m/s³]",
                   "corr(F̂, F_load)", "gain F̂/F_load", "F_lumped rms [m/s³]",
                   "corr(F̂, F_lumped)", "gain F̂/F_lumped", "paper"])
    for config in CONFIGS:
        for controller in CONTROLLERS:
            r = results.get(disturbance_name(config, controller))
            if r is None:
                continue
            clean = results.get(table_name("sine", config, controller))
            track.rows.append([config.label, controller.upper(),
                               *(_mark(r, num(metric(r, ours))) for _, ours in POSITION_INDICES),
                               num(metric(clean, "M_e_mm")) if clean else "not run",
                               sat_pct(r), NOT_TABULATED, status(r)])
            d = r.get("analysis", {}).get("disturbance")
            if d and "vs_load" in d:
                est.rows.append([config.label, num(d["load_force_rms_N"]),
                                 num(d["vs_load"]["rms_estimate"]),
                                 num(d["vs_load"]["rms_reference"]),
                                 num(d["vs_load"]["correlation"]), num(d["vs_load"]["gain"]),
                                 num(d["vs_lumped"]["rms_reference"]),
                                 num(d["vs_lumped"]["correlation"]),
                                 num(d["vs_lumped"]["gain"]), NOT_TABULATED])
    track.notes.append(f"paper: disturbance printed as {paper['fig7']['disturbance']}; here a "
                       "load force on the rod (ERRATA).")
    if fallback_note:
        track.notes.append(fallback_note)
    note_stops(track)
    est.notes.append("F_load = −ḟ/m − 4·A·βe·Ct·PL/(m·Vt) from the recorded load force and PL "
                     "with the emulated plant's parameters; F_lumped = ẋ3 + a1·x2 + a2·x3 − "
                     "b0·u with the controller's model and states (what σ' = F − F̂ − … "
                     "makes F̂ follow). All smoothed over 10 ms (the load cell's AUX period).")
    est.notes.append(f"paper: {paper['fig7']['statement']}.")
    return [track, est]


def gains_section(results: dict[str, dict[str, Any]],
                  margins: dict[str, Any] | None = None) -> Section:
    from rig.compare.margins import MARGINS_NOTE, margin_columns

    sec = Section("gains", "Are the gain sets usable through the stack? (sine, recorded u)",
                  ["plant / gains", "controller", "status", "sat [%]", "u rms [V]",
                   "u >20 Hz rms [V]", "HF peak [Hz]", "HF power near peak", "verdict",
                   "gain margin", "delay margin"])
    for config in present_configs(results, "sine"):
        for controller in CONTROLLERS:
            r = results[table_name("sine", config, controller)]
            effort = r.get("analysis", {}).get("control", {})
            sec.rows.append([config.label, controller.upper(), status(r), sat_pct(r),
                             num(effort.get("u_rms_V")), num(effort.get("u_hf_rms_V")),
                             num(effort.get("u_hf_peak_hz")),
                             num(effort.get("u_hf_peak_fraction")), verdict(r),
                             *margin_columns(margins, config, controller)])
    sec.notes.append("limit cycle: > 1 V rms of u above 20 Hz with at least half of that power "
                     "within 3 Hz of one peak; the emulator adds the stack's 0.3 ms "
                     "sample-to-actuation dead time, states come from the observer.")
    sec.notes.append(MARGINS_NOTE)
    return sec


def verdict(result: dict[str, Any]) -> str:
    """stable / limit cycle at f / stopped: the judgement the gains table and findings share."""
    if not completed(result):
        return "unusable (stopped)"
    effort = result.get("analysis", {}).get("control", {})
    if "limit_cycle" not in effort:
        return "not recorded"
    if effort["limit_cycle"]:
        return f"limit cycle at {effort['u_hf_peak_hz']:.0f} Hz"
    return "stable"


def timing_section(results: dict[str, dict[str, Any]], wall_s: float, jobs: int) -> Section:
    sim = sum(summary_of(r).duration_s or 0.0 for r in results.values())
    busy = sum(r["wall_s"] for r in results.values())
    sec = Section("timing", "Study timing", ["runs", "simulated [s]", "sum of run walls [s]",
                                             "study wall [s]", "jobs",
                                             "× real time per run"])
    sec.rows.append([str(len(results)), num(sim), num(busy), num(wall_s), str(jobs),
                     num(sim / busy if busy else None)])
    sec.notes.append("lockstep: simulated time is cycles × 1 ms; a run's wall includes its "
                     "build, pre-roll and (recorded runs) the recorder process.")
    return sec
