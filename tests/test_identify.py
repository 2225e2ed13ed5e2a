"""rig identify on the embedded emulator, where the truth is the emulator's plant file.

The runs are short lockstep identifications (3 s; 1 s fitted, 0.5 s held out) of the bench
plant. The estimates must come back within TOLERANCE of the bench plant's values, a
perturbation turned down to nothing must leave parameters reported as not identifiable, bad
input is one line with exit 2 and nothing run, and the written plant.toml must load and run
as the controllers' model and as the emulator's plant.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
from array import array
from pathlib import Path

import numpy as np
import pytest

import rig.identify.fit as fit_module
from rig.cli import main
from rig.control.pid import PID
from rig.errors import ConfigError
from rig.host.rundir import RunFileError
from rig.identify.excitation import ExcitedController, excitation_buffer, multisine, prbs
from rig.identify.fit import (
    NRMSE_FIT_MAX,
    PARAMS,
    _failure,
    budget_note,
    fit,
    simulate_segment,
)
from rig.identify.render import Context, goal_line, write_json, write_markdown, write_plant
from rig.identify.runner import in_prior_terms, load_recording, read_summary
from rig.identify.settings import IdentifySettings, recorded_excitation
from rig.plant import PlantParams, load_plant, load_plant_file
from rig.tune import SE_WIDTH, SPREAD
from test_identify_support import synthetic_recording

TOLERANCE = 0.10  # relative error to the truth of every fitted parameter (the goal; 1 s fitted)
PERIOD = 1e-3
_channels = itertools.count()

RIG = """
name = "identify-test"
[bus]
interface = "virtual"
channel = "{channel}"
[model]
plant = "{model}"
[emulator]
plant = "{plant}"
mode = "lockstep"
seed = 3
"""

EXPERIMENT = """
name = "identify"
duration_s = 3.1
[controller]
name = "pid"
gain_set = "bench"
[controller.gains]
kp = 60.0
ki = 50.0
kd = 0.0
[trajectory]
kind = "sine"
amplitude_m = 0.015
frequency_hz = 0.5
ramp_s = 0.5
[identify]
amplitude_v = {amplitude}
fit_s = 1.0
validate_s = 0.5
segment_s = 0.5
"""


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _rig(folder: Path, model: str = "paper", plant: str = "bench") -> Path:
    channel = f"rig-identify-{os.getpid()}-{next(_channels)}"
    return _write(folder / f"rig-{channel}.toml",
                  RIG.format(channel=channel, model=model, plant=plant))


def _identify(folder: Path, amplitude: float, *extra: str,
              quiet: bool = True) -> tuple[int, Path]:
    exp = _write(folder / f"identify-{amplitude:g}.toml", EXPERIMENT.format(amplitude=amplitude))
    out = folder / f"out-{amplitude:g}"
    code = main(["identify", str(exp), "--rig", str(_rig(folder)), "--out", str(out),
                 "--no-dashboard", *(["--quiet"] if quiet else []), *extra])
    return code, out


@pytest.fixture(scope="module")
def bench_fit(tmp_path_factory) -> Path:
    code, out = _identify(tmp_path_factory.mktemp("identify"), 0.6, "--mass", "220")
    assert code == 0
    return out


def test_estimates_within_tolerance_of_the_emulators_plant(bench_fit):
    doc = json.loads((bench_fit / "identify.json").read_text())
    truth = load_plant("bench")
    fitted = doc["parameters"]
    assert set(fitted) == {p.name for p in PARAMS} - {"m"}  # mass known: not fitted
    for name, est in fitted.items():
        expected = getattr(truth, name)
        assert est["identified"], (name, est["reason"])
        assert abs(est["value"] - expected) <= TOLERANCE * expected, (name, est["value"])
        assert est["truth"] == expected
    assert max(doc["nrmse_validation"].values()) < 0.05
    assert doc["failure"] is None and max(doc["nrmse_fit"].values()) <= NRMSE_FIT_MAX
    text = (bench_fit / "identify.md").read_text()
    assert "emulator's truth" in text and "**met**" in text
    # the bench's search starts from the first guess, and both files say so
    assert doc["started_from"] == "first guess"
    assert "the search started from the equation-error first guess (column `start`)" in text
    for png in ("validation.png", "fit.png", "residuals.png"):
        assert (bench_fit / png).stat().st_size > 10_000


def test_simulation_reproduces_the_recording_with_the_true_plant(bench_fit):
    rec = load_recording(bench_fit, read_summary(bench_fit), 0.0003)  # emulator dead time
    y, pa, _ = simulate_segment(load_plant("bench"), rec, 1500, 2500, burn=150)
    # Sensor noise is 4 µm and 400 Pa (one A/D code each); the segment starts from noisy
    # measurements, so allow a few codes.
    assert np.sqrt(np.mean((y - rec.y[1501:2501]) ** 2)) < 30e-6
    assert np.sqrt(np.mean((pa - rec.pa[1501:2501]) ** 2)) < 2e3


def test_written_plant_loads_and_runs_as_model_and_emulator(bench_fit, tmp_path):
    plant = load_plant(str(bench_fit / "plant.toml"))
    doc = json.loads((bench_fit / "identify.json").read_text())
    for name, est in doc["parameters"].items():
        assert math.isclose(getattr(plant, name), est["value"], rel_tol=1e-5)
    rig = _rig(tmp_path, model=str(bench_fit / "plant.toml"), plant=str(bench_fit / "plant.toml"))
    out = tmp_path / "run"
    code = main(["run", "--rig", str(rig), "--lockstep", "--duration", "1.5", "--no-dashboard",
                 "--no-record", "--quiet", "--out", str(out)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"] == summary["model"] == "identify-test-identified"
    assert summary["exit"] == "completed"


def test_no_perturbation_leaves_parameters_unidentifiable(tmp_path, capsys):
    code, out = _identify(tmp_path, 1e-4, "--mass", "220", quiet=False)
    assert code == 0
    doc = json.loads((out / "identify.json").read_text())
    unidentified = {n for n, e in doc["parameters"].items() if not e["identified"]}
    # Without the perturbation the loop only follows a 0.5 Hz sine: nothing reaches the
    # valve's 100 Hz dynamics (relative standard errors far above 10 %), while the slow
    # motion and its friction reversals still determine the actuator's own parameters.
    assert unidentified == {"valve_bw_hz", "valve_zeta", "delay_s"}
    err = capsys.readouterr().err
    for name in unidentified:
        assert f"rig: warning: {name}: not identifiable from this data" in err
    assert "**no**" in (out / "identify.md").read_text()


@pytest.mark.parametrize(("table", "needle"), [
    ("amplitude_v = -1.0", "identify.amplitude_v: -1 V is outside (0, 12] V"),
    ("amplitude_v = 20.0", "identify.amplitude_v: 20 V is outside (0, 12] V"),
    ("f_min_hz = 200.0", "identify.f_min_hz: must be below f_max_hz"),
    ("f_max_hz = 450.0", "identify.f_max_hz: 450 Hz is beyond 0.4 of the cycle rate"),
    ("signal = \"chirp\"", "identify.signal"),
    ("amplitud_v = 1.0", "identify.amplitud_v: unknown key"),
    ("fit_s = 30.0", "duration_s: 3.1 s is shorter"),
    ("position_min_m = 0.05", "identify.position_min_m: must be below position_max_m"),
    ("position_min_m = 0.125\nposition_max_m = 0.2", "is outside the rig's soft limits"),
    ("prior = \"nonesuch\"", "identify.prior: nonesuch: no shipped plant"),
])
def test_bad_input_is_one_line_and_nothing_runs(tmp_path, capsys, table, needle):
    key = table.split(" = ")[0]
    lines = [line for line in EXPERIMENT.format(amplitude=0.6).splitlines()
             if not line.startswith(f"{key} = ")]
    text = "\n".join(lines).replace("[identify]", f"[identify]\n{table}") + "\n"
    exp = _write(tmp_path / "bad.toml", text)
    out = tmp_path / "out"
    code = main(["identify", str(exp), "--rig", str(_rig(tmp_path)), "--out", str(out),
                 "--no-dashboard", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("rig: error: ") and needle in err, err
    assert not out.exists()


def test_bad_mass_and_missing_run_are_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["identify", "--mass", "-3"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--mass" in err
    code = main(["identify", "--from-run", str(tmp_path / "nothing"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "summary.json" in err


def test_multisine_and_prbs_stay_in_their_band_and_amplitude():
    n = 4000
    ms = multisine(n, PERIOD, 0.5, 150.0, 0.6, 2.0)
    assert math.isclose(np.max(np.abs(ms)), 0.6, rel_tol=1e-9)
    spectrum = np.abs(np.fft.rfft(ms[:2000])) ** 2
    freqs = np.fft.rfftfreq(2000, PERIOD)
    band = (freqs >= 0.5) & (freqs <= 150.0)
    assert spectrum[~band].sum() < 1e-9 * spectrum[band].sum()
    assert np.count_nonzero(spectrum[band] > 1e-6 * spectrum.max()) >= 40
    bits = prbs(n, PERIOD, 0.5, 150.0, 0.3)
    assert set(np.unique(bits)) == {-0.3, 0.3}
    buffer = excitation_buffer("multisine", n, PERIOD, 1.0, 0.5, 150.0, 0.6, 2.0)
    assert all(v == 0.0 for v in buffer[:1000]) and max(abs(v) for v in buffer) <= 0.6


def test_excited_controller_adds_the_buffer_and_saturates():
    inner = PID(24.0, {"kp": 100.0, "ki": 0.0, "kd": 0.0})
    ctl = ExcitedController(inner, array("d", [1.0, -2.0, 30.0]), 24.0)
    ctl.reset()
    outputs = [ctl.step(0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0, PERIOD) for _ in range(4)]
    assert outputs == [2.0, -1.0, 24.0, 1.0]  # kp·e = 1 V, plus 1, −2, 30 (clipped), then 0
    assert ctl.saturated is False and ctl.u_raw == 1.0
    ctl.reset()
    assert ctl.step(0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0, PERIOD) == 2.0


def test_a_reference_outside_the_window_is_refused_before_the_run(tmp_path, capsys):
    # The window narrows the position interlocks; a reference that leaves it could only end
    # at the interlock, so it is refused before anything runs (exit 2, one line).
    text = EXPERIMENT.format(amplitude=0.6).replace(
        "[identify]", "[identify]\nposition_min_m = -0.005\nposition_max_m = 0.005")
    exp = _write(tmp_path / "narrow.toml", text)
    out = tmp_path / "out"
    code = main(["identify", str(exp), "--rig", str(_rig(tmp_path)), "--out", str(out),
                 "--no-dashboard", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "outside the soft limits" in err, err
    assert "narrow.toml" in err
    assert not (out / "summary.json").exists() and not (out / "plant.toml").exists()


def test_shipped_experiment_is_the_hil_one_and_matches_the_defaults():
    from rig.identify.settings import IdentifySettings, load_identify_experiment

    hil = Path(__file__).resolve().parents[1] / "hil" / "experiments" / "identify.toml"
    shipped, settings = load_identify_experiment(None, PERIOD, 24.0)
    from_hil, settings_hil = load_identify_experiment(hil, PERIOD, 24.0)
    assert settings == settings_hil == IdentifySettings()
    assert shipped.controller == from_hil.controller == "pid"
    assert shipped.duration_s >= settings.needed_s


def test_written_standard_errors_are_the_fits_and_drive_the_tuners_draws(bench_fit, tmp_path):
    plant, errors = load_plant_file(str(bench_fit / "plant.toml"))
    doc = json.loads((bench_fit / "identify.json").read_text())
    assert set(errors) == set(doc["parameters"])
    for name, est in doc["parameters"].items():
        assert math.isclose(errors[name], est["standard_error"], rel_tol=1e-5)
        assert est["standard_error"] >= est["se"]  # the same, or widened if not identified
    out = tmp_path / "tune"
    code = main(["tune", "--model", str(bench_fit / "plant.toml"), "--quick", "--draws", "2",
                 "--trials", "1", "--seed", "3", "--no-margins", "--out", str(out)])
    assert code in (0, 1)  # 1: the one trial was not feasible; the model was accepted
    draw = load_plant(str(out / "draws" / "draw-1.toml"))
    moved = {f.name for f in dataclasses.fields(plant)
             if f.name != "name" and getattr(draw, f.name) != getattr(plant, f.name)}
    assert moved == set(errors)  # the mass was given (--mass): known, so not spread
    for name in moved:
        assert abs(getattr(draw, name) - getattr(plant, name)) <= 2 * errors[name] + 1e-300


@pytest.mark.parametrize("command", ["tune", "run"])
def test_a_bad_standard_error_is_one_line_and_exit_2(bench_fit, tmp_path, capsys, command):
    bad = tmp_path / "bad.toml"
    bad.write_text((bench_fit / "plant.toml").read_text() + "A = -1.0\n")
    if command == "tune":
        argv = ["tune", "--model", str(bad), "--out", str(tmp_path / "t")]
    else:
        rig = _rig(tmp_path, model=str(bad))
        argv = ["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--no-record",
                "--quiet", "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0], err
    assert str(bad) in err[0] and "standard_error.A" in err[0] and "outside" in err[0]


def _fit_spring(truth_k: float, prior_k: float):
    truth = dataclasses.replace(load_plant("bench"), K=truth_k)
    rec = synthetic_recording(truth, 1.2, seed=5)
    prior = dataclasses.replace(truth, K=prior_k, B=1.2e3)
    return truth, fit(rec, prior, ["K", "B"], (100, 1100), (1100, 1199), 500, 100)


def test_a_prior_value_near_zero_is_still_fitted():
    # The prior may hold a value found as ~0 before (a plant.toml of an earlier
    # identification: K = 3e-13 N/m). A Jacobian step relative to the value alone (1e-3 of
    # it) vanished there: K got a zero column and was never moved from the prior.
    truth, result = _fit_spring(6.0e3, 3e-13)
    k = result.estimates[0]
    assert k.identified and abs(k.value - truth.K) <= TOLERANCE * truth.K, k


def test_a_spring_at_zero_gets_the_same_estimate_and_error_from_any_prior(tmp_path):
    # Found as ~0, the spring's estimate and standard error are the data's, whatever the
    # prior's value (0: the parameter's default first guess; 3e-13: an earlier fit's ~0),
    # and the standard error is one a plant file accepts (at 0 it came out ~1e12 N/m).
    results = [_fit_spring(0.0, prior)[1] for prior in (0.0, 3e-13)]
    (k0, b0), (k1, _) = (r.estimates for r in results)
    assert k0.identified and k1.identified and k0.se < 10.0
    assert k1.value == pytest.approx(k0.value, abs=1.0)
    assert k1.se == pytest.approx(k0.se, rel=0.05)
    assert abs(b0.value - load_plant("bench").B) <= TOLERANCE * load_plant("bench").B
    context = Context(rig="t", experiment="t", run_dir=tmp_path, mode="lockstep", prior="bench",
                      actuation_s=3e-4, ps_measured=results[1].plant.Ps, fit_s=(0.1, 1.1),
                      validate_s=(1.1, 1.2), truth=None, elapsed_s=0.0)
    write_plant(tmp_path / "plant.toml", results[1], context)
    _, errors = load_plant_file(str(tmp_path / "plant.toml"))
    assert errors["K"] == pytest.approx(k1.se, rel=1e-5)


def test_a_fit_that_does_not_reproduce_the_data_identifies_nothing(tmp_path):
    # A fit that ends far from the data (here: the flow gain held 30 % off, as a stalled
    # fit leaves a parameter) has standard errors of a few percent, as an identified one
    # may; what tells it apart is that it does not reproduce the recording.
    truth = load_plant("bench")
    rec = synthetic_recording(truth, 1.2, seed=5)
    prior = dataclasses.replace(truth, w=0.7 * truth.w)
    result = fit(rec, prior, ["beta_e", "coulomb"], (100, 1100), (1100, 1199), 500, 100)
    assert max(result.nrmse_fit.values()) > NRMSE_FIT_MAX
    assert "does not reproduce the recording" in result.failure
    assert not any(est.identified for est in result.estimates)
    # and the emulator's goal is not met by a fit that identified nothing
    line = goal_line(result, truth)
    assert "**not met**: no estimate is identified" in line, line
    # an estimate that is not identified is not one `rig tune` may take as known: its draws
    # span at least the default ±20 % of a plant nobody identified, however small the
    # fit's own standard error
    context = Context(rig="t", experiment="t", run_dir=tmp_path, mode="lockstep", prior="t",
                      actuation_s=3e-4, ps_measured=truth.Ps, fit_s=(0.1, 1.1),
                      validate_s=(1.1, 1.2), truth=None, elapsed_s=0.0)
    write_plant(tmp_path / "plant.toml", result, context)
    plant, errors = load_plant_file(str(tmp_path / "plant.toml"))
    spreads = {e.name: SPREAD / SE_WIDTH * getattr(plant, e.name) for e in result.estimates}
    for est in result.estimates:
        assert errors[est.name] == pytest.approx(max(est.se, spreads[est.name]), rel=1e-5)
    assert any(est.se < spreads[est.name] for est in result.estimates)  # one was raised to it
    # identify.json gives the same standard error as plant.toml, beside the fit's own
    write_json(tmp_path / "identify.json", result, context)
    doc = json.loads((tmp_path / "identify.json").read_text())["parameters"]
    for est in result.estimates:
        assert doc[est.name]["se"] == pytest.approx(est.se)
        assert doc[est.name]["standard_error"] == pytest.approx(errors[est.name], rel=1e-5)
    # and so does an estimate whose fit gave no standard error at all (inf): not held fixed
    blind = dataclasses.replace(result, estimates=[dataclasses.replace(est, se=math.inf)
                                                   for est in result.estimates])
    write_plant(tmp_path / "blind.toml", blind, context)
    _, blind_errors = load_plant_file(str(tmp_path / "blind.toml"))
    assert blind_errors == pytest.approx(spreads, rel=1e-5)


def test_the_fit_is_judged_at_nrmse_fit_max_not_at_the_old_five_percent():
    # 2 % on one channel was 'identified' at the old 5 %: a local optimum on an emulated
    # plant, whose own model reproduces it to 0.3 %. The bench may set its own limit.
    assert _failure({"position": 0.01, "pA": 0.02, "pB": 0.02}, NRMSE_FIT_MAX) == (
        "the fit does not reproduce the recording (pA NRMSE 2 % > 1.5 % on the fitted window)")
    assert _failure({"position": 0.01, "pA": 0.012, "pB": 0.012}, NRMSE_FIT_MAX) is None
    assert _failure({"position": 0.01, "pA": 0.02, "pB": 0.02}, 0.03) is None
    # a simulation that diverged is the worst fit there is, not one within the limit
    assert "position NRMSE" in _failure({"position": math.nan, "pA": 0.2, "pB": 0.0}, 0.03)


def test_a_failed_fit_exits_1_says_once_why_and_writes_no_plant(bench_fit, tmp_path, capsys):
    # The bench recording refitted with the mass given 30 % wrong: nothing is identified; one
    # stderr line names the held mass and the two ways to fix it; there is no plant.toml to
    # reach a rig's model or `rig tune --model`, and a refit in place removes the one before.
    # The experiment given now has another band: the recording's is used, and said so.
    exp = _write(tmp_path / "identify.toml",
                 EXPERIMENT.format(amplitude=0.6) + "f_max_hz = 20.0\n")
    out = tmp_path / "refit"
    out.mkdir()
    (out / "plant.toml").write_text((bench_fit / "plant.toml").read_text())  # an earlier fit's
    code = main(["identify", str(exp), "--rig", str(_rig(tmp_path)), "--from-run",
                 str(bench_fit), "--mass", "150", "--out", str(out), "--no-dashboard"])
    assert code == 1
    captured = capsys.readouterr()
    failure = [line for line in captured.err.splitlines() if "nothing identified" in line]
    assert len(failure) == 1 and failure[0].startswith("rig identify: nothing identified: the "
                                                       "fit does not reproduce"), captured.err
    held = "the mass is held at 150 kg (from --mass), and the recording's force balance says "
    assert held in failure[0]
    said, rest = failure[0].split(held)[1].split(" kg (±", 1)
    assert float(said) == pytest.approx(load_plant("bench").m, rel=0.05)  # the emulator's load
    assert rest.split(" %)", 1)[1].startswith(": give the right one with --mass KG, or fit it "
                                              "with --unknown-mass")
    assert "not identifiable from this data" not in captured.err  # not ten more lines of it
    assert (f"{exp}: identify.f_max_hz: 20.0 is not the recording's 150.0 "
            f"({bench_fit / 'config.json'}): the recording's is used") in captured.err
    assert "no plant.toml: nothing was identified" in " ".join(captured.out.split())
    assert not (out / "plant.toml").exists()
    doc = json.loads((out / "identify.json").read_text())
    assert doc["failure"] in failure[0]
    assert not any(e["identified"] for e in doc["parameters"].values())
    md = (out / "identify.md").read_text()
    assert md.count("does not reproduce the recording") == 1 and "**not met**" in md


def test_a_fit_stopped_at_its_evaluation_budget_says_so(monkeypatch):
    # Out of evaluations, the fit is wherever it was; the operator is told, and the same fit
    # with its budget converges and says nothing.
    truth = load_plant("bench")
    rec = synthetic_recording(truth, 1.2, seed=5)
    prior = dataclasses.replace(truth, beta_e=0.6 * truth.beta_e, B=2.0 * truth.B)
    names = ["beta_e", "B"]
    converged = fit(rec, prior, names, (100, 1100), (1100, 1199), 500, 100)
    assert converged.converged and budget_note(converged) is None
    assert all(e.identified for e in converged.estimates), converged.estimates
    monkeypatch.setattr(fit_module, "MAX_NFEV", 2)
    stopped = fit(rec, prior, names, (100, 1100), (1100, 1199), 500, 100)
    assert stopped.evaluations <= 2 < converged.evaluations and not stopped.converged
    assert "budget of 2 evaluations before converging" in budget_note(stopped)


def test_a_valve_with_another_gain_per_volt_is_scored_on_the_flow_gain_the_fit_can_see():
    # The fit takes ksv (and Cd, ρ) from the prior and fits w: on an emulated valve with 15 %
    # less spool travel per volt it finds the same flow, as a w 15 % lower. That is the truth
    # the estimate is scored on; the emulator's own w would call the right flow gain wrong.
    bench = load_plant("bench")
    truth = dataclasses.replace(bench, ksv=0.85 * bench.ksv)
    rec = synthetic_recording(truth, 1.2, seed=5)
    prior = dataclasses.replace(bench, w=1.2 * bench.w)  # the fit's start: 20 % off the truth
    result = fit(rec, prior, ["w", "B"], (100, 1100), (1100, 1199), 500, 100)
    w = result.estimates[0]
    seen = in_prior_terms(truth, prior)
    assert seen.ksv == prior.ksv and seen.w == pytest.approx(0.85 * truth.w)
    assert seen.flow_gain == pytest.approx(truth.flow_gain)
    assert w.identified and w.value == pytest.approx(seen.w, rel=0.01), w
    assert abs(w.value - truth.w) > TOLERANCE * truth.w


def test_an_excitation_stopped_by_an_interlock_says_to_lower_the_amplitude(tmp_path, capsys):
    # A plant that answers the perturbation with more motion than the oscillation limit
    # allows (here: the limit set far below what the 3 V perturbation moves the bench by)
    # is stopped safely; the one line says what to change.
    rig = _rig(tmp_path)
    rig.write_text(rig.read_text() + '[limits]\noscillation = 1e-5\n')
    exp = _write(tmp_path / "identify.toml", EXPERIMENT.format(amplitude=3.0))
    code = main(["identify", str(exp), "--rig", str(rig), "--out", str(tmp_path / "out"),
                 "--no-dashboard", "--quiet", "--mass", "220"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 1 and "oscillation (m rms)" in err and "nothing fitted" in err
    assert err.endswith("try a smaller [identify] amplitude_v than 3 V")


def _fit_valve_and_delay(band: tuple[float, float], names: tuple[str, ...] = (
        "valve_bw_hz", "delay_s")) -> tuple[PlantParams, fit_module.FitResult]:
    # the bench plant's 100 Hz valve with 0.2 ms; the search starts off the truth on both
    truth = load_plant("bench")
    rec = synthetic_recording(truth, 1.2, seed=7, band=band)
    prior = dataclasses.replace(truth, delay_s=1.5 * truth.delay_s,
                                valve_bw_hz=0.8 * truth.valve_bw_hz)
    return truth, fit(rec, prior, list(names), (100, 1100), (1100, 1199), 500, 100,
                      f_max_hz=band[1])


def test_the_valve_and_the_delay_are_searched_from_three_points_of_their_ridge(tmp_path):
    # Broadband, the three searches (from the start, and from the delay 0.2 ms less and more
    # at the same total lag) meet at the truth; the lowest end is the one reported, and
    # identify.md and identify.json list all three.
    truth, result = _fit_valve_and_delay((2.0, 100.0))
    starts = sorted(e.start_delay_s for e in result.ends)
    assert starts == pytest.approx([1e-4, 3e-4, 5e-4])
    assert [e.kept for e in result.ends].count(True) == 1
    kept = min(result.ends, key=lambda e: e.cost)
    assert kept.kept and result.plant.delay_s == kept.delay_s
    for e in result.ends:
        assert e.delay_s == pytest.approx(truth.delay_s, rel=0.05)
        assert e.valve_bw_hz == pytest.approx(truth.valve_bw_hz, rel=0.05)
    assert all(e.identified for e in result.estimates), result.estimates
    # the start column stays the search's own start (here the prior's), not a neighbour's
    assert [e.start for e in result.estimates] == pytest.approx([80.0, 3e-4])
    context = Context(rig="t", experiment="t", run_dir=tmp_path, mode="lockstep", prior="bench",
                      actuation_s=3e-4, ps_measured=result.plant.Ps, fit_s=(0.1, 1.1),
                      validate_s=(1.1, 1.2), truth=truth, elapsed_s=0.0)
    write_json(tmp_path / "identify.json", result, context)
    ends = json.loads((tmp_path / "identify.json").read_text())["ends"]
    assert sorted(e["start_delay_s"] for e in ends) == pytest.approx(starts)
    write_markdown(tmp_path / "identify.md", result, context, [], None)
    md = " ".join((tmp_path / "identify.md").read_text().split())
    assert "over 3 searches" in md
    assert md.count("above the kept") + md.count("the kept one's cost to 0.01 %") == 2
    assert "from a delay of 0.100 ms to 0.2032 ms" in md


def test_the_ridge_starts_keep_the_total_lag_and_stay_in_bounds():
    # From 0.1 ms only the neighbour 0.2 ms later is a delay; the valve keeps the total lag
    # τ + 2ζ/ω. With the delay or the valve not fitted there is no ridge to move along.
    truth = load_plant("bench")
    rec = synthetic_recording(truth, 0.3, seed=1)
    start = dataclasses.replace(truth, delay_s=1e-4)
    lag = start.delay_s + start.valve_zeta / (math.pi * start.valve_bw_hz)
    for names, count in ((["valve_bw_hz", "delay_s"], 1), (["delay_s"], 0), (["B"], 0)):
        problem = fit_module.Problem(rec, start, names, [(50, 250)], 50)
        bounds = [np.array([getattr(fit_module.BY_NAME[n], side) for n in names])
                  / problem.scale for side in ("lower", "upper")]
        moved = fit_module._ridge_starts(problem, problem.theta(start), *bounds)
        assert len(moved) == count, names
        for theta in moved:
            p = problem.params(theta)
            assert p.delay_s == pytest.approx(3e-4)
            assert p.delay_s + p.valve_zeta / (math.pi * p.valve_bw_hz) == pytest.approx(lag)


def test_a_band_far_below_the_valve_leaves_its_lag_and_the_delay_unidentified():
    # Excited to 8 Hz only, the 100 Hz valve's lag and the delay are one dead time to the
    # data: the searches end apart (0.1 and 0.5 ms) at costs that differ by more than TIE,
    # with relative standard errors that look fine, so it is the band that says they are
    # not identified, and what to change. The valve's damping goes with them.
    _, result = _fit_valve_and_delay((0.5, 8.0), ("valve_bw_hz", "valve_zeta", "delay_s"))
    delays = [e.delay_s for e in result.ends]
    assert max(delays) - min(delays) > 2e-4
    for est in result.estimates:
        assert not est.identified and "stops at 8 Hz" in est.reason, est
        assert "excite to at least" in est.reason and "f_max_hz" in est.reason


def test_ends_that_fit_alike_but_lie_apart_are_not_identified():
    # Seed 18's p1 of tools/identify_sweep.py: ends 15 % apart on the delay (from the kept
    # one) within 6 % of each other's cost. What lies within SPREAD_MAX of the other end,
    # or an end well above the best's cost, changes nothing.
    def estimates():
        return [fit_module.Estimate("delay_s", 1.68e-3, 1e-6, 1.6e-3, True),
                fit_module.Estimate("B", 1000.0, 5.0, 1000.0, True)]

    tied = estimates()
    fit_module._mark_spread(tied, 0.0282, [(np.array([1.43e-3, 1030.0]), 0.0298)])
    assert not tied[0].identified and "ridge" in tied[0].reason and tied[1].identified
    assert "(15 % away)" in tied[0].reason and "5.7 % higher" in tied[0].reason
    worse = estimates()
    fit_module._mark_spread(worse, 0.0282, [(np.array([1.43e-3, 1030.0]), 0.0282 * 1.2)])
    assert all(e.identified for e in worse)
    # seed 15's p2 (no delay): tied ends at 9 and 15 µs are both none, below the 50 µs floor
    none = [fit_module.Estimate("delay_s", 9e-6, 1e-7, 5e-5, True)]
    fit_module._mark_spread(none, 0.0206, [(np.array([15e-6]), 0.02065)])
    assert none[0].identified
    fit_module._mark_spread(none, 0.0206, [(np.array([60e-6]), 0.02065)])
    assert not none[0].identified


def _ar1(rng: np.random.Generator, rho: float, lengths: list[int]) -> np.ndarray:
    """AR(1) noise of unit innovations, started afresh (stationary) in each piece."""
    out = []
    for n in lengths:
        x = np.empty(n)
        x[0] = rng.normal() / math.sqrt(1.0 - rho ** 2)
        for k in range(1, n):
            x[k] = rho * x[k - 1] + rng.normal()
        out.append(x)
    return np.concatenate(out)


@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_the_standard_errors_count_the_residuals_correlation(rho):
    # The mean of three channels of AR(1) noise, fitted as one parameter: its standard
    # error is sqrt(σ²/(1−ρ)² / N) (the long-run variance), where the white-noise formula
    # s²·(JᵀJ)⁻¹ gives sqrt(σ²/(1−ρ²) / N), 4.4 times less at ρ = 0.9.
    rng = np.random.default_rng(7)
    lengths = [500] * 12
    fun = np.concatenate([_ar1(rng, rho, lengths) for _ in fit_module.CHANNELS])
    jac = np.ones((len(fun), 1))
    spread = fit_module._uncertainty(jac, fun - fun.mean(), ["B"], lengths)
    truth = 1.0 / (1.0 - rho) / math.sqrt(len(fun))
    white = float(np.std(fun)) / math.sqrt(len(fun))
    assert spread.se[0] == pytest.approx(truth, rel=0.2)
    if rho:
        assert spread.se[0] > 3.0 * white and spread.width > 20.0
    else:
        assert spread.se[0] == pytest.approx(white, rel=0.1) and spread.width < 5.0


def test_the_long_run_covariance_pairs_no_samples_of_two_segments():
    # Each segment is simulated from its own measured start: its errors are not the last
    # segment's, and the lagged products stop at its edges.
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(400, 2)), rng.normal(size=(400, 2))
    both = np.concatenate([a, b])
    apart = fit_module.long_run(both, [400, 400], 30.0)
    np.testing.assert_allclose(apart, fit_module.long_run(a, [400], 30.0)
                               + fit_module.long_run(b, [400], 30.0))
    assert not np.allclose(apart, fit_module.long_run(both, [800], 30.0))
    assert fit_module.bandwidth(np.cumsum(both, axis=0), [400, 400]) <= 400.0
    assert fit_module.bandwidth(both[:3], [1, 1, 1]) == 1.0  # no lag within a piece
    with pytest.raises(ValueError, match="not 3 channels of 8 samples"):
        fit_module._uncertainty(np.ones((10, 1)), np.ones(10), ["B"], [4, 4])


def test_a_spring_at_zero_is_none_only_when_its_error_is_small():
    # A bound of 0 is a finding when the data put the value there to within a tenth of its
    # floor (100 N/m for K); with a larger error they do not say there is no spring.
    small = fit_module.Estimate("K", 0.0, 5.0, 1e3, True)
    fit_module._classify(small, -1)
    assert small.identified and small.reason == "at its lower bound 0: none in the data"
    large = fit_module.Estimate("K", 0.0, 30.0, 1e3, True)
    fit_module._classify(large, -1)
    assert not large.identified and "± 30 N/m" in large.reason and "not say" in large.reason


def test_a_refit_takes_the_excitation_from_the_recordings_config(bench_fit, tmp_path):
    # --from-run refits with what the recording had (config.json), not what the experiment
    # file says now: a band edited to 20 Hz since must not pass the band check on 150 Hz
    # data, nor the reverse. The fit's own settings (its windows) are the file's.
    config = bench_fit / "config.json"
    given = dataclasses.replace(IdentifySettings(), f_max_hz=20.0, start_s=0.7, fit_s=0.8)
    used, warnings = recorded_excitation(config, given, "x.toml", PERIOD, 24.0)
    assert (used.f_max_hz, used.start_s, used.fit_s) == (150.0, 1.0, 0.8)
    assert [w.split(":")[1] for w in warnings] == [" identify.f_max_hz", " identify.start_s"]
    doc = json.loads(config.read_text())
    edited = tmp_path / "config.json"
    edited.write_text(json.dumps({**doc, "identify": None}))  # a run from before
    kept, said = recorded_excitation(edited, given, "x.toml", PERIOD, 24.0)
    assert kept == given and said == [f"{edited} records no excitation: signal, amplitude_v, "
                                      "f_min_hz, f_max_hz, period_s, start_s, position_min_m, "
                                      "position_max_m are x.toml's"]
    for value, needle in (({**doc["identify"], "f_max_hz": "x"}, "identify.f_max_hz: "),
                          ("multisine", "identify: expected a table"),
                          ({"signal": "prbs"}, "identify.amplitude_v: missing")):
        edited.write_text(json.dumps({**doc, "identify": value}))
        with pytest.raises(ConfigError, match=f"^{edited}: {needle}"):
            recorded_excitation(edited, given, "x.toml", PERIOD, 24.0)
    edited.write_text("{")  # not JSON: not a config.json rig wrote, and not ignored
    with pytest.raises(RunFileError, match=f"^{edited}: "):
        recorded_excitation(edited, given, "x.toml", PERIOD, 24.0)
