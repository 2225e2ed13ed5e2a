"""rig report: figures and report.md from a synthetic run directory."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from rig.commands.report import (
    ReportDependencyError,
    ReportError,
    _counters_section,
    _deadlines,
    _step_section,
    _summary_section,
    _timing_section,
    _tracking_section,
    error_indices,
    scoring_window,
    step_responses,
    write_report,
)
from rig.record.layout import CYCLE_DTYPE, make_cycle_records
from rig.record.npyfile import NpyAppender

PNG = b"\x89PNG\r\n\x1a\n"


def write_run(run_dir, rows, summary=None):
    """A run directory as the recorder and the host leave it."""
    out = NpyAppender(run_dir / "cycles.npy", CYCLE_DTYPE)
    out.append(make_cycle_records(rows))
    out.close()
    if summary is not None:
        (run_dir / "summary.json").write_text(json.dumps(summary))


def sine_rows(n=2000):
    rows = []
    for i in range(n):
        t = i * 1e-3
        xd = 0.06 * math.sin(2 * math.pi * t)
        e = 0.001 * math.sin(2 * math.pi * 5 * t)  # |e| peaks at 1 mm
        u = 30 * math.sin(2 * math.pi * t)
        rows.append(
            {"seq": i, "t": t, "xd": xd, "y": xd - e, "u": max(-24, min(24, u)), "u_raw": u,
             "sat": int(abs(u) > 24),
             "F_hat": 100 * math.sin(2 * math.pi * t), "f_load": 110 * math.sin(2 * math.pi * t),
             "lateness": 1e-6 * (i % 50), "fb_latency": 2e-4, "compute": 1.5e-5,
             "cmd_offset": 2.6e-4, "deadline_misses": i // 1000, "tx_frames": 2 * i}
        )  # fmt: skip
    return rows


def step_rows(n=3000, target=0.06, tau=0.05, overshoot=0.1):
    """y(t) = target (1 - e^{-t/tau} cos(w t)): settles from 0 to 60 mm with some overshoot."""
    w = math.pi / (tau * math.log(1 / overshoot))  # first peak at pi/w with that overshoot
    rows = []
    for i in range(n):
        t = i * 1e-3
        y = target * (1 - math.exp(-t / tau) * math.cos(w * t))
        rows.append({"seq": i, "t": t, "xd": target, "xd1": 0.0, "y": y, "u": 1.0})
    return rows


def test_report_writes_the_paper_figures_and_indices(tmp_path):
    pytest.importorskip("matplotlib")
    summary = {"experiment": "sine60", "controller": "ABSMC", "metrics": {"M_e_mm": 1.0}}
    write_run(tmp_path, sine_rows(), summary)
    paths = write_report(tmp_path)
    names = {p.name for p in paths}
    assert {"tracking.png", "error.png", "control.png", "disturbance.png", "timing.png",
            "report.md"} <= names  # fmt: skip
    assert "step.png" not in names  # a sine is not a step
    for p in paths:
        assert p.parent == tmp_path and p.stat().st_size > 0
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == PNG
    md = (tmp_path / "report.md").read_text()
    cycles = np.load(tmp_path / "cycles.npy")
    idx = error_indices(cycles)
    assert idx["M_e"] == pytest.approx(0.001, rel=1e-3)
    assert idx["mu_e"] == pytest.approx(0.001 * 2 / math.pi, rel=1e-2)  # mean |sin|
    assert f"| {idx['M_e'] * 1e3:.4f} |" in md
    assert f"| {idx['mu_e'] * 1e3:.4f} |" in md
    assert "| wake-up lateness after the tick | 24.5 | 49.0 | 49.0 |" in md
    assert "fb_latency" not in md and "feedback latency (SYNC sent → FEEDBACK received)" in md
    assert "| deadline_misses | 1 |" in md
    assert "| controller | ABSMC |" in md and "| metrics.M_e_mm | 1.0 |" in md
    assert "![tracking](tracking.png)" in md


def test_report_scores_the_summarys_window(tmp_path):
    """report.md's M_e is the summary's, over its scoring window, not the whole run's."""
    pytest.importorskip("matplotlib")
    rows = sine_rows(3000)
    for row in rows[:500]:
        row["y"] = row["xd"] - 0.005  # a 5 mm error during the ramp-in, outside the window
    window = [1.0, 2.999]
    write_run(tmp_path, rows, {"metrics": {"M_e_mm": 1.0, "window_s": window}})
    write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    cycles = np.load(tmp_path / "cycles.npy")
    scored = cycles[(cycles["t"] >= 1.0) & (cycles["t"] <= 2.999)]
    m_e = error_indices(scored)["M_e"]
    assert m_e == pytest.approx(0.001, rel=1e-3)  # not the 5 mm of the ramp-in
    assert f"| M_e (max \\|e\\|) | {m_e * 1e3:.4f} |" in md
    assert "Over t = 1.000 … 2.999 s, the summary's scoring window." in md
    assert scoring_window(cycles, {}) == (0.0, pytest.approx(2.999))


def test_report_sections_appear_only_for_what_the_run_recorded():
    """A recording with only the required columns gets the indices and no empty tables."""
    bare = make_cycle_records(
        [{"seq": i, "t": i * 1e-3, "xd": 0.0, "y": 0.0, "u": 0.0} for i in range(10)])
    tracking = _tracking_section(bare, {})
    assert "Over t = 0.000 … 0.009 s, the whole run (no summary.json names a scoring window)." \
        in tracking
    assert "| M_e (max \\|e\\|) | 0.0000 |" in tracking
    assert _step_section([]) == [] and _summary_section({}) == []
    counted = make_cycle_records(sine_rows())  # u = 30 sin: |u| > 24 V where |sin| > 0.8
    counters = _counters_section(counted)
    assert counters[:2] == ["## Counters at the end", ""] and counters[-1] == ""
    (share,) = [line for line in counters if line.startswith("| saturated cycles |")]
    expected = (1 - 2 / math.pi * math.asin(0.8)) * 100  # share of time that |sin| > 0.8
    assert float(share.split("|")[2].split("%")[0]) == pytest.approx(expected, abs=0.2)
    assert any(line.startswith("| wake-up lateness") for line in _timing_section(counted))


def test_disturbance_plot_only_where_there_is_an_estimate(tmp_path):
    pytest.importorskip("matplotlib")
    smc = [{**row, "F_hat": 0.0} for row in sine_rows(500)]  # SMC / PID: no F estimate
    write_run(tmp_path, smc)
    names = {p.name for p in write_report(tmp_path)}
    assert "disturbance.png" not in names and "control.png" in names


def test_timing_plot_marks_the_deadlines_from_the_run(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps(
        {"rig": {"cycle": {"period_s": 0.002, "feedback_deadline_s": 0.0005,
                           "command_deadline_s": 0.0007}}}))
    assert _deadlines(tmp_path) == {"period": 0.002, "feedback": 0.0005, "command": 0.0007}
    (tmp_path / "config.json").write_text("{}")
    assert _deadlines(tmp_path) == {"period": 1e-3}


def test_step_run_gets_the_settling_band(tmp_path):
    pytest.importorskip("matplotlib")
    write_run(tmp_path, step_rows())
    steps = step_responses(np.load(tmp_path / "cycles.npy"))
    assert len(steps) == 1
    (step,) = steps
    assert step.start == 0.0 and step.target == 0.06
    y = np.load(tmp_path / "cycles.npy")["y"]
    # the damped cosine peaks a little above its 10 % value at t = pi / w
    assert 10.0 < step.overshoot < 15.0
    assert step.overshoot == pytest.approx((y.max() - 0.06) / 0.06 * 100)
    # settled from the sample after the last one outside 60 mm +- 1.2 mm
    outside = np.flatnonzero(np.abs(y - 0.06) > 0.02 * 0.06)
    assert step.settling_time == pytest.approx((outside[-1] + 1) * 1e-3)
    assert step.steady_state_error < 1e-6
    paths = write_report(tmp_path)
    assert (tmp_path / "step.png") in paths
    md = (tmp_path / "report.md").read_text()
    assert f"| {step.settling_time:.3f} |" in md and "Step response" in md


def test_step_that_never_settles_says_so():
    rows = step_rows(n=200, tau=1.0)  # far from 60 mm after 0.2 s
    (step,) = step_responses(make_cycle_records(rows))
    assert math.isnan(step.settling_time)


def test_reference_steps_mid_run():
    rows = [{"seq": i, "t": i * 1e-3, "xd": 0.0 if i < 500 else 0.02, "y": 0.0 if i < 520 else 0.02}
            for i in range(1000)]  # fmt: skip
    (step,) = step_responses(make_cycle_records(rows))
    assert step.t_start == pytest.approx(0.5) and step.start == 0.0 and step.target == 0.02
    assert step.settling_time == pytest.approx(0.02)


def test_missing_recording_is_a_one_line_error(tmp_path):
    with pytest.raises(ReportError, match=r"cycles\.npy: no such file"):
        write_report(tmp_path)
    (tmp_path / "cycles.npy").write_bytes(b"not numpy")
    with pytest.raises(ReportError, match="not a readable"):
        write_report(tmp_path)


def test_bad_summary_is_a_one_line_error(tmp_path):
    write_run(tmp_path, step_rows(50))
    (tmp_path / "summary.json").write_text("{not json")
    with pytest.raises(ReportError, match=r"summary\.json: not JSON: .*line 1"):
        write_report(tmp_path)


def test_without_matplotlib_the_error_names_the_extra(tmp_path, monkeypatch):
    write_run(tmp_path, step_rows(50))
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    with pytest.raises(ReportDependencyError) as err:
        write_report(tmp_path)
    assert str(err.value) == "rig report needs matplotlib: pip install 'rig[report]'"
