"""The fit's equation-error first guess (rig.identify.initial) and the choice of the start.

A plant far from the prior (2.5× the mass, a valve four times slower and 1.2 ms of delay,
40 % less bulk modulus, 250 N of friction) stops the local output-error search in an optimum
that does not reproduce the recording. The two equations regressed on the recording put the
search next to the plant; the search then identifies it.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from rig.identify.fit import BY_NAME, PARAMS, Problem, _starting_point, fit, segments
from rig.identify.initial import first_guess
from rig.identify.render import _start_sentence
from rig.plant import load_plant
from test_identify_support import synthetic_recording

FIT = (300, 3300)  # samples fitted (3 s)


def _far_plant():
    bench = load_plant("bench")
    return bench, dataclasses.replace(bench, m=2.5 * bench.m, beta_e=0.6 * bench.beta_e,
                                      coulomb=250.0, valve_bw_hz=60.0, valve_zeta=0.6,
                                      delay_s=1.2e-3, B=1.5 * bench.B)


@pytest.fixture(scope="module")
def far():
    prior, truth = _far_plant()
    return prior, truth, synthetic_recording(truth, 4.0, seed=3, band=(0.5, 150.0))


def test_the_regressions_put_every_parameter_near_a_plant_far_from_the_prior(far):
    prior, truth, rec = far
    found = first_guess(rec, prior, FIT, fit_mass=True)
    guess = found.plants[0]  # the continuity's best split
    assert found.mass == guess.m and found.mass_rel_se < 0.03
    assert 1 < len(found.plants) <= 3  # other splits of the valve's lag and the delay too
    assert all(p.m == guess.m and p.B == guess.B for p in found.plants)
    for name in ("m", "B", "K", "beta_e", "Ct", "w", "coulomb"):  # linear in the regressions
        assert getattr(guess, name) == pytest.approx(getattr(truth, name), rel=0.06), name
    # the valve and delay come from a refined grid (the fit hardly moves them along the
    # ridge on which they trade, so the guess must be close)
    assert guess.valve_bw_hz == pytest.approx(truth.valve_bw_hz, rel=0.05)
    assert guess.valve_zeta == pytest.approx(truth.valve_zeta, rel=0.1)
    assert guess.delay_s == pytest.approx(truth.delay_s, rel=0.1)
    # the geometry and what the fit takes as known stay the prior's
    assert (guess.A, guess.Vt, guess.Cd, guess.ksv, guess.Ps) == (
        prior.A, prior.Vt, prior.Cd, prior.ksv, prior.Ps)


def test_a_fit_started_from_the_first_guess_identifies_the_far_plant(far):
    prior, truth, rec = far
    names = [p.name for p in PARAMS]
    window = (300, 2300)  # 2 s: enough here, and half the test's time
    guess = first_guess(rec, prior, window, fit_mass=True).plants[0]
    result = fit(rec, prior, names, window, (3300, 3999), 500, 150, guesses=[guess])
    assert result.started_from == "first guess" and result.failure is None
    for est in result.estimates:
        true = getattr(truth, est.name)
        if true:
            assert est.value == pytest.approx(true, rel=0.10), est
        # the search started at the guess's value (kept off the bounds by 1e-9 of the scale)
        assert est.start == pytest.approx(getattr(guess, est.name), rel=1e-6, abs=1e-6 * abs(
            getattr(prior, est.name) or BY_NAME[est.name].default))


def test_with_the_mass_held_the_guess_keeps_it_and_still_says_the_recordings():
    # The operator's mass is the fit's; the friction and damping start from the force
    # balance at that mass (not at the regressed one), and the regressed mass is kept apart
    # for the failure line to name.
    prior, truth = _far_plant()
    rec = synthetic_recording(truth, 3.0, seed=4, band=(0.5, 150.0))
    held = first_guess(rec, prior, (300, 2700), fit_mass=False)
    free = first_guess(rec, prior, (300, 2700), fit_mass=True)
    assert held.plants[0].m == prior.m and free.plants[0].m == pytest.approx(truth.m, rel=0.05)
    assert held.mass == free.mass and held.mass_rel_se == free.mass_rel_se
    assert held.plants[0].B != free.plants[0].B  # another mass, another balance
    assert abs(free.plants[0].B - truth.B) <= 0.06 * truth.B


def test_the_search_starts_from_whichever_reproduces_the_recording_better(far):
    prior, truth, rec = far
    names = ["m", "beta_e", "valve_bw_hz"]
    problem = Problem(rec, truth, names, segments(*FIT, 500), 150)
    lower, upper = np.zeros(3), np.full(3, 1e3)
    # the truth as the prior: a guess elsewhere is worse, and is not taken
    theta, started = _starting_point(problem, [prior], lower, upper)
    assert started == "prior" and np.allclose(theta, 1.0)
    # the far prior: the truth as the guess is taken
    problem = Problem(rec, prior, names, segments(*FIT, 500), 150)
    theta, started = _starting_point(problem, [prior, truth], lower, upper)
    assert started == "first guess"
    assert problem.params(theta).m == pytest.approx(truth.m)
    assert _starting_point(problem, (), lower, upper)[1] == "prior"


def test_a_recording_without_motion_gives_no_first_guess():
    prior, truth = _far_plant()
    rec = synthetic_recording(truth, 1.0, seed=3, amplitude=0.0)
    with pytest.raises(ValueError, match="the command did not change"):
        first_guess(rec, prior, (100, 900), fit_mass=True)
    with pytest.raises(ValueError, match="too few samples"):
        first_guess(rec, prior, (100, 120), fit_mass=True)
    moving = synthetic_recording(truth, 1.0, seed=3)
    moving.pa[500] = float("nan")  # a sample the A/D never gave
    with pytest.raises(ValueError, match="not finite"):
        first_guess(moving, prior, (100, 900), fit_mass=True)


def test_identify_md_says_where_the_search_started_and_why_not_from_the_guess():
    sentence = {
        (start, why): _start_sentence(SimpleNamespace(started_from=start),
                                      SimpleNamespace(no_guess=why))
        for start, why in (("first guess", None), ("prior", None),
                           ("prior", "no first guess from the recording (the piston hardly "
                                     "moved)"))}
    assert "started from the equation-error first guess" in sentence["first guess", None]
    assert sentence["prior", None].endswith(
        "the model reproduced the recording less well from the first guess")
    assert sentence["prior", "no first guess from the recording (the piston hardly moved)"
                    ].endswith(": no first guess from the recording (the piston hardly moved)")
