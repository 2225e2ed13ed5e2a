"""``rig report RUN_DIR``: the paper's figures and indices for one recorded run.

Reads ``cycles.npy`` (the recorder's structured array) and ``summary.json`` (the host's, if
present) and writes into the run directory:

- ``tracking.png``   reference x_d and position y (mm) against time, the scoring window shaded
  (the paper's Figs. 4, 9)
- ``error.png``      tracking error e = x_d - y (mm), the scoring window and ±M_e marked (5, 10)
- ``control.png``    valve voltage u, applied and before saturation, on an axis that fits it,
  beside a gauge of the range used within the ±24 V limits (6, 11)
- ``disturbance.png`` the uncertainty estimate F̂ (m/s³) with the load's share of F (−ḟ/m, same
  units) and, in its own panel, the load force (N) (7); not drawn for controllers without F̂
- ``step.png``       for step references: the response with the ±2 % settling band (Fig. 17)
- ``timing.png``     loop timing histograms on log scales with the period and the feedback and
  command deadlines marked
- ``report.md``      the indices M_e, μ_e, σ_e (paper eq. 34) over the summary's scoring window,
  step indices (settling time, overshoot, steady-state error; Table 5), how near the run came
  to each interlock (rig.commands.headroom), timing percentiles, counters and the summary.

matplotlib is an optional extra (``rig[report]``): it is imported only here, on use, with the
non-interactive Agg backend so the report also works on a headless CI machine.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.commands.headroom import approaches, headroom_lines
from rig.host.rundir import RunFileError, RunFolder

CYCLES_FILE = RunFolder.CYCLES
SUMMARY_FILE = RunFolder.SUMMARY
CONFIG_FILE = RunFolder.CONFIG
REPORT_FILE = RunFolder.REPORT
SETTLING_BAND = 0.02  # ±2 % of the step size
U_MAX = 24.0
_MAX_STEPS = 20  # more level changes than this is not a step reference
_REQUIRED = ("t", "xd", "y", "u")
_HEADROOM_FIELDS = {"seq", "flags", "sat", "u_raw", "pA", "pB"}


class ReportError(ValueError):
    """The run directory does not hold a readable recording."""


class ReportDependencyError(RuntimeError):
    """matplotlib (the ``report`` extra) is not installed."""


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:
        raise ReportDependencyError(
            "rig report needs matplotlib: pip install 'rig[report]'"
        ) from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _check_run_dir(run_dir: Path) -> None:
    """Say what the folder is when it is not a run folder (missing, a file, a compare study)."""
    if not run_dir.exists():
        raise ReportError(f"{run_dir}: no such folder")
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir}: not a folder")
    if (run_dir / "compare.json").exists() and not (run_dir / CYCLES_FILE).exists():
        raise ReportError(f"{run_dir}: a rig compare folder, not a run: its runs are in "
                          f"{run_dir / 'runs'}/<name>/ (rig report one of them)")


def load_cycles(run_dir: Path) -> np.ndarray:
    """The run's cycle records, checked for the fields the report needs."""
    _check_run_dir(run_dir)
    path = run_dir / CYCLES_FILE
    try:
        cycles = np.load(path)
    except FileNotFoundError:
        raise ReportError(f"{path}: no such file (not a recorded run directory?)") from None
    except (OSError, ValueError) as exc:
        raise ReportError(f"{path}: not a readable .npy file ({exc})") from None
    names = cycles.dtype.names or ()
    missing = [n for n in _REQUIRED if n not in names]
    if missing:
        raise ReportError(f"{path}: missing fields {', '.join(missing)}")
    if len(cycles) == 0:
        raise ReportError(f"{path}: no cycles recorded")
    return cycles


def load_summary(run_dir: Path) -> dict[str, Any]:
    """The host's summary.json ({} when the run has none)."""
    return _read_object(run_dir, SUMMARY_FILE)


def _read_object(run_dir: Path, name: str) -> dict[str, Any]:
    """A JSON object of the run folder ({} when the file is not there)."""
    try:
        return RunFolder(run_dir).read_json(name)
    except FileNotFoundError:
        return {}
    except RunFileError as exc:
        raise ReportError(str(exc)) from None


def error_indices(cycles: np.ndarray) -> dict[str, float]:
    """M_e, μ_e, σ_e of e = x_d - y in metres (paper eq. 34), over the finite samples."""
    e = np.abs(cycles["xd"] - cycles["y"])
    e = e[np.isfinite(e)]
    if len(e) == 0:
        return {"M_e": math.nan, "mu_e": math.nan, "sigma_e": math.nan}
    mu = float(e.mean())
    return {"M_e": float(e.max()), "mu_e": mu, "sigma_e": float(np.sqrt(np.mean((e - mu) ** 2)))}


@dataclass(frozen=True)
class StepResponse:
    """One level of a step reference and how the position reached it."""

    t_start: float  # s, when the reference jumped (or run start)
    t_end: float  # s, end of this level
    start: float  # m, level before (or the initial position)
    target: float  # m
    settling_time: float  # s after t_start until y stays within the band; NaN if it never does
    overshoot: float  # % of the step size
    steady_state_error: float  # m, mean |target - y| over the last 10 % of the level


def step_responses(cycles: np.ndarray) -> list[StepResponse]:
    """The step levels of a piecewise-constant reference ([] for any other reference)."""
    t, xd, y = cycles["t"], cycles["xd"], cycles["y"]
    if len(t) < 10 or not np.all(np.isfinite(xd)):
        return []
    jumps = np.flatnonzero(np.abs(np.diff(xd)) > 1e-9) + 1
    if len(jumps) > _MAX_STEPS:
        return []
    starts = [0, *jumps.tolist()]
    ends = [*jumps.tolist(), len(t)]
    steps = []
    for k, (a, b) in enumerate(zip(starts, ends, strict=True)):
        target = float(xd[a])
        start = float(y[a]) if k == 0 else float(xd[a - 1])
        size = target - start
        if b - a < 10 or not math.isfinite(size) or abs(size) < 1e-6:
            continue
        ys = y[a:b]
        band = SETTLING_BAND * abs(size)
        outside = np.flatnonzero(~(np.abs(ys - target) <= band))
        if len(outside) == 0:
            settling = 0.0
        elif outside[-1] == len(ys) - 1:
            settling = math.nan
        else:
            settling = float(t[a + outside[-1] + 1] - t[a])
        over = np.nanmax((ys - target) * np.sign(size))
        tail = ys[-max(1, (b - a) // 10) :]
        steps.append(
            StepResponse(
                t_start=float(t[a]),
                t_end=float(t[b - 1]),
                start=start,
                target=target,
                settling_time=settling,
                overshoot=max(0.0, float(over)) / abs(size) * 100.0,
                steady_state_error=float(np.nanmean(np.abs(target - tail))),
            )
        )
    return steps


def timing_percentiles(cycles: np.ndarray) -> dict[str, tuple[float, float, float]]:
    """p50, p99, max in seconds of each timing field present."""
    out = {}
    for name in ("lateness", "fb_latency", "compute", "cmd_offset"):
        if name not in (cycles.dtype.names or ()):
            continue
        v = cycles[name][np.isfinite(cycles[name])]
        if len(v):
            p50, p99 = np.percentile(v, (50, 99))
            out[name] = (float(p50), float(p99), float(v.max()))
    return out


# --- figures -------------------------------------------------------------------------------
#: The timing fields in words, with what they measure.
TIMING_LABELS = {
    "lateness": "wake-up lateness after the tick",
    "fb_latency": "feedback latency (SYNC sent → FEEDBACK received)",
    "compute": "compute (estimate + control + encode)",
    "cmd_offset": "command sent, after the tick",
}


def scoring_window(cycles: np.ndarray, summary: dict[str, Any]) -> tuple[float, float]:
    """The window the summary scored M_e over (the whole run when it names none)."""
    window = (summary.get("metrics") or {}).get("window_s")
    t = cycles["t"]
    if (isinstance(window, list) and len(window) == 2
            and all(isinstance(v, (int, float)) and math.isfinite(v) for v in window)):
        return float(window[0]), float(window[1])
    return float(t[0]), float(t[-1])


def _in_window(cycles: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    t = cycles["t"]
    return cycles[(t >= window[0]) & (t <= window[1])]


def _figure(plt, ylabel: str, title: str):
    fig, ax = plt.subplots(figsize=(9, 4.6), dpi=110)
    ax.set_xlabel("Time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _shade_window(ax, window: tuple[float, float], label: bool = True) -> None:
    ax.axvspan(*window, color="tab:green", alpha=0.07, lw=0,
               label=f"scoring window {window[0]:g}–{window[1]:g} s" if label else None)


def _tracking_plot(plt, cycles, window, path: Path) -> Path:
    fig, ax = _figure(plt, "Position (mm)", "Tracking: reference and measured position")
    _shade_window(ax, window)
    t = cycles["t"]
    ax.plot(t, cycles["xd"] * 1e3, label="reference $x_d$", color="k", lw=1.0, ls="--")
    ax.plot(t, cycles["y"] * 1e3, label="position $y$", color="tab:red", lw=1.0)
    _legend_below(ax, 3)
    return _save(plt, fig, path)


def _error_plot(plt, cycles, window, path: Path) -> Path:
    """e against time with the scoring window shaded and M_e drawn at its instant."""
    fig, ax = _figure(plt, "Tracking error $e = x_d - y$ (mm)", "Tracking error")
    _shade_window(ax, window)
    t, e = cycles["t"], (cycles["xd"] - cycles["y"]) * 1e3
    ax.plot(t, e, color="tab:blue", lw=0.7, label="$e$")
    scored = _in_window(cycles, window)
    err = np.abs(scored["xd"] - scored["y"]) * 1e3
    if len(err) and np.isfinite(err).any():
        i = int(np.nanargmax(err))
        m_e, t_m = float(err[i]), float(scored["t"][i])
        for sign in (1, -1):
            ax.axhline(sign * m_e, color="tab:red", lw=0.8, ls="--",
                       label=f"±$M_e$ = {m_e:.4f} mm (in the window)" if sign > 0 else None)
        e_m = float((scored["xd"][i] - scored["y"][i]) * 1e3)
        ax.plot([t_m], [e_m], "o", color="tab:red", ms=5)
        ax.annotate(f"$M_e$ at {t_m:.3f} s", (t_m, e_m), textcoords="offset points",
                    xytext=(6, 6 if e_m >= 0 else -14), color="tab:red", fontsize=9)
        ax.set_ylim(-1.6 * m_e, 1.6 * m_e)  # an error outside the window may leave the axes
    _legend_below(ax, 3)
    return _save(plt, fig, path)


def _legend_below(ax, columns: int) -> None:
    """The legend under the axes, where it hides no data."""
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=columns, fontsize=8,
              frameon=False)


def _control_plot(plt, cycles, path: Path) -> Path:
    """u on an axis that fits it, beside a gauge of the range used within the ±24 V limits."""
    fig, (ax, gauge) = plt.subplots(1, 2, figsize=(9, 4.6), dpi=110, sharey=False,
                                    gridspec_kw={"width_ratios": [12, 1]})
    t, u = cycles["t"], cycles["u"]
    names = cycles.dtype.names
    if "u_raw" in names:
        ax.plot(t, cycles["u_raw"], color="0.65", lw=0.8, label="$u$ before saturation")
    ax.plot(t, u, color="tab:green", lw=0.8, label="$u$ applied")
    peak = float(np.nanmax(np.abs(u))) if np.isfinite(u).any() else 0.0
    raw = cycles["u_raw"] if "u_raw" in names else u
    top = max(peak, float(np.nanmax(np.abs(raw))) if np.isfinite(raw).any() else 0.0)
    if top >= 0.7 * U_MAX:  # near the limits: show them on the same axis
        for limit in (-U_MAX, U_MAX):
            ax.axhline(limit, color="tab:red", lw=0.8, ls="--")
        ax.set_ylim(-1.1 * max(top, U_MAX), 1.1 * max(top, U_MAX))
    else:
        ax.set_ylim(-1.15 * max(top, 0.01), 1.15 * max(top, 0.01))
    ax.set_xlabel("Time (s)")
    ax.set_ylabel("Valve voltage $u$ (V)")
    ax.set_title(f"Control input: peak |u| {peak:.2f} V = {peak / U_MAX * 100:.0f} % of ±24 V")
    ax.grid(True, alpha=0.3)
    _legend_below(ax, 2)
    lo, hi = (float(np.nanmin(u)), float(np.nanmax(u))) if np.isfinite(u).any() else (0, 0)
    gauge.axhspan(-U_MAX, U_MAX, color="0.92")
    gauge.axhspan(lo, hi, color="tab:green", alpha=0.8)
    for limit in (-U_MAX, U_MAX):
        gauge.axhline(limit, color="tab:red", lw=1.2, ls="--")
    gauge.set_ylim(-1.1 * U_MAX, 1.1 * U_MAX)
    gauge.set_xticks([])
    gauge.yaxis.tick_right()
    gauge.set_yticks([-24, -12, 0, 12, 24])
    gauge.set_title("range used\nof ±24 V", fontsize=8)
    return _save(plt, fig, path)


def _model_mass(summary: dict[str, Any]) -> float | None:
    """The controller model's moving mass in kg, to put the load in F's units (or None)."""
    from rig.plant import PlantConfigError, load_plant

    name = summary.get("model")
    if not isinstance(name, str):
        return None
    try:
        return float(load_plant(name).m)
    except (PlantConfigError, OSError, ValueError, KeyError):
        return None


def _disturbance_plot(plt, cycles, summary, path: Path) -> Path | None:
    """F̂ (m/s³) with the load's share of F in the same units, and the load force (N) apart.

    F is the model's lumped uncertainty in the third state equation; a load force f enters it
    as −ḟ/m. So the comparable curve is −ḟ/m (with the model's mass m), not f itself.
    """
    names = cycles.dtype.names
    if "F_hat" not in names or not np.any(np.isfinite(cycles["F_hat"]) & (cycles["F_hat"] != 0)):
        return None  # no estimate (SMC, PID): nothing to show
    t = cycles["t"]
    load = cycles["f_load"] if "f_load" in names else np.full(len(t), np.nan)
    has_load = bool(np.isfinite(load).any() and np.nanmax(np.abs(load)) >= 1.0)
    fig, axes = plt.subplots(2 if has_load else 1, 1, figsize=(9, 6 if has_load else 4),
                             dpi=110, sharex=True, squeeze=False)
    ax = axes[0][0]
    ax.plot(t, cycles["F_hat"], color="tab:purple", lw=0.8, label=r"estimate $\hat F$")
    mass = _model_mass(summary)
    if has_load and mass:
        # The load force arrives in AUX every 10 ms: differentiate it smoothed over 20 ms.
        n = max(1, round(0.02 / max(float(np.median(np.diff(t))), 1e-6)))
        padded = np.pad(np.nan_to_num(load), (n // 2, n - 1 - n // 2), mode="edge")
        smooth = np.convolve(padded, np.ones(n) / n, mode="valid")
        share = -np.gradient(smooth, t) / mass
        ax.plot(t, share, color="k", lw=0.8, ls="--", alpha=0.7,
                label=rf"load's share of $F$: $-\dot f/m$ (m = {mass:g} kg)")
    ax.set_ylabel(r"$\hat F$ (m/s³)")
    ax.set_title("Disturbance estimation" + ("" if has_load else ": no load force in this run"))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=9)
    if has_load:
        force = axes[1][0]
        force.plot(t, load, color="k", lw=0.9, label="load force $f$ (emulator / load cell)")
        force.set_ylabel("Load force (N)")
        force.grid(True, alpha=0.3)
        force.legend(loc="upper right", fontsize=9)
    axes[-1][0].set_xlabel("Time (s)")
    return _save(plt, fig, path)


def _step_plot(plt, cycles, steps: list[StepResponse], path: Path) -> Path:
    fig, ax = _figure(plt, "Position (mm)", "Step response")
    t = cycles["t"]
    ax.plot(t, cycles["xd"] * 1e3, color="k", lw=1.0, ls="--", label="reference")
    ax.plot(t, cycles["y"] * 1e3, color="tab:red", lw=1.0, label="position")
    for i, s in enumerate(steps):
        band = SETTLING_BAND * abs(s.target - s.start) * 1e3
        ax.fill_between([s.t_start, s.t_end], s.target * 1e3 - band, s.target * 1e3 + band,
                        color="tab:orange", alpha=0.25, label="±2 % band" if i == 0 else None)
        if math.isfinite(s.settling_time):
            ax.axvline(s.t_start + s.settling_time, color="tab:orange", lw=0.8,
                       label="settled" if i == 0 else None)
    ax.legend(loc="best")
    return _save(plt, fig, path)


def _deadlines(run_dir: Path) -> dict[str, float]:
    """The cycle's period and the feedback / command deadlines from config.json, in s."""
    try:
        cycle = RunFolder(run_dir).read_json(RunFolder.CONFIG)["rig"]["cycle"]
    except (OSError, ValueError, KeyError, TypeError):
        cycle = {}
    out = {"period": 1e-3}
    for key, name in (("period_s", "period"), ("feedback_deadline_s", "feedback"),
                      ("command_deadline_s", "command")):
        value = cycle.get(key) if isinstance(cycle, dict) else None
        if isinstance(value, (int, float)) and math.isfinite(value) and value > 0:
            out[name] = float(value)
    return out


def _timing_plot(plt, cycles, deadlines: dict[str, float], path: Path) -> Path | None:
    """Log-log histograms of the timing fields with the deadlines drawn."""
    names = cycles.dtype.names
    timing = {name: cycles[name][np.isfinite(cycles[name])] * 1e6
              for name in TIMING_LABELS if name in names and np.isfinite(cycles[name]).any()}
    if not timing:
        return None
    floor = 0.1  # µs: a zero lateness is counted in the first bin
    top = max(float(v.max()) for v in timing.values())
    top = max(top, deadlines["period"] * 1e6) * 1.5
    bins = np.geomspace(floor, top, 120)
    fig, ax = plt.subplots(figsize=(9, 5.5), dpi=110)
    for name, values in timing.items():
        zeros = int(np.count_nonzero(values < floor))
        note = f" ({zeros} below {floor} µs in the first bin)" if zeros else ""
        ax.hist(np.clip(values, floor, None), bins=bins, histtype="step", lw=1.1,
                label=TIMING_LABELS[name] + note)
    styles = {"period": ("tab:red", "-", "1 ms period: the cycle's deadline"),
              "feedback": ("tab:orange", "--", "feedback deadline"),
              "command": ("tab:brown", ":", "command deadline")}
    for name, value in deadlines.items():
        color, ls, label = styles[name]
        ax.axvline(value * 1e6, color=color, ls=ls, lw=1.2,
                   label=f"{label} ({value * 1e6:.0f} µs)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("Time (µs, log scale)")
    ax.set_ylabel("Cycles (log scale)")
    ax.set_title(f"Loop timing over {len(cycles)} cycles")
    ax.grid(True, which="both", alpha=0.2)
    _legend_below(ax, 2)
    return _save(plt, fig, path)


def _plots(plt, cycles: np.ndarray, steps: list[StepResponse], run_dir: Path,
           summary: dict[str, Any] | None = None) -> list[Path]:
    summary = summary or {}
    window = scoring_window(cycles, summary)
    written = [
        _tracking_plot(plt, cycles, window, run_dir / "tracking.png"),
        _error_plot(plt, cycles, window, run_dir / "error.png"),
        _control_plot(plt, cycles, run_dir / "control.png"),
        _disturbance_plot(plt, cycles, summary, run_dir / "disturbance.png"),
        _step_plot(plt, cycles, steps, run_dir / "step.png") if steps else None,
        _timing_plot(plt, cycles, _deadlines(run_dir), run_dir / "timing.png"),
    ]
    return [path for path in written if path is not None]


# --- markdown ------------------------------------------------------------------------------
def _fmt(value: float, scale: float = 1.0, digits: int = 4) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value * scale:.{digits}f}"


def _flatten(doc: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    rows = []
    for key, value in doc.items():
        if isinstance(value, dict):
            rows.extend(_flatten(value, f"{prefix}{key}."))
        else:
            rows.append((f"{prefix}{key}", value))
    return rows


_END_COUNTERS = ("deadline_misses", "longest_miss_streak", "feedback_missing", "tx_frames",
                 "rx_frames", "crc_errors", "counter_errors", "error_frames", "trips")


def _tracking_section(cycles: np.ndarray, summary: dict[str, Any]) -> list[str]:
    """The paper's eq. 34 indices over the scoring window, in mm."""
    window = scoring_window(cycles, summary)
    idx = error_indices(_in_window(cycles, window))
    scored = ("the summary's scoring window" if (summary.get("metrics") or {}).get("window_s")
              else "the whole run (no summary.json names a scoring window)")
    return [
        "## Tracking indices (paper eq. 34)",
        "",
        f"Over t = {window[0]:.3f} … {window[1]:.3f} s, {scored}.",
        "",
        "| Index | Value (mm) |",
        "|---|---|",
        f"| M_e (max \\|e\\|) | {_fmt(idx['M_e'], 1e3)} |",
        f"| μ_e (mean \\|e\\|) | {_fmt(idx['mu_e'], 1e3)} |",
        f"| σ_e (std of \\|e\\|) | {_fmt(idx['sigma_e'], 1e3)} |",
        "",
    ]


def _step_section(steps: list[StepResponse]) -> list[str]:
    """One row per level change of a step reference; nothing for a run without steps."""
    if not steps:
        return []
    lines = [
        "## Step response (±2 % band)",
        "",
        "| Step | From (mm) | To (mm) | Settling time (s) | Overshoot (%) "
        "| Steady-state error (mm) |",
        "|---|---|---|---|---|---|",
    ]
    for i, s in enumerate(steps, 1):
        lines.append(
            f"| {i} at {s.t_start:.3f} s | {s.start * 1e3:.3f} | {s.target * 1e3:.3f} | "
            f"{_fmt(s.settling_time, digits=3)} | {_fmt(s.overshoot, digits=2)} | "
            f"{_fmt(s.steady_state_error, 1e3)} |"
        )
    return [*lines, ""]


def _timing_section(cycles: np.ndarray) -> list[str]:
    """Percentiles of the loop's timing columns, in µs; nothing if none was recorded."""
    timing = timing_percentiles(cycles)
    if not timing:
        return []
    lines = ["## Loop timing", "", "| Measure | p50 (µs) | p99 (µs) | max (µs) |",
             "|---|---|---|---|"]
    for name, (p50, p99, vmax) in timing.items():
        lines.append(f"| {TIMING_LABELS[name]} | {p50 * 1e6:.1f} | {p99 * 1e6:.1f} "
                     f"| {vmax * 1e6:.1f} |")
    return [*lines, ""]


def _headroom_section(cycles: np.ndarray, run_dir: Path) -> list[str]:
    """How near the run came to each interlock, with the limits of its config.json (nothing
    for a recording without one, or without the fields the interlocks read). Read before any
    figure is written: a config.json that cannot be read writes nothing."""
    path = run_dir / CONFIG_FILE
    rig = _read_object(run_dir, CONFIG_FILE).get("rig")
    if not isinstance(rig, dict) or not set(cycles.dtype.names) >= _HEADROOM_FIELDS:
        return []
    try:
        headroom = approaches(cycles, rig["limits"], float(rig["cycle"]["period_s"]))
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise ReportError(f"{path}: rig.limits or rig.cycle.period_s unreadable "
                          f"({type(exc).__name__}: {exc})") from None
    return headroom_lines(headroom)


def _counters_section(cycles: np.ndarray) -> list[str]:
    """The last cycle's running counters and the share of saturated cycles."""
    counters = [n for n in _END_COUNTERS if n in cycles.dtype.names]
    if not counters:
        return []
    lines = ["## Counters at the end", "", "| Counter | Value |", "|---|---|"]
    lines += [f"| {n} | {int(cycles[n][-1])} |" for n in counters]
    if "sat" in cycles.dtype.names:
        share = float(np.mean(cycles["sat"] != 0)) * 100
        lines.append(f"| saturated cycles | {share:.2f} % |")
    return [*lines, ""]


def _summary_section(summary: dict[str, Any]) -> list[str]:
    """summary.json flattened to dotted keys, one row each."""
    if not summary:
        return []
    lines = ["## Summary (summary.json)", "", "| Key | Value |", "|---|---|"]
    lines += [
        f"| {k} | {json.dumps(v) if not isinstance(v, str) else v} |"
        for k, v in _flatten(summary)
    ]
    return [*lines, ""]


def _markdown(
    run_dir: Path,
    cycles: np.ndarray,
    summary: dict[str, Any],
    steps: list[StepResponse],
    figures: list[Path],
    headroom: list[str],
) -> str:
    """report.md: a heading, then one section per kind of figure the run has."""
    t = cycles["t"]
    span = f"{len(cycles)} cycles, t = {t[0]:.3f} … {t[-1]:.3f} s."
    lines = [f"# Run report: {run_dir.name}", "", span, ""]
    lines += _tracking_section(cycles, summary)
    lines += _step_section(steps)
    lines += headroom
    lines += _timing_section(cycles)
    lines += _counters_section(cycles)
    lines += _summary_section(summary)
    lines += ["## Figures", "", *(f"![{p.stem}]({p.name})" for p in figures), ""]
    return "\n".join(lines)


def write_report(run_dir: str | Path) -> list[Path]:
    """Write the figures and report.md into ``run_dir``; returns the paths written."""
    run_dir = Path(run_dir)
    cycles = load_cycles(run_dir)
    summary = load_summary(run_dir)
    headroom = _headroom_section(cycles, run_dir)
    plt = _pyplot()
    steps = step_responses(cycles)
    figures = _plots(plt, cycles, steps, run_dir, summary)
    report = run_dir / REPORT_FILE
    report.write_text(_markdown(run_dir, cycles, summary, steps, figures, headroom),
                      encoding="utf-8")
    return [*figures, report]


def add_subparser(subparsers) -> None:
    """Add `rig report` to the `rig` command's subparsers."""
    report = subparsers.add_parser("report", help="plots and a markdown summary of a run folder")
    report.add_argument("run_dir")
    report.set_defaults(func=_cmd_report)


def _cmd_report(args) -> int:
    from rig.errors import RigError

    try:
        written = write_report(Path(args.run_dir))
    except (ReportError, ReportDependencyError) as exc:
        raise RigError(str(exc)) from None
    for path in written:
        print(path)
    return 0
