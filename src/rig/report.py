"""``rig report RUN_DIR``: the paper's figures and indices for one recorded run.

Reads ``cycles.npy`` (the recorder's structured array) and ``summary.json`` (the host's, if
present) and writes into the run directory:

- ``tracking.png``   reference x_d and position y (mm) against time (the paper's Figs. 4, 9)
- ``error.png``      tracking error e = x_d - y (mm) (Figs. 5, 10)
- ``control.png``    valve voltage u, applied and before saturation, with the ±24 V limits (6, 11)
- ``disturbance.png`` the uncertainty estimate F̂ (m/s³) beside the recorded load force (N) (7)
- ``step.png``       for step references: the response with the ±2 % settling band (Fig. 17)
- ``timing.png``     loop timing: wake-up lateness, feedback latency, compute time
- ``report.md``      the indices M_e, μ_e, σ_e (paper eq. 34), step indices (settling time,
  overshoot, steady-state error; Table 5), timing percentiles, counters and the summary.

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

CYCLES_FILE = "cycles.npy"
SUMMARY_FILE = "summary.json"
REPORT_FILE = "report.md"
SETTLING_BAND = 0.02  # ±2 % of the step size
U_MAX = 24.0
_MAX_STEPS = 20  # more level changes than this is not a step reference
_REQUIRED = ("t", "xd", "y", "u")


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
    path = run_dir / SUMMARY_FILE
    try:
        with open(path) as f:
            summary = json.load(f)
    except FileNotFoundError:
        return {}
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    if not isinstance(summary, dict):
        raise ReportError(f"{path}: expected a JSON object")
    return summary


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
def _figure(plt, ylabel: str):
    fig, ax = plt.subplots(figsize=(8, 4), dpi=100)
    ax.set_xlabel("Time (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _save(plt, fig, ax, path: Path, legend: bool = True) -> Path:
    if legend:
        ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _plots(plt, cycles: np.ndarray, steps: list[StepResponse], run_dir: Path) -> list[Path]:
    t = cycles["t"]
    names = cycles.dtype.names
    written = []

    fig, ax = _figure(plt, "Position (mm)")
    ax.plot(t, cycles["xd"] * 1e3, label="reference $x_d$", color="k", lw=1.0, ls="--")
    ax.plot(t, cycles["y"] * 1e3, label="position $y$", color="tab:red", lw=1.0)
    ax.set_title("Tracking")
    written.append(_save(plt, fig, ax, run_dir / "tracking.png"))

    fig, ax = _figure(plt, "Tracking error (mm)")
    ax.plot(t, (cycles["xd"] - cycles["y"]) * 1e3, color="tab:blue", lw=0.8, label="$e = x_d - y$")
    ax.set_title("Tracking error")
    written.append(_save(plt, fig, ax, run_dir / "error.png"))

    fig, ax = _figure(plt, "Control input (V)")
    if "u_raw" in names:
        ax.plot(t, cycles["u_raw"], color="0.6", lw=0.8, label="$u$ before saturation")
    ax.plot(t, cycles["u"], color="tab:green", lw=0.8, label="$u$ applied")
    for limit in (-U_MAX, U_MAX):
        ax.axhline(limit, color="k", lw=0.6, ls=":")
    ax.set_title("Valve voltage")
    written.append(_save(plt, fig, ax, run_dir / "control.png"))

    if "F_hat" in names and np.isfinite(cycles["F_hat"]).any():
        # F̂ estimates the lumped uncertainty F of the model (ERRATA eq 5), in m/s³, not a force:
        # the load force it answers to (−ḟ/m is its share of F) goes on its own axis, in N.
        fig, ax = _figure(plt, r"$\hat F$ (m/s³)")
        ax.plot(t, cycles["F_hat"], color="tab:purple", lw=0.8, label=r"estimate $\hat F$")
        if "f_load" in names and np.isfinite(cycles["f_load"]).any():
            force_ax = ax.twinx()
            force_ax.plot(t, cycles["f_load"], color="k", lw=0.8, ls="--",
                          label="load force (load cell)")
            force_ax.set_ylabel("Load force (N)")
            force_ax.legend(loc="lower right")
        ax.set_title("Disturbance estimation")
        written.append(_save(plt, fig, ax, run_dir / "disturbance.png"))

    if steps:
        fig, ax = _figure(plt, "Position (mm)")
        ax.plot(t, cycles["xd"] * 1e3, color="k", lw=1.0, ls="--", label="reference")
        ax.plot(t, cycles["y"] * 1e3, color="tab:red", lw=1.0, label="position")
        for i, s in enumerate(steps):
            band = SETTLING_BAND * abs(s.target - s.start) * 1e3
            ax.fill_between(
                [s.t_start, s.t_end],
                s.target * 1e3 - band,
                s.target * 1e3 + band,
                color="tab:orange",
                alpha=0.25,
                label="±2 % band" if i == 0 else None,
            )
            if math.isfinite(s.settling_time):
                ax.axvline(
                    s.t_start + s.settling_time,
                    color="tab:orange",
                    lw=0.8,
                    label="settled" if i == 0 else None,
                )
        ax.set_title("Step response")
        written.append(_save(plt, fig, ax, run_dir / "step.png"))

    timing = {
        name: cycles[name][np.isfinite(cycles[name])] * 1e6
        for name in ("lateness", "fb_latency", "compute")
        if name in names and np.isfinite(cycles[name]).any()
    }
    if timing:
        fig, ax = plt.subplots(figsize=(8, 4), dpi=100)
        for name, values in timing.items():
            ax.hist(values, bins=100, histtype="step", label=name, log=True)
        ax.set_xlabel("Time (µs)")
        ax.set_ylabel("Cycles")
        ax.set_title("Loop timing")
        ax.grid(True, alpha=0.3)
        written.append(_save(plt, fig, ax, run_dir / "timing.png"))
    return written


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


def _markdown(
    run_dir: Path,
    cycles: np.ndarray,
    summary: dict[str, Any],
    steps: list[StepResponse],
    figures: list[Path],
) -> str:
    idx = error_indices(cycles)
    t = cycles["t"]
    lines = [
        f"# Run report: {run_dir.name}",
        "",
        f"{len(cycles)} cycles, t = {t[0]:.3f} … {t[-1]:.3f} s.",
        "",
        "## Tracking indices (paper eq. 34)",
        "",
        "| Index | Value (mm) |",
        "|---|---|",
        f"| M_e (max \\|e\\|) | {_fmt(idx['M_e'], 1e3)} |",
        f"| μ_e (mean \\|e\\|) | {_fmt(idx['mu_e'], 1e3)} |",
        f"| σ_e (std of \\|e\\|) | {_fmt(idx['sigma_e'], 1e3)} |",
        "",
    ]
    if steps:
        lines += [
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
        lines.append("")
    timing = timing_percentiles(cycles)
    if timing:
        lines += [
            "## Loop timing",
            "",
            "| Measure | p50 (µs) | p99 (µs) | max (µs) |",
            "|---|---|---|---|",
        ]
        for name, (p50, p99, vmax) in timing.items():
            lines.append(f"| {name} | {p50 * 1e6:.1f} | {p99 * 1e6:.1f} | {vmax * 1e6:.1f} |")
        lines.append("")
    counters = [
        n
        for n in (
            "deadline_misses",
            "longest_miss_streak",
            "feedback_missing",
            "tx_frames",
            "rx_frames",
            "crc_errors",
            "counter_errors",
            "error_frames",
            "trips",
        )
        if n in cycles.dtype.names
    ]
    if counters:
        lines += ["## Counters at the end", "", "| Counter | Value |", "|---|---|"]
        lines += [f"| {n} | {int(cycles[n][-1])} |" for n in counters]
        if "sat" in cycles.dtype.names:
            share = float(np.mean(cycles["sat"] != 0)) * 100
            lines.append(f"| saturated cycles | {share:.2f} % |")
        lines.append("")
    if summary:
        lines += ["## Summary (summary.json)", "", "| Key | Value |", "|---|---|"]
        lines += [
            f"| {k} | {json.dumps(v) if not isinstance(v, str) else v} |"
            for k, v in _flatten(summary)
        ]
        lines.append("")
    lines += ["## Figures", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figures]
    lines.append("")
    return "\n".join(lines)


def write_report(run_dir: str | Path) -> list[Path]:
    """Write the figures and report.md into ``run_dir``; returns the paths written."""
    run_dir = Path(run_dir)
    cycles = load_cycles(run_dir)
    summary = load_summary(run_dir)
    plt = _pyplot()
    steps = step_responses(cycles)
    figures = _plots(plt, cycles, steps, run_dir)
    report = run_dir / REPORT_FILE
    report.write_text(_markdown(run_dir, cycles, summary, steps, figures), encoding="utf-8")
    return [*figures, report]
