"""The oscillation interlock through the whole stack: it stops the mass x2 limit cycle, stays
silent on the comparative study's clean runs, and its [limits] key is read strictly.

The faulty plant is the shipped bench plant with twice the moving mass: ABSMC with the shipped
bench gains runs a ±24 V limit cycle on it (the valve saturates from ~0.75 s of the paper's
sine on), which no other interlock sees.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import tomllib

from rig.cli import main
from rig.compare.study import build_tasks
from rig.config import LimitSettings, parse_experiment, parse_rig
from rig.errors import ConfigError
from rig.host.oscillation import RANGES, first_trip, peak_statistic
from rig.host.run import Run, RunRequest
from rig.host.safety import OSCILLATION

T = 1e-3
THRESHOLD = LimitSettings().oscillation.value
BOUND = round(0.25 / T)  # cycles from the onset


def mass2_plant(tmp_path: Path, factor: int = 2) -> Path:
    """The shipped bench plant with `factor` times its moving mass, as a plant TOML."""
    text = (resources.files("rig") / "data" / "plants" / "bench.toml").read_text()
    mass = tomllib.loads(text)["m"]
    lines = [f"m = {factor * mass}" if line.startswith("m =") else line
             for line in text.splitlines()]
    assert f"m = {factor * mass}" in lines
    path = tmp_path / f"mass{factor}.toml"
    path.write_text("\n".join(lines).replace('name = "bench"', f'name = "bench-mass{factor}"')
                    + "\n")
    return path


def mass2_rig(tmp_path: Path, channel: str, oscillation: str = "", factor: int = 2) -> Path:
    plant = mass2_plant(tmp_path, factor)
    path = tmp_path / "rig.toml"
    path.write_text(
        f'name = "mass2"\n[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
        f'[emulator]\nplant = "{plant}"\nmode = "lockstep"\nseed = 1\n'
        + (f"[limits]\noscillation = {oscillation}\n" if oscillation else ""))
    return path


def cli(capsys, *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    return code, capsys.readouterr().err


def test_the_mass_x2_limit_cycle_is_stopped_within_the_bound(tmp_path, capsys, channel):
    out = tmp_path / "run"
    code, _ = cli(capsys, "run", "--lockstep", "--no-dashboard", "--rig",
                  str(mass2_rig(tmp_path, channel)), "--duration", "2", "--out", str(out))
    summary = json.loads((out / "summary.json").read_text())
    assert code != 0
    assert summary["exit"].startswith(f"stopped: {OSCILLATION}")
    (trip,) = summary["safety"]["trips"]
    assert trip["name"] == OSCILLATION and trip["action"] == "stop"
    assert trip["value"] > trip["limit"] == THRESHOLD
    # Onset: the first cycle the valve hits its rail. The trip is within the bound of it.
    rec = np.load(out / "cycles.npy")
    i_trip = round(trip["time_s"] / T)
    i_sat = int(np.argmax(rec["sat"] == 1))
    assert rec["sat"][i_sat] == 1
    assert i_sat - BOUND <= i_trip <= i_sat + BOUND
    assert len(rec) == i_trip + 1 and rec["u"][-1] == 0.0  # the tripping cycle sent 0 V
    # The recorded arrays give the very same trip through the array function.
    assert first_trip(rec["xd"] - rec["y"], rec["xd"]) == i_trip


def test_a_slow_limit_cycle_of_a_far_heavier_plant_is_stopped_by_the_slow_band(
        tmp_path, capsys, channel):
    # Five times the mass: on the held step the bench ABSMC runs a ~±20 mm, 2.5 Hz limit cycle,
    # half of it saturated. The 4 Hz band passes ~15 % of it: with the slow band moved up to
    # 3.9 Hz (nearly the high band alone) the run ends "completed"; the 1 Hz band stops it.
    runs = {}
    for name, oscillation in (("default", ""), ("high band only", "{ slow_highpass_hz = 3.9 }")):
        folder, out = tmp_path / name.replace(" ", "-"), tmp_path / f"run-{len(runs)}"
        folder.mkdir()
        cli(capsys, "run", "step", "--lockstep", "--no-dashboard", "--rig",
            str(mass2_rig(folder, channel, oscillation, factor=5)), "--duration", "4",
            "--out", str(out))
        runs[name] = json.loads((out / "summary.json").read_text()), np.load(out / "cycles.npy")
    assert runs["high band only"][0]["exit"] == "completed"
    y, xd = (runs["high band only"][1][k] for k in ("y", "xd"))
    assert np.sqrt(np.mean((xd - y)[2000:] ** 2)) > 0.01  # the limit cycle ran on, > 10 mm rms
    summary, rec = runs["default"]
    assert summary["exit"].startswith(f"stopped: {OSCILLATION}")
    (trip,) = [t for t in summary["safety"]["trips"] if t["name"] == OSCILLATION]
    assert first_trip(rec["xd"] - rec["y"], rec["xd"]) == round(trip["time_s"] / T)


def test_indicate_reports_the_limit_cycle_and_lets_the_run_go_on(tmp_path, capsys, channel):
    out = tmp_path / "run"
    rig = mass2_rig(tmp_path, channel, '{ value = 0.0035, action = "indicate" }')
    code, _ = cli(capsys, "run", "--lockstep", "--no-dashboard", "--rig", str(rig),
                  "--duration", "1.5", "--out", str(out))
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0 and summary["exit"] == "completed"
    assert summary["cycles"] == 1500
    (trip,) = [t for t in summary["safety"]["trips"] if t["name"] == OSCILLATION]
    assert trip["action"] == "indicate" and 0.5 < trip["time_s"] < 1.5


def test_a_loop_near_the_oscillation_limit_is_named_in_the_summary(tmp_path, capsys,
                                                                     channel):
    # The mass x2 limit cycle's peak p, learnt with the interlock at indicate: with the limit
    # at p / 0.9 the loop runs the same and never trips, and the summary names how near it
    # came; at p / 0.5 it is not near, and there is no warning.
    def run(limit: str, name: str) -> dict:
        out = tmp_path / name
        cli(capsys, "run", "--lockstep", "--no-dashboard", "--rig",
            str(mass2_rig(tmp_path, channel, limit)), "--duration", "1.5", "--out", str(out))
        return json.loads((out / "summary.json").read_text())

    first = run('{ value = 0.0035, action = "indicate" }', "indicate")
    peak = first["safety"]["oscillation_peak_m"]
    assert peak > THRESHOLD and first["safety"]["near_misses"] == []
    near = run(f"{peak / 0.9:.9f}", "near")
    assert near["safety"]["oscillation_peak_m"] == pytest.approx(peak)
    assert not any(t["name"] == OSCILLATION for t in near["safety"]["trips"])
    (line,) = near["safety"]["near_misses"]
    assert line.startswith("oscillation reached 90% of its limit")
    assert f"{peak * 1e3:.3g} of {peak / 0.9 * 1e3:.3g} mm rms" in line
    assert not any("oscillation" in w for w in near["warnings"])  # the feasibility's list
    far = run(f"{peak / 0.5:.9f}", "far")
    assert far["safety"]["near_misses"] == []


def clean_tasks():
    return [t for t in build_tasks(quick=True) if t.group == "table"]


@pytest.mark.parametrize("task", clean_tasks(), ids=lambda t: f"{t.reference}-{t.controller}")
def test_the_studys_clean_runs_are_silent_with_margin(tmp_path, task):
    # Every reference x controller of `rig compare --quick` on the bench plant with the shipped
    # bench gains, through the whole stack: no oscillation trip, and the detector's peak at
    # less than half its threshold (on the bench plant the full study peaks at 0.61 mm, in the
    # slow band, against 3.5 mm).
    source = f"test: {task.name}"
    run = Run(RunRequest(rig=parse_rig(task.rig_table(), source),
                         experiment=parse_experiment(task.experiment_table(), source),
                         lockstep=True, record=False, quiet=True, out_dir=tmp_path / "run"))
    summary = run.execute()
    assert not [t for t in summary["safety"]["trips"] if t["name"] == OSCILLATION]
    n = run.trace.n
    assert n == round(task.duration_s / T)
    xd = np.frombuffer(run.trace.xd)[:n]
    y = np.frombuffer(run.trace.y)[:n]
    assert peak_statistic(xd - y, xd) < 0.5 * THRESHOLD


def test_every_shipped_profile_has_the_interlock_on():
    root = Path(__file__).resolve().parents[1]
    for path in (root / "src/rig/data/rigs/sim.toml", root / "hil/rigs/bench.toml",
                 root / "hil/rigs/vcan.toml"):
        with path.open("rb") as f:
            limit = parse_rig(tomllib.load(f), str(path), path).limits.oscillation
        assert limit.action == "stop" and limit.value == THRESHOLD, path
    assert LimitSettings().oscillation.action == "stop"


def rig_with(oscillation) -> dict:
    return {"name": "x", "limits": {"oscillation": oscillation}}


def test_both_forms_are_read():
    assert parse_rig(rig_with(0.003), "<t>").limits.oscillation.value == 0.003
    limit = parse_rig(rig_with({"value": 0.004, "action": "indicate", "highpass_hz": 6.0,
                                "window_s": 0.1, "allowance": 3.0, "hold_s": 0.0}),
                      "<t>").limits.oscillation
    params = limit.params()
    assert (limit.action, params.threshold_m, params.highpass_hz, params.window_s,
            params.allowance, params.hold_s) == ("indicate", 0.004, 6.0, 0.1, 3.0, 0.0)


BAD = [math.nan, math.inf, -math.inf, -1.0, 1e9, "2 mm", True]


@pytest.mark.parametrize("bad", BAD)
def test_a_bad_threshold_is_refused_in_either_form(bad):
    for form in (bad, {"value": bad}):
        with pytest.raises(ConfigError, match=r"limits\.oscillation"):
            parse_rig(rig_with(form), "<t>")


@pytest.mark.parametrize("key", sorted(set(RANGES) - {"threshold_m"}))
@pytest.mark.parametrize("bad", BAD)
def test_a_bad_parameter_is_refused(key, bad):
    with pytest.raises(ConfigError, match=rf"limits\.oscillation\.{key}"):
        parse_rig(rig_with({"value": 0.002, key: bad}), "<t>")


@pytest.mark.parametrize(("table", "needle"), [
    ({"value": 0.002, "action": "ignore"}, "action"),
    ({"value": 0.002, "cutoff_hz": 5.0}, "cutoff_hz"),
])
def test_an_unknown_action_or_key_is_refused(table, needle):
    with pytest.raises(ConfigError, match=needle):
        parse_rig(rig_with(table), "<t>")


@pytest.mark.parametrize("slow", [4.0, 10.0])
def test_a_slow_band_not_below_the_high_band_is_refused(slow):
    with pytest.raises(ConfigError, match=r"limits\.oscillation\.slow_highpass_hz: .* below "
                                          r"highpass_hz \(4 Hz\)"):
        parse_rig(rig_with({"value": 0.002, "slow_highpass_hz": slow}), "<t>")


def test_a_high_band_at_the_slow_bands_default_names_the_key_written():
    with pytest.raises(ConfigError, match=r"limits\.oscillation\.highpass_hz: 0\.8 Hz must be "
                                          r"above .*slow_highpass_hz \(1 Hz by default\)"):
        parse_rig(rig_with({"value": 0.002, "highpass_hz": 0.8}), "<t>")
    limit = parse_rig(rig_with({"highpass_hz": 0.8, "slow_highpass_hz": 0.5}), "<t>")
    assert limit.limits.oscillation.params().slow_highpass_hz == 0.5


def test_a_high_pass_the_cycle_cannot_carry_is_refused():
    doc = {"name": "x", "cycle": {"period_s": 0.1, "feedback_deadline_s": 0.04,
                                  "command_deadline_s": 0.06}}
    with pytest.raises(ConfigError, match=r"limits\.oscillation\.highpass_hz"):
        parse_rig(doc, "<t>")


def test_a_bad_oscillation_limit_is_one_line_exit_2(tmp_path, capsys, channel):
    rig = mass2_rig(tmp_path, channel, "nan")
    code, err = cli(capsys, "run", "--lockstep", "--no-dashboard", "--rig", str(rig))
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert str(rig) in err and "limits.oscillation" in err and "finite" in err
