"""rig tune: short studies (--quick: two short references, one plant) through the stack.

Deterministic with a seed, resumable (the study in the out folder's SQLite goes on to the new
--trials), one line and exit 2 for bad input, and its gains.toml is a gain set `rig run` takes.
"""

from __future__ import annotations

import dataclasses
import signal

import optuna
import pytest

from rig.cli import main
from rig.config import load_rig, parse_experiment
from rig.errors import Interrupted
from rig.host.run import Run, RunRequest, run_experiment
from rig.margins.measure import WITHIN
from rig.margins.probe import plant_toml
from rig.plant import load_plant
from rig.tune.objective import RunScore, Scoring, raise_if_interrupted
from rig.tune.study import Objective, TuneSpec, open_study

QUICK = ["tune", "--quick", "--draws", "1", "--seed", "7", "--no-margins"]


def _trials(out):
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name="rig-tune-absmc", storage=f"sqlite:///{out / 'tune.db'}")
    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    return [t for t in study.trials if t.state in finished]


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    """A 3-trial ABSMC study, then the same command asking for 5."""
    out = tmp_path_factory.mktemp("tune") / "a"
    args = [*QUICK, "--controller", "absmc", "--out", str(out)]
    first = main([*args, "--trials", "3"])
    three = [(t.number, t.params, t.value) for t in _trials(out)]
    second = main([*args, "--trials", "5"])
    return out, first, second, three


def test_a_study_resumes_up_to_the_new_trial_count(resumed):
    out, first, second, three = resumed
    assert first in (0, 1) and second in (0, 1)
    assert len(three) == 3
    trials = _trials(out)
    assert len(trials) == 5
    assert [(t.number, t.params, t.value) for t in trials[:3]] == three
    assert trials[0].user_attrs["shipped"] is True  # the bench set is trial 0


def test_the_same_seed_gives_the_same_trials(resumed, tmp_path):
    *_, three = resumed
    other = tmp_path / "b"
    main([*QUICK, "--controller", "absmc", "--out", str(other), "--trials", "3"])
    assert [(t.number, t.params, t.value) for t in _trials(other)] == three


def test_a_stopped_trial_could_not_have_been_the_best(resumed):
    out, *_ = resumed
    trials = _trials(out)
    pruned = sum(t.state == optuna.trial.TrialState.PRUNED for t in trials)
    text = (out / "tune.md").read_text()
    assert f"{len(trials)} trials in the study, {pruned} of them stopped early" in text
    assert "## Goals" in text and "trials/min per worker" in text
    for t in trials:
        if t.state == optuna.trial.TrialState.PRUNED:
            # its lower bound had reached the best feasible score of the trials before it
            before = [p.value for p in trials
                      if p.number < t.number and p.user_attrs.get("feasible")]
            assert before and t.intermediate_values[t.last_step] >= min(before)
        elif t.user_attrs.get("feasible"):
            assert t.value == pytest.approx(max(t.intermediate_values.values()))


def test_the_report_says_how_every_trial_ended(resumed):
    """One row per outcome (a trip's cause, saturation, margins, pruned, feasible), counting
    every trial once: what an operator reads when no candidate was feasible."""
    out, *_ = resumed
    trials = _trials(out)
    text = (out / "tune.md").read_text()
    table = text.split("## How the trials ended")[1].split("##")[0]
    rows = [line.split("|")[1:3] for line in table.splitlines() if line.startswith("| ")][1:]
    assert sum(int(n) for n, _ in rows) == len(trials)
    outcomes = {t.user_attrs["outcome"] for t in trials}
    assert 1 <= len(rows) <= len(outcomes)  # trips differing only in numbers share a row
    complete = sum(bool(t.user_attrs.get("feasible")) for t in trials)
    assert complete == sum(int(n) for n, o in rows if "every constraint met" in o)
    for t in trials:  # the margins are probed first: a candidate that failed ran nothing else
        if t.user_attrs["outcome"].startswith("stopped first:"):
            assert not t.intermediate_values and not t.user_attrs["indices"]


def test_the_reports_rows_keep_the_studys_own_outcomes_whole():
    """Trips that differ only in their numbers share a row; the study's own outcome texts
    are kept as written (the spread check's names the fraction of the goals it probed)."""
    from types import SimpleNamespace

    from rig.tune.report import outcome_lines
    from rig.tune.study import OUTCOMES

    trips = [f"sine: stopped: oscillation (m rms): {v} beyond 0.0035 at t={t} s"
             for v, t in ((0.004, 1.2), (0.005, 0.9))]
    trials = [SimpleNamespace(user_attrs={"outcome": o})
              for o in (*trips, OUTCOMES["spread"], OUTCOMES["spread"])]
    rows = [line for line in outcome_lines(trials) if line.startswith("| ") and "---" not in line]
    assert f"| 2 | {OUTCOMES['spread']} |" in rows
    assert all(f"{f:g}" in OUTCOMES["spread"] for f in WITHIN)
    assert "| 2 | sine: stopped: oscillation (m rms): … beyond … at t=… s |" in rows


def test_the_lower_bound_rises_to_the_score_and_saturation_stops_early():
    scoring = Scoring(n=4, plants=2, planned_cycles=1000)
    bounds = []
    for plant, values, saturated in ((0, (1.0, 2.0), 0), (1, (0.5, 0.5), 30),
                                     (0, (3.0, 1.0), 0), (1, (0.5, 4.0), 10)):
        run = RunScore({f"i{k}": v for k, v in enumerate(values)},
                       {f"i{k}": v for k, v in enumerate(values)}, saturated, 500)
        scoring.add(plant, run)
        bounds.append(scoring.bound())
        assert not scoring.saturation_exceeds(0.05)  # 40 of 1000 allowed 50
    # plant 0: 1 + (2 + 10·1) + (3 + 10·1) + 1 = 27; plant 1: 0.5·3 + (4 + 10·1) = 15.5
    assert bounds == sorted(bounds) and bounds[-1] == pytest.approx(27.0 / 4)
    assert scoring.worst() == 0 and scoring.saturation() == pytest.approx(0.04)
    assert scoring.saturation_exceeds(0.035)


def test_an_index_worse_than_the_papers_outweighs_a_better_mean():
    """The trade a plain mean makes (the fourth identify→tune plant: one ratio at 1.33 bought
    with small others): every index at 0.5 but one at 1.33 has the lower mean (0.56 against
    0.7), and scores worse than every index at 0.7."""
    def score(values: list[float]) -> float:
        scoring = Scoring(n=len(values), plants=1, planned_cycles=1)
        named = {f"i{k}": v for k, v in enumerate(values)}
        scoring.add(0, RunScore(named, named))
        return scoring.bound()

    one_above = [0.5] * 13 + [1.33]
    assert sum(one_above) / 14 < 0.7
    assert score(one_above) == pytest.approx((6.5 + 1.33 + 3.3) / 14)  # 1.33 + 10·0.33
    assert score([0.7] * 14) == pytest.approx(0.7)
    assert score([0.7] * 14) < score(one_above)
    assert score([1.0] * 14) == pytest.approx(1.0)  # at the paper's: no charge


def test_gains_toml_is_a_gain_set_rig_run_accepts(resumed, tmp_path):
    out, *_ = resumed
    gains = out / "gains.toml"
    assert gains.is_file() and (out / "tune.md").is_file()
    best = min((t for t in _trials(out) if t.user_attrs.get("feasible")), key=lambda t: t.value)
    text = (out / "tune.md").read_text()
    assert f"Best: trial {best.number}" in text
    exp = parse_experiment({"name": "tuned", "duration_s": 0.5,
                            "controller": {"name": "absmc", "gain_set": str(gains)}}, "test")
    summary = run_experiment(RunRequest(rig=load_rig(None), experiment=exp, lockstep=True,
                                        record=False, quiet=True, out_dir=tmp_path / "run"))
    assert summary["exit"] == "completed"
    assert main(["run", "--lockstep", "--no-record", "--quiet", "--duration", "0.3",
                 "--out", str(tmp_path / "run2"), str(_experiment(tmp_path, gains))]) == 0


def _experiment(folder, gains):
    path = folder / "exp.toml"
    path.write_text(f'name = "tuned"\n[controller]\nname = "absmc"\ngain_set = "{gains}"\n'
                    '[trajectory]\nkind = "sine"\namplitude_m = 0.06\nfrequency_hz = 1.0\n')
    return path


@pytest.mark.parametrize("argv, where", [
    (["--trials", "0"], "--trials"),
    (["--jobs", "-1"], "--jobs"),
    (["--spread", "1.5"], "--spread"),
    (["--worker"], "--worker"),
    (["--storage", "not-a-url"], "--storage"),
    (["--model", "no-such-plant.toml"], "no-such-plant.toml"),
])
def test_bad_input_is_one_line_and_exit_2(argv, where, tmp_path, capsys):
    assert _exit(["tune", "--out", str(tmp_path / "t"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rig") and "error" in err[0] and where in err[0]
    assert not (tmp_path / "t" / "tune.db").exists()


def _exit(argv) -> int:
    """main's status, or argparse's (it exits from inside parse_args)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_a_signal_that_stopped_a_run_ends_the_tune_and_is_no_trip():
    # A run stops safely on SIGINT/SIGTERM and returns; scored as a trip, the study went on.
    def stopped(signum):
        return {"exit": "stopped: …", "safety": {"stop_kind": "signal", "stop_signal": signum}}

    with pytest.raises(Interrupted) as info:
        raise_if_interrupted(stopped(signal.SIGTERM))
    assert info.value.signum == signal.SIGTERM
    with pytest.raises(Interrupted):
        raise_if_interrupted(stopped(signal.SIGINT))
    raise_if_interrupted({"exit": "stopped: tracking error (m): 0.03 beyond 0.03 at t=0.5 s",
                          "safety": {"stop_kind": "interlock", "stop_signal": None}})
    raise_if_interrupted({"exit": "completed"})  # a summary of an older version


def test_with_a_model_the_controllers_believe_it_as_the_emulator_runs_it(tmp_path):
    """--model is the bench as identified: the candidates' runs build their controllers on it
    (what the bench's rig will have as its [model] plant), not on the rig's `paper`."""
    model = dataclasses.replace(load_plant("bench"), name="identified", m=300.0, coulomb=150.0)
    path = tmp_path / "plant.toml"
    path.write_text(plant_toml(model))
    out = tmp_path / "t"
    spec = TuneSpec(rig=None, model=str(path), controller="absmc", trials=1, draws=2,
                    spread=0.2, seed=3, max_saturation=0.02, out=str(out),
                    storage=f"sqlite:///{out / 'tune.db'}", quick=True)
    out.mkdir()
    study, rig = open_study(spec, create=True)
    objective = Objective(spec, study, rig)
    for run_rig in objective.rigs:
        request = RunRequest(rig=run_rig, experiment=parse_experiment(
            {"name": "t", "duration_s": 0.1}, "t"), lockstep=True, record=False, quiet=True,
            out_dir=tmp_path / "run")
        believed = Run(request).model
        assert (believed.m, believed.coulomb) == (300.0, 150.0)
    assert load_rig(None).model_plant == "paper"  # the embedded rig itself is unchanged
    assert objective.fixed == {"valve_inverse": 1}  # the model has a 100 Hz valve to invert


@pytest.mark.parametrize("url", ["sqlite:///{tmp}/shared.db", "sqlite:///{tmp}/shared.db?timeout=5"])
def test_a_study_in_the_users_own_storage_is_not_deleted_by_another_out(tmp_path, url):
    """A study refused for other settings in a --storage the user gave: another --out would
    open the same database, so the line names the database's file, not --out."""
    from rig.errors import ConfigError

    storage = url.format(tmp=tmp_path)
    spec = TuneSpec(rig=None, model=None, controller="pid", trials=1, draws=1, spread=0.2,
                    seed=3, max_saturation=0.02, out=str(tmp_path / "a"), storage=storage,
                    quick=True)
    open_study(spec, create=True)
    other = dataclasses.replace(spec, max_saturation=0.05, out=str(tmp_path / "b"))
    with pytest.raises(ConfigError) as refused:
        open_study(other, create=True)
    assert str(refused.value).endswith(f"another --storage or delete {tmp_path / 'shared.db'}")


def test_a_shipped_trial_that_failed_is_queued_again_on_resume(tmp_path):
    # A Ctrl-C (or a kill) while the shipped set is scored leaves it failed: a resumed study
    # would never score it, and tune.md would have no shipped line to compare with.
    out = tmp_path / "q"
    out.mkdir()
    spec = TuneSpec(rig=None, model=None, controller="pid", trials=2, draws=1, spread=0.2,
                    seed=3, max_saturation=0.02, out=str(out),
                    storage=f"sqlite:///{out / 'tune.db'}", quick=True)
    study, _ = open_study(spec, create=True)
    trial = study.ask()  # takes the queued shipped set
    assert trial.user_attrs["shipped"]
    study.tell(trial, state=optuna.trial.TrialState.FAIL)
    study, _ = open_study(spec, create=True)
    waiting = study.get_trials(states=(optuna.trial.TrialState.WAITING,))
    assert len(waiting) == 1 and waiting[0].user_attrs["shipped"]
    study, _ = open_study(spec, create=True)  # and only once
    assert len(study.get_trials(states=(optuna.trial.TrialState.WAITING,))) == 1


def test_without_a_valve_in_the_model_no_candidate_inverts_one(resumed):
    out, *_ = resumed  # the embedded rig's model, `paper`: an ideal valve
    assert all("valve_inverse" not in t.user_attrs["gains"] for t in _trials(out))


def test_a_study_is_not_resumed_with_other_controllers(resumed, tmp_path, capsys):
    """The controllers' model is part of the study: resuming it with another --model (or the
    same file changed) is refused in one line, before a trial runs."""
    out, *_ = resumed
    before = len(_trials(out))
    argv = [*QUICK, "--controller", "absmc", "--out", str(out), "--trials", str(before + 1)]
    path = tmp_path / "plant.toml"
    path.write_text(plant_toml(load_plant("bench")))
    assert _exit([*argv, "--model", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "model: made with None" in err[0] and "plant.toml" in err[0]
    assert err[0].endswith(f"use another --out or delete {out / 'tune.db'}")  # start afresh
    assert len(_trials(out)) == before


def test_with_two_workers_the_shipped_set_is_scored_once_before_they_start(tmp_path):
    # optuna's take of a queued trial is not atomic on SQLite: two workers could both take
    # the shipped set, and the second then died on telling it (one worker lost for the run).
    out = tmp_path / "jobs2"
    assert main([*QUICK, "--controller", "absmc", "--out", str(out), "--trials", "4",
                 "--jobs", "2"]) in (0, 1)
    trials = _trials(out)
    assert 4 <= len(trials) <= 5  # a worker finishes the trial it is on when the count is met
    shipped = [t for t in trials if t.user_attrs.get("shipped")]
    assert len(shipped) == 1 and shipped[0].number == 0
    assert all(shipped[0].datetime_complete <= t.datetime_start for t in trials[1:])
    assert (out / "gains.toml").exists()


def test_a_relative_out_folder_is_the_working_folders(tmp_path, monkeypatch):
    # The plant draws written to a relative --out were read from the rig profile's folder
    # (relative [emulator] plant paths are the profile's): "draws/draw-0.toml: no such file".
    monkeypatch.chdir(tmp_path)
    assert main([*QUICK, "--controller", "absmc", "--out", "rel", "--trials", "1"]) in (0, 1)
    assert (tmp_path / "rel" / "tune.md").exists()


def test_a_best_candidate_whose_linearised_loop_is_unstable_is_refused(tmp_path):
    """The fourth plant's SMC passes the probes and both quick references, and would be the
    best; its loop is unstable inside the boundary layer (tests/test_margins.py), so the
    study records it infeasible, for that reason, its constraint 1. The same law with its
    layer twice as wide, scored next, is complete and feasible."""
    from rig.tune.objective import INFEASIBLE
    from rig.tune.study import OUTCOMES
    from test_boundary_layer_support import SMC_PARAMS, fourth_rig

    _, model = fourth_rig(tmp_path, "unused")
    out = tmp_path / "t"
    out.mkdir()
    spec = TuneSpec(rig=None, model=str(model), controller="smc", trials=2, draws=2,
                    spread=0.2, seed=3, max_saturation=0.02, out=str(out),
                    storage=f"sqlite:///{out / 'tune.db'}", quick=True)
    study, rig = open_study(spec, create=True)
    objective = Objective(spec, study, rig)
    shipped = study.ask()  # the queued bench set: not the point here
    study.tell(shipped, state=optuna.trial.TrialState.FAIL)
    done = []
    for params in (SMC_PARAMS, {**SMC_PARAMS, "phi": 2.0 * SMC_PARAMS["phi"]}):
        study.enqueue_trial(params)
        trial = study.ask()
        value = objective(trial)
        study.tell(trial, value)
        done.append((value, study.trials[-1]))
    (value, narrow), (wide_value, wide) = done
    assert value == INFEASIBLE and narrow.user_attrs["feasible"] is False
    assert narrow.user_attrs["outcome"] == OUTCOMES["linear"]
    assert narrow.user_attrs["complete"] is False and len(narrow.user_attrs["indices"]) > 0
    assert narrow.system_attrs["constraints:linear"] == 1.0  # optuna's key for set_constraint
    assert narrow.system_attrs["constraints:margins"] == -1.0  # probed first, and held
    assert wide.user_attrs["outcome"] == OUTCOMES["complete"] and wide.user_attrs["feasible"]
    assert wide_value < INFEASIBLE



def _score_trial(tmp_path, plants, controller="absmc", params=None, quick=True):
    """One candidate scored by an Objective whose study has these plants: the queued bench
    set, or `params` in its place."""
    out = tmp_path / f"t{len(list(tmp_path.iterdir()))}"
    out.mkdir()
    spec = TuneSpec(rig=None, model=None, controller=controller, trials=1, draws=len(plants),
                    spread=0.2, seed=3, max_saturation=0.02, out=str(out),
                    storage=f"sqlite:///{out / 'tune.db'}", quick=quick)
    study, rig = open_study(spec, create=True)
    study.set_user_attr("plants", [dataclasses.asdict(p) for p in plants])
    objective = Objective(spec, study, rig)
    if params is not None:
        study.tell(study.ask(), state=optuna.trial.TrialState.FAIL)  # the shipped set
        study.enqueue_trial(params)
    trial = study.ask()
    value = objective(trial)
    study.tell(trial, value)
    return value, study.trials[-1]


def test_a_best_candidate_under_its_margins_on_another_draw_is_refused(tmp_path):
    """The bench ABSMC set holds +6 dB and +1 ms on the bench plant, and with 30 % more mass
    it is stable as it is and on both quick references but limit-cycles at +6 dB
    (tests/test_margins.py probes that loop). Scored on the bench plant alone it is kept; with
    the heavier plant as the second draw it is refused as the best, for that reason, after
    running everything: only the first draw is probed before the references."""
    from rig.tune.objective import INFEASIBLE
    from rig.tune.study import OUTCOMES

    bench = load_plant("bench")
    heavy = dataclasses.replace(bench, name="bench-m-x1.3", m=1.3 * bench.m)
    alone, kept = _score_trial(tmp_path, [bench])
    assert kept.user_attrs["outcome"] == OUTCOMES["complete"] and alone < INFEASIBLE
    value, refused = _score_trial(tmp_path, [bench, heavy])
    assert value == INFEASIBLE and refused.user_attrs["feasible"] is False
    assert refused.user_attrs["outcome"] == OUTCOMES["spread"]
    scores = refused.user_attrs["plant_scores"]
    assert len(scores) == 2 and all(score > 0 for score in scores)  # both plants ran
    assert refused.system_attrs["constraints:spread"] == 1.0
    assert all(refused.system_attrs[f"constraints:{key}"] == -1.0
               for key in ("margins", "interlock", "saturation", "linear"))


def test_a_best_candidate_that_trips_after_the_tuners_window_is_refused(tmp_path):
    """A PID tuned on the 80 Hz identify → tune plant scores the tuner's 2.5 s multisine
    cleanly and trips the oscillation interlock at 2.6 s of the study's 5 s record: it meets
    every other constraint, runs every reference, and is refused for that trip, which its
    outcome names."""
    from rig.tune.objective import INFEASIBLE

    bench = load_plant("bench")
    slow_valve = dataclasses.replace(bench, name="valve-80hz", valve_bw_hz=80.0, delay_s=4e-4,
                                     coulomb=200.0)
    value, refused = _score_trial(tmp_path, [slow_valve], "pid",
                                  {"kp": 214.8, "ki": 4012.0, "kd": 7.73}, quick=False)
    assert value == INFEASIBLE and refused.user_attrs["feasible"] is False
    assert refused.user_attrs["indices"]["multisine M_e"] is not None  # its window ran clean
    outcome = refused.user_attrs["outcome"]
    assert outcome.startswith("multisine: stopped: oscillation") and "full length" in outcome
    assert refused.system_attrs["constraints:full_length"] == 1.0
    assert all(refused.system_attrs[f"constraints:{key}"] == -1.0
               for key in ("margins", "interlock", "saturation", "linear", "spread"))


def test_the_tuners_stochastic_window_is_as_intense_as_the_studys_whole_record():
    """The tuner scores a short window of the stochastic record; its acceleration and jerk are
    within 5 % of the record's over the study's window (from 0.5 s to 2.0 s they were 24 % and
    22 % lower: the tuned σ_e read 20 % better than the whole record's)."""
    import numpy as np

    from rig.trajectory import make_reference
    from rig.tune.objective import REFERENCES, study_reference

    tune = next(r for r in REFERENCES if r.key == "stochastic")
    study = study_reference("stochastic")
    params = dict(study.trajectory)
    ref = make_reference(params.pop("kind"), **params)
    t = np.arange(0.0, study.duration_s, 1e-3)
    samples = np.array([ref.sample(x) for x in t])
    whole = t >= study.start_s
    window = (t >= tune.start_s) & (t < tune.duration_s)
    for column in (2, 3):  # acceleration, jerk
        ratio = samples[window, column].std() / samples[whole, column].std()
        assert abs(ratio - 1.0) <= 0.05, (column, ratio)
