"""rig report's headroom table replays each interlock over cycles.npy: where the live interlock
tripped, the replay's worst value and time are the trip's own (so the table measures what
the interlocks measure), and a clean run shows every measure inside its limit."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rig.cli import main
from rig.commands.headroom import Approach, approaches, headroom_lines
from test_faults_limits import inverted, slow_valve_model
from test_faults_support import cycles, execute, fault, trip
from test_oscillation_run import mass2_rig

T = 1e-3


def rows_of(run_dir: Path) -> dict[str, Approach]:
    config = json.loads((run_dir / "config.json").read_text())
    rows = approaches(cycles_of(run_dir), config["rig"]["limits"],
                      config["rig"]["cycle"]["period_s"])
    return {r.interlock: r for r in rows}


def cycles_of(run_dir: Path):
    import numpy as np

    return np.load(run_dir / "cycles.npy")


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
    item = trip(summary, prefix)
    row = rows_of(run.out_dir)[name]
    if name == "feedback missing":  # its time is the last missing cycle's, one before the trip
        assert row.worst == item["value"] and row.left < 0
    else:
        assert_replays(row, item)


def test_the_replayed_oscillation_peak_reaches_the_trip(tmp_path, capsys, channel):
    out = tmp_path / "run"
    main(["run", "--lockstep", "--no-dashboard", "--rig", str(mass2_rig(tmp_path, channel)),
          "--duration", "2", "--out", str(out)])
    (item,) = json.loads((out / "summary.json").read_text())["safety"]["trips"]
    row = rows_of(out)["oscillation"]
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
    assert "\n".join(headroom_lines(list(rows.values()))) in text


def test_a_config_without_limits_leaves_the_table_out_and_a_broken_one_is_one_line(
        tmp_path, channel, capsys):
    _, run = execute(tmp_path, channel, record=True, duration=0.5)
    config = run.out_dir / "config.json"
    doc = json.loads(config.read_text())
    config.write_text(json.dumps({k: v for k, v in doc.items() if k != "rig"}))
    assert main(["report", str(run.out_dir)]) == 0
    assert "Headroom" not in (run.out_dir / "report.md").read_text()
    del doc["rig"]["limits"]["chatter_max_hz"]
    config.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["report", str(run.out_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"rig: error: {config}: rig.limits") and "chatter_max_hz" in err
    assert "\n" not in err
