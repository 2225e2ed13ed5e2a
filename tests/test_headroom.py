"""rig report's headroom table replays each interlock over cycles.npy: where the live interlock
tripped, the replay's worst value and time are the trip's own (so the table measures what
the interlocks measure), and a clean run shows every measure inside its limit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig.cli import main
from rig.commands.headroom import Approach, approaches, headroom_lines
from rig.record.layout import CycleFlag
from test_faults_limits import inverted, slow_valve_model
from test_faults_support import cycles, execute, fault, trip
from test_oscillation_run import mass2_rig

T = 1e-3


def rows_of(run_dir: Path) -> dict[str, Approach]:
    config = json.loads((run_dir / "config.json").read_text())
    headroom = approaches(np.load(run_dir / "cycles.npy"), config["rig"]["limits"],
                          config["rig"]["cycle"]["period_s"])
    assert headroom.absent == []
    return {r.interlock: r for r in headroom.rows}


def assert_replays(row: Approach, item: dict) -> None:
    """The replayed worst value is the live trip's value, at the trip's time."""
    assert row.worst == pytest.approx(item["value"], rel=1e-9)
    assert row.at_s == pytest.approx(item["time_s"], abs=1e-9)
    assert row.limit == item["limit"] and row.action == item["action"]
    assert row.left < 0 and row.used > 1.0


def test_the_replayed_chatter_rate_is_the_interlocks(tmp_path, channel):
    summary, run = execute(tmp_path, channel, record=True, experiment=inverted(),
                           model={"plant": slow_valve_model(tmp_path)})
    assert_replays(rows_of(run.out_dir)["valve chatter"], trip(summary, "valve chatter"))


@pytest.mark.parametrize(("faults", "limits", "name", "prefix"), [
    ([fault("load_force", profile="step", force_N=2000.0)],
     {"tracking_error_max_m": 0.001}, "tracking error", "tracking error"),
    ([fault("load_force", force_N=6000.0)],
     {"saturation_max_s": 0.05, "tracking_error_max_m": 0.2}, "saturation held",
     "saturation held"),
    ([fault("drop_feedback", duration_s=0.05)], {}, "feedback missing", "feedback missing"),
    ([fault("freeze_sensor", sensor="pressure_b", duration_s=1.0)],
     {"sensor_frozen_s": {"value": 0.05, "action": "stop"}}, "sensor frozen",
     "chamber B pressure sensor frozen"),
])
def test_the_replayed_measures_are_the_interlocks(tmp_path, channel, faults, limits, name,
                                                  prefix):
    summary, run = execute(tmp_path, channel, faults, record=True, limits=limits)
    assert_replays(rows_of(run.out_dir)[name], trip(summary, prefix))


def test_the_replayed_oscillation_peak_reaches_the_trip(tmp_path, capsys, channel):
    out = tmp_path / "run"
    main(["run", "--lockstep", "--no-dashboard", "--rig", str(mass2_rig(tmp_path, channel)),
          "--duration", "2", "--out", str(out)])
    safety = json.loads((out / "summary.json").read_text())["safety"]
    (item,) = safety["trips"]
    row = rows_of(out)["oscillation"]
    assert row.worst == safety["oscillation_peak_m"]  # the live detector's own peak
    assert row.worst >= item["value"] > row.limit == item["limit"]
    assert row.at_s <= item["time_s"] + 1e-9


def test_a_clean_run_is_inside_every_limit_and_the_report_shows_it(tmp_path, channel):
    summary, run = execute(tmp_path, channel, record=True)
    assert summary["exit"] == "completed"
    rows = rows_of(run.out_dir)
    assert len(rows) == 9 and all(r.left > 0 for r in rows.values())
    rec = cycles(run)
    assert rows["position, upper soft limit"].worst == rec["y"].max()
    assert 0.0 < rows["oscillation"].worst < rows["oscillation"].limit
    assert main(["report", str(run.out_dir)]) == 0
    text = (run.out_dir / "report.md").read_text()
    assert "\n".join(headroom_lines(approaches(
        rec, json.loads((run.out_dir / "config.json").read_text())["rig"]["limits"], T))) in text


def test_a_config_without_limits_leaves_the_table_out_and_a_broken_one_writes_nothing(
        tmp_path, channel, capsys):
    _, run = execute(tmp_path, channel, record=True, duration=0.5)
    config = run.out_dir / "config.json"
    doc = json.loads(config.read_text())
    config.write_text(json.dumps({k: v for k, v in doc.items() if k != "rig"}))
    assert main(["report", str(run.out_dir)]) == 0
    assert "Headroom" not in (run.out_dir / "report.md").read_text()
    for written in run.out_dir.glob("*.png"):
        written.unlink()
    (run.out_dir / "report.md").unlink()
    doc["rig"]["cycle"]["period_s"] = "one millisecond"
    config.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["report", str(run.out_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"rig: error: {config}: rig.limits or rig.cycle.period_s") and (
        "\n" not in err)
    assert not list(run.out_dir.glob("*.png")) and not (run.out_dir / "report.md").exists()


def test_a_run_of_an_older_rig_replays_only_the_limits_it_had(tmp_path, channel):
    # Before the chatter interlock and the oscillation's slow band, config.json had neither:
    # replaying them with today's defaults would show what that run's interlocks never did.
    _, run = execute(tmp_path, channel, record=True, duration=0.5)
    limits = json.loads((run.out_dir / "config.json").read_text())["rig"]["limits"]
    del limits["chatter_max_hz"], limits["oscillation"]["slow_highpass_hz"]
    headroom = approaches(np.load(run.out_dir / "cycles.npy"), limits, T)
    assert headroom.absent == ["valve chatter", "oscillation"]
    assert "valve chatter" not in {r.interlock for r in headroom.rows}
    assert "Not replayed: valve chatter, oscillation" in "\n".join(headroom_lines(headroom))


def test_cycles_without_feedback_or_with_a_nan_leave_the_measured_rows_empty_not_wrong(
        tmp_path, channel):
    _, run = execute(tmp_path, channel, record=True, duration=0.5)
    rec = np.load(run.out_dir / "cycles.npy")
    limits = json.loads((run.out_dir / "config.json").read_text())["rig"]["limits"]
    clean = {r.interlock: r for r in approaches(rec, limits, T).rows}
    rec["y"][100] = np.nan
    with_nan = {r.interlock: r for r in approaches(rec, limits, T).rows}
    for name in ("position, upper soft limit", "tracking error"):
        assert with_nan[name].worst == clean[name].worst  # the finite extreme, not the NaN
    rec["flags"] |= int(CycleFlag.FEEDBACK_MISSING)
    lost = {r.interlock: r for r in approaches(rec, limits, T).rows}
    assert len(lost) == 9 and lost["feedback missing"].worst == len(rec)
    assert all(np.isnan(lost[name].worst) for name in (
        "sensor frozen", "position, lower soft limit", "chamber pressure", "oscillation"))
    assert "| tracking error (mm) | — | — | 30 | — | — | stop |" in headroom_lines(
        approaches(rec, limits, T))
