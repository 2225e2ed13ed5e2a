"""Fault matrix (hil/faults.md), the plant and its sensors: frozen sensors, soft limits,
tracking error, sustained saturation, rail-to-rail chatter and limit cycles.

The reaction bound of a host interlock is 0 cycles: it trips in the cycle whose sample first
crosses the limit. These tests find that cycle in the recorded data (cycles.npy) and compare it
with the trip's cycle in summary.json.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from rig.config import parse_experiment
from rig.margins.probe import plant_toml
from rig.plant import load_plant
from rig.record.layout import CycleFlag
from test_faults_support import K_INJECT, assert_safe, cycles, execute, fault, flagged, trip


def first(mask: np.ndarray, seq: np.ndarray) -> int:
    assert mask.any(), "the limit was never crossed"
    return int(seq[np.argmax(mask)])


def test_a_short_position_freeze_is_absorbed(tmp_path, channel):
    summary, _ = execute(tmp_path, channel, [fault("freeze_sensor", duration_s=0.010)])
    assert summary["exit"] == "completed"
    assert summary["metrics"]["M_e_mm"] < 2.0


def test_a_frozen_position_sensor_ends_on_the_tracking_error(tmp_path, channel):
    # Not detected as such: the reading stands still while the reference moves on, and the
    # tracking-error interlock trips in the first cycle the gap exceeds its limit.
    summary, run = execute(tmp_path, channel, [fault("freeze_sensor", duration_s=2.0)],
                           record=True)
    item = trip(summary, "tracking error")
    rec = cycles(run)
    frozen = rec[rec["seq"] >= K_INJECT]
    assert np.all(frozen["y"] == frozen["y"][0])  # what the host saw: one value
    crossed = first(np.abs(frozen["xd"] - frozen["y"]) > 0.03, frozen["seq"])
    assert item["cycle"] == crossed
    # How long that takes is the reference's business: here 60 mm at 1 Hz, 0.2 s in.
    assert 100 < item["cycle"] - K_INJECT < 300
    assert_safe(run)


def test_a_frozen_pressure_sensor_is_indicated_after_its_limit(tmp_path, channel):
    # Pressures only feed the load-pressure estimate and the position loop rides a frozen one
    # out; the frozen-sensor interlock names it (default action: indicate) once its value has
    # repeated exactly for sensor_frozen_s (0.25 s), and the run goes on.
    summary, _ = execute(tmp_path, channel,
                         [fault("freeze_sensor", sensor="pressure_a", duration_s=1.0)])
    assert summary["exit"] == "completed"
    item = trip(summary, "chamber A pressure sensor frozen")
    assert item["action"] == "indicate"
    # The first frozen sample is the injection cycle's; 250 repeats later the limit is passed.
    assert item["cycle"] - K_INJECT == 251
    assert [t["name"] for t in summary["safety"]["trips"]] == [item["name"]]


def test_a_frozen_sensor_stops_when_configured_to(tmp_path, channel):
    summary, run = execute(tmp_path, channel,
                           [fault("freeze_sensor", sensor="pressure_b", duration_s=1.0)],
                           limits={"sensor_frozen_s": {"value": 0.05, "action": "stop"}})
    assert summary["exit"].startswith("stopped: chamber B pressure sensor frozen")
    assert trip(summary, "chamber B pressure sensor frozen")["cycle"] - K_INJECT == 51
    assert_safe(run)


def test_position_beyond_the_soft_limit_stops_in_that_cycle(tmp_path, channel):
    # A reference beyond the soft limit is refused before the run; here the reference stays
    # inside and a load beyond the stall force (A·Ps ≈ 4 kN) pushes the piston out.
    inside = parse_experiment({"name": "sine", "duration_s": 3.0, "trajectory": {
        "kind": "sine", "amplitude_m": 0.04, "frequency_hz": 1.0}}, "<test experiment>")
    summary, run = execute(tmp_path, channel, [fault("load_force", force_N=-6000.0)],
                           record=True, experiment=inside,
                           limits={"position_max_m": 0.05, "tracking_error_max_m": 0.25})
    item = trip(summary, "position above soft limit")
    rec = cycles(run)
    assert item["cycle"] == first(rec["y"] > 0.05, rec["seq"])
    assert rec["seq"][-1] == item["cycle"]  # and that cycle was the last
    assert list(flagged(rec, CycleFlag.INTERLOCK)) == [item["cycle"]]
    assert_safe(run)


def test_tracking_error_beyond_its_limit_stops_in_that_cycle(tmp_path, channel):
    summary, run = execute(tmp_path, channel,
                           [fault("load_force", profile="step", force_N=2000.0)],
                           record=True, limits={"tracking_error_max_m": 0.001})
    item = trip(summary, "tracking error")
    rec = cycles(run)
    assert item["cycle"] == first(np.abs(rec["xd"] - rec["y"]) > 0.001, rec["seq"])
    assert item["cycle"] >= K_INJECT  # the load step, not the tracking before it
    assert_safe(run)


def test_saturation_held_beyond_its_limit_stops(tmp_path, channel):
    # A load beyond what the cylinder can push (A·Ps ≈ 4 kN): the valve sits at its rail.
    summary, run = execute(tmp_path, channel, [fault("load_force", force_N=6000.0)],
                           record=True,
                           limits={"saturation_max_s": 0.05, "tracking_error_max_m": 0.2})
    item = trip(summary, "saturation held")
    rec = cycles(run)
    sat = rec["sat"].astype(bool)
    # The trip comes with the 51st saturated cycle in a row (held 0.051 s > 0.05 s).
    assert np.all(sat[-51:]) and not sat[-52]
    assert item["cycle"] == rec["seq"][-1]
    assert np.all(np.abs(rec["u"][-51:-1]) == 24.0)
    assert_safe(run)


def rail_reversals(rec: np.ndarray) -> np.ndarray:
    """Cycles (seq) in which the controller saturates at the rail opposite to the one it was
    last saturated at (its unclipped u_raw: the stopping cycle records u = 0 V)."""
    saturated = rec[rec["sat"] == 1]
    rails = np.sign(saturated["u_raw"])
    return saturated["seq"][1:][rails[1:] != rails[:-1]]


def slow_valve_model(tmp_path: Path) -> str:
    """The bench plant as the controllers' model, but with a 20 Hz valve (the bench's: 100 Hz)."""
    path = tmp_path / "slow-valve.toml"
    path.write_text(plant_toml(dataclasses.replace(load_plant("bench"), valve_bw_hz=20.0)))
    return str(path)


def inverted(gain_set: str = "tuned", duration_s: float = 2.0):
    """The sine with a gain set whose valve inverse is on."""
    return parse_experiment({"name": "sine", "duration_s": duration_s, "controller": {
        "gain_set": gain_set, "gains": {"valve_inverse": 1}}}, "<inverted valve>")


def test_rail_to_rail_chatter_stops_on_the_reversal_that_passes_its_rate(tmp_path, channel):
    # Inverting a valve model 5x slower than the bench's valve drives it rail to rail at
    # ~100 Hz: the piston barely follows (no oscillation trip) and no saturated run lasts
    # (no hold trip). The chatter interlock measures the reversals' rate over the last 13
    # intervals between them (⌈50/s · 0.25 s⌉): above 50/s, i.e. 14 reversals within less
    # than 260 cycles, stops the run in that cycle.
    summary, run = execute(tmp_path, channel, record=True, experiment=inverted(),
                           model={"plant": slow_valve_model(tmp_path)})
    item = trip(summary, "valve chatter")
    assert summary["exit"].startswith("stopped: valve chatter")
    rec = cycles(run)
    at = rail_reversals(rec)
    within = at[13:] - at[:-13] < 260
    assert item["cycle"] == at[13:][np.argmax(within)]
    assert item["value"] > item["limit"] == 50.0
    assert rec["seq"][-1] == item["cycle"]
    assert_safe(run)


def test_chatter_as_indicate_names_it_and_the_run_goes_on(tmp_path, channel):
    summary, _ = execute(tmp_path, channel, experiment=inverted(duration_s=1.5),
                         model={"plant": slow_valve_model(tmp_path)},
                         limits={"chatter_max_hz": {"value": 50.0, "action": "indicate"},
                                 "tracking_error_max_m": 0.2})
    assert summary["exit"] == "completed"
    assert trip(summary, "valve chatter")["action"] == "indicate"


def test_the_valve_following_a_fast_reference_rail_to_rail_is_not_chatter(tmp_path, channel):
    # The paper's 10 Hz quasi-sine asks more than the valve can give: it swings rail to rail
    # 20 times a second, by the reference's own doing. That stays below the chatter limit.
    quasi = parse_experiment({"name": "quasi-sine", "duration_s": 2.0, "trajectory": {
        "kind": "quasi-sine", "amplitude_m": 0.03, "frequency_hz": 10.0}}, "<quasi-sine>")
    summary, run = execute(tmp_path, channel, record=True, experiment=quasi,
                           limits={"tracking_error_max_m": 0.2})
    assert summary["exit"] == "completed"
    assert len(rail_reversals(cycles(run))) > 20


def test_a_chattering_limit_cycle_is_counted_not_stopped(tmp_path, channel):
    # The paper's gains on the bench plant (ERRATA point 1) chatter in and out of saturation:
    # no run of saturated cycles lasts, so the hold interlock does not trip, and the valve
    # seldom reaches the opposite rail, so the chatter interlock does not either; the saturated
    # cycles are counted in the summary and flagged in the record, for the operator to judge.
    paper = parse_experiment({"name": "sine", "duration_s": 2.0,
                              "controller": {"gain_set": "paper"}}, "<paper gains>")
    summary, run = execute(tmp_path, channel, record=True, experiment=paper)
    assert summary["exit"] == "completed"
    rec = cycles(run)
    saturated = flagged(rec, CycleFlag.SATURATED)
    assert summary["saturation"]["cycles"] == len(saturated) > 20
